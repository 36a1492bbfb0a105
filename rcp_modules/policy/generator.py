"""The weight-shared recursive generator ``G_theta`` (paper 3.3, Eq. 1-3).

Per segment it reads ``[level, latent, start, end, mask x (k-1)]`` (``k+3`` tokens whatever the
horizon), runs ``N`` blocks of self-attention (within the segment), cross-attention to the
observation tokens and a feed-forward network, and returns the ``k`` features at the start and
mask positions. The observation keys/values of each block are projected once per observation
(:meth:`RecursiveGenerator.project_memory`) and shared by every segment of every level.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor, nn

from rcp_modules.policy.layers import FeedForward, KeyValue, MultiHeadAttention

__all__ = ["GeneratorBlock", "RecursiveGenerator"]

LEVEL, LATENT, START, END, FIRST_MASK = range(5)


class GeneratorBlock(nn.Module):
    """Self-attention within each segment, cross-attention to ``t_obs``, feed-forward.

    Works on token rows ``[B*N*P, D]`` (segment after segment, ``P`` rows each), so that every
    projection is one 2-D matrix product (a ``Gemm`` with its bias in an ONNX export).
    """

    def __init__(self, dim: int, num_heads: int, ffn_dim: int, dropout: float = 0.0) -> None:
        super().__init__()
        self.norm_self = nn.LayerNorm(dim)
        self.self_attn = MultiHeadAttention(dim, num_heads, dropout)
        self.norm_cross = nn.LayerNorm(dim)
        self.cross_attn = MultiHeadAttention(dim, num_heads, dropout)
        self.norm_ffn = nn.LayerNorm(dim)
        self.ffn = FeedForward(dim, ffn_dim, dropout)
        self.drop = nn.Dropout(dropout)

    def forward(
        self,
        x: Tensor,
        memory_kv: KeyValue,
        segments: int,
        length: int,
        keep: Tensor | None = None,
    ) -> Tensor:
        """Token rows ``x`` ``[B*N*P, D]`` of ``segments`` (N) segments per batch element, each
        of ``length`` (P) tokens; ``memory_kv`` this block's projected observation keys/values.

        With ``keep`` (positions within a segment) only those rows go on past self-attention,
        which still reads all ``P`` tokens: returns ``[B*N*len(keep), D]`` (else ``[B*N*P, D]``).
        """
        h = self.self_attn.self_attend(self.norm_self(x), length, keep)
        if keep is not None:
            d = x.shape[-1]
            x = x.reshape(-1, length, d).index_select(1, keep).reshape(-1, d)  # [B*N*K, D]
            length = keep.numel()
        x = x + self.drop(h)
        # Cross-attention treats each query on its own: all N*P queries of a batch element attend
        # to one projection of that element's observation tokens.
        x = x + self.drop(self.cross_attn.attend(self.norm_cross(x), memory_kv, segments * length))
        return x + self.drop(self.ffn(self.norm_ffn(x)))


class RecursiveGenerator(nn.Module):
    """``G_theta`` with its learned tokens: level embeddings, null latent, open end, mask."""

    def __init__(
        self,
        k: int,
        depth: int,
        dim: int,
        num_heads: int,
        num_blocks: int,
        ffn_dim: int,
        dropout: float = 0.0,
    ) -> None:
        super().__init__()
        self.k = k
        self.depth = depth
        self.level_embedding = nn.Embedding(depth, dim)
        self.null_latent = nn.Parameter(torch.randn(dim) * 0.02)
        self.open_end = nn.Parameter(torch.randn(dim) * 0.02)
        self.mask_token = nn.Parameter(torch.randn(dim) * 0.02)
        self.position = nn.Parameter(torch.randn(self.sequence_length, dim) * 0.02)
        self.blocks = nn.ModuleList(
            GeneratorBlock(dim, num_heads, ffn_dim, dropout) for _ in range(num_blocks)
        )
        self.norm = nn.LayerNorm(dim)
        outputs = torch.tensor([START, *range(FIRST_MASK, self.sequence_length)])
        self.register_buffer("output_positions", outputs, persistent=False)  # [k]

    @property
    def sequence_length(self) -> int:
        return self.k + 3

    def tokens(
        self,
        level: int | Tensor,
        start: Tensor,
        end: Tensor,
        end_is_open: Tensor,
        latent: Tensor | None,
    ) -> Tensor:
        """The input sequence ``x^l`` of every segment, ``[B, N, k+3, D]`` (paper Eq. 1)."""
        b, n, d = start.shape
        if isinstance(level, int):
            level_tok = self.level_embedding.weight[level].expand(b, n, d)
        else:
            level_tok = self.level_embedding(level).expand(b, n, d)
        latent = self.null_latent.expand(b, n, d) if latent is None else latent
        end = torch.where(end_is_open.unsqueeze(-1), self.open_end, end)  # [B, N, D]
        masks = self.mask_token.expand(b, n, self.k - 1, d)
        fixed = torch.stack([level_tok, latent, start, end], dim=2)  # [B, N, 4, D]
        return torch.cat([fixed, masks], dim=2) + self.position  # [B, N, k+3, D]

    def project_memory(self, memory: Tensor) -> list[KeyValue]:
        """Every block's cross-attention keys/values of the observation tokens ``[B, T, D]``."""
        return [block.cross_attn.project_kv(memory) for block in self.blocks]

    def forward(
        self,
        memory_kv: Sequence[KeyValue],
        level: int | Tensor,
        start: Tensor,
        end: Tensor,
        end_is_open: Tensor,
        latent: Tensor | None = None,
    ) -> Tensor:
        """The waypoint latent ``z^l`` ``[B, N, k, D]`` of ``N`` segments in one call.

        Args:
            memory_kv: :meth:`project_memory` of the observation tokens.
            level: the level of every segment (an int), or ``[B, N]`` levels.
            start: embedded start anchors ``[B, N, D]``.
            end: embedded end anchors ``[B, N, D]``; replaced by the open-end token where open.
            end_is_open: bool ``[N]`` or ``[B, N]``.
            latent: parent latents ``[B, N, D]``; ``None`` for the null token.
        """
        x = self.tokens(level, start, end, end_is_open, latent)
        _, n, p, d = x.shape
        x = x.reshape(-1, d)  # [B*N*P, D] token rows
        last = len(self.blocks) - 1
        for i, (block, kv) in enumerate(zip(self.blocks, memory_kv, strict=True)):
            # The last block computes only the k output positions past self-attention.
            x = block(x, kv, n, p, self.output_positions if i == last else None)
        return self.norm(x).reshape(-1, n, self.k, d)  # [B, N, k, D]
