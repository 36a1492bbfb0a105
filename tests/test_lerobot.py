"""LeRobot datasets: ours converted and loaded by LeRobot's own class, LeRobot's own read by ours."""

import json
import subprocess
import sys

import numpy as np
import pytest

LeRobotDataset = pytest.importorskip(
    "lerobot.datasets.lerobot_dataset",
    reason="the lerobot package is not installed (bash scripts/install_lerobot.sh)",
).LeRobotDataset

from hydra import compose, initialize_config_dir  # noqa: E402

from rcp_modules.data.anchors import RECORDED  # noqa: E402
from rcp_modules.data.buffer import load_windows  # noqa: E402
from rcp_modules.data.collect import CollectConfig, env_args  # noqa: E402
from rcp_modules.data.errors import DatasetError  # noqa: E402
from rcp_modules.data.lerobot import ROBOSUITE_META, read_lerobot, write_lerobot  # noqa: E402
from rcp_modules.data.robomimic import RobomimicWriter, read_robomimic  # noqa: E402
from rcp_modules.train import recipe  # noqa: E402
from tests.helpers import episode, write  # noqa: E402
from tests.test_recipe import ROOT, recipe_command  # noqa: E402


@pytest.fixture(autouse=True)
def offline(monkeypatch):
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")


def test_our_file_converted_loads_in_lerobot_with_our_frames_fps_features_and_episodes(tmp_path):
    demos = [episode(5), episode(7, seed=1), episode(4, seed=2)]
    source = write(tmp_path / "demos.hdf5", demos)
    out = tmp_path / "lerobot"
    done = subprocess.run(
        [sys.executable, "-m", "rcp_modules.data.convert", str(source), str(out), "format=lerobot"],
        capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr[-2000:]
    theirs = LeRobotDataset("local/demos", root=out)
    assert (theirs.num_episodes, theirs.num_frames, theirs.fps) == (3, 16, 20)
    assert {"observation.robot0_joint_pos", "observation.object-state", "action"} <= set(
        theirs.meta.features
    )
    assert theirs.meta.features["observation.images.agentview"]["shape"] == [8, 6, 3] or tuple(
        theirs.meta.features["observation.images.agentview"]["shape"]
    ) == (8, 6, 3)
    lengths = [int(theirs.meta.episodes[i]["length"]) for i in range(3)]
    assert lengths == [5, 7, 4]
    frame = theirs[5 + 2]  # episode 1, step 2
    assert int(frame["episode_index"]) == 1 and int(frame["frame_index"]) == 2
    np.testing.assert_allclose(frame["action"].numpy(), demos[1].actions[2])
    np.testing.assert_allclose(
        frame["observation.robot0_joint_pos"].numpy(), demos[1].obs["robot0_joint_pos"][2]
    )
    meta = json.loads((out / ROBOSUITE_META).read_text())
    assert meta["env_args"]["env_name"] == "Lift" and meta["filter_keys"]["valid"] == [2]
    back = read_lerobot(out)  # and ours reads it back as it was written
    for original, read in zip(read_robomimic(source), back, strict=True):
        np.testing.assert_array_equal(read.actions, original.actions)
        for key, value in original.obs.items():
            np.testing.assert_array_equal(read.obs[key], value)
    with pytest.raises(FileExistsError, match="exists"):
        write_lerobot(source, out)


def video_frame(episode, t, size=(32, 48)):
    """A frame that survives lossy video coding: two flat bands whose shades step with ``t``."""
    image = np.full((*size, 3), 30 * episode, np.uint8)  # [H, W, 3]
    image[: size[0] // 2, :, 0] = 10 * t  # t < 20
    image[size[0] // 2 :, :, 1] = 200 - 10 * t
    return image


def lerobots_own_dataset(root, lengths=(6, 3), image=True, video=False, size=(32, 48)):
    """A dataset written by LeRobot's own ``LeRobotDataset.create``/``add_frame``, not by ours:
    with a camera stored as images, or as an mp4 video (``video``)."""
    features = {
        "observation.state": {"dtype": "float32", "shape": (9,), "names": None},
        "action": {"dtype": "float32", "shape": (7,), "names": None},
    }
    shape = (*size, 3) if video else (6, 4, 3)
    if image or video:
        features["observation.images.front"] = {
            "dtype": "video" if video else "image", "shape": shape,
            "names": ["height", "width", "channels"],
        }  # fmt: skip
    theirs = LeRobotDataset.create("local/theirs", fps=10, features=features, root=root, use_videos=video)  # fmt: skip
    rng = np.random.default_rng(0)
    for n, length in enumerate(lengths):
        for t in range(length):
            frame = {
                "observation.state": rng.normal(size=9).astype(np.float32),
                "action": rng.normal(size=7).astype(np.float32),
                "task": "push the block",
            }
            if video:
                frame["observation.images.front"] = video_frame(n, t, size)
            elif image:
                frame["observation.images.front"] = rng.integers(0, 256, shape, dtype=np.uint8)
            theirs.add_frame(frame)
        theirs.save_episode()
    theirs.finalize()
    return root


def test_a_dataset_written_by_lerobot_itself_reads_as_our_episodes(tmp_path):
    lerobots_own_dataset(tmp_path / "d")
    ours = read_lerobot(tmp_path / "d")
    assert [len(e) for e in ours] == [6, 3] and [e.name for e in ours] == ["episode_0", "episode_1"]
    assert sorted(ours[0].obs) == ["front_image", "state"]
    assert (
        ours[0].obs["front_image"].shape == (6, 3, 6, 4)
        and ours[0].obs["front_image"].dtype == np.uint8
    )
    loaded = LeRobotDataset("local/theirs", root=tmp_path / "d")
    np.testing.assert_allclose(ours[1].actions[0], loaded[6]["action"].numpy())
    np.testing.assert_allclose(ours[1].obs["state"][2], loaded[8]["observation.state"].numpy())
    image = (
        (loaded[0]["observation.images.front"].numpy() * 255).round().astype(np.uint8)
    )  # [3, H, W]
    np.testing.assert_array_equal(ours[0].obs["front_image"][0], image)


def recipe_config(tmp_path, *overrides):
    with initialize_config_dir(str(ROOT / "recipes" / "config"), version_base=None):
        return compose("bc_rcp", [*overrides, f"data.cache_dir={tmp_path / 'cache'}"])


def test_a_converted_dataset_is_a_recipes_data_path_and_one_without_its_env_has_none(tmp_path):
    source = tmp_path / "demos.hdf5"
    with RobomimicWriter(source, env_args(CollectConfig(env="Lift"))) as writer:
        for seed in range(4):
            writer.add(episode(20, image=False, seed=seed))
    out = write_lerobot(source, tmp_path / "lerobot")
    keys = ["env.proprio_keys=[robot0_joint_pos]", "env.object_keys=[object-state]"]
    plan = recipe.plan_run(recipe_config(tmp_path, f"data.path={out}", *keys), set(keys))
    converted = recipe.ensure_demos(plan.cfg, progress=False)
    assert converted.parent == tmp_path / "cache" and plan.cfg.env.name == "Lift"
    again = recipe.plan_run(recipe_config(tmp_path, f"data.path={out}", *keys), set(keys))
    assert again.cfg.data.path == str(converted)  # converted once
    obs_keys = ["robot0_joint_pos", "anchor"]
    windows = load_windows(converted, 4, "train", obs_keys, "joint_position")
    assert windows["action_chunk"].shape[1:] == (4, 8)
    (out / ROBOSUITE_META).unlink()  # now no simulator behind it: nothing to evaluate in
    plan = recipe.plan_run(recipe_config(tmp_path, f"data.path={out}"))
    assert plan.cfg.env.name is None and plan.cfg.env.action_space == RECORDED


def test_a_dataset_written_by_lerobot_itself_trains_through_the_recipe(tmp_path):
    root = lerobots_own_dataset(tmp_path / "d", lengths=(20,) * 10, image=False)
    run_dir = tmp_path / "run"
    command = recipe_command(
        tmp_path, run_dir, f"data.path={root}", "train.steps=4", "train.val_every=2",
        "train.warmup_steps=1",
    )  # fmt: skip
    command.remove("env=Lift")
    done = subprocess.run(command, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    assert "NOTHING WAS EVALUATED" in done.stdout
    results = json.loads((run_dir / "results.json").read_text())
    assert results["evaluated"] is False and results["train_steps"] == 4
    assert results["n_train_windows"] == 180 and results["n_valid_windows"] == 20  # by episode
    assert {"l1_level0", "l1_level1", "l1_cascade"} <= set(results["validation"])
    assert results["onnx"]["max_abs_err"] <= 1e-4 and (run_dir / "policy.onnx").is_file()


def test_a_camera_stored_as_video_reads_as_our_images_frame_by_frame(tmp_path):
    """LeRobot's own writer encodes the camera to one mp4 for both episodes; ours decodes each
    episode's frames at its timestamps (AV1 is lossy: within a few shades of what was written)."""
    lerobots_own_dataset(tmp_path / "d", lengths=(6, 4), video=True)
    ours = read_lerobot(tmp_path / "d")
    assert [len(e) for e in ours] == [6, 4] and sorted(ours[0].obs) == ["front_image", "state"]
    for n, read in enumerate(ours):
        images = read.obs["front_image"]
        assert images.shape == (len(read), 3, 32, 48) and images.dtype == np.uint8
        written = np.stack([np.moveaxis(video_frame(n, t), -1, 0) for t in range(len(read))])
        error = np.abs(images.astype(int) - written.astype(int)).mean(axis=(1, 2, 3))
        assert error.max() < 6, error  # the next frame's shades are 10 apart
    (
        tmp_path / "d" / "videos" / "observation.images.front" / "chunk-000" / "file-000.mp4"
    ).write_bytes(b"not a video")
    with pytest.raises(DatasetError, match=r"file-000\.mp4: cannot decode"):
        read_lerobot(tmp_path / "d")


def test_a_dataset_with_a_video_camera_trains_through_the_recipe_on_images(tmp_path):
    root = lerobots_own_dataset(tmp_path / "d", lengths=(20,) * 6, video=True, size=(84, 84))
    run_dir = tmp_path / "run"
    command = recipe_command(
        tmp_path, run_dir, f"data.path={root}", "obs=rgb", "train.steps=2", "train.val_every=2",
        "train.warmup_steps=1", "train.batch_size=4",
    )  # fmt: skip
    command.remove("env=Lift")
    done = subprocess.run(command, capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stderr[-3000:]
    assert "obs.cameras=['front']" in done.stdout + done.stderr
    results = json.loads((run_dir / "results.json").read_text())
    assert results["evaluated"] is False and results["train_steps"] == 2
