import json
import shutil

import h5py
import numpy as np
import pytest

from rcp_modules.data.collect import CollectConfig, collect
from rcp_modules.data.env_meta import dataset_env
from rcp_modules.data.errors import DatasetError
from rcp_modules.data.render import RenderConfig, main, render, rendered_env_args
from rcp_modules.data.robomimic import read_dataset_env, read_env_args, read_meta, read_robomimic

CAMERAS = ["agentview", "robot0_eye_in_hand"]
SIZE = 32
STEPS = 4
"""Demos are cut to their first steps: each rendered step costs about 0.15 s here."""
NAMES = {"demo_0": "demo_7", "demo_1": "demo_10"}
"""IN's demos are renamed: OUT keeps names that the writer would not give, in numeric order."""
MASKS = {"train": ["demo_10"], "valid": ["demo_7"], "20_percent": ["demo_7"]}


def _cut(src: h5py.Group, dst: h5py.Group) -> None:
    dst.attrs.update(src.attrs)
    for key, item in src.items():
        if isinstance(item, h5py.Group):
            _cut(item, dst.create_group(key))
        else:
            dst.create_dataset(key, data=item[:STEPS])


@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    """Two collected Lift demos, cut and renamed, low-dim only as robomimic's v1.5 files, and
    the agentview images that collect recorded for them (``[T, H, W, 3]``)."""
    root = tmp_path_factory.mktemp("render")
    config = CollectConfig(
        env="Lift",
        n=2,
        out=str(root / "full.hdf5"),
        cameras=["agentview"],
        image_size=SIZE,
        progress=False,
    )
    full = collect(config)
    path, recorded = root / "lift.hdf5", {}
    with h5py.File(full) as src, h5py.File(path, "w") as dst:
        data = dst.create_group("data")
        data.attrs.update(src["data"].attrs)
        env_args = json.loads(src["data"].attrs["env_args"])
        env_args["env_kwargs"].update(use_camera_obs=False, has_offscreen_renderer=False)
        data.attrs["env_args"] = json.dumps(env_args)
        data.attrs["total"] = STEPS * len(NAMES)
        for old, new in NAMES.items():
            _cut(src["data"][old], data.create_group(new))
            recorded[new] = data[new]["obs/agentview_image"][()]
            del data[new]["obs/agentview_image"], data[new]["next_obs/agentview_image"]
            data[new].attrs["num_samples"] = STEPS
        for split, names in MASKS.items():
            dst.create_dataset(f"mask/{split}", data=np.array(names, dtype="S"))
    return path, recorded


@pytest.fixture(scope="module")
def rendered(demos):
    path, _ = demos
    out = path.with_name("image.hdf5")
    main([str(path), str(out), f"cameras=[{','.join(CAMERAS)}]", f"size={SIZE}", "progress=false"])
    return out


def test_images_have_the_layout_and_show_the_scene(demos, rendered):
    _, recorded = demos
    with h5py.File(rendered) as f:
        for name in NAMES.values():
            group = f["data"][name]
            obs = {c: group[f"obs/{c}_image"][()] for c in CAMERAS}
            for camera, images in obs.items():
                assert images.shape == (STEPS, SIZE, SIZE, 3)
                assert images.dtype == np.uint8
                assert images.std() > 10, f"{name} {camera}: a constant image"
                following = group[f"next_obs/{camera}_image"][()]
                assert following.shape == images.shape
                np.testing.assert_array_equal(following[:-1], images[1:])
                assert not np.array_equal(following[-1], images[-1])
            assert np.abs(obs["agentview"].astype(int) - obs["robot0_eye_in_hand"]).mean() > 10
            # what collect recorded, upright: re-rendering differs only by the obs lag (ATOL)
            error = np.abs(obs["agentview"].astype(int) - recorded[name]).mean()
            flipped = np.abs(obs["agentview"][:, ::-1].astype(int) - recorded[name]).mean()
            assert error < 1.0 < flipped, (error, flipped)
    (episode, _) = read_robomimic(rendered)
    assert episode.obs["agentview_image"].shape == (STEPS, 3, SIZE, SIZE)


def test_everything_else_is_copied(demos, rendered):
    path, _ = demos
    with h5py.File(path) as f, h5py.File(rendered) as g:
        assert list(g["data"]) == list(f["data"])
        for name in NAMES.values():
            src, dst = f["data"][name], g["data"][name]
            assert dict(dst.attrs) == dict(src.attrs)
            for key in ("actions", "rewards", "dones", "states"):
                np.testing.assert_array_equal(dst[key][()], src[key][()], err_msg=key)
            for section in ("obs", "next_obs"):
                images = {f"{c}_image" for c in CAMERAS}
                assert set(dst[section]) == set(src[section]) | images
                for key in src[section]:
                    assert dst[section][key].dtype == src[section][key].dtype
                    np.testing.assert_array_equal(dst[section][key][()], src[section][key][()])
        assert {k: list(v.asstr()[()]) for k, v in g["mask"].items()} == MASKS
        assert g["data"].attrs["total"] == STEPS * len(NAMES)
    kwargs = read_env_args(rendered)["env_kwargs"]
    assert kwargs["camera_names"] == CAMERAS
    assert kwargs["camera_heights"] == kwargs["camera_widths"] == SIZE
    assert kwargs["use_camera_obs"] and kwargs["has_offscreen_renderer"]
    assert kwargs["controller_configs"] == read_env_args(path)["env_kwargs"]["controller_configs"]
    assert read_dataset_env(rendered).cameras == CAMERAS
    meta = read_meta(rendered)
    assert meta["collect"] == read_meta(path)["collect"]
    assert meta["render"] == {"cameras": CAMERAS, "size": SIZE, "source": str(path.resolve())}


ROBOMIMIC_OBS = (
    "object",
    "robot0_eef_pos",
    "robot0_eef_quat",
    "robot0_gripper_qpos",
    "robot0_joint_pos",
)
"""The observations of robomimic's v1.5 low-dim files: no per-object keys, ``object`` is checked."""


@pytest.mark.parametrize(("keep", "key"), [(None, "cube_pos"), (ROBOMIMIC_OBS, "object")])
def test_a_state_of_another_scene_fails_and_writes_nothing(demos, tmp_path, keep, key):
    path = shutil.copy(demos[0], tmp_path / "lift.hdf5")
    with h5py.File(path, "a") as f:
        group = f["data/demo_10"]
        states, cube = group["states"][()], group["obs/cube_pos"][0]
        i = next(i for i in range(states.shape[1] - 2) if np.allclose(states[0, i : i + 3], cube))
        states[:, i] += 0.05  # the cube's free joint: 5 cm along x
        group["states"][...] = states
        for name in f["data"]:
            for section in ("obs", "next_obs"):
                for obs in set(f["data"][name][section]) - set(keep or f["data"][name][section]):
                    del f["data"][name][section][obs]
    out = tmp_path / "image.hdf5"
    match = rf"demo 'demo_10', key 'obs/{key}': step 0: .* 0\.05"
    with pytest.raises(DatasetError, match=match):
        render(RenderConfig(str(path), str(out), CAMERAS, SIZE, progress=False))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["lift.hdf5"]


@pytest.mark.slow  # 17 s: two rendering processes
def test_two_workers_render_as_one(demos, rendered, tmp_path):
    path, _ = demos
    out = tmp_path / "image.hdf5"
    render(RenderConfig(str(path), str(out), CAMERAS, SIZE, workers=2))
    with h5py.File(rendered) as f, h5py.File(out) as g:
        assert list(g["data"]) == list(f["data"])
        for name in NAMES.values():
            for camera in CAMERAS:
                key = f"obs/{camera}_image"
                np.testing.assert_array_equal(g["data"][name][key][()], f["data"][name][key][()])


def _without_env_args(path, tmp_path):
    copy = shutil.copy(path, tmp_path / "bare.hdf5")
    with h5py.File(copy, "a") as f:
        del f["data"].attrs["env_args"]
    return copy


@pytest.mark.parametrize(
    ("args", "error", "match"),
    [
        (["missing.hdf5", "out.hdf5"], FileNotFoundError, r"missing\.hdf5: no such file"),
        (["IN", "IN"], ValueError, r"OUT .* is IN"),
        (
            ["IN", "out.hdf5", "cameras=[agentview,nocam]"],
            ValueError,
            r"unknown camera \['nocam'\]",
        ),
        (["IN", "out.hdf5", "size=0"], ValueError, r"size must be >= 1"),
        (["IN"], ValueError, r"expected IN and OUT"),
        (["BARE", "out.hdf5"], DatasetError, r"bare\.hdf5: no env_args"),
    ],
)
def test_cli_rejects(demos, tmp_path, monkeypatch, args, error, match):
    monkeypatch.chdir(tmp_path)
    files = {"IN": str(demos[0]), "BARE": str(_without_env_args(demos[0], tmp_path))}
    with pytest.raises(error, match=match):
        main([files.get(a, a) for a in args])
    assert not (tmp_path / "out.hdf5").exists()


def test_env_args_of_a_format_1_file_become_robosuite_arguments():
    env_args = {"env_name": "Lift", "type": 1, "env_kwargs": {"action_space": "osc_delta"}}
    rendered = rendered_env_args(env_args, ["agentview"], 64)
    kwargs = rendered["env_kwargs"]
    assert "action_space" not in kwargs and "controller_configs" in kwargs
    assert kwargs["camera_names"] == ["agentview"] and kwargs["camera_heights"] == 64
    env = dataset_env(rendered)
    assert (env.action_space, env.cameras, env.image_size) == ("osc_delta", ["agentview"], 64)


def test_fast_rendering_is_kept_across_demos_recorded_and_followed_by_a_run(demos, rendered):
    from rcp_modules.train.dataset_config import ConfigError, configure_from_dataset
    from tests.test_robomimic_files import config

    path, _ = demos
    out = path.with_name("fast.hdf5")
    render(RenderConfig(str(path), str(out), CAMERAS, SIZE, progress=False, fast_render=True))
    assert read_meta(out)["fast_render"] is True and read_meta(rendered)["fast_render"] is False
    fast_demos = read_robomimic(out, obs_keys=["agentview_image"])
    full_demos = read_robomimic(rendered, obs_keys=["agentview_image"])
    assert len(fast_demos) == len(NAMES)
    for fast, full in zip(fast_demos, full_demos, strict=True):  # each demo rebuilds its scene
        difference = np.abs(fast.obs["agentview_image"].astype(int) - full.obs["agentview_image"])
        assert difference.max() > 0 and difference.mean() < 10, fast.name
    # a run on a file takes its rendering; obs=rgb's own default gives way to it
    run = configure_from_dataset(config(f"data.path={rendered}", "obs=rgb"), {"obs.name"})
    assert run.obs.fast_render is False
    run = configure_from_dataset(config(f"data.path={out}", "obs=rgb_agentview"), {"obs.name"})
    assert run.obs.fast_render is True
    explicit = config(f"data.path={rendered}", "obs=rgb", "obs.fast_render=true")
    with pytest.raises(ConfigError, match=r"obs.fast_render=True contradicts"):
        configure_from_dataset(explicit, {"obs.name", "obs.fast_render"})
