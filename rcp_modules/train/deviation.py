"""Open-loop deviation from held-out demos (paper Fig. 4 in spirit): no simulator needed.

Every window of a held-out demo gives the policy the expert's observation at step ``t``; the
policy's chunk is compared with the expert's next actions, and the chunks of consecutive steps
are combined by the evaluation's temporal ensembling into the action it would execute at ``t``.
Deviations are L2 norms over the arm's action entries (all but the last, the gripper), in the
action space's units (radians for joint positions).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictModuleBase
from torch import Tensor

from rcp_modules.data.buffer import EPISODE, STEP
from rcp_modules.keys import ACTION, ACTION_CHUNK, ACTION_IS_PAD, OBSERVATION
from rcp_modules.policy.execution import TemporalEnsembleActor

__all__ = ["PREDICTED", "Deviation", "deviation", "ensembled_actions", "predicted_chunks"]

PREDICTED = "predicted_chunk"


@torch.no_grad()
def predicted_chunks(
    actor: TensorDictModuleBase, windows: TensorDictBase, batch_size: int = 256
) -> Tensor:
    """The actor's chunk ``[N, H, A]`` (env units) for the observation of each of ``N`` windows."""
    chunks = []
    for start in range(0, len(windows), batch_size):
        observations = windows[start : start + batch_size].select(OBSERVATION)
        chunks.append(actor(observations)[ACTION_CHUNK])
    return torch.cat(chunks)


@torch.no_grad()
def ensembled_actions(chunks: Tensor, decay: float) -> Tensor:
    """The actions ``[T, A]`` that temporal ensembling executes along one episode, given the
    chunk ``[T, H, A]`` predicted at each of its steps (the evaluation's own ensembler)."""
    replay = TensorDictModule(lambda chunk: chunk, in_keys=[PREDICTED], out_keys=[ACTION_CHUNK])
    ensembler = TemporalEnsembleActor(replay, decay)
    return torch.stack(
        [ensembler(TensorDict({PREDICTED: chunk}, []))[ACTION] for chunk in chunks.unbind(0)]
    )


@dataclass
class Deviation:
    """Per-step L2 deviations of one policy on held-out demos."""

    by_progress: Tensor  # [bins]: executed action vs the expert's, mean per episode-progress bin
    by_chunk_step: Tensor  # [H]: chunk entry h vs the expert's action at t + h, mean over windows
    executed_mean: float  # mean over every step of every demo of the executed action's deviation
    episodes: int

    def to_dict(self) -> dict:
        return {
            "by_progress": self.by_progress.tolist(),
            "by_chunk_step": self.by_chunk_step.tolist(),
            "executed_mean": self.executed_mean,
            "episodes": self.episodes,
        }


def deviation(
    actor: TensorDictModuleBase, windows: TensorDictBase, decay: float, bins: int = 20
) -> Deviation:
    """:class:`Deviation` of ``actor`` on ``windows`` (every step of held-out demos, in order
    within each episode, as :func:`rcp_modules.data.buffer.window_dataset` builds them)."""
    chunks = predicted_chunks(actor, windows)  # [N, H, A]
    expert = windows[ACTION_CHUNK]  # [N, H, A]
    valid = ~windows[ACTION_IS_PAD]  # [N, H]
    per_entry = (chunks - expert)[..., :-1].norm(dim=-1)  # [N, H]
    by_chunk_step = (per_entry * valid).sum(0) / valid.sum(0).clamp_min(1)
    totals, counts = torch.zeros(bins), torch.zeros(bins)
    executed = []
    episodes = windows[EPISODE].unique()
    for episode in episodes:
        rows = (windows[EPISODE] == episode).nonzero().squeeze(-1)
        rows = rows[windows[STEP][rows].argsort()]
        error = (ensembled_actions(chunks[rows], decay) - windows[ACTION][rows])[..., :-1]
        error = error.norm(dim=-1)  # [T]
        progress = (torch.arange(len(rows)) * bins // len(rows)).clamp_max(bins - 1)
        totals.index_add_(0, progress, error)
        counts.index_add_(0, progress, torch.ones_like(error))
        executed.append(error)
    return Deviation(
        by_progress=totals / counts.clamp_min(1),
        by_chunk_step=by_chunk_step,
        executed_mean=torch.cat(executed).mean().item(),
        episodes=len(episodes),
    )
