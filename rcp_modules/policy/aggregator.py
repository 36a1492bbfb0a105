"""Latent aggregation (paper Eq. 4): a learnable query attends over a segment's waypoint latent."""

from __future__ import annotations

import torch
from torch import Tensor, nn

from rcp_modules.policy.layers import MultiHeadAttention

__all__ = ["LatentAggregator"]


class LatentAggregator(nn.Module):
    """``z^l`` ``[B, N, k, D]`` to the parent latent ``t_latent^l`` ``[B, N, D]`` its children share."""

    def __init__(self, dim: int, num_heads: int) -> None:
        super().__init__()
        self.query = nn.Parameter(torch.randn(1, 1, dim) * 0.02)
        self.norm = nn.LayerNorm(dim)
        self.attn = MultiHeadAttention(dim, num_heads)

    def forward(self, z: Tensor) -> Tensor:
        b, n, k, d = z.shape
        kv = self.attn.project_kv(self.norm(z).reshape(-1, d), k)  # from [B*N*k, D] rows
        return self.attn.attend(self.query.expand(b * n, 1, d), kv).reshape(b, n, d)
