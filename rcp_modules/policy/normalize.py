"""Normalisation with its statistics stored as buffers, applied at the policy boundary: z-scores
(RCP, ACT) and min-max to ``[-1, 1]`` (Diffusion Policy, whose samples are clipped there).

Statistics come from the training split only; the standard deviation is clipped at ``min_std``
(1e-3) so constant dimensions (a fixed joint, an unused gripper) do not blow up, and a range
below ``MIN_RANGE`` is taken as 2 (the dimension is shifted, not scaled).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torch import Tensor, nn

__all__ = ["MIN_RANGE", "MIN_STD", "MinMax", "Stats", "ZScore", "compute_stats", "set_stats"]

MIN_STD = 1e-3
MIN_RANGE = 1e-4


@dataclass(frozen=True)
class Stats:
    """Per-dimension mean and standard deviation of one entry, and its range where computed."""

    mean: Tensor
    std: Tensor
    low: Tensor | None = None
    high: Tensor | None = None

    @classmethod
    def of(cls, data: Tensor, min_std: float = MIN_STD) -> Stats:
        """Statistics over every leading dimension of ``data`` (``[..., D]``)."""
        flat = data.detach().reshape(-1, data.shape[-1]).double()
        if flat.shape[0] == 0:
            raise ValueError("cannot compute statistics of an empty tensor")
        if not torch.isfinite(flat).all():
            raise ValueError("cannot compute statistics of data that holds NaN or inf")
        std = (
            flat.std(0, correction=0)
            if flat.shape[0] > 1
            else torch.zeros(flat.shape[1], dtype=flat.dtype)
        )
        return cls(
            mean=flat.mean(0).float(),
            std=std.clamp_min(min_std).float(),
            low=flat.min(0).values.float(),
            high=flat.max(0).values.float(),
        )


def compute_stats(
    data: TensorDictBase, keys: Iterable[NestedKey], min_std: float = MIN_STD
) -> dict[NestedKey, Stats]:
    """Z-score statistics of ``keys`` in ``data`` (e.g. the training split of a dataset)."""
    return {key: Stats.of(data.get(key), min_std) for key in keys}


class ZScore(nn.Module):
    """``(x - mean) / std`` with ``mean`` and ``std`` as buffers; identity until stats are set."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.dim = dim
        self.register_buffer("mean", torch.zeros(dim))
        self.register_buffer("std", torch.ones(dim))

    def set_stats(self, stats: Stats) -> None:
        if stats.mean.shape != (self.dim,) or stats.std.shape != (self.dim,):
            raise ValueError(
                f"statistics must have shape [{self.dim}], got mean {list(stats.mean.shape)} "
                f"and std {list(stats.std.shape)}"
            )
        if (stats.std <= 0).any():
            raise ValueError("standard deviations must be positive")
        self.mean.copy_(stats.mean)
        self.std.copy_(stats.std)

    def forward(self, x: Tensor) -> Tensor:
        return (x - self.mean) / self.std

    def inverse(self, x: Tensor) -> Tensor:
        return x * self.std + self.mean

    def extra_repr(self) -> str:
        return f"dim={self.dim}"


class MinMax(nn.Module):
    """The training range ``[low, high]`` mapped to ``[-1, 1]``, with ``low`` and ``span`` as
    buffers; identity until stats are set."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.dim = dim
        self.register_buffer("low", -torch.ones(dim))
        self.register_buffer("span", 2 * torch.ones(dim))

    def set_stats(self, stats: Stats) -> None:
        if stats.low is None or stats.high is None:
            raise ValueError("min-max normalisation needs statistics with a range (Stats.of)")
        if stats.low.shape != (self.dim,) or stats.high.shape != (self.dim,):
            raise ValueError(
                f"statistics must have shape [{self.dim}], got low {list(stats.low.shape)} "
                f"and high {list(stats.high.shape)}"
            )
        span = stats.high - stats.low
        self.low.copy_(stats.low)
        self.span.copy_(torch.where(span < MIN_RANGE, torch.full_like(span, 2.0), span))

    def forward(self, x: Tensor) -> Tensor:
        return (x - self.low) / self.span * 2 - 1

    def inverse(self, x: Tensor) -> Tensor:
        return (x + 1) / 2 * self.span + self.low

    def extra_repr(self) -> str:
        return f"dim={self.dim}"


def set_stats(
    normalizers: Mapping[NestedKey, ZScore | MinMax], stats: Mapping[NestedKey, Stats]
) -> None:
    """Load ``stats`` into the matching normalisers; every normaliser must get its statistics."""
    missing = [k for k in normalizers if k not in stats]
    if missing:
        raise ValueError(f"missing statistics for {missing}; got statistics for {list(stats)}")
    for key, norm in normalizers.items():
        norm.set_stats(stats[key])
