"""Executing action chunks in an env: ACT-style temporal ensembling, or chunks via TorchRL.

``TemporalEnsembleActor`` queries the policy every step and executes the weighted average of
every prediction made so far for the current step, with weights ``exp(-m * i)``, ``i = 0`` the
oldest prediction (ACT, Zhao et al. 2023; m = 0.01). For open-loop or receding-horizon chunks
use :class:`torchrl.modules.MultiStepActorWrapper` (:func:`chunk_executor`).
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey
from torch import Tensor
from torchrl.modules import MultiStepActorWrapper

from rcp_modules.keys import ACTION, ACTION_CHUNK

__all__ = [
    "INIT_KEY",
    "ChunkExecutor",
    "TemporalEnsembleActor",
    "chunk_executor",
    "ensemble_weights",
]

INIT_KEY = "is_init"


def ensemble_weights(count: int, decay: float) -> Tensor:
    """``[count]`` normalised weights ``exp(-m * i)``, ``i = 0`` the oldest prediction."""
    w = torch.exp(-decay * torch.arange(count, dtype=torch.float32))
    return w / w.sum()


class TemporalEnsembleActor(TensorDictModuleBase):
    """Wrap a chunking actor (``"action_chunk"`` ``[..., H, A]``) so it writes one ``"action"``.

    The per-env history resets where ``"is_init"`` is True (TorchRL's ``InitTracker``
    transform writes it) or on :meth:`reset`. Works for unbatched and batched envs.
    """

    def __init__(
        self,
        actor: TensorDictModuleBase,
        decay: float = 0.01,
        chunk_key: NestedKey = ACTION_CHUNK,
        action_key: NestedKey = ACTION,
        init_key: NestedKey = INIT_KEY,
    ) -> None:
        super().__init__()
        if decay < 0:
            raise ValueError(f"decay must be >= 0, got {decay}")
        self.actor = actor
        self.decay = decay
        self.chunk_key, self.action_key, self.init_key = chunk_key, action_key, init_key
        self.in_keys = list(actor.in_keys)
        self.out_keys = [action_key, chunk_key]
        self._history: Tensor | None = None  # [*B, H(age), H(step), A], column 0 = the current step
        self._count: Tensor | None = None  # [*B] predictions available for the current step

    def reset(self) -> None:
        self._history = None
        self._count = None

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        tensordict = self.actor(tensordict)
        chunk = tensordict.get(self.chunk_key)  # [*B, H, A]
        *batch, horizon, _ = chunk.shape
        fresh = self._history is None or self._history.shape[:-2] != (*batch, horizon)
        if fresh:
            self._history = chunk.new_zeros(*batch, horizon, *chunk.shape[-2:])
            self._count = torch.zeros(batch, dtype=torch.long, device=chunk.device)
        init = tensordict.get(self.init_key, None)
        if init is not None:
            init = init.reshape(*batch, -1).any(-1)
            self._count = torch.where(init, torch.zeros_like(self._count), self._count)
        # Age every stored chunk by one step: drop its executed first action, then add the new one.
        shifted = torch.roll(self._history, shifts=(1, -1), dims=(-3, -2))
        shifted[..., 0, :, :] = chunk
        self._history = shifted
        self._count = (self._count + 1).clamp_max(horizon)
        tensordict.set(self.action_key, self._ensemble())
        return tensordict

    def _ensemble(self) -> Tensor:
        current = self._history[..., :, 0, :]  # [*B, H(age), A]: every prediction for this step
        horizon = current.shape[-2]
        age = torch.arange(horizon, device=current.device)  # 0 = newest
        count = self._count.unsqueeze(-1)  # [*B, 1]
        valid = age < count
        order = (count - 1 - age).clamp_min(0)  # i = 0 the oldest
        weights = torch.exp(-self.decay * order.float()) * valid  # [*B, H]
        weights = weights / weights.sum(-1, keepdim=True)
        return (weights.unsqueeze(-1) * current).sum(-2)


class ChunkExecutor(MultiStepActorWrapper):
    """TorchRL's ``MultiStepActorWrapper``, also for envs without a batch dimension.

    The wrapper caches a chunk ``[*B, H, A]`` and indexes its time axis at ``dim=len(B)``; for an
    unbatched tensordict it filters with a 0-d mask, which adds a batch dimension of one to the
    cached chunk and then fails its own shape check. Unbatched tensordicts run as a batch of one.
    """

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        if tensordict.batch_dims:
            return super().forward(tensordict)
        return tensordict.update(super().forward(tensordict.unsqueeze(0)).squeeze(0))


def chunk_executor(
    actor: TensorDictModuleBase, horizon: int, replan_every: int | None = None
) -> ChunkExecutor:
    """Open-loop (``replan_every=None``: execute the whole chunk) or receding-horizon execution."""
    return ChunkExecutor(actor, n_steps=horizon, replan_interval=replan_every)
