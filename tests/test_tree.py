import pytest
import torch

from rcp_modules.policy.tree import CascadeTree, split_segments

SIZES = [(k, depth) for depth in (1, 2, 3) for k in (2, 3, 4)]


@pytest.mark.parametrize(("k", "depth"), SIZES)
def test_last_level_emits_every_index_once_in_order(k, depth):
    tree = CascadeTree(k, depth)
    emitted = tree.output_indices(depth - 1).flatten()
    assert torch.equal(emitted, torch.arange(k**depth))


@pytest.mark.parametrize(("k", "depth"), SIZES)
def test_indices_follow_design(k, depth):
    tree = CascadeTree(k, depth)
    horizon = k**depth
    for level in range(depth):
        s = k ** (depth - 1 - level)
        assert tree.stride(level) == s
        assert tree.num_segments(level) == k**level
        for j in range(k**level):
            assert tree.output_indices(level)[j].tolist() == [j * k * s + i * s for i in range(k)]
            assert tree.start_indices(level)[j] == j * k * s
            last = j == k**level - 1
            assert bool(tree.end_is_open(level)[j]) == last
            if not last:
                assert tree.end_indices(level)[j] == (j + 1) * k * s
            else:
                assert tree.end_indices(level)[j] == horizon


@pytest.mark.parametrize(("k", "depth"), SIZES)
def test_split_segments_matches_indices(k, depth):
    """Splitting with waypoint *indices* as values reproduces the next level's anchors."""
    tree = CascadeTree(k, depth)
    ends = torch.tensor([[float(tree.horizon)]])  # [N=1, A=1], the root's (open) end
    end_is_open = tree.end_is_open(0)
    for level in range(depth - 1):
        outputs = tree.output_indices(level).float().unsqueeze(-1)  # [N, k, 1]
        starts, ends, end_is_open = split_segments(outputs, ends, end_is_open)
        assert torch.equal(starts.squeeze(-1).long(), tree.start_indices(level + 1))
        assert torch.equal(ends.squeeze(-1).long(), tree.end_indices(level + 1))
        assert torch.equal(end_is_open, tree.end_is_open(level + 1))


def test_segment_table_weights_uniform_level_then_segment():
    tree = CascadeTree(4, 3)
    table = tree.segments
    assert table.level.shape == (1 + 4 + 16,)
    for level in range(3):
        mask = table.level == level
        assert torch.allclose(table.weight[mask].sum(), torch.tensor(1 / 3))
        assert torch.equal(table.outputs[mask], tree.output_indices(level))


@pytest.mark.parametrize(
    ("horizon", "k", "depth"), [(4, 4, 1), (16, 4, 2), (64, 4, 3), (8, 2, 3), (27, 3, 3)]
)
def test_from_horizon(horizon, k, depth):
    assert CascadeTree.from_horizon(horizon, k) == CascadeTree(k, depth)


@pytest.mark.parametrize(("horizon", "k", "depth"), [(10, 4, 2), (32, 4, 3), (12, 3, 3), (5, 2, 3)])
def test_from_horizon_not_power_of_k(horizon, k, depth):
    """Any horizon: the tree of depth ceil(log_k H), cut to H (tests/test_any_horizon.py)."""
    tree = CascadeTree.from_horizon(horizon, k)
    assert (tree.k, tree.depth, tree.horizon) == (k, depth, horizon)


@pytest.mark.parametrize(("horizon", "k"), [(1, 4), (0, 4), (-3, 2)])
def test_horizon_below_two(horizon, k):
    with pytest.raises(ValueError, match=rf"horizon must be an integer >= 2.*got {horizon}"):
        CascadeTree.from_horizon(horizon, k)


@pytest.mark.parametrize(("k", "depth", "field"), [(1, 2, "branching"), (4, 0, "depth")])
def test_invalid_tree(k, depth, field):
    with pytest.raises(ValueError, match=field):
        CascadeTree(k, depth)
