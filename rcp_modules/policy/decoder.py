"""Waypoint decoder ``D_psi``: generator features to z-scored waypoints (actions)."""

from __future__ import annotations

from torch import Tensor, nn

from rcp_modules.policy.layers import mlp

__all__ = ["WaypointDecoder"]


class WaypointDecoder(nn.Module):
    """``[..., D]`` features to ``[..., A]`` z-scored actions."""

    def __init__(self, dim: int, action_dim: int) -> None:
        super().__init__()
        self.net = mlp(dim, dim, action_dim)

    def forward(self, features: Tensor) -> Tensor:
        return self.net(features)
