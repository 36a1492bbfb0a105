"""Cascade arithmetic: levels, strides and the waypoints each segment reads and writes.

Horizon ``H = k**L`` waypoints ``w[0..H-1]``. At level ``l`` the stride is ``s = k**(L-1-l)``
and segment ``j`` (``0 <= j < k**l``) outputs ``w[j*k*s + i*s]`` for ``i = 0..k-1``. Its start
anchor is ``w[j*k*s]`` (the robot's anchor at level 0) and its end anchor ``w[(j+1)*k*s]``,
which is open (the learned open-end token) for the last segment of every level.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import torch
from torch import Tensor


@dataclass(frozen=True)
class SegmentTable:
    """Every segment of a tree, all levels stacked: ``S = (k**L - 1) / (k - 1)`` rows."""

    level: Tensor  # [S] int64
    start: Tensor  # [S] int64, waypoint index of the start anchor (the robot anchor at level 0)
    end: Tensor  # [S] int64, waypoint index of the end anchor (``horizon`` when open)
    end_is_open: Tensor  # [S] bool
    outputs: Tensor  # [S, k] int64, the waypoint indices the segment emits
    weight: Tensor  # [S] float, sampling probability: uniform level, then uniform segment


@dataclass(frozen=True)
class CascadeTree:
    """The recursive tree of a cascade with branching ``k`` and depth ``L``."""

    k: int
    depth: int

    def __post_init__(self) -> None:
        if not isinstance(self.k, int) or self.k < 2:
            raise ValueError(f"branching factor k must be an integer >= 2, got {self.k!r}")
        if not isinstance(self.depth, int) or self.depth < 1:
            raise ValueError(f"tree depth L must be an integer >= 1, got {self.depth!r}")

    @classmethod
    def from_horizon(cls, horizon: int, k: int) -> CascadeTree:
        """The tree whose last level emits ``horizon`` waypoints; ``horizon`` must be a power of ``k``."""
        depth, size = 0, 1
        while size < horizon:
            size *= k
            depth += 1
        if k < 2 or size != horizon or depth < 1:
            raise ValueError(
                f"horizon must be a power of k={k} (k, k**2, ...), got horizon={horizon}"
            )
        return cls(k=k, depth=depth)

    @property
    def horizon(self) -> int:
        return self.k**self.depth

    def _check_level(self, level: int) -> None:
        if not 0 <= level < self.depth:
            raise ValueError(f"level must be in [0, {self.depth - 1}], got {level}")

    def stride(self, level: int) -> int:
        self._check_level(level)
        return self.k ** (self.depth - 1 - level)

    def num_segments(self, level: int) -> int:
        self._check_level(level)
        return self.k**level

    def output_indices(self, level: int) -> Tensor:
        """``[k**l, k]``: the waypoint index of each output of each segment at ``level``."""
        s, n = self.stride(level), self.num_segments(level)
        j = torch.arange(n).unsqueeze(-1)
        i = torch.arange(self.k)
        return j * self.k * s + i * s

    def start_indices(self, level: int) -> Tensor:
        """``[k**l]``: waypoint index of each start anchor (at level 0 the robot anchor replaces it)."""
        return self.output_indices(level)[:, 0]

    def end_indices(self, level: int) -> Tensor:
        """``[k**l]``: waypoint index of each end anchor; ``horizon`` marks an open end."""
        return self.start_indices(level) + self.k * self.stride(level)

    def end_is_open(self, level: int) -> Tensor:
        """``[k**l]`` bool: True for the segment whose end is the open-end token (the last one)."""
        return self.end_indices(level) >= self.horizon

    @cached_property
    def segments(self) -> SegmentTable:
        """All segments of all levels, for sampling in segment mode."""
        levels = range(self.depth)
        level = torch.cat([torch.full((self.num_segments(lv),), lv) for lv in levels])
        weight = torch.cat(
            [
                torch.full((self.num_segments(lv),), 1.0 / (self.depth * self.num_segments(lv)))
                for lv in levels
            ]
        )
        return SegmentTable(
            level=level,
            start=torch.cat([self.start_indices(lv) for lv in levels]),
            end=torch.cat([self.end_indices(lv) for lv in levels]),
            end_is_open=torch.cat([self.end_is_open(lv) for lv in levels]),
            outputs=torch.cat([self.output_indices(lv) for lv in levels]),
            weight=weight,
        )


def split_segments(
    waypoints: Tensor, ends: Tensor, end_is_open: Tensor
) -> tuple[Tensor, Tensor, Tensor]:
    """Turn one level's outputs into the next level's segments (paper Alg. 3, lines 16-26).

    Each of the ``k`` waypoints of segment ``j`` starts a child; child ``i < k-1`` ends at its
    next sibling, the last child inherits its parent's end (and open flag).

    Args:
        waypoints: ``[..., N, k, A]`` outputs of the ``N`` segments of a level.
        ends: ``[..., N, A]`` end anchors of those segments.
        end_is_open: ``[N]`` bool, open-end flags of those segments.

    Returns:
        starts ``[..., N*k, A]``, ends ``[..., N*k, A]`` and ``end_is_open`` ``[N*k]`` of the children.
    """
    *batch, n, k, a = waypoints.shape
    starts = waypoints.reshape(*batch, n * k, a)
    child_ends = torch.cat([waypoints[..., 1:, :], ends.unsqueeze(-2)], dim=-2)  # [..., N, k, A]
    child_open = torch.zeros(n, k, dtype=torch.bool, device=end_is_open.device)
    child_open[:, -1] = end_is_open
    return starts, child_ends.reshape(*batch, n * k, a), child_open.reshape(n * k)
