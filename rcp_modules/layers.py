"""Transformer building blocks shared by the encoder, the generator and the aggregator."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

KeyValue = tuple[Tensor, Tensor]
"""Projected attention keys and values, each ``[B, h, T, D/h]`` (``[B, T, D]`` in an ONNX export)."""


class MultiHeadAttention(nn.Module):
    """Multi-head attention whose keys/values can be projected once and attended many times."""

    def __init__(self, dim: int, num_heads: int, dropout: float = 0.0) -> None:
        super().__init__()
        if dim % num_heads:
            raise ValueError(f"embed_dim ({dim}) must be divisible by num_heads ({num_heads})")
        self.num_heads = num_heads
        self.dropout = dropout
        self.query = nn.Linear(dim, dim)
        self.key_value = nn.Linear(dim, 2 * dim)
        self.out = nn.Linear(dim, dim)

    def _split_heads(self, x: Tensor) -> Tensor:
        b, t, d = x.shape
        return x.view(b, t, self.num_heads, d // self.num_heads).transpose(1, 2)  # [B, h, T, D/h]

    def project_kv(self, memory: Tensor) -> KeyValue:
        """Keys and values ``[B, h, T, D/h]`` of ``memory`` ``[B, T, D]``."""
        key, value = self.key_value(memory).chunk(2, dim=-1)
        if torch.onnx.is_in_onnx_export():
            return key, value  # the ONNX Attention op splits the heads itself
        return self._split_heads(key), self._split_heads(value)

    def attend(self, x: Tensor, kv: KeyValue) -> Tensor:
        """Queries from ``x`` ``[B, Q, D]`` attend to projected keys/values; returns ``[B, Q, D]``."""
        if torch.onnx.is_in_onnx_export():
            # One opset-23 Attention node on [B, Q, D] / [B, T, D]: no head reshapes in the graph.
            h = self.num_heads
            return self.out(
                torch.onnx.ops.attention(self.query(x), *kv, q_num_heads=h, kv_num_heads=h)[0]
            )
        b, q, d = x.shape
        query = self._split_heads(self.query(x))
        dropout = self.dropout if self.training else 0.0
        out = F.scaled_dot_product_attention(query, *kv, dropout_p=dropout)  # [B, h, Q, D/h]
        return self.out(out.transpose(1, 2).reshape(b, q, d))

    def forward(self, x: Tensor, memory: Tensor | None = None) -> Tensor:
        return self.attend(x, self.project_kv(x if memory is None else memory))


class FeedForward(nn.Sequential):
    def __init__(self, dim: int, hidden_dim: int, dropout: float = 0.0) -> None:
        super().__init__(
            nn.Linear(dim, hidden_dim), nn.GELU(), nn.Dropout(dropout), nn.Linear(hidden_dim, dim)
        )


class SelfAttentionBlock(nn.Module):
    """Pre-norm transformer encoder block: self-attention, then a feed-forward network."""

    def __init__(self, dim: int, num_heads: int, ffn_dim: int, dropout: float = 0.0) -> None:
        super().__init__()
        self.norm_attn = nn.LayerNorm(dim)
        self.attn = MultiHeadAttention(dim, num_heads, dropout)
        self.norm_ffn = nn.LayerNorm(dim)
        self.ffn = FeedForward(dim, ffn_dim, dropout)
        self.drop = nn.Dropout(dropout)

    def forward(self, x: Tensor) -> Tensor:  # [B, T, D]
        x = x + self.drop(self.attn(self.norm_attn(x)))
        return x + self.drop(self.ffn(self.norm_ffn(x)))


def mlp(in_dim: int, hidden_dim: int, out_dim: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(in_dim, hidden_dim), nn.GELU(), nn.Linear(hidden_dim, out_dim))
