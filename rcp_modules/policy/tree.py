"""Cascade arithmetic: levels, strides and the waypoints each segment reads and writes.

Horizon ``H`` waypoints ``w[0..H-1]``, any ``H >= 2``, on the ``k``-ary tree of depth
``L = ceil(log_k H)`` (``k**(L-1) < H <= k**L``). At level ``l`` the stride is
``s = k**(L-1-l)``; the level keeps the segments that start inside the horizon,
``j = 0..ceil(H / (k*s)) - 1``, and segment ``j`` outputs ``w[j*k*s + i*s]`` for ``i = 0..k-1``.
Its start anchor is ``w[j*k*s]`` (the robot's anchor at level 0) and its end anchor
``w[(j+1)*k*s]``, which is open (the learned open-end token) where it lies at or past ``H``.
Outputs past ``H`` are computed (every segment has ``k``) but neither supervised nor read.
For ``H = k**L`` nothing lies past ``H`` but the last end of each level: the full tree.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import torch
from torch import Tensor

__all__ = ["CascadeTree", "SegmentTable", "split_anchors", "split_segments", "tree_depth"]


@dataclass(frozen=True)
class SegmentTable:
    """Every segment of a tree, all levels stacked: ``S = sum_l num_segments(l)`` rows."""

    level: Tensor  # [S] int64
    start: Tensor  # [S] int64, waypoint index of the start anchor (the robot anchor at level 0)
    end: Tensor  # [S] int64, waypoint index of the end anchor (``horizon`` when open)
    end_is_open: Tensor  # [S] bool
    outputs: Tensor  # [S, k] int64, the waypoint indices the segment emits
    inside: Tensor  # [S, k] bool, outputs inside the horizon (supervised)
    weight: Tensor  # [S] float, sampling probability: uniform level, then uniform segment


def tree_depth(horizon: int, k: int) -> int:
    """The depth ``L >= 1`` of the tree for ``horizon`` actions: ``k**(L-1) < horizon <= k**L``."""
    if not isinstance(k, int) or k < 2:
        raise ValueError(f"branching factor k must be an integer >= 2, got {k!r}")
    if not isinstance(horizon, int) or horizon < 2:
        raise ValueError(f"horizon must be an integer >= 2 (actions per chunk), got {horizon!r}")
    depth, size = 1, k
    while size < horizon:
        size *= k
        depth += 1
    return depth


@dataclass(frozen=True)
class CascadeTree:
    """The recursive tree of a cascade with branching ``k`` and depth ``L``, cut to ``horizon``
    actions (``None``: the full tree, ``k**L``)."""

    k: int
    depth: int
    horizon: int | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.k, int) or self.k < 2:
            raise ValueError(f"branching factor k must be an integer >= 2, got {self.k!r}")
        if not isinstance(self.depth, int) or self.depth < 1:
            raise ValueError(f"tree depth L must be an integer >= 1, got {self.depth!r}")
        if self.horizon is None:
            object.__setattr__(self, "horizon", self.k**self.depth)
        elif tree_depth(self.horizon, self.k) != self.depth:
            raise ValueError(
                f"horizon={self.horizon} with k={self.k} needs depth "
                f"{tree_depth(self.horizon, self.k)} (k**(depth-1) < horizon <= k**depth), "
                f"got depth={self.depth}"
            )

    @classmethod
    def from_horizon(cls, horizon: int, k: int) -> CascadeTree:
        """The tree whose last level emits ``horizon`` consecutive waypoints (any ``horizon >= 2``)."""
        return cls(k=k, depth=tree_depth(horizon, k), horizon=horizon)

    def _check_level(self, level: int) -> None:
        if not 0 <= level < self.depth:
            raise ValueError(f"level must be in [0, {self.depth - 1}], got {level}")

    def stride(self, level: int) -> int:
        self._check_level(level)
        return self.k ** (self.depth - 1 - level)

    def num_segments(self, level: int) -> int:
        """Segments of ``level`` that start inside the horizon (``k**l`` in a full tree)."""
        return -(-self.horizon // (self.k * self.stride(level)))

    def output_indices(self, level: int) -> Tensor:
        """``[N, k]``: the waypoint index of each output of each of the ``N`` segments at ``level``."""
        s, n = self.stride(level), self.num_segments(level)
        j = torch.arange(n).unsqueeze(-1)
        i = torch.arange(self.k)
        return j * self.k * s + i * s

    def output_inside(self, level: int) -> Tensor:
        """``[N, k]`` bool: the outputs inside the horizon (all of them in a full tree)."""
        return self.output_indices(level) < self.horizon

    def timesteps(self, level: int) -> Tensor:
        """The action steps of ``level``'s outputs inside the horizon, in order: ``0, s, 2s, ...``;
        they are the first entries of ``output_indices(level).flatten()``."""
        return torch.arange(0, self.horizon, self.stride(level))

    def start_indices(self, level: int) -> Tensor:
        """``[N]``: waypoint index of each start anchor (at level 0 the robot anchor replaces it)."""
        return self.output_indices(level)[:, 0]

    def end_indices(self, level: int) -> Tensor:
        """``[N]``: waypoint index of each end anchor; ``horizon`` marks an open end."""
        return (self.start_indices(level) + self.k * self.stride(level)).clamp_max(self.horizon)

    def end_is_open(self, level: int) -> Tensor:
        """``[N]`` bool: True where the end is the open-end token (at or past the horizon)."""
        return self.end_indices(level) >= self.horizon

    def children(
        self, level: int, waypoints: Tensor, ends: Tensor
    ) -> tuple[Tensor, Tensor, Tensor]:
        """The segments of ``level + 1`` from the outputs of ``level``: :func:`split_segments`,
        keeping the children that start inside the horizon (a prefix), with their open flags.

        Args:
            waypoints: ``[..., N, k, A]`` outputs of the ``N`` segments of ``level``.
            ends: ``[..., N, A]`` end anchors of those segments.

        Returns:
            starts ``[..., N', A]``, ends ``[..., N', A]`` and ``end_is_open`` ``[N']`` of the
            ``N' = num_segments(level + 1)`` children.
        """
        n = self.num_segments(level + 1)
        starts, child_ends = split_anchors(waypoints, ends)
        end_is_open = self.end_is_open(level + 1).to(waypoints.device)
        return starts[..., :n, :], child_ends[..., :n, :], end_is_open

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
            inside=torch.cat([self.output_inside(lv) for lv in levels]),
            weight=weight,
        )


def split_segments(
    waypoints: Tensor, ends: Tensor, end_is_open: Tensor
) -> tuple[Tensor, Tensor, Tensor]:
    """Turn one level's outputs into the next level's segments (paper Alg. 3, lines 16-26).

    Each of the ``k`` waypoints of segment ``j`` starts a child; child ``i < k-1`` ends at its
    next sibling, the last child inherits its parent's end (and open flag). All ``N*k``
    children: :meth:`CascadeTree.children` keeps those inside a horizon that is not ``k**L``.

    Args:
        waypoints: ``[..., N, k, A]`` outputs of the ``N`` segments of a level.
        ends: ``[..., N, A]`` end anchors of those segments.
        end_is_open: ``[N]`` bool, open-end flags of those segments.

    Returns:
        starts ``[..., N*k, A]``, ends ``[..., N*k, A]`` and ``end_is_open`` ``[N*k]`` of the children.
    """
    n, k = waypoints.shape[-3:-1]
    starts, child_ends = split_anchors(waypoints, ends)
    child_open = torch.zeros(n, k, dtype=torch.bool, device=end_is_open.device)
    child_open[:, -1] = end_is_open
    return starts, child_ends, child_open.reshape(n * k)


def split_anchors(waypoints: Tensor, ends: Tensor) -> tuple[Tensor, Tensor]:
    """The start and end anchors ``[..., N*k, A]`` of the children of :func:`split_segments`."""
    *batch, n, k, a = waypoints.shape
    starts = waypoints.reshape(*batch, n * k, a)
    child_ends = torch.cat([waypoints[..., 1:, :], ends.unsqueeze(-2)], dim=-2)  # [..., N, k, A]
    return starts, child_ends.reshape(*batch, n * k, a)
