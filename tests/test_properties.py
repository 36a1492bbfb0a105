"""Property-based tests (hypothesis): the tree arithmetic, windows at episode boundaries, the
robomimic reader's round trip."""

import tempfile
from pathlib import Path

import numpy as np
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from rcp_modules.data.buffer import window_dataset
from rcp_modules.data.robomimic import Episode, RobomimicWriter, read_robomimic
from rcp_modules.keys import ACTION_CHUNK, ACTION_IS_PAD
from rcp_modules.policy.tree import CascadeTree, split_segments

trees = st.tuples(st.integers(2, 6), st.integers(1, 5)).filter(lambda kd: kd[0] ** kd[1] <= 4096)


@settings(max_examples=60, deadline=None)
@given(trees)
def test_tree_levels_nest_and_split_into_the_next_level(kd):
    k, depth = kd
    tree = CascadeTree(k, depth)
    horizon = tree.horizon
    last = tree.output_indices(depth - 1).flatten()
    assert torch.equal(last, torch.arange(horizon))
    table = tree.segments
    assert torch.isclose(table.weight.sum(), torch.tensor(1.0))
    for level in range(depth):
        outputs = tree.output_indices(level)  # [N, k]
        assert outputs.shape == (k**level, k)
        assert torch.equal(outputs.diff(dim=-1), torch.full((k**level, k - 1), tree.stride(level)))
        starts, ends = tree.start_indices(level), tree.end_indices(level)
        assert torch.equal(ends[:-1], starts[1:])  # segments tile the level
        assert tree.end_is_open(level).tolist() == [False] * (k**level - 1) + [True]
        per_level = table.weight[table.level == level].sum()
        assert torch.isclose(per_level, torch.tensor(1.0 / depth))
        if level + 1 < depth:
            assert set(outputs.flatten().tolist()) <= set(
                tree.output_indices(level + 1).flatten().tolist()
            )
            # Waypoint values = their indices: splitting a level gives the next level's anchors.
            values = outputs.float().unsqueeze(-1)  # [N, k, 1]
            child_starts, child_ends, child_open = split_segments(
                values, ends.float().unsqueeze(-1), tree.end_is_open(level)
            )
            assert torch.equal(child_starts.squeeze(-1).long(), tree.start_indices(level + 1))
            assert torch.equal(child_ends.squeeze(-1).long(), tree.end_indices(level + 1))
            assert torch.equal(child_open, tree.end_is_open(level + 1))


def episode_of(length: int, action_dim: int, seed: int) -> Episode:
    rng = np.random.default_rng(seed)
    return Episode(
        obs={"x": rng.normal(size=(length, 3)).astype(np.float32)},
        actions=rng.uniform(-1, 1, (length, action_dim)).astype(np.float32),
        rewards=np.zeros(length, np.float32),
        dones=(np.arange(length) == length - 1).astype(np.int64),
    )


@settings(max_examples=60, deadline=None)
@given(
    lengths=st.lists(st.integers(1, 25), min_size=1, max_size=5),
    horizon=st.integers(1, 20),
    seed=st.integers(0, 2**16),
)
def test_windows_pad_at_episode_ends_and_never_mix_episodes(lengths, horizon, seed):
    episodes = [episode_of(n, 2, seed + i) for i, n in enumerate(lengths)]
    windows = window_dataset(episodes, horizon)
    assert len(windows) == sum(lengths)
    row = 0
    for ep in episodes:
        actions = torch.from_numpy(ep.actions)
        for t in range(len(ep)):
            index = torch.clamp(torch.arange(t, t + horizon), max=len(ep) - 1)
            torch.testing.assert_close(windows[ACTION_CHUNK][row], actions[index])
            pad = torch.arange(t, t + horizon) >= len(ep)
            assert torch.equal(windows[ACTION_IS_PAD][row], pad)
            row += 1


@settings(max_examples=25, deadline=None)
@given(
    lengths=st.lists(st.integers(1, 12), min_size=1, max_size=6),
    state_dim=st.integers(1, 6),
    image=st.booleans(),
    valid_fraction=st.sampled_from([0.0, 0.25, 0.5]),
    seed=st.integers(0, 2**16),
)
def test_robomimic_round_trip(lengths, state_dim, image, valid_fraction, seed):
    rng = np.random.default_rng(seed)
    episodes = []
    for n in lengths:
        obs = {"state": rng.normal(size=(n, state_dim)).astype(np.float32)}
        if image:
            obs["cam_image"] = rng.integers(0, 256, (n, 3, 5, 4), dtype=np.uint8)
        episodes.append(
            Episode(
                obs=obs,
                actions=rng.uniform(-1, 1, (n, 3)).astype(np.float32),
                rewards=rng.normal(size=n).astype(np.float32),
                dones=(np.arange(n) == n - 1).astype(np.int64),
            )
        )
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "demos.hdf5"
        with RobomimicWriter(path, {"env_name": "Lift"}, valid_fraction) as writer:
            for ep in episodes:
                writer.add(ep)
        read = read_robomimic(path)
        train, valid = read_robomimic(path, split="train"), read_robomimic(path, split="valid")
    assert len(read) == len(episodes) and len(train) + len(valid) == len(episodes)
    assert len(valid) == round(len(episodes) * valid_fraction)
    for got, want in zip(read, episodes, strict=True):
        assert set(got.obs) == set(want.obs)
        for key, value in want.obs.items():
            assert got.obs[key].dtype == value.dtype
            np.testing.assert_array_equal(got.obs[key], value)
        np.testing.assert_array_equal(got.actions, want.actions)
        np.testing.assert_array_equal(got.rewards, want.rewards)
        np.testing.assert_array_equal(got.dones, want.dones)
