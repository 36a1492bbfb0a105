"""Closed-loop evaluation of a chunking actor in the robosuite env on fixed seeds."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass

import torch
from tensordict.nn import TensorDictModuleBase
from tqdm import tqdm

from rcp_modules.envs import RobosuiteEnv
from rcp_modules.execution import TemporalEnsembleActor, chunk_executor
from rcp_modules.keys import SUCCESS

EXECUTIONS = ("ensemble", "open_loop", "receding")


def wilson_interval(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """The Wilson score interval of a binomial proportion (95% for ``z=1.96``)."""
    if n <= 0:
        raise ValueError(f"n must be positive, got {n}")
    p = successes / n
    denom = 1 + z**2 / n
    centre = (p + z**2 / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z**2 / (4 * n**2)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)


@dataclass
class EvalResult:
    success_rate: float
    ci95_low: float
    ci95_high: float
    n_episodes: int
    mean_episode_length: float
    successes: list[bool]
    lengths: list[int]
    seeds: list[int]

    @classmethod
    def from_episodes(
        cls, seeds: Sequence[int], successes: Sequence[bool], lengths: Sequence[int]
    ) -> EvalResult:
        n = len(successes)
        low, high = wilson_interval(sum(successes), n)
        return cls(
            success_rate=sum(successes) / n,
            ci95_low=low,
            ci95_high=high,
            n_episodes=n,
            mean_episode_length=sum(lengths) / n,
            successes=list(map(bool, successes)),
            lengths=list(map(int, lengths)),
            seeds=list(map(int, seeds)),
        )

    def to_dict(self) -> dict:
        return asdict(self)


def executor(
    actor: TensorDictModuleBase, execution: str, horizon: int, decay: float, replan_every: int
):
    """The actor that writes ``"action"``: temporal ensembling, open-loop or receding-horizon chunks."""
    if execution == "ensemble":
        return TemporalEnsembleActor(actor, decay=decay)
    if execution == "open_loop":
        return chunk_executor(actor, horizon)
    if execution == "receding":
        return chunk_executor(actor, horizon, replan_every=replan_every)
    raise ValueError(f"execution must be one of {EXECUTIONS}, got {execution!r}")


def run_episodes(
    make_env: Callable[[], RobosuiteEnv],
    make_actor: Callable[[], TensorDictModuleBase],
    seeds: Sequence[int],
    progress: bool = True,
) -> tuple[list[bool], list[int]]:
    """Run one episode per seed; returns per-episode success and length."""
    from torchrl.envs import InitTracker, TransformedEnv

    env = TransformedEnv(make_env(), InitTracker())
    actor = make_actor()
    successes, lengths = [], []
    try:
        with torch.no_grad():
            for seed in tqdm(seeds, desc="evaluation", unit="episode", disable=not progress):
                env.set_seed(int(seed))
                if hasattr(actor, "reset"):
                    actor.reset()
                rollout = env.rollout(env.base_env.horizon, actor, break_when_any_done=True)
                successes.append(bool(rollout["next", SUCCESS].any()))
                lengths.append(rollout.shape[0])
    finally:
        env.close()
    return successes, lengths
