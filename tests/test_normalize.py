import pytest
import torch
from tensordict import TensorDict

from rcp_modules.policy.normalize import MIN_STD, MinMax, Stats, ZScore, compute_stats, set_stats


def test_stats_over_leading_dims_and_clipped():
    data = torch.stack([torch.arange(6.0).view(2, 3), torch.ones(2, 3)])  # [2, 2, 3]
    data[..., 2] = 4.0  # constant
    stats = Stats.of(data)
    torch.testing.assert_close(stats.mean, data.reshape(-1, 3).mean(0))
    assert stats.std[2] == MIN_STD
    assert stats.std[0] > 1.0


def test_zscore_round_trip():
    norm = ZScore(3)
    norm.set_stats(Stats(torch.tensor([1.0, 2.0, 3.0]), torch.tensor([0.5, 2.0, 10.0])))
    x = torch.randn(5, 3)
    torch.testing.assert_close(norm.inverse(norm(x)), x)
    assert "mean" in norm.state_dict() and "std" in norm.state_dict()


def test_compute_stats_of_nested_keys():
    td = TensorDict({"observation": {"x": torch.randn(100, 2) * 3 + 1}}, [100])
    stats = compute_stats(td, [("observation", "x")])
    assert torch.allclose(stats[("observation", "x")].mean, td["observation", "x"].mean(0))


def test_bad_statistics():
    with pytest.raises(ValueError, match="NaN"):
        Stats.of(torch.tensor([[float("nan")]]))
    with pytest.raises(ValueError, match=r"shape \[3\]"):
        ZScore(3).set_stats(Stats(torch.zeros(2), torch.ones(2)))
    with pytest.raises(ValueError, match=r"missing statistics for \['b'\]"):
        set_stats({"a": ZScore(1), "b": ZScore(1)}, {"a": Stats(torch.zeros(1), torch.ones(1))})


def test_min_max_maps_the_training_range_to_minus_one_one_and_back():
    data = torch.tensor([[0.0, 5.0, 2.0], [4.0, 7.0, 2.0], [2.0, 6.0, 2.0]])  # last: constant
    stats = Stats.of(data)
    assert stats.low.tolist() == [0.0, 5.0, 2.0] and stats.high.tolist() == [4.0, 7.0, 2.0]
    norm = MinMax(3)
    norm.set_stats(stats)
    out = norm(data)
    torch.testing.assert_close(out[:, :2], torch.tensor([[-1.0, -1.0], [1.0, 1.0], [0.0, 0.0]]))
    assert (out[:, 2] == -1).all()  # a constant entry is shifted to -1, not scaled up
    torch.testing.assert_close(norm.inverse(out), data)
    with pytest.raises(ValueError, match="needs statistics with a range"):
        MinMax(3).set_stats(Stats(torch.zeros(3), torch.ones(3)))
