"""Where an evaluation episode's time goes: the actor's calls against the rest of the step (the
simulator, its controllers and the env's transforms)."""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass

from rcp_modules.train.evaluation import EpisodeRunner

__all__ = ["EpisodeTiming", "time_episodes"]


@dataclass
class EpisodeTiming:
    """Wall time of some episodes, and the share of it spent in the actor's calls."""

    episodes: int
    steps: int
    successes: int
    wall_s: float
    actor_s: float

    @property
    def env_s(self) -> float:
        """Everything but the actor: the env's steps and resets, the transforms, the rollout loop."""
        return self.wall_s - self.actor_s

    def per_step_ms(self) -> dict[str, float]:
        """Milliseconds per env step: in all, in the actor, and in the rest."""
        return {
            "total": self.wall_s / self.steps * 1e3,
            "actor": self.actor_s / self.steps * 1e3,
            "env": self.env_s / self.steps * 1e3,
        }


def time_episodes(runner: EpisodeRunner, seeds: Sequence[int]) -> EpisodeTiming:
    """Run the episode of each seed (:meth:`EpisodeRunner.run`), timing the actor's calls with
    forward hooks, removed afterwards."""
    starts, calls = [], []
    hooks = [
        runner.actor.register_forward_pre_hook(lambda *_: starts.append(time.perf_counter())),
        runner.actor.register_forward_hook(
            lambda *_: calls.append(time.perf_counter() - starts.pop())
        ),
    ]
    start = time.perf_counter()
    try:
        outcomes = [runner.run(seed) for seed in seeds]
    finally:
        for hook in hooks:
            hook.remove()
    wall = time.perf_counter() - start
    steps, successes = sum(o.length for o in outcomes), sum(o.success for o in outcomes)
    return EpisodeTiming(len(seeds), steps, successes, wall, sum(calls))
