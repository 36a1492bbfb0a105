"""What a grid's cell records say: success per task and policy, paired differences, goals, and
the summary's markdown and figure.

A record is one finished cell as :class:`~rcp_modules.train.grid.Grid` keeps it: its task,
policy and training seed, its evaluation seeds with each episode's success, its train time and
how it acted. Nothing here runs a cell.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from rcp_modules.benchmarking import markdown_table
from rcp_modules.train.evaluation import wilson_interval
from rcp_modules.train.trainer import POLICIES

TASKS = ("Lift", "Stack", "PickPlaceCan", "Square", "TwoArmLift")
"""The report grid's tasks, in the order its tables list them."""
SEEDS = (0, 1, 2)
"""The report grid's training seeds: a goal is complete once all of them are in."""
RCP_TARGETS = {"Lift": 1.0, "Stack": 0.98, "PickPlaceCan": 0.98, "Square": 0.85, "TwoArmLift": 0.9}
"""The report grid's goals for RCP's mean success over training seeds, beside RCP >= ACT."""
LEGACY_EVALUATION = {"decay": 0.01, "replan_every": 8}
"""How cells acted before ``results.json`` recorded it (``"evaluation"``): the defaults of then."""


def recorded_evaluation(record: dict[str, Any]) -> dict[str, Any]:
    """How a finished cell acted (``LEGACY_EVALUATION`` where its results did not say)."""
    return record.get("evaluation") or {
        "execution": record.get("execution", "ensemble"),
        **LEGACY_EVALUATION,
    }


def acting(evaluation: dict[str, Any]) -> str:
    """How a cell executed its chunks, in words for the summary."""
    if evaluation["execution"] == "ensemble":
        words = f"temporal ensembling, m = {evaluation['decay']}"
    elif evaluation["execution"] == "receding":
        words = f"receding horizon, replanning every {evaluation['replan_every']} steps"
    else:
        words = "open-loop chunks"
    if not evaluation.get("parent_latents", True):
        words += ", null parent latents"
    return words


def saved_records(summary_path: Path) -> list[dict[str, Any]]:
    """Every cell record of a written summary, its outdated ones included (without the mark)."""
    saved = json.loads(summary_path.read_text())
    outdated = [
        {k: v for k, v in r.items() if k != "outdated_by"} for r in saved.get("outdated", [])
    ]
    return [*saved.get("cells", []), *outdated]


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


def goal_checks(
    records: Sequence[dict[str, Any]],
    targets: dict[str, float],
    seeds: Sequence[int] = SEEDS,
    policy: str = "rcp",
    baseline: str = "act",
) -> list[dict[str, Any]]:
    """Per task: ``policy``'s mean success over its training seeds against ``targets[task]``, and
    against ``baseline``'s mean on the training seeds both have; ``complete`` once ``seeds`` are in."""
    rate = {(r["task"], r["policy"], r["seed"]): r["success_rate"] for r in records}
    out = []
    for task in sorted({r["task"] for r in records}, key=task_order):
        mine = sorted(s for t, p, s in rate if t == task and p == policy)
        both = [s for s in mine if (task, baseline, s) in rate]
        checks = []
        if mine and task in targets:
            checks.append((f"{policy.upper()} >= {targets[task]:.0%}", mine, targets[task]))
        if both:
            mean = sum(rate[task, baseline, s] for s in both) / len(both)
            checks.append((f"{policy.upper()} >= {baseline.upper()}", both, mean))
        for goal, used, target in checks:
            measured = sum(rate[task, policy, s] for s in used) / len(used)
            out.append(
                {
                    "task": task,
                    "goal": goal,
                    "measured": measured,
                    "target": target,
                    "seeds": used,
                    "holds": measured >= target - 1e-9,
                    "complete": set(seeds) <= set(used),
                }
            )
    return out


def task_order(task: str) -> int:
    return TASKS.index(task) if task in TASKS else len(TASKS)


GROUP_COLUMNS = ["mean success", "per training seed", "pooled", "95% Wilson CI", "mean train s"]


def group_cells(group: dict[str, Any]) -> list[str]:
    """A :func:`summarize` group's :data:`GROUP_COLUMNS`, formatted for a markdown table."""
    seeds = ", ".join(map(str, group["seeds"]))
    return [
        f"{group['mean_success']:.0%}",
        ", ".join(f"{v:.0%}" for v in group["per_seed"]) + f" (seeds {seeds})",
        f"{group['successes']}/{group['episodes']}",
        f"[{group['ci95_low']:.2f}, {group['ci95_high']:.2f}]",
        f"{group['mean_train_wall_s']:.0f}",
    ]


def failed_seeds(record: dict[str, Any]) -> list[int]:
    """The evaluation seeds a cell failed, in order."""
    return [s for s, ok in zip(record["eval_seeds"], record["success"], strict=True) if not ok]


def summary_markdown(summary: dict[str, Any]) -> str:
    """The grid as markdown: success per task and policy, paired differences, every command."""
    shaped = any("mean_max_reward" in g for g in summary["groups"])
    table = markdown_table(
        ["task", "policy", *GROUP_COLUMNS, *(["mean max shaped reward"] if shaped else [])],
        [
            [
                g["task"],
                g["policy"],
                *group_cells(g),
                *([f"{g['mean_max_reward']:.3f}" if "mean_max_reward" in g else ""] * shaped),
            ]
            for g in summary["groups"]
        ],
    )
    if shaped:
        table += (
            "\n\nMean max shaped reward: each episode's largest step reward with robosuite's "
            "reward shaping (`eval.reward_shaping=true`), averaged over the episodes: how far "
            "the episodes got, failed ones included (robosuite scales it to 1.0 at success)."
        )
    paired = markdown_table(
        [
            "task",
            "training seeds",
            "pairs",
            "RCP - ACT",
            "95% CI",
            "only RCP solved",
            "only ACT solved",
        ],
        [
            [
                p["task"],
                ", ".join(map(str, p["training_seeds"])),
                p["pairs"],
                f"{p['mean_difference']:+.1%}",
                f"[{p['ci95_low']:+.2f}, {p['ci95_high']:+.2f}]",
                p[f"{p['policy']}_only"],
                p[f"{p['baseline']}_only"],
            ]
            for p in summary["paired"]
        ],
    )
    paired = (
        "Paired differences: the same evaluation seeds of the same training seed, one pair per "
        f"episode; the interval is the normal approximation over the pairs.\n\n{paired}\n\n"
        if summary["paired"]
        else ""
    )
    goals = ""
    if "goals" in summary:
        rows = [
            [
                g["task"],
                g["goal"],
                f"{g['measured']:.1%}",
                f"{g['target']:.1%}",
                ", ".join(map(str, g["seeds"])),
                ("yes" if g["holds"] else "no") + ("" if g["complete"] else " (so far)"),
            ]
            for g in summary["goals"]
        ]
        columns = ["task", "goal", "RCP mean", "target", "training seeds", "holds"]
        goals = (
            "Goals: RCP's mean success over the training seeds against its target, and against "
            'ACT\'s mean on the same training seeds; "so far" until all of them are in.\n\n'
            f"{markdown_table(columns, rows)}\n\n"
        )
    commands = "\n".join(
        f"- `{r['command']}` (torch threads: {r.get('threads') or 'all'}; train "
        f"{r['train_wall_s']:.0f} s; failed: {', '.join(map(str, failed_seeds(r))) or 'none'}; "
        f"{acting(recorded_evaluation(r))})"
        for r in summary["cells"]
    )
    outdated = "".join(
        f"- {r['name']}: {r['success_rate']:.0%}, trained or evaluated otherwise than its command "
        f"now does ({', '.join(r['outdated_by'])}): to run again\n"
        for r in summary.get("outdated", [])
    )
    if outdated:
        outdated = f"Records left out above until their cells run again:\n\n{outdated}\n"
    machines = "; ".join(summary["machines"]) or "none yet"
    first = summary["eval_seed_offset"]
    return (
        f"# {summary['title']}\n\n"
        f"Machines: {machines}. {summary['episodes_per_cell']} evaluation episodes per cell "
        f"on the seeds from {first:,}; every cell is one run of the recipe's command below "
        f"(`python benchmarks/success.py` reruns the missing ones).\n\n"
        f"{table}\n\n"
        f"{paired}"
        f"{goals}"
        f"{outdated}"
        f"Commands:\n\n{commands}\n"
    )


def save_success_figure(summary: dict[str, Any], path: Path) -> None:
    """Success per task and policy: pooled rate, Wilson interval and each training seed's value."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups = summary["groups"]
    if not groups:
        return
    tasks = sorted({g["task"] for g in groups}, key=task_order)
    policies = [p for p in POLICIES if any(g["policy"] == p for g in groups)]
    width = 0.8 / len(policies)
    fig, ax = plt.subplots(figsize=(1.8 * len(tasks) + 2, 3.6))
    for j, policy in enumerate(policies):
        for i, task in enumerate(tasks):
            g = next((g for g in groups if g["task"] == task and g["policy"] == policy), None)
            if g is None:
                continue
            x = i + (j - (len(policies) - 1) / 2) * width
            rate = g["successes"] / g["episodes"]
            ax.bar(x, rate, width * 0.9, color=f"C{j}", label=policy.upper() if i == 0 else None)
            below, above = max(rate - g["ci95_low"], 0.0), max(g["ci95_high"] - rate, 0.0)
            ax.errorbar(x, rate, [[below], [above]], color="k", capsize=3)  # rounding: 100/100
            ax.scatter([x] * len(g["per_seed"]), g["per_seed"], color="k", s=10, zorder=3)
    ax.set_xticks(range(len(tasks)), tasks)
    ax.set_ylim(0, 1.05)
    ax.set_ylabel("success (pooled over seeds)")
    ax.set_title(
        f"{summary['title']}: {summary['episodes_per_cell']} episodes per seed; dots: seeds"
    )
    ax.legend(loc="lower left")
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
