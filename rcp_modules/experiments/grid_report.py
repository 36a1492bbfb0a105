"""What a grid's summary looks like: how each cell acted, the markdown and the figure.

Nothing here runs a cell; :mod:`~rcp_modules.experiments.statistics` computes what it shows.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from rcp_modules.baselines.registry import policy_names
from rcp_modules.benchmarking import markdown_table
from rcp_modules.experiments.failure_stages import taxonomy_markdown
from rcp_modules.experiments.statistics import in_order

__all__ = [
    "GROUP_COLUMNS",
    "LEGACY_EVALUATION",
    "acting",
    "group_cells",
    "recorded_evaluation",
    "save_success_figure",
    "saved_records",
    "summary_markdown",
]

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


def groups_markdown(groups: list[dict[str, Any]]) -> str:
    """Success per task and policy (:func:`~rcp_modules.experiments.statistics.summarize`)."""
    shaped = any("mean_max_reward" in g for g in groups)
    table = markdown_table(
        ["task", "policy", *GROUP_COLUMNS, *(["mean max shaped reward"] if shaped else [])],
        [
            [
                g["task"],
                g["policy"],
                *group_cells(g),
                *([f"{g['mean_max_reward']:.3f}" if "mean_max_reward" in g else ""] * shaped),
            ]
            for g in groups
        ],
    )
    if shaped:
        table += (
            "\n\nMean max shaped reward: each episode's largest step reward with robosuite's "
            "reward shaping (`eval.reward_shaping=true`), averaged over the episodes: how far "
            "the episodes got, failed ones included (robosuite scales it to 1.0 at success)."
        )
    return table


def paired_markdown(paired: list[dict[str, Any]]) -> str:
    """The paired differences (:func:`~rcp_modules.experiments.statistics.paired_differences`),
    one table per pair of policies, with the sentence that says how they pair; nothing without
    pairs."""
    if not paired:
        return ""
    tables = []
    for policy, baseline in dict.fromkeys((p["policy"], p["baseline"]) for p in paired):
        mine, theirs = policy.upper(), baseline.upper()
        columns = ["task", "training seeds", "pairs", f"{mine} - {theirs}", "95% CI"]
        rows = [
            [
                p["task"],
                ", ".join(map(str, p["training_seeds"])),
                p["pairs"],
                f"{p['mean_difference']:+.1%}",
                f"[{p['ci95_low']:+.2f}, {p['ci95_high']:+.2f}]",
                p[f"{policy}_only"],
                p[f"{baseline}_only"],
            ]
            for p in paired
            if (p["policy"], p["baseline"]) == (policy, baseline)
        ]
        tables.append(
            markdown_table([*columns, f"only {mine} solved", f"only {theirs} solved"], rows)
        )
    return (
        "Paired differences: the same evaluation seeds of the same training seed, one pair per "
        "episode; the interval is the normal approximation over the pairs.\n\n"
        + "\n\n".join(tables)
        + "\n\n"
    )


def goals_markdown(goals: list[dict[str, Any]] | None) -> str:
    """The goal checks (:func:`~rcp_modules.experiments.statistics.goal_checks`); nothing
    for a summary without goals."""
    if goals is None:
        return ""
    rows = [
        [
            g["task"],
            g["goal"],
            f"{g['measured']:.1%}",
            f"{g['target']:.1%}",
            ", ".join(map(str, g["seeds"])),
            ("yes" if g["holds"] else "no") + ("" if g["complete"] else " (so far)"),
        ]
        for g in goals
    ]
    columns = ["task", "goal", "mean", "target", "training seeds", "holds"]
    return (
        "Goals: a policy's mean success over the training seeds against its target, and RCP's "
        'against each other policy\'s mean on the same training seeds; "so far" until all of '
        f"them are in.\n\n{markdown_table(columns, rows)}\n\n"
    )


def commands_markdown(summary: dict[str, Any]) -> str:
    """Every cell's command with how it ran, and the records left out until they run again."""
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
    return f"{outdated}Commands:\n\n{commands}\n"


def summary_markdown(summary: dict[str, Any]) -> str:
    """The grid as markdown: success per task and policy, paired differences, every command."""
    machines = "; ".join(summary["machines"]) or "none yet"
    first = summary["eval_seed_offset"]
    return (
        f"# {summary['title']}\n\n"
        f"Machines: {machines}. {summary['episodes_per_cell']} evaluation episodes per cell "
        f"on the seeds from {first:,}; every cell is one run of the recipe's command below "
        f"(`python benchmarks/success.py` reruns the missing ones).\n\n"
        f"{groups_markdown(summary['groups'])}\n\n"
        f"{paired_markdown(summary['paired'])}"
        f"{taxonomy_markdown(summary.get('failures', []))}"
        f"{goals_markdown(summary.get('goals'))}"
        f"{commands_markdown(summary)}"
    )


def save_success_figure(summary: dict[str, Any], path: Path, tasks: Sequence[str] = ()) -> None:
    """Success per task (in ``tasks`` order, others after them) and policy: pooled rate, Wilson
    interval and each training seed's value."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups = summary["groups"]
    if not groups:
        return
    tasks = in_order({g["task"] for g in groups}, tasks)
    policies = [p for p in policy_names() if any(g["policy"] == p for g in groups)]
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
