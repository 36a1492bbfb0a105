import h5py
import numpy as np
import pytest

from rcp_modules.data.buffer import load_windows
from rcp_modules.data.errors import DatasetError
from rcp_modules.data.robomimic import (
    RobomimicWriter,
    demo_names,
    read_env_args,
    read_masks,
    read_robomimic,
)
from rcp_modules.data.validate import check_demo_file
from tests.helpers import episode, write


def test_round_trip(tmp_path):
    episodes = [episode(5 + i, seed=i) for i in range(4)]
    path = write(tmp_path / "demos.hdf5", episodes)
    with h5py.File(path) as f:
        assert f["data"].attrs["total"] == sum(len(e) for e in episodes)
        assert f["data/demo_0"].attrs["num_samples"] == 5
        assert f["data/demo_0/obs/agentview_image"].shape == (5, 8, 6, 3)  # robomimic: HWC on disk
        assert f["data/demo_0"].attrs["model_file"] == "<mujoco/>"
        for key in ("obs", "next_obs", "actions", "states", "rewards", "dones"):
            assert key in f["data/demo_3"]
    assert read_env_args(path)["env_name"] == "Lift"
    assert demo_names(path, "train") == ["demo_0", "demo_1", "demo_2"]
    assert demo_names(path, "valid") == ["demo_3"]
    loaded = read_robomimic(path, with_states=True)
    for original, back in zip(episodes, loaded, strict=True):
        for key, value in original.obs.items():
            np.testing.assert_array_equal(back.obs[key], value)
        np.testing.assert_array_equal(back.actions, original.actions)
        np.testing.assert_array_equal(back.states, original.states)
        np.testing.assert_array_equal(back.dones, original.dones)
    assert [e.name for e in read_robomimic(path, split="valid")] == ["demo_3"]


def test_selected_keys_and_derived_anchor(tmp_path):
    path = write(tmp_path / "demos.hdf5", [episode(4, image=False)])
    (ep,) = read_robomimic(
        path, obs_keys=["robot0_joint_pos", "anchor"], action_space_name="joint_position"
    )
    assert sorted(ep.obs) == ["anchor", "robot0_joint_pos"]
    np.testing.assert_array_equal(ep.obs["anchor"][:, :7], ep.obs["robot0_joint_pos"])
    # the gripper state, as the env gives it: the sign of the previous command (they are fractional here)
    np.testing.assert_array_equal(ep.obs["anchor"][:, 7], np.r_[-1.0, np.sign(ep.actions[:-1, 7])])
    (osc,) = read_robomimic(path, obs_keys=["anchor"], action_space_name="osc_delta")
    np.testing.assert_array_equal(osc.obs["anchor"][:, :6], 0.0)


def test_writer_publishes_only_complete_files(tmp_path):
    path = tmp_path / "demos.hdf5"
    with pytest.raises(RuntimeError), RobomimicWriter(path, {}) as writer:
        writer.add(episode())
        raise RuntimeError("crash while collecting")
    assert not path.exists()
    assert not list(tmp_path.iterdir())


def corrupt(path, edit):
    with h5py.File(path, "a") as f:
        edit(f)
    return path


@pytest.mark.parametrize(
    ("edit", "match"),
    [
        (lambda f: f.move("data", "other"), r"missing group 'data'"),
        (
            lambda f: f.__delitem__("data/demo_1/obs"),
            r"demo 'demo_1', key 'obs': missing group 'obs'",
        ),
        (
            lambda f: f.__delitem__("data/demo_1/actions"),
            r"demo 'demo_1', key 'actions': missing dataset",
        ),
        (
            lambda f: f["data/demo_1/actions"].__setitem__((2, 3), np.nan),
            r"demo 'demo_1', key 'actions': NaN or inf at step 2",
        ),
        (
            lambda f: f["data/demo_0/actions"].__setitem__((4, 0), np.inf),
            r"demo 'demo_0', key 'actions': NaN or inf at step 4",
        ),
        (
            lambda f: f["data/demo_1/obs/object"].__setitem__((0, 0), np.nan),
            r"demo 'demo_1', key 'obs/object': contains NaN",
        ),
        (
            lambda f: (
                f.__delitem__("data/demo_1/actions"),
                f.create_dataset("data/demo_1/actions", shape=(0, 8), dtype="f4"),
            ),
            r"demo 'demo_1', key 'actions': expected a non-empty",
        ),
        (
            lambda f: (
                f.__delitem__("data/demo_1/obs/object"),
                f.create_dataset("data/demo_1/obs/object", data=np.zeros((3, 10), "f4")),
            ),
            r"demo 'demo_1', key 'obs/object': has 3 steps, 'actions' has 6",
        ),
        (
            lambda f: f["data/demo_0"].attrs.__setitem__("num_samples", 9),
            r"demo 'demo_0', key 'num_samples'",
        ),
        (lambda f: f.__delitem__("mask"), r"missing split 'mask/train'"),
        (
            lambda f: (
                f.__delitem__("data/demo_1/actions"),
                f.create_dataset("data/demo_1/actions", data=np.full((6, 8), b"0.5")),
            ),
            r"demo 'demo_1', key 'actions': expected a float array, got dtype \|S3",
        ),
        (
            lambda f: (
                f.__delitem__("data/demo_0/obs/object"),
                f.create_dataset("data/demo_0/obs/object", data=np.full((5, 10), b"x")),
            ),
            r"demo 'demo_0', key 'obs/object': expected a numeric array, got dtype \|S1",
        ),
        (
            lambda f: (
                f.__delitem__("data/demo_0/obs/agentview_image"),
                f.create_dataset("data/demo_0/obs/agentview_image", data=np.zeros((5, 8, 6, 3))),
            ),
            r"demo 'demo_0', key 'obs/agentview_image': expected uint8 images, got dtype float64",
        ),
    ],
)
def test_invalid_files_name_file_demo_and_key(tmp_path, edit, match):
    path = corrupt(
        write(tmp_path / "bad.hdf5", [episode(5), episode(6, seed=1)], valid_fraction=0.0), edit
    )
    with pytest.raises(DatasetError, match=match) as info:
        read_robomimic(path, split="train")
    assert str(path) in str(info.value)


def test_missing_observation_key_lists_available(tmp_path):
    path = write(tmp_path / "demos.hdf5", [episode(3, image=False)])
    with pytest.raises(
        DatasetError,
        match=r"key 'obs/cube_pos': missing observation; the demo has \['object', 'robot0_joint_pos'\]",
    ):
        read_robomimic(path, obs_keys=["cube_pos"])


def test_missing_file(tmp_path):
    with pytest.raises(DatasetError, match="no such file"):
        read_robomimic(tmp_path / "nope.hdf5")


def test_cannot_write_empty_episode(tmp_path):
    with (
        RobomimicWriter(tmp_path / "x.hdf5", {}) as writer,
        pytest.raises(ValueError, match="empty"),
    ):
        writer.add(episode(0, image=False))


def test_writer_keeps_given_demo_names_and_masks(tmp_path):
    masks = {"train": ["demo_10"], "valid": ["demo_9"], "20_percent": ["demo_9"]}
    path = tmp_path / "named.hdf5"
    with RobomimicWriter(path, {}, masks=masks) as writer:
        writer.add(episode(), "demo_10")
        writer.add(episode(), "demo_9")
        with pytest.raises(ValueError, match="demo 'demo_9' is written already"):
            writer.add(episode(), "demo_9")
    assert read_masks(path) == masks
    assert demo_names(path) == ["demo_9", "demo_10"]
    bad = tmp_path / "bad.hdf5"
    unwritten = r"masks name demos that were not written: \['demo_3'\]"
    with (
        pytest.raises(ValueError, match=unwritten),
        RobomimicWriter(bad, {}, masks={"train": ["demo_3"]}) as writer,
    ):
        writer.add(episode())
    assert not list(tmp_path.glob("bad*"))


@pytest.mark.parametrize(
    ("damage", "match"),
    [
        (lambda raw: raw[: len(raw) // 2], r"not a readable HDF5 file .*truncated or corrupt"),
        (lambda raw: b"\x00" * 64 + raw[64:], r"not a readable HDF5 file .*truncated or corrupt"),
        (lambda raw: b"not an hdf5 file", r"not a readable HDF5 file"),
    ],
)
def test_a_truncated_or_corrupt_file_is_named_with_what_to_do(tmp_path, damage, match):
    path = write(tmp_path / "demos.hdf5", [episode(5), episode(6, seed=1)])
    path.write_bytes(damage(path.read_bytes()))
    for read in (read_robomimic, read_env_args, demo_names):
        with pytest.raises(DatasetError, match=match) as info:
            read(path)
        assert str(info.value).startswith(f"{path}: ") and "copy or collect it again" in str(
            info.value
        )


def test_a_file_without_demos_or_windows_of_an_empty_split_are_refused(tmp_path):
    path = write(tmp_path / "demos.hdf5", [episode(5), episode(6, seed=1)], valid_fraction=0.0)
    with h5py.File(path, "a") as f:
        del f["mask/valid"]
        f["mask"].create_dataset("valid", data=np.array([], dtype="S8"))
    assert read_robomimic(path, split="valid") == []  # an empty split is a split
    with pytest.raises(DatasetError, match=r"demos.hdf5: key 'mask/valid': no demos"):
        load_windows(path, 4, split="valid", action_space_name=None)
    with h5py.File(path, "a") as f:
        for name in list(f["data"]):
            del f["data"][name]
    with pytest.raises(DatasetError, match=r"demos.hdf5: key 'data': no demos"):
        read_robomimic(path)


@pytest.mark.parametrize(
    ("edit", "match"),
    [
        (lambda f: f["data/demo_1/actions"].__setitem__((2, 3), np.nan), r"demo 'demo_1', key 'actions': NaN or inf at step 2"),
        (lambda f: f["data/demo_0/obs/object"].__setitem__((1, 0), -np.inf), r"demo 'demo_0', key 'obs/object': contains NaN or inf"),
        (lambda f: f.__delitem__("data/demo_1/actions"), r"demo 'demo_1', key 'actions': missing dataset"),
        (lambda f: [f["data"].__delitem__(n) for n in list(f["data"])], r"key 'data': no demos"),
    ],
)  # fmt: skip
def test_the_recipes_first_check_refuses_what_the_reader_refuses(tmp_path, edit, match):
    path = write(tmp_path / "demos.hdf5", [episode(5), episode(6, seed=1)])
    check_demo_file(path)  # a good file passes
    check_demo_file(None)  # so does a run without one
    corrupt(path, edit)
    with pytest.raises(DatasetError, match=match) as info:
        check_demo_file(path)
    assert str(info.value).startswith(f"{path}: ")
    truncated = tmp_path / "cut.hdf5"
    truncated.write_bytes(path.read_bytes()[:100])
    with pytest.raises(DatasetError, match=r"cut.hdf5: not a readable HDF5 file"):
        check_demo_file(truncated)


def test_the_recipes_first_check_loads_no_torch():
    """``recipes/bc_*.py`` check ``data.path`` before importing the recipe: in seconds."""
    import subprocess
    import sys

    code = "import sys, rcp_modules.data.validate; print('torch' in sys.modules)"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.strip() == "False"
