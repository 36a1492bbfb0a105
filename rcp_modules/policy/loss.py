"""RCPLoss: segment mode (paper Alg. 1) and cascade mode (Alg. 2), L1 on z-scored actions."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torch import Tensor
from torchrl.objectives import LossModule

from rcp_modules.keys import ACTION_CHUNK, ACTION_IS_PAD
from rcp_modules.policy.cascade import CascadeActor, RecursiveCascadePolicy

__all__ = ["RCPLoss", "gather_waypoints", "masked_l1"]

SEGMENT, CASCADE = "segment", "cascade"


def masked_l1(prediction: Tensor, target: Tensor, valid: Tensor) -> Tensor:
    """Mean L1 over the action dimension and the valid waypoints; ``valid`` is ``[...]`` bool."""
    error = (prediction - target).abs().mean(-1)  # [...]
    weight = valid.to(error.dtype)
    return (error * weight).sum() / weight.sum().clamp_min(1.0)


def gather_waypoints(waypoints: Tensor, index: Tensor) -> Tensor:
    """``waypoints`` ``[B, H, ...]`` at per-sample indices ``index`` ``[B, *I]``: ``[B, *I, ...]``."""
    b, *rest = index.shape
    flat = index.reshape(b, -1)
    out = waypoints[torch.arange(b, device=index.device).unsqueeze(-1), flat]  # [B, prod(I), ...]
    return out.reshape(b, *rest, *waypoints.shape[2:])


class RCPLoss(LossModule):
    """Imitation loss of the Recursive Cascade Policy.

    Each call runs one mode, the caller's ``mode`` or, when ``None``, segment mode with
    probability ``segment_ratio`` and cascade mode otherwise:

    - segment mode (teacher forcing): every sample draws ``segments_per_sample`` segments
      (uniform level, then uniform segment), conditions the generator on ground-truth anchors
      and the null latent, and replaces a bounded end by the open-end token with probability
      ``open_end_prob``. Writes ``"loss_segment"``.
    - cascade mode: unrolls the whole tree from the anchor, each level conditioned on its
      parent's predictions and latents, and sums the per-level L1 with ``level_weights``
      (default ``1/L`` each). Writes ``"loss_cascade"`` and, detached, ``"l1_level{l}"``.

    Waypoints marked in ``action_is_pad`` (when present), and outputs past the horizon (a
    horizon that is not ``k**L``), are left out of every L1 term.

    Reads the actor's observation keys and the expert ``"action_chunk"`` ``[B, H, A]`` in
    env units (``set_keys`` renames ``action_chunk`` and ``action_is_pad``).
    """

    @dataclass
    class _AcceptedKeys:
        """Configurable keys: the expert chunk and its padding mask."""

        action_chunk: NestedKey = ACTION_CHUNK
        action_is_pad: NestedKey = ACTION_IS_PAD

    default_keys = _AcceptedKeys()

    def __init__(
        self,
        actor_network: CascadeActor | RecursiveCascadePolicy,
        *,
        segment_ratio: float = 0.8,
        open_end_prob: float = 0.1,
        level_weights: Sequence[float] | None = None,
        segments_per_sample: int = 1,
    ) -> None:
        super().__init__()
        if isinstance(actor_network, RecursiveCascadePolicy):
            actor_network = CascadeActor(actor_network)
        self.actor_network = actor_network
        depth = self.policy.config.depth
        if not 0.0 <= segment_ratio <= 1.0:
            raise ValueError(f"segment_ratio must be in [0, 1], got {segment_ratio}")
        if not 0.0 <= open_end_prob <= 1.0:
            raise ValueError(f"open_end_prob must be in [0, 1], got {open_end_prob}")
        if segments_per_sample < 1:
            raise ValueError(f"segments_per_sample must be >= 1, got {segments_per_sample}")
        weights = [1.0 / depth] * depth if level_weights is None else list(level_weights)
        if len(weights) != depth or any(w < 0 for w in weights):
            raise ValueError(
                f"level_weights must be {depth} non-negative numbers (one per level), got {weights}"
            )
        self.segment_ratio = segment_ratio
        self.open_end_prob = open_end_prob
        self.segments_per_sample = segments_per_sample
        self.register_buffer("level_weights", torch.tensor(weights, dtype=torch.float32))

    @property
    def policy(self) -> RecursiveCascadePolicy:
        return self.actor_network.module

    @property
    def in_keys(self) -> list[NestedKey]:
        return [
            *self.actor_network.in_keys,
            self.tensor_keys.action_chunk,
            self.tensor_keys.action_is_pad,
        ]

    @property
    def out_keys(self) -> list[NestedKey]:
        return [
            "loss_segment",
            "loss_cascade",
            *(f"l1_level{lv}" for lv in range(self.policy.config.depth)),
        ]

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        pass

    def forward(self, tensordict: TensorDictBase, mode: str | None = None) -> TensorDict:
        if mode is None:
            mode = SEGMENT if torch.rand(()) < self.segment_ratio else CASCADE
        if mode not in (SEGMENT, CASCADE):
            raise ValueError(f"mode must be {SEGMENT!r}, {CASCADE!r} or None, got {mode!r}")
        td = tensordict.reshape(-1) if tensordict.batch_dims != 1 else tensordict
        policy = self.policy
        horizon, action_dim = policy.tree.horizon, policy.action_dim
        chunk = td.get(self.tensor_keys.action_chunk)
        if chunk.shape[1:] != (horizon, action_dim):
            raise ValueError(
                f"{self.tensor_keys.action_chunk!r}: expected shape [B, {horizon}, {action_dim}] "
                f"(the policy's horizon {horizon}), got {list(chunk.shape)}"
            )
        pad = td.get(self.tensor_keys.action_is_pad, None)
        valid = (
            torch.ones(chunk.shape[:2], dtype=torch.bool, device=chunk.device)
            if pad is None
            else ~pad
        )
        memory, anchor, _ = policy.prepare(*(td.get(key) for key in self.actor_network.in_keys))
        actions = policy.action_normalizer(chunk)  # [B, H, A]
        if mode == SEGMENT:
            return TensorDict({"loss_segment": self._segment_loss(memory, anchor, actions, valid)})
        return self._cascade_loss(memory, anchor, actions, valid)

    @torch.no_grad()
    def validate(self, tensordict: TensorDictBase) -> dict[str, Tensor]:
        """The inference path's error: cascade-mode L1 (z-scored, padding left out) per level
        (``l1_level<i>``) and level-weighted (``l1_cascade``)."""
        losses = self(tensordict, mode=CASCADE)
        levels = {name: value for name, value in losses.items() if name.startswith("l1_level")}
        return {"l1_cascade": losses["loss_cascade"], **levels}

    def _segment_loss(
        self, memory: Tensor, anchor: Tensor, actions: Tensor, valid: Tensor
    ) -> Tensor:
        table = self.policy.tree.segments
        device = actions.device
        b, horizon, _ = actions.shape
        m = self.segments_per_sample
        rows = torch.multinomial(table.weight, b * m, replacement=True).view(b, m)  # [B, m]
        level = table.level[rows].to(device)
        outputs = table.outputs[rows].to(device).clamp_max(horizon - 1)  # [B, m, k]
        inside = table.inside[rows].to(device)  # [B, m, k]
        start_index = table.start[rows].to(device)
        end_index = table.end[rows].to(device).clamp_max(horizon - 1)
        end_is_open = table.end_is_open[rows].to(device)
        dropped = torch.rand(b, m, device=device) < self.open_end_prob
        starts = gather_waypoints(actions, start_index)  # [B, m, A]
        starts = torch.where((level == 0).unsqueeze(-1), anchor.unsqueeze(1), starts)
        ends = gather_waypoints(actions, end_index)  # [B, m, A]
        memory_kv = self.policy.generator.project_memory(memory)
        predicted, _ = self.policy.refine(
            memory_kv, level, starts, ends, end_is_open | dropped, None, aggregate=False
        )
        return masked_l1(
            predicted,
            gather_waypoints(actions, outputs),
            gather_waypoints(valid, outputs) & inside,
        )

    def _cascade_loss(
        self, memory: Tensor, anchor: Tensor, actions: Tensor, valid: Tensor
    ) -> TensorDict:
        tree = self.policy.tree
        out = {}
        total = actions.new_zeros(())
        for level, predicted in enumerate(self.policy.unroll(memory, anchor)):
            index = tree.output_indices(level).to(actions.device)  # [N, k]
            inside = tree.output_inside(level).to(actions.device)  # [N, k]
            index = index.clamp_max(tree.horizon - 1)
            l1 = masked_l1(predicted, actions[:, index], valid[:, index] & inside)
            total = total + self.level_weights[level] * l1
            out[f"l1_level{level}"] = l1.detach()
        return TensorDict({"loss_cascade": total, **out})
