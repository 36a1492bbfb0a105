"""Chi et al.'s ``ConditionalUnet1D``: a 1-D U-Net over the action chunk's time axis whose every
residual block takes a FiLM scale and bias from the diffusion step's embedding and the
observation features (Diffusion Policy, section III.B; LeRobot's ``DiffusionConditionalUnet1d``)."""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence

import torch
from torch import Tensor, nn

__all__ = ["ConditionalResidualBlock1D", "ConditionalUnet1D", "SinusoidalStepEmbedding"]


class SinusoidalStepEmbedding(nn.Module):
    """Integer diffusion steps ``[B]`` to ``[B, dim]`` sines and cosines (Vaswani et al.)."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        if dim < 2 or dim % 2:
            raise ValueError(f"the step embedding needs an even size >= 2, got {dim}")
        half = dim // 2
        scale = math.log(10000) / max(half - 1, 1)
        self.register_buffer(
            "frequencies", torch.exp(-scale * torch.arange(half)), persistent=False
        )

    def forward(self, steps: Tensor) -> Tensor:
        angles = steps.float()[:, None] * self.frequencies[None]  # [B, dim / 2]
        return torch.cat([angles.sin(), angles.cos()], dim=-1)


def conv_block(channels_in: int, channels_out: int, kernel: int, groups: int) -> nn.Sequential:
    """Conv1d, GroupNorm, Mish: the U-Net's unit, length kept."""
    return nn.Sequential(
        nn.Conv1d(channels_in, channels_out, kernel, padding=kernel // 2),
        nn.GroupNorm(groups, channels_out),
        nn.Mish(),
    )


class ConditionalResidualBlock1D(nn.Module):
    """Two conv blocks with a FiLM modulation between them, ``scale * h + bias`` per channel from
    the condition, and a residual connection (a 1x1 conv where the width changes)."""

    def __init__(
        self, channels_in: int, channels_out: int, cond_dim: int, kernel: int, groups: int
    ) -> None:
        super().__init__()
        self.first = conv_block(channels_in, channels_out, kernel, groups)
        self.second = conv_block(channels_out, channels_out, kernel, groups)
        self.film = nn.Sequential(nn.Mish(), nn.Linear(cond_dim, 2 * channels_out))
        self.residual = (
            nn.Conv1d(channels_in, channels_out, 1)
            if channels_in != channels_out
            else nn.Identity()
        )

    def forward(self, x: Tensor, cond: Tensor) -> Tensor:
        h = self.first(x)  # [B, C, T]
        scale, bias = self.film(cond).unsqueeze(-1).chunk(2, dim=1)  # [B, C, 1] each
        return self.second(scale * h + bias) + self.residual(x)


class ConditionalUnet1D(nn.Module):
    """Noisy chunk ``[B, T, A]``, diffusion steps ``[B]`` and observation features ``[B, G]`` to the
    predicted noise ``[B, T, A]``.

    Each of ``down_dims`` is one level of two residual blocks; every level but the last halves
    ``T`` (so ``T`` must divide by ``2 ** (len(down_dims) - 1)``), the way up doubles it again and
    concatenates the skip connection.
    """

    def __init__(
        self,
        action_dim: int,
        cond_dim: int,
        down_dims: Sequence[int] = (256, 512, 1024),
        step_embed_dim: int = 256,
        kernel: int = 5,
        groups: int = 8,
    ) -> None:
        super().__init__()
        dims = [action_dim, *down_dims]
        levels = list(itertools.pairwise(dims))
        film_dim = step_embed_dim + cond_dim
        self.downsampling = 2 ** (len(down_dims) - 1)
        self.step_encoder = nn.Sequential(
            SinusoidalStepEmbedding(step_embed_dim),
            nn.Linear(step_embed_dim, 4 * step_embed_dim),
            nn.Mish(),
            nn.Linear(4 * step_embed_dim, step_embed_dim),
        )

        def block(channels_in: int, channels_out: int) -> ConditionalResidualBlock1D:
            return ConditionalResidualBlock1D(channels_in, channels_out, film_dim, kernel, groups)

        last = len(levels) - 1
        self.down = nn.ModuleList(
            nn.ModuleList(
                [
                    block(c_in, c_out),
                    block(c_out, c_out),
                    nn.Conv1d(c_out, c_out, 3, stride=2, padding=1) if i < last else nn.Identity(),
                ]
            )
            for i, (c_in, c_out) in enumerate(levels)
        )
        self.middle = nn.ModuleList([block(dims[-1], dims[-1]), block(dims[-1], dims[-1])])
        self.up = nn.ModuleList(
            nn.ModuleList(
                [
                    block(2 * c_out, c_in),
                    block(c_in, c_in),
                    nn.ConvTranspose1d(c_in, c_in, 4, stride=2, padding=1),
                ]
            )
            for c_in, c_out in reversed(levels[1:])
        )
        self.head = nn.Sequential(
            conv_block(down_dims[0], down_dims[0], kernel, groups),
            nn.Conv1d(down_dims[0], action_dim, 1),
        )

    def forward(self, sample: Tensor, steps: Tensor, cond: Tensor) -> Tensor:
        if sample.shape[-2] % self.downsampling:
            raise ValueError(
                f"the chunk's length must divide by {self.downsampling} "
                f"(2 ** (levels - 1)), got {sample.shape[-2]}"
            )
        film = torch.cat([self.step_encoder(steps), cond], dim=-1)  # [B, step_embed + G]
        x = sample.transpose(-1, -2)  # [B, A, T]
        skips = []
        for first, second, downsample in self.down:
            x = second(first(x, film), film)
            skips.append(x)
            x = downsample(x)
        for middle in self.middle:
            x = middle(x, film)
        for first, second, upsample in self.up:
            x = torch.cat([x, skips.pop()], dim=1)
            x = upsample(second(first(x, film), film))
        return self.head(x).transpose(-1, -2)  # [B, T, A]
