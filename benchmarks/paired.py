"""Paired difference of two success grids' cells: the same task, policy and training seed, the
same evaluation seeds, one pair per episode (e.g. one checkpoint acting two ways).

    python benchmarks/paired.py docs/results/parent_latents/square_rcp_null_latents.json \
        docs/results/success.json
    python benchmarks/paired.py RUN_DIR_A RUN_DIR_B   # two recipe runs (their results.json)

Prints, per task and policy both summaries have, the first grid's pooled success minus the
second's, a normal-approximation 95% interval over the pairs, and the episodes only one solved.
Where the second grid holds one other policy of a task (e.g. an ACT row against an RCP row), the
two policies are paired on that task ("act - rcp").
``--measure max_reward`` pairs the episodes' largest shaped rewards instead (grids evaluated with
``eval.reward_shaping=true``): how much further one row's episodes got, for rows that solve few.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from rcp_modules.experiments.cells import shaped_rewards
from rcp_modules.experiments.statistics import paired_between


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "summary", type=Path, help="a grid's summary .json, or a run's directory (the first side)"
    )
    parser.add_argument("baseline", type=Path, help="the same, compared with")
    parser.add_argument(
        "--measure",
        choices=("success", "max_reward"),
        default="success",
        help="what is paired per episode: success, or the largest shaped reward",
    )
    args = parser.parse_args()
    cells = [load_cells(path) for path in (args.summary, args.baseline)]
    rewards = args.measure == "max_reward"
    if rewards and not all("max_reward" in r for c in cells for r in c):
        parser.error("--measure max_reward needs grids evaluated with eval.reward_shaping=true")
    higher = ("first higher", "second higher") if rewards else ("only the first", "only the second")
    rows = []
    for task, policy in sorted({(r["task"], r["policy"]) for r in cells[0]}):
        other = baseline_policy(cells[1], task, policy)
        if other is None:
            continue
        sides = [
            [r for r in c if (r["task"], r["policy"]) == (task, p)]
            for c, p in zip(cells, (policy, other), strict=True)
        ]
        paired = paired_between(*sides, measure=args.measure)
        if paired is None:
            continue
        label = policy if other == policy else f"{policy} - {other}"
        difference = (
            f"{paired['mean_difference']:+.3f}" if rewards else f"{paired['mean_difference']:+.1%}"
        )
        rows.append(
            f"| {task} | {label} | {', '.join(map(str, paired['training_seeds']))} | "
            f"{paired['pairs']} | {difference} | "
            f"[{paired['ci95_low']:+.3f}, {paired['ci95_high']:+.3f}] | {paired['a_only']} | "
            f"{paired['b_only']} |"
        )
    if not rows:
        parser.exit(
            2,
            f"paired.py: no cells pair: {args.summary} and {args.baseline} share no task and "
            "training seed (with the same policy, or one policy each)\n",
        )
    print(
        f"| task | policy | training seeds | pairs | {args.summary.stem} - {args.baseline.stem} "
        f"| 95% CI | {higher[0]} | {higher[1]} |"
    )
    print("|---|---|---|---|---|---|---|---|")
    print("\n".join(rows))


def load_cells(path: Path) -> list[dict]:
    """A grid summary's cells, or one recipe run's (a directory or its ``results.json``) as one
    cell: its env, policy and training seed, and its episodes."""
    results_file = path / "results.json" if path.is_dir() else path
    loaded = json.loads(results_file.read_text())
    if "cells" in loaded:
        return loaded["cells"]
    episodes = loaded["episodes"]
    cell = {
        "task": loaded["env"],
        "policy": loaded["policy"],
        "seed": loaded["training"]["seed"],
        "eval_seeds": episodes["seeds"],
        "success": [bool(s) for s in episodes["success"]],
    }
    return [{**cell, **shaped_rewards(loaded)}]


def baseline_policy(cells: list[dict], task: str, policy: str) -> str | None:
    """The second grid's policy to pair with ``policy`` on ``task``: the same one, else its only one."""
    policies = {r["policy"] for r in cells if r["task"] == task}
    if policy in policies:
        return policy
    return policies.pop() if len(policies) == 1 else None


if __name__ == "__main__":
    main()
