"""robomimic files in and out: env metadata, key names, a user's file through the recipe."""

import json
import shutil
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from rcp_modules.data.buffer import load_windows
from rcp_modules.data.collect import CollectConfig, collect, make_env, record_episode
from rcp_modules.data.env_meta import controller_action_space, dataset_env
from rcp_modules.data.errors import DatasetError
from rcp_modules.data.playback import make_env_from_metadata, play_back
from rcp_modules.data.robomimic import read_dataset_env, read_meta, read_robomimic
from rcp_modules.train import recipe
from rcp_modules.train.checkpoint import load_checkpoint
from rcp_modules.train.dataset_config import (
    ConfigError,
    DefaultsGaveWay,
    configure_from_dataset,
    explicit_keys,
)
from tests.test_recipe import TINY

ROOT = Path(__file__).resolve().parents[1]

# robomimic v1.5's Lift datasets, as robomimic documents them: robosuite <= 1.4's OSC_POSE part
# config, robomimic's own env flags, "object" for robosuite's "object-state".
ROBOMIMIC_OSC_POSE = {
    "type": "OSC_POSE",
    "input_max": 1,
    "input_min": -1,
    "output_max": [0.05, 0.05, 0.05, 0.5, 0.5, 0.5],
    "output_min": [-0.05, -0.05, -0.05, -0.5, -0.5, -0.5],
    "kp": 150,
    "damping": 1,
    "impedance_mode": "fixed",
    "kp_limits": [0, 300],
    "damping_limits": [0, 10],
    "position_limits": None,
    "orientation_limits": None,
    "uncouple_pos_ori": True,
    "control_delta": True,
    "interpolation": None,
    "ramp_ratio": 0.2,
}
ROBOMIMIC_ENV_ARGS = {
    "env_name": "Lift",
    "env_version": "1.4.1",
    "type": 1,
    "env_kwargs": {
        "has_renderer": False,
        "has_offscreen_renderer": False,
        "ignore_done": True,
        "use_object_obs": True,
        "use_camera_obs": False,
        "control_freq": 20,
        "controller_configs": ROBOMIMIC_OSC_POSE,
        "robots": ["Panda"],
        "camera_depths": False,
        "camera_heights": 84,
        "camera_widths": 84,
        "camera_names": ["agentview", "robot0_eye_in_hand"],
        "reward_shaping": False,
    },
}
ROBOMIMIC_OBS = {
    "object-state": "object",
    "robot0_eef_pos": "robot0_eef_pos",
    "robot0_eef_quat": "robot0_eef_quat",
    "robot0_gripper_qpos": "robot0_gripper_qpos",
    "robot0_joint_pos": "robot0_joint_pos",
    "robot0_joint_vel": "robot0_joint_vel",
}


def write_robomimic_layout(path: Path, episodes, env_args=ROBOMIMIC_ENV_ARGS, n_valid: int = 1):
    """A file laid out as robomimic's datasets are, written with h5py alone: demos named from
    demo_0 (so demo_10 follows demo_9), masks as byte strings, ``ep_meta`` attrs, no anchor."""
    names = [f"demo_{i}" for i in range(len(episodes))]
    with h5py.File(path, "w") as f:
        data = f.create_group("data")
        data.attrs["env_args"] = json.dumps(env_args)
        data.attrs["total"] = sum(len(ep.actions) for ep in episodes)
        for name, ep in zip(names, episodes, strict=True):
            demo = data.create_group(name)
            demo.attrs["num_samples"] = len(ep.actions)
            demo.attrs["model_file"] = ep.model_file
            demo.attrs["ep_meta"] = json.dumps({"lang": "lift the cube"})
            for section, obs in (("obs", ep.obs), ("next_obs", ep.next_obs)):
                for ours, theirs in ROBOMIMIC_OBS.items():
                    demo.create_dataset(f"{section}/{theirs}", data=obs[ours].astype(np.float64))
            demo.create_dataset("actions", data=ep.actions.astype(np.float64))
            demo.create_dataset("states", data=ep.states)
            demo.create_dataset("rewards", data=ep.rewards.astype(np.float64))
            demo.create_dataset("dones", data=ep.dones.astype(np.int64))
        train = sorted(names[: len(names) - n_valid], key=lambda n: int(n[5:]))
        f.create_dataset("mask/train", data=np.array(train, dtype="S"))
        f.create_dataset("mask/valid", data=np.array(names[len(names) - n_valid :], dtype="S"))
    return path


@pytest.fixture(scope="module")
def osc_episodes():
    """Three successful Lift demos in robosuite's OSC_POSE delta action space."""
    env = make_env(CollectConfig(env="Lift", action_space="osc_delta", progress=False))
    try:
        episodes = [record_episode(env, seed) for seed in range(3)]
    finally:
        env.close()
    assert all(ep is not None for ep in episodes)
    return episodes


@pytest.fixture(scope="module")
def robomimic_file(osc_episodes, tmp_path_factory):
    # 11 demos (the three repeated) so that the numeric order of names matters
    episodes = [osc_episodes[i % 3] for i in range(11)]
    return write_robomimic_layout(tmp_path_factory.mktemp("rm") / "lift_osc.hdf5", episodes)


def config(*overrides: str):
    with initialize_config_dir(str(ROOT / "recipes" / "config"), version_base=None):
        return compose("bc_rcp", list(overrides))


def test_controller_configs_give_the_action_space():
    assert controller_action_space(ROBOMIMIC_OSC_POSE) == "osc_delta"  # robosuite <= 1.4
    composite = {"type": "BASIC", "body_parts": {"right": {"type": "OSC_POSE"}}}
    assert controller_action_space(composite) == "osc_delta"  # >= 1.5, delta by default
    absolute = {
        "type": "BASIC",
        "body_parts": {"right": {"type": "JOINT_POSITION", "input_type": "absolute"}},
    }
    assert controller_action_space(absolute) == "joint_position"
    for unknown in ({"type": "JOINT_VELOCITY"}, {"type": "OSC_POSE", "control_delta": False}):
        with pytest.raises(ValueError, match=r"no action space here \(OSC_POSE with delta"):
            controller_action_space(unknown)


def test_collected_files_carry_robomimic_env_args(tmp_path):
    path = collect(CollectConfig(env="Lift", n=1, out=str(tmp_path / "lift.hdf5"), progress=False))
    with h5py.File(path) as f:
        env_args = json.loads(f["data"].attrs["env_args"])
        assert "object" in f["data/demo_0/obs"] and "object-state" not in f["data/demo_0/obs"]
        model_file = f["data/demo_0"].attrs["model_file"]
        states = f["data/demo_0/states"][()]
        actions = f["data/demo_0/actions"][()]
    assert set(env_args) == {"env_name", "type", "env_kwargs"}
    meta = read_meta(path)
    assert meta["action_space"] == "joint_position" and meta["collect"]["n"] == 1
    assert "joint positions" in meta["anchor"] and meta["format_version"] == 2

    # what robomimic's EnvRobosuite and playback_dataset.py do: env from env_args, reset to the
    # model and first state, the actions open loop
    env = make_env_from_metadata(env_args)
    try:
        arm = env.robots[0].part_controllers["right"]
        assert type(arm).__name__ == "JointPositionController" and arm.input_type == "absolute"
        assert play_back(env, model_file, states, actions)
        assert not play_back(env, model_file, states, actions[:5])
    finally:
        env.close()

    described = read_dataset_env(path)
    assert (described.task, described.robot, described.action_space) == (
        "Lift",
        "Panda",
        "joint_position",
    )
    (episode,) = read_robomimic(path, obs_keys=["object-state", "robot0_eef_pos"])
    assert episode.obs["object-state"].shape[-1] == 10


def test_two_arm_files_carry_robomimic_env_args_and_read_back(tmp_path):
    path = collect(
        CollectConfig(env="TwoArmLift", n=1, out=str(tmp_path / "lift2.hdf5"), progress=False)
    )
    with h5py.File(path) as f:
        env_args = json.loads(f["data"].attrs["env_args"])
        model_file = f["data/demo_0"].attrs["model_file"]
        states = f["data/demo_0/states"][()]
    kwargs = env_args["env_kwargs"]
    assert kwargs["robots"] == ["Panda", "Panda"] and kwargs["env_configuration"] == "opposed"
    assert read_meta(path)["anchor"].startswith("per robot, robot0 first")
    (episode,) = read_robomimic(path)
    assert episode.actions.shape[1] == 16 and episode.obs["anchor"].shape[1] == 16

    env = make_env_from_metadata(env_args)  # robosuite.make(env_name, **env_kwargs)
    try:
        assert env.action_dim == 16 and env.env_configuration == "opposed"
        assert play_back(env, model_file, states, episode.actions)
    finally:
        env.close()
    described = read_dataset_env(path)
    assert (described.task, described.robot, described.action_space) == (
        "TwoArmLift",
        "Panda",
        "joint_position",
    )

    # data.path alone: the env and a proprio token per robot come from the file
    cfg = configure_from_dataset(config(f"data.path={path}"), set())
    two_arm = OmegaConf.load(ROOT / "recipes" / "config" / "env" / "TwoArmLift.yaml")
    assert cfg.env.name == "TwoArmLift" and cfg.env.horizon == two_arm.horizon
    assert list(cfg.env.proprio_keys) == list(two_arm.proprio_keys)

    with h5py.File(path, "a") as f:  # a robomimic file stores no anchor: the reader derives it
        del f["data/demo_0/obs/anchor"]
    (derived,) = read_robomimic(path, action_space_name="joint_position")
    np.testing.assert_array_equal(derived.obs["anchor"], episode.obs["anchor"])
    windows = load_windows(path, horizon=8, split=None, obs_keys=["robot1_eef_pos", "anchor"])
    assert windows["action_chunk"].shape[1:] == (8, 16)
    with h5py.File(path, "a") as f:
        del f["data/demo_0/obs/robot1_joint_pos"]
    with pytest.raises(ConfigError, match=r"needs \['robot1_joint_pos'\] \(or 'anchor'\)"):
        configure_from_dataset(config(f"data.path={path}"), set())


def test_files_of_earlier_versions_still_read(tmp_path):
    path = tmp_path / "v1.hdf5"
    env_args = {
        "env_name": "Stack",
        "type": 1,
        "env_kwargs": {
            "robots": ["Panda"],
            "action_space": "joint_position",
            "cameras": [],
            "image_size": 84,
            "horizon": 400,
            "control_freq": 20,
        },
    }
    with h5py.File(path, "w") as f:
        f.create_group("data").attrs["env_args"] = json.dumps(env_args)
        f.create_dataset("data/demo_0/obs/object-state", data=np.zeros((4, 10), "f4"))
        f.create_dataset("data/demo_0/obs/robot0_joint_pos", data=np.zeros((4, 7), "f4"))
        f.create_dataset("data/demo_0/actions", data=np.zeros((4, 8), "f4"))
    described = read_dataset_env(path)
    assert (described.task, described.action_space, described.horizon) == (
        "Stack",
        "joint_position",
        400,
    )
    assert described.controller_configs is None  # the action space's own, as written then
    for name in ("object-state", "object"):
        (episode,) = read_robomimic(
            path, obs_keys=[name, "anchor"], action_space_name="joint_position"
        )
        assert sorted(episode.obs) == ["anchor", "object-state"]


def test_a_robomimic_layout_file_gives_the_run_its_env(robomimic_file):
    described = read_dataset_env(robomimic_file)
    assert described.action_space == "osc_delta"
    assert described.robosuite_kwargs["ignore_done"] is True
    cfg = configure_from_dataset(config(f"data.path={robomimic_file}"), set())
    assert (cfg.env.name, cfg.env.action_space, cfg.env.horizon) == ("Lift", "osc_delta", 300)
    assert list(cfg.env.object_keys) == ["object-state"]
    kwargs = recipe.env_kwargs(cfg)
    assert kwargs["controller_configs"]["type"] == "OSC_POSE" and kwargs["reward_shaping"] is False
    # eval.reward_shaping turns the evaluation env's shaped reward on over the file's False
    cfg.eval.reward_shaping = True
    assert recipe.env_kwargs(cfg, evaluation=True)["reward_shaping"] is True
    assert recipe.env_kwargs(cfg)["reward_shaping"] is False
    # the user may name the object key as the file does
    named = config(f"data.path={robomimic_file}", "env.object_keys=[object]")
    assert list(configure_from_dataset(named, {"env.object_keys"}).env.object_keys) == [
        "object-state"
    ]
    episodes = read_robomimic(robomimic_file, action_space_name="osc_delta")
    assert [e.name for e in episodes] == [f"demo_{i}" for i in range(11)]  # demo_10 last
    assert [e.name for e in read_robomimic(robomimic_file, split="valid")] == ["demo_10"]
    np.testing.assert_array_equal(episodes[0].obs["anchor"][:, :6], 0.0)


@pytest.mark.parametrize(
    ("overrides", "match"),
    [
        (["env=Stack"], r"env.name=Stack contradicts .*which has Lift"),
        (
            ["env.action_space=joint_position"],
            r"env.action_space=joint_position contradicts .*osc_delta",
        ),
        (
            ["env.proprio_keys=[robot0_eef_vel_lin]"],
            r"env.proprio_keys asks for 'robot0_eef_vel_lin'",
        ),
        (["obs=rgb"], r"obs.cameras asks for 'agentview_image'.*render them"),
    ],
)
def test_a_config_that_contradicts_the_file_is_refused_before_any_demo_loads(
    robomimic_file, tmp_path, monkeypatch, overrides, match
):
    def no_loading(*args, **kwargs):
        raise AssertionError("demos were loaded before the config was checked")

    monkeypatch.setattr(recipe, "load_windows", no_loading)
    overrides = [f"data.path={robomimic_file}", *overrides]
    with pytest.raises(ConfigError, match=match) as info:
        recipe.run(config(*overrides), tmp_path / "run", explicit=explicit_keys(overrides))
    assert str(robomimic_file) in str(info.value)
    assert not (tmp_path / "run" / "checkpoint.pt").exists()


def edited_copy(source: Path, path: Path, drop=(), add=()) -> Path:
    """``source`` copied to ``path`` with the obs ``drop`` deleted from every demo and the
    uint8 image obs ``add`` (zeros) added to each."""
    shutil.copy(source, path)
    with h5py.File(path, "a") as f:
        for demo in f["data"].values():
            n = demo["actions"].shape[0]
            for name in drop:
                del demo[f"obs/{name}"]
            for name in add:
                demo.create_dataset(f"obs/{name}", data=np.zeros((n, 84, 84, 3), np.uint8))
    return path


def gave_way(cfg, explicit=()) -> tuple:
    """``cfg`` configured from its file, with the message of the one warning that says what gave way."""
    with pytest.warns(DefaultsGaveWay) as caught:
        configured = configure_from_dataset(cfg, set(explicit))
    (warning,) = [w for w in caught if issubclass(w.category, DefaultsGaveWay)]
    return configured, str(warning.message)


def test_defaults_the_file_lacks_give_way_and_the_run_says_so_once(robomimic_file, tmp_path):
    no_velocities = edited_copy(robomimic_file, tmp_path / "novel.hdf5", drop=["robot0_joint_vel"])
    cfg, said = gave_way(config(f"data.path={no_velocities}"))  # the file: Lift, OSC
    assert list(cfg.env.proprio_keys) == [
        "robot0_eef_pos",
        "robot0_eef_quat",
        "robot0_gripper_qpos",
    ]
    assert "env.proprio_keys=" in said and "['robot0_joint_vel'], which the file lacks" in said
    assert str(no_velocities) in said
    with pytest.warns(DefaultsGaveWay, match="robot0_joint_vel"):  # the run's own step
        plan = recipe.plan_run(config(f"data.path={no_velocities}"), set())
    assert "robot0_joint_vel" not in plan.cfg.env.proprio_keys
    named = ["env.proprio_keys=[robot0_eef_pos,robot0_joint_vel]"]
    with pytest.raises(ConfigError, match=r"env.proprio_keys asks for 'robot0_joint_vel'"):
        configure_from_dataset(config(f"data.path={no_velocities}", *named), explicit_keys(named))

    one_camera = edited_copy(robomimic_file, tmp_path / "cam.hdf5", add=["agentview_image"])
    cfg, said = gave_way(config(f"data.path={one_camera}", "obs=rgb"), {"obs.name"})
    assert list(cfg.obs.cameras) == ["agentview"] and "['robot0_eye_in_hand']" in said
    both = ["obs.cameras=[agentview,robot0_eye_in_hand]"]
    with pytest.raises(ConfigError, match=r"obs.cameras asks for 'robot0_eye_in_hand_image'"):
        configure_from_dataset(config(f"data.path={one_camera}", "obs=rgb", *both), {"obs.cameras"})

    no_object = edited_copy(robomimic_file, tmp_path / "noobj.hdf5", drop=["object"])
    cfg, said = gave_way(config(f"data.path={no_object}"))
    assert cfg.obs.object_state is False and "obs.object_state=false" in said
    with pytest.raises(ConfigError, match=r"env.object_keys asks for 'object-state'"):
        configure_from_dataset(config(f"data.path={no_object}", "obs.object_state=true"),
                               {"obs.object_state"})  # fmt: skip


def test_the_files_control_frequency_and_horizon_replace_the_defaults(robomimic_file, tmp_path):
    path = tmp_path / "freq.hdf5"
    shutil.copy(robomimic_file, path)
    env_args = json.loads(json.dumps(ROBOMIMIC_ENV_ARGS))
    env_args["env_kwargs"].update(control_freq=10, horizon=500)
    with h5py.File(path, "a") as f:
        f["data"].attrs["env_args"] = json.dumps(env_args)
    cfg, said = gave_way(config(f"data.path={path}"))
    assert (cfg.env.control_freq, cfg.env.horizon) == (10, 500)
    assert "env.horizon=500 from the file's env_args, not the default 300" in said
    with pytest.raises(ConfigError, match=r"env.control_freq=20 contradicts .*which has 10"):
        configure_from_dataset(config(f"data.path={path}", "+env.control_freq=20"),
                               {"env.control_freq"})  # fmt: skip
    longer = configure_from_dataset(config(f"data.path={path}", "env.horizon=800"), {"env.horizon"})
    assert longer.env.horizon == 800  # the evaluation's episodes: the user's to lengthen


def truncated(path: Path) -> None:
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])


def emptied(path: Path) -> None:
    with h5py.File(path, "a") as f:
        for name in list(f["data"]):
            del f["data"][name]


def poisoned(demo: str, key: str, value: float):
    def poison(path: Path) -> None:
        with h5py.File(path, "a") as f:
            f[f"data/{demo}/{key}"][3, 0] = value

    return poison


@pytest.mark.parametrize(
    ("damage", "match"),
    [
        (truncated, r"not a readable HDF5 file .*truncated or corrupt"),
        (emptied, r"key 'data': no demos"),
        (poisoned("demo_4", "actions", np.nan), r"demo 'demo_4', key 'actions': NaN or inf at step 3"),
        (poisoned("demo_2", "obs/robot0_eef_pos", np.inf), r"demo 'demo_2', key 'obs/robot0_eef_pos': contains NaN or inf"),
    ],
)  # fmt: skip
def test_a_bad_file_is_refused_by_the_recipe_before_any_training(
    robomimic_file, tmp_path, monkeypatch, damage, match
):
    def no_training(*args, **kwargs):
        raise AssertionError("training started on a bad file")

    monkeypatch.setattr(recipe, "train_policy", no_training)
    path = tmp_path / "bad.hdf5"
    shutil.copy(robomimic_file, path)
    damage(path)
    with pytest.raises(DatasetError, match=match) as info:
        recipe.run(config(f"data.path={path}"), tmp_path / "run", explicit={"data.path"})
    assert str(info.value).startswith(f"{path}: ")


def test_an_unknown_controller_is_a_clear_error(osc_episodes, tmp_path):
    env_args = json.loads(json.dumps(ROBOMIMIC_ENV_ARGS))
    env_args["env_kwargs"]["controller_configs"] = {"type": "JOINT_VELOCITY"}
    path = write_robomimic_layout(tmp_path / "vel.hdf5", osc_episodes, env_args)
    with pytest.raises(DatasetError, match=r"vel.hdf5: key 'env_args': controller JOINT_VELOCITY"):
        read_dataset_env(path)
    with pytest.raises(ValueError, match=r"one robot is supported"):
        dataset_env({**ROBOMIMIC_ENV_ARGS, "env_kwargs": {"robots": ["Panda", "Panda"]}})
    two_models = {"robots": ["Panda", "Sawyer"], "controller_configs": {}}
    with pytest.raises(ValueError, match=r"two of one model"):
        dataset_env({"env_name": "TwoArmLift", "env_kwargs": two_models})


def test_explicit_keys_of_a_command_line():
    assert explicit_keys(["env=Stack", "+model.overrides.dropout=0", "data.path=x.hdf5"]) == {
        "env.name",
        "model.overrides.dropout",
        "data.path",
    }


def test_a_robomimic_layout_file_trains_and_evaluates_with_data_path_alone(
    robomimic_file, tmp_path
):
    run_dir = tmp_path / "run"
    command = [
        sys.executable,
        str(ROOT / "recipes" / "bc_rcp.py"),
        f"data.path={robomimic_file}",
        "progress=false",
        f"hydra.run.dir={run_dir}",
        *TINY,
        "train.steps=4",
        "train.warmup_steps=1",
        "train.val_every=2",
        "eval.episodes=1",
        "eval.horizon=20",
    ]
    done = subprocess.run(command, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    results = json.loads((run_dir / "results.json").read_text())
    assert results["env"] == "Lift" and results["n_episodes"] == 1
    saved = load_checkpoint(run_dir / "checkpoint.pt")["config"]["env"]
    assert saved["action_space"] == "osc_delta" and saved["object_keys"] == ["object-state"]
    assert results["n_train_windows"] == sum(
        len(ep) for ep in read_robomimic(robomimic_file, split="train")
    )


def test_robomimic_reads_our_files_and_makes_their_env(tmp_path):
    """robomimic 0.3.0's own SequenceDataset and env metadata on a collected file (optional)."""
    pytest.importorskip(
        "robomimic",
        reason="robomimic is not installed (pip install --no-deps robomimic==0.3.0 termcolor)",
    )
    import robomimic.utils.file_utils as FileUtils
    import robomimic.utils.obs_utils as ObsUtils
    from robomimic.utils.dataset import SequenceDataset

    path = collect(CollectConfig(env="Lift", n=2, out=str(tmp_path / "lift.hdf5"), progress=False))
    keys = ["robot0_eef_pos", "object"]
    ObsUtils.initialize_obs_utils_with_obs_specs({"obs": {"low_dim": keys, "rgb": []}})
    dataset = SequenceDataset(
        hdf5_path=str(path),
        obs_keys=keys,
        dataset_keys=["actions"],
        seq_length=10,
        hdf5_cache_mode="all",
        filter_by_attribute="train",
    )
    sample = dataset[0]
    assert sample["obs"]["object"].shape == (10, 10) and sample["actions"].shape == (10, 8)

    env_meta = FileUtils.get_env_metadata_from_dataset(dataset_path=str(path))
    # robomimic's EnvRobosuite imports mujoco_py, which robosuite 1.5 no longer uses:
    # make_env_from_metadata makes the robosuite.make call it makes, with its flags
    env = make_env_from_metadata(env_meta)
    try:
        assert env.action_dim == 8
    finally:
        env.close()
