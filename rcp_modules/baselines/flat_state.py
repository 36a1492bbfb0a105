"""The input side the baselines share: low-dimensional observations, each normalised with the
training split's statistics, concatenated into one vector (ACT's ``ACTModel`` and Diffusion
Policy's U-Net condition both read one flat observation)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import torch
from tensordict.utils import NestedKey
from torch import Tensor, nn

from rcp_modules.keys import ACTION
from rcp_modules.policy.normalize import MinMax, Stats, ZScore, set_stats
from rcp_modules.policy.validation import check_batch, check_input

__all__ = ["FlatStatePolicy"]


class FlatStatePolicy(nn.Module):
    """A policy over ``state_shapes`` (key -> size) with one ``normalizer`` (``ZScore`` or
    ``MinMax``) per key and one for the actions; subclasses add the model."""

    def __init__(
        self,
        action_dim: int,
        state_shapes: Mapping[NestedKey, int],
        normalizer: type[ZScore] | type[MinMax],
    ) -> None:
        super().__init__()
        if not state_shapes:
            raise ValueError(
                f"{type(self).__name__} needs at least one low-dimensional observation"
            )
        self.action_dim = action_dim
        self.state_shapes = dict(state_shapes)
        self.state_normalizers = nn.ModuleList(normalizer(d) for d in self.state_shapes.values())
        self.action_normalizer = normalizer(action_dim)

    @classmethod
    def without_cameras(
        cls,
        config: Any,
        action_dim: int,
        state_shapes: Mapping[NestedKey, int],
        camera_shapes: Mapping[NestedKey, tuple[int, int]],
    ) -> FlatStatePolicy:
        """A family's ``build`` for a subclass ``cls(config, action_dim, state_shapes)``: the
        spec's camera shapes are empty (its family takes no cameras)."""
        return cls(config, action_dim, state_shapes)

    @property
    def in_keys(self) -> list[NestedKey]:
        return list(self.state_shapes)

    def input_shapes(self) -> dict[NestedKey, tuple[tuple[int, ...], torch.dtype]]:
        return {key: ((dim,), torch.float32) for key, dim in self.state_shapes.items()}

    @property
    def normalizers(self) -> dict[NestedKey, ZScore | MinMax]:
        """Every normaliser, by the key whose statistics it needs (``"action"`` for actions)."""
        return {
            ACTION: self.action_normalizer,
            **dict(zip(self.state_shapes, self.state_normalizers, strict=True)),
        }

    def set_stats(self, stats: Mapping[NestedKey, Stats]) -> None:
        set_stats(self.normalizers, stats)

    def backbone_parameters(self) -> list[nn.Parameter]:
        """Parameters trained at the backbone learning rate: none (no camera encoder)."""
        return []

    def flat_observation(self, *inputs: Tensor) -> tuple[Tensor, torch.Size]:
        """Check raw inputs (ordered as ``in_keys``); normalised and concatenated
        ``[B, obs_dim]``, and the leading batch shape (flattened into ``B``)."""
        if len(inputs) != len(self.in_keys):
            raise ValueError(
                f"expected {len(self.in_keys)} inputs {self.in_keys}, got {len(inputs)}"
            )
        for key, x in zip(self.in_keys, inputs, strict=True):
            check_input(key, x, [self.state_shapes[key]])
        check_batch(self.in_keys, [x.shape[:-1] for x in inputs])
        parts = [
            norm(x.reshape(-1, x.shape[-1]))
            for norm, x in zip(self.state_normalizers, inputs, strict=True)
        ]
        return torch.cat(parts, dim=-1), inputs[0].shape[:-1]  # [B, obs_dim]
