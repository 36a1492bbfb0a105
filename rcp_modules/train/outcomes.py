"""What evaluation episodes came to: each episode's outcome, a run's success rate and its Wilson
interval, results merged across processes."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import NamedTuple

__all__ = ["EpisodeOutcome", "EvalResult", "merge_results", "wilson_interval"]


def wilson_interval(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """The Wilson score interval of a binomial proportion (95% for ``z=1.96``)."""
    if n <= 0:
        raise ValueError(f"n must be positive, got {n}")
    p = successes / n
    denom = 1 + z**2 / n
    centre = (p + z**2 / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z**2 / (4 * n**2)) / denom
    return max(0.0, min(p, centre - half)), min(1.0, max(p, centre + half))  # rounding: 100/100


class EpisodeOutcome(NamedTuple):
    """One evaluation episode: solved or not, its steps, and the largest reward of a step (with
    ``eval.reward_shaping``, robosuite's shaped reward: how far a failed episode got)."""

    success: bool
    length: int
    max_reward: float


@dataclass
class EvalResult:
    success_rate: float
    ci95_low: float
    ci95_high: float
    n_episodes: int
    mean_episode_length: float
    mean_max_reward: float
    successes: list[bool]
    lengths: list[int]
    max_rewards: list[float]
    seeds: list[int]

    @classmethod
    def from_episodes(cls, seeds: Sequence[int], episodes: Sequence[EpisodeOutcome]) -> EvalResult:
        n = len(episodes)
        successes = [bool(e.success) for e in episodes]
        low, high = wilson_interval(sum(successes), n)
        return cls(
            success_rate=sum(successes) / n,
            ci95_low=low,
            ci95_high=high,
            n_episodes=n,
            mean_episode_length=sum(e.length for e in episodes) / n,
            mean_max_reward=sum(e.max_reward for e in episodes) / n,
            successes=successes,
            lengths=[int(e.length) for e in episodes],
            max_rewards=[float(e.max_reward) for e in episodes],
            seeds=list(map(int, seeds)),
        )

    def episodes(self) -> list[EpisodeOutcome]:
        """The episodes, in seed order."""
        return list(map(EpisodeOutcome, self.successes, self.lengths, self.max_rewards))

    def to_dict(self) -> dict:
        return asdict(self)


def merge_results(parts: Sequence[EvalResult], seeds: Sequence[int]) -> EvalResult:
    """One result over ``seeds`` from results on disjoint subsets of them (e.g. one per rank)."""
    by_seed = {}
    for part in parts:
        by_seed.update(zip(part.seeds, part.episodes(), strict=True))
    missing = sorted(set(seeds) - set(by_seed))
    if missing:
        raise ValueError(f"no result for evaluation seeds {missing[:5]}")
    return EvalResult.from_episodes(seeds, [by_seed[s] for s in seeds])
