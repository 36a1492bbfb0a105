"""Transformer building blocks shared by the encoder, the generator and the aggregator."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

__all__ = ["FeedForward", "KeyValue", "MultiHeadAttention", "SelfAttentionBlock", "mlp"]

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
        if torch.onnx.is_in_onnx_export():
            return x  # the ONNX Attention op splits the heads itself
        b, t, d = x.shape
        return x.view(b, t, self.num_heads, d // self.num_heads).transpose(1, 2)  # [B, h, T, D/h]

    def project_kv(self, memory: Tensor, length: int | None = None) -> KeyValue:
        """Keys and values ``[B, h, T, D/h]`` of ``memory`` ``[B, T, D]``, or of ``memory`` rows
        ``[B*T, D]`` with ``length=T`` (a 2-D input keeps the projection one ``Gemm`` in ONNX)."""
        kv = self.key_value(memory)
        if length is not None:
            kv = kv.reshape(-1, length, kv.shape[-1])  # [B, T, 2D]
        key, value = kv.chunk(2, dim=-1)
        return self._split_heads(key), self._split_heads(value)

    def attention(self, query: Tensor, kv: KeyValue) -> Tensor:
        """Projected queries ``[B, Q, D]`` attend to projected keys/values: ``[B, Q, D]``, heads
        merged, before the output projection."""
        if torch.onnx.is_in_onnx_export():
            # One opset-23 Attention node on [B, Q, D] / [B, T, D]: no head reshapes in the graph.
            h = self.num_heads
            return torch.onnx.ops.attention(query, *kv, q_num_heads=h, kv_num_heads=h)[0]
        b, q, d = query.shape
        dropout = self.dropout if self.training else 0.0
        out = F.scaled_dot_product_attention(self._split_heads(query), *kv, dropout_p=dropout)
        return out.transpose(1, 2).reshape(b, q, d)

    def attend(self, x: Tensor, kv: KeyValue, length: int | None = None) -> Tensor:
        """Queries from ``x`` ``[B, Q, D]`` (or rows ``[B*Q, D]`` with ``length=Q``) attend to
        projected keys/values; returns the same layout as ``x``."""
        query = self.query(x)
        if length is None:
            return self.out(self.attention(query, kv))
        d = query.shape[-1]
        return self.out(self.attention(query.reshape(-1, length, d), kv).reshape(-1, d))

    def self_attend(self, x: Tensor, length: int, keep: Tensor | None = None) -> Tensor:
        """Self-attention within each sequence of ``length`` rows of ``x`` ``[B*T, D]``.

        With ``keep`` (positions within a sequence) only their outputs are computed, attending
        to all ``length`` tokens: ``[B*len(keep), D]`` (else ``[B*T, D]``).
        """
        d = x.shape[-1]
        if torch.onnx.is_in_onnx_export():
            # Queries, keys and values from one Gemm (onnxruntime folds the weight concatenation).
            weight = torch.cat([self.query.weight, self.key_value.weight])
            bias = torch.cat([self.query.bias, self.key_value.bias])
            query, *kv = F.linear(x, weight, bias).reshape(-1, length, 3 * d).chunk(3, dim=-1)
        else:
            query = self.query(x).reshape(-1, length, d)  # [B, T, D]
            kv = self.project_kv(x, length)
        if keep is not None:
            query = query.index_select(1, keep)  # [B, K, D]
        return self.out(self.attention(query, kv).reshape(-1, d))

    def forward(self, x: Tensor, memory: Tensor | None = None) -> Tensor:
        return self.attend(x, self.project_kv(x if memory is None else memory))


class FeedForward(nn.Sequential):
    def __init__(self, dim: int, hidden_dim: int, dropout: float = 0.0) -> None:
        super().__init__(
            nn.Linear(dim, hidden_dim), nn.GELU(), nn.Dropout(dropout), nn.Linear(hidden_dim, dim)
        )


class SelfAttentionBlock(nn.Module):
    """Pre-norm transformer encoder block: self-attention, then a feed-forward network.

    Works on token rows ``[B*T, D]`` (``T`` rows per sequence), like the generator's blocks.
    """

    def __init__(self, dim: int, num_heads: int, ffn_dim: int, dropout: float = 0.0) -> None:
        super().__init__()
        self.norm_attn = nn.LayerNorm(dim)
        self.attn = MultiHeadAttention(dim, num_heads, dropout)
        self.norm_ffn = nn.LayerNorm(dim)
        self.ffn = FeedForward(dim, ffn_dim, dropout)
        self.drop = nn.Dropout(dropout)

    def forward(self, x: Tensor, length: int) -> Tensor:
        """Token rows ``x`` ``[B*T, D]`` of sequences of ``length`` (T) tokens."""
        x = x + self.drop(self.attn.self_attend(self.norm_attn(x), length))
        return x + self.drop(self.ffn(self.norm_ffn(x)))


def mlp(in_dim: int, hidden_dim: int, out_dim: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(in_dim, hidden_dim), nn.GELU(), nn.Linear(hidden_dim, out_dim))
