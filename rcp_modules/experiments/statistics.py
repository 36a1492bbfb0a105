"""Statistics of a grid's cell records: success per task and policy with pooled Wilson intervals,
paired differences on shared evaluation seeds, and goal checks.

A record is one finished cell as :class:`~rcp_modules.experiments.grid.Grid` keeps it: its task,
policy and training seed, its evaluation seeds with each episode's success, its train time and
how it acted.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

from rcp_modules.baselines.registry import policy_names
from rcp_modules.train.outcomes import wilson_interval

__all__ = [
    "baselines_of",
    "goal_checks",
    "mean_max_reward",
    "paired_against_baselines",
    "paired_between",
    "paired_differences",
    "summarize",
]


def summarize(records: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per task and policy: the mean success over seeds, each seed's, a pooled Wilson interval."""
    groups: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for record in records:
        groups.setdefault((record["task"], record["policy"]), []).append(record)
    out = []
    for (task, policy), group in sorted(groups.items()):
        wins = sum(sum(r["success"]) for r in group)
        episodes = sum(len(r["success"]) for r in group)
        low, high = wilson_interval(wins, episodes)
        out.append(
            {
                "task": task,
                "policy": policy,
                "seeds": [r["seed"] for r in group],
                "per_seed": [r["success_rate"] for r in group],
                "mean_success": sum(r["success_rate"] for r in group) / len(group),
                "successes": wins,
                "episodes": episodes,
                "ci95_low": low,
                "ci95_high": high,
                "mean_train_wall_s": sum(r["train_wall_s"] for r in group) / len(group),
                **mean_max_reward(group),
            }
        )
    return out


def mean_max_reward(group: Sequence[dict[str, Any]]) -> dict[str, float]:
    """``{"mean_max_reward": ...}`` over every episode of records that all have their shaped
    rewards (``eval.reward_shaping``), else nothing."""
    if not group or not all("max_reward" in r for r in group):
        return {}
    rewards = [v for r in group for v in r["max_reward"]]
    return {"mean_max_reward": sum(rewards) / len(rewards)}


def paired_differences(
    records: Sequence[dict[str, Any]],
    policy: str = "rcp",
    baseline: str = "act",
    measure: str = "success",
) -> list[dict[str, Any]]:
    """Per task: ``policy`` minus ``baseline`` on the same evaluation seeds of the same training seed.

    Each pair is one evaluation episode of both policies (same training seed, same env seed):
    the mean difference of the episodes' ``measure`` (``success``, or ``max_reward`` of records
    with shaped rewards) with a normal-approximation 95% interval, and the discordant pairs
    (``<policy>_only``: episodes where ``policy``'s value is the higher; for success, the
    episodes only it solved).
    """
    by_key = {(r["task"], r["policy"], r["seed"]): r for r in records}
    out = []
    for task in sorted({r["task"] for r in records}):
        diffs, seeds = [], []
        for seed in sorted({r["seed"] for r in records if r["task"] == task}):
            a, b = by_key.get((task, policy, seed)), by_key.get((task, baseline, seed))
            if a is None or b is None:
                continue
            paired = dict(zip(b["eval_seeds"], b[measure], strict=True))
            common = [
                (s, v) for s, v in zip(a["eval_seeds"], a[measure], strict=True) if s in paired
            ]
            diffs += [float(v) - float(paired[s]) for s, v in common]
            seeds.append(seed)
        if not diffs:
            continue
        n = len(diffs)
        mean = sum(diffs) / n
        sd = math.sqrt(sum((d - mean) ** 2 for d in diffs) / (n - 1)) if n > 1 else 0.0
        half = 1.96 * sd / math.sqrt(n)
        out.append(
            {
                "task": task,
                "policy": policy,
                "baseline": baseline,
                "training_seeds": seeds,
                "pairs": n,
                "mean_difference": mean,
                "ci95_low": mean - half,
                "ci95_high": mean + half,
                f"{policy}_only": sum(d > 0 for d in diffs),
                f"{baseline}_only": sum(d < 0 for d in diffs),
            }
        )
    return out


def paired_between(
    records: Sequence[dict[str, Any]],
    baseline: Sequence[dict[str, Any]],
    measure: str = "success",
) -> dict[str, Any] | None:
    """:func:`paired_differences` of two sets of one task's records (e.g. one policy at two sweep
    values, or one checkpoint acting two ways), on the training and evaluation seeds both have;
    ``None`` when they share no training seed. ``a_only``/``b_only``: episodes only one solved
    (for ``max_reward``: where its value is the higher)."""
    seeds = {r["seed"] for r in records} & {r["seed"] for r in baseline}
    relabelled = [
        {**r, "policy": side}
        for side, group in (("a", records), ("b", baseline))
        for r in group
        if r["seed"] in seeds
    ]
    paired = paired_differences(relabelled, policy="a", baseline="b", measure=measure)
    return paired[0] if paired else None


def baselines_of(records: Sequence[dict[str, Any]], policy: str = "rcp") -> list[str]:
    """The policies of ``records`` other than ``policy``, in registry order (unknown ones after)."""
    others = {r["policy"] for r in records} - {policy}
    return in_order(others, policy_names())


def paired_against_baselines(
    records: Sequence[dict[str, Any]], policy: str = "rcp", measure: str = "success"
) -> list[dict[str, Any]]:
    """:func:`paired_differences` of ``policy`` against every other policy of ``records``."""
    return [
        pair
        for baseline in baselines_of(records, policy)
        for pair in paired_differences(records, policy, baseline, measure)
    ]


def goal_checks(
    records: Sequence[dict[str, Any]],
    targets: dict[str, float],
    seeds: Sequence[int],
    tasks: Sequence[str] = (),
    policy: str = "rcp",
    baselines: Sequence[str] | None = None,
) -> list[dict[str, Any]]:
    """Per task (in ``tasks`` order, others after them): ``policy``'s mean success over its
    training seeds against ``targets[task]``, and against each of ``baselines``' means on the
    training seeds both have (``None``: every other policy of ``records``); ``complete`` once
    ``seeds`` are in."""
    rate = {(r["task"], r["policy"], r["seed"]): r["success_rate"] for r in records}
    baselines = baselines_of(records, policy) if baselines is None else baselines
    out = []
    for task in in_order({r["task"] for r in records}, tasks):
        mine = sorted(s for t, p, s in rate if t == task and p == policy)
        checks = []
        if mine and task in targets:
            checks.append((f"{policy.upper()} >= {targets[task]:.0%}", mine, targets[task]))
        for baseline in baselines:
            both = [s for s in mine if (task, baseline, s) in rate]
            if both:
                mean = sum(rate[task, baseline, s] for s in both) / len(both)
                checks.append((f"{policy.upper()} >= {baseline.upper()}", both, mean))
        for goal, used, target in checks:
            measured = sum(rate[task, policy, s] for s in used) / len(used)
            out.append(
                {
                    "task": task,
                    "policy": policy,
                    "goal": goal,
                    "measured": measured,
                    "target": target,
                    "seeds": used,
                    "holds": measured >= target - 1e-9,
                    "complete": set(seeds) <= set(used),
                }
            )
    return out


def in_order(tasks: Sequence[str] | set[str], order: Sequence[str]) -> list[str]:
    """``tasks`` in ``order``, those it does not list after them, alphabetically."""
    return sorted(tasks, key=lambda t: (order.index(t) if t in order else len(order), t))
