"""Where an evaluation episode's time goes: the actor's calls against the rest of the step (the
simulator, its controllers and the env's transforms)."""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass

from rcp_modules.keys import SUCCESS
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
    """Run the episode of each seed (:meth:`EpisodeRunner.rollout`), timing the actor's calls."""
    actor, calls = runner.actor, []
    forward = actor.forward

    def timed_forward(*args, **kwargs):
        start = time.perf_counter()
        out = forward(*args, **kwargs)
        calls.append(time.perf_counter() - start)
        return out

    actor.forward = timed_forward
    steps = successes = 0
    start = time.perf_counter()
    try:
        for seed in seeds:
            rollout = runner.rollout(seed)
            steps += rollout.shape[0]
            successes += bool(rollout["next", SUCCESS].any())
    finally:
        del actor.forward  # the instance attribute goes; the class's forward is back
    return EpisodeTiming(len(seeds), steps, successes, time.perf_counter() - start, sum(calls))
