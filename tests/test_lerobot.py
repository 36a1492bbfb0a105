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

from rcp_modules.data.lerobot import ROBOSUITE_META, read_lerobot, write_lerobot  # noqa: E402
from rcp_modules.data.robomimic import read_robomimic  # noqa: E402
from tests.helpers import episode, write  # noqa: E402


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


def test_a_dataset_written_by_lerobot_itself_reads_as_our_episodes(tmp_path):
    features = {
        "observation.state": {"dtype": "float32", "shape": (9,), "names": None},
        "observation.images.front": {"dtype": "image", "shape": (6, 4, 3), "names": ["height", "width", "channels"]},
        "action": {"dtype": "float32", "shape": (7,), "names": None},
    }  # fmt: skip
    theirs = LeRobotDataset.create(
        "local/theirs", fps=10, features=features, root=tmp_path / "d", use_videos=False
    )
    rng = np.random.default_rng(0)
    for length in (6, 3):
        for _ in range(length):
            theirs.add_frame({
                "observation.state": rng.normal(size=9).astype(np.float32),
                "observation.images.front": rng.integers(0, 256, (6, 4, 3), dtype=np.uint8),
                "action": rng.normal(size=7).astype(np.float32),
                "task": "push the block",
            })  # fmt: skip
        theirs.save_episode()
    theirs.finalize()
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
