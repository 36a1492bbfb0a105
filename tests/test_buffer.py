import numpy as np
import pytest
import torch

from rcp_modules.data.buffer import load_windows, make_replay_buffer, window_dataset
from rcp_modules.keys import ACTION, ACTION_CHUNK, ACTION_IS_PAD, ANCHOR, OBSERVATION
from tests.helpers import episode, write


def counting_episode(n, offset):
    ep = episode(n, seed=offset)
    ep.actions = (offset + np.arange(n, dtype=np.float32))[:, None].repeat(8, axis=1)
    ep.obs["anchor"] = ep.actions.copy()
    return ep


def test_windows_and_padding_at_episode_boundaries():
    data = window_dataset([counting_episode(5, 0), counting_episode(3, 100)], horizon=4)
    assert data.shape == (8,)
    chunks = data[ACTION_CHUNK][..., 0]
    # Episode 0: steps 0..4; windows past the end repeat action 4 and are flagged.
    assert chunks[0].tolist() == [0, 1, 2, 3]
    assert chunks[3].tolist() == [3, 4, 4, 4]
    assert data[ACTION_IS_PAD][3].tolist() == [False, False, True, True]
    assert chunks[4].tolist() == [4, 4, 4, 4]
    # Episode 1 never borrows from episode 0 (and vice versa).
    assert chunks[5].tolist() == [100, 101, 102, 102]
    assert data[ACTION_IS_PAD][7].tolist() == [False, True, True, True]
    assert data["episode"].tolist() == [0] * 5 + [1] * 3
    torch.testing.assert_close(data[ANCHOR][:, 0], data[ACTION][:, 0])


@pytest.mark.parametrize("storage", ["tensor", "memmap"])
def test_replay_buffer_samples_windows(tmp_path, storage):
    data = window_dataset([counting_episode(20, 0), counting_episode(30, 1000)], horizon=16)
    buffer = make_replay_buffer(
        data, batch_size=64, storage=storage, scratch_dir=tmp_path / "memmap"
    )
    batch = buffer.sample()
    assert batch.shape == (64,)
    assert batch[ACTION_CHUNK].shape == (64, 16, 8)
    assert batch[ACTION_IS_PAD].shape == (64, 16)
    assert batch[OBSERVATION, "agentview_image"].dtype == torch.uint8
    assert batch[OBSERVATION, "agentview_image"].shape == (64, 3, 8, 6)
    first = batch[ACTION_CHUNK][:, 0, 0]
    torch.testing.assert_close(first, batch[ACTION][:, 0])  # each window starts at its own step


def test_load_windows_uses_the_split(tmp_path):
    path = write(
        tmp_path / "demos.hdf5", [episode(5, seed=i) for i in range(4)], valid_fraction=0.25
    )
    train = load_windows(path, horizon=4, split="train", action_space_name="joint_position")
    valid = load_windows(path, horizon=4, split="valid", action_space_name="joint_position")
    assert train.shape == (15,) and valid.shape == (5,)
    assert ANCHOR in train.keys(include_nested=True)


def test_bad_arguments():
    with pytest.raises(ValueError, match="no episodes"):
        window_dataset([], 4)
    with pytest.raises(ValueError, match="storage"):
        make_replay_buffer(window_dataset([episode(3)], 2), 4, storage="disk")


def test_an_observation_history_concatenates_past_steps_and_the_window_starts_at_the_oldest():
    ep = episode(6, image=False)
    windows = window_dataset([ep], horizon=4, history=2)
    state = torch.as_tensor(ep.obs["object-state"])  # [T, 10]
    actions = torch.as_tensor(ep.actions)  # [T, A]
    history = windows[OBSERVATION, "object-state"]
    torch.testing.assert_close(history[0], torch.cat([state[0], state[0]]))  # first step repeated
    torch.testing.assert_close(history[3], torch.cat([state[2], state[3]]))  # oldest first
    torch.testing.assert_close(windows[ACTION_CHUNK][3], actions[2:6])  # a[t-1] .. a[t+2]
    torch.testing.assert_close(windows[ACTION_CHUNK][0, 1:], actions[:3])
    pad = windows[ACTION_IS_PAD]
    assert pad[0].tolist() == [True, False, False, False]  # before the episode
    assert pad[5].tolist() == [False, False, True, True]  # after it
    assert not pad[1:4].any()
    assert window_dataset([ep], horizon=4, history=1)[OBSERVATION, "object-state"].shape == (6, 10)
    with pytest.raises(ValueError, match="low-dimensional entries only"):
        window_dataset([episode(6)], horizon=4, history=2)
    with pytest.raises(ValueError, match=r"history must be in \[1, horizon=4\]"):
        window_dataset([ep], horizon=4, history=5)
