"""Success against one hyperparameter (paper Fig. 5 in spirit): one success grid per value.

A sweep runs, for each value of its parameter, the cells ``task x policies x seeds`` of a
:class:`~rcp_modules.experiments.grid.Grid` whose every command carries ``key=value``; each value keeps
its own run directories and summary (``DOCS/NAME/VALUE.json``), so a sweep resumes as a grid
does. A value whose cells train and act as the report grid's (the recipe's default, e.g.
``model.horizon=16``) reuses that grid's finished cells (``reuse_from``). After every cell the
sweep's own summary (``DOCS/NAME.json``, ``.md``, ``.png``) is rewritten: per value and policy
the mean success over seeds, each seed's, a pooled Wilson interval, the mean train time and the
paired difference from the same policy at the recipe's default value.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rcp_modules.benchmarking import markdown_table
from rcp_modules.experiments.cells import Cell, run_subprocess
from rcp_modules.experiments.grid import Grid
from rcp_modules.experiments.grid_report import GROUP_COLUMNS, group_cells
from rcp_modules.experiments.recipe_configs import RecipeConfigs
from rcp_modules.experiments.statistics import paired_between
from rcp_modules.files import write_atomic
from rcp_modules.seeds import EVAL_SEED_OFFSET

__all__ = [
    "MIN_SEEDS",
    "Sweep",
    "SweepGoal",
    "SweepRun",
    "default_value",
    "save_sweep_figure",
    "sweep_goal_checks",
    "sweep_markdown",
]

MIN_SEEDS = 2
"""Training seeds a sweep point needs before its goal is final."""


@dataclass(frozen=True)
class SweepGoal:
    """``policy`` at ``value`` against ``baseline`` at ``baseline_value``: its mean success over
    the training seeds both have is at least the baseline's plus ``margin`` (negative: within)."""

    policy: str
    value: Any
    baseline: str
    baseline_value: Any
    margin: float = 0.0

    @property
    def label(self) -> str:
        within = f" - {-self.margin:.0%}" if self.margin < 0 else ""
        return (
            f"{self.policy.upper()} at {self.value} >= "
            f"{self.baseline.upper()} at {self.baseline_value}{within}"
        )


@dataclass(frozen=True)
class Sweep:
    """A hydra ``key`` swept over ``values`` for ``policies`` (the paper's experiment it mirrors),
    with the ``goals`` its summary checks."""

    key: str
    values: tuple[Any, ...]
    policies: tuple[str, ...]
    label: str
    goals: tuple[SweepGoal, ...] = ()

    def override(self, value: Any) -> str:
        return f"{self.key}={value}"


def default_value(sweep: Sweep, task: str, configs: RecipeConfigs) -> Any | None:
    """The value of ``sweep`` whose command trains exactly as the recipe's own on ``task`` (the
    architecture resolved, so ``model.horizon=16`` is the small preset's 16), if it has one."""
    policy, plain = sweep.policies[0], [f"env={task}"]
    default = configs.architecture_for(policy, plain)
    return next(
        (
            v
            for v in sweep.values
            if configs.architecture_for(policy, [*plain, sweep.override(v)]) == default
        ),
        None,
    )


class SweepRun:
    """The grids of one sweep on one task, under ``out_dir/NAME/VALUE`` and ``docs_dir/NAME/``."""

    def __init__(
        self,
        sweep: Sweep,
        name: str,
        task: str,
        root: Path,
        out_dir: Path,
        docs_dir: Path,
        configs: RecipeConfigs,
        episodes: int = 50,
        seed_offset: int = EVAL_SEED_OFFSET,
        overrides: Sequence[str] = (),
        threads: int | None = None,
        runner: Callable[[list[str], Path, Path, int | None], int] = run_subprocess,
        reuse_from: Grid | None = None,
    ) -> None:
        self.sweep, self.name, self.task = sweep, name, task
        self.default = default_value(sweep, task, configs)
        self.summary_path = Path(docs_dir) / f"{name}.json"
        self.grids = {
            value: Grid(
                root,
                Path(out_dir) / name / str(value),
                Path(docs_dir) / name / f"{value}.json",
                configs,
                episodes=episodes,
                seed_offset=seed_offset,
                overrides=[sweep.override(value), *overrides],
                runner=runner,
                title=f"{task}, {sweep.override(value)}",
                threads=threads,
                reuse_from=reuse_from,
            )
            for value in sweep.values
        }

    def cells(
        self,
        seeds: Sequence[int],
        policies: Sequence[str] | None = None,
        values: Sequence[Any] | None = None,
    ) -> list[tuple[Any, Cell]]:
        """``(value, cell)`` seed-major, so that every value has a first seed before any a second;
        ``values``: a subset of the sweep's (the summary keeps every value's finished cells)."""
        policies = policies or self.sweep.policies
        unknown = sorted(set(policies) - set(self.sweep.policies))
        if unknown:
            raise ValueError(
                f"the {self.name} sweep runs {list(self.sweep.policies)}, not {unknown}"
            )
        values = self.sweep.values if values is None else values
        outside = [v for v in values if v not in self.sweep.values]
        if outside:
            raise ValueError(f"the {self.name} sweep has {list(self.sweep.values)}, not {outside}")
        return [
            (value, Cell(self.task, policy, seed))
            for seed in seeds
            for value in self.sweep.values
            if value in values
            for policy in policies
        ]

    def run(
        self,
        seeds: Sequence[int],
        policies: Sequence[str] | None = None,
        values: Sequence[Any] | None = None,
        log: Callable[[str], None] = print,
    ) -> dict[str, Any]:
        todo = self.cells(seeds, policies, values)
        for index, (value, cell) in enumerate(todo, 1):
            prefix = f"[{index}/{len(todo)}] {self.sweep.override(value)}"
            # the grid's own lines start with its "[1/1]"
            self.grids[value].run(
                [cell], log=lambda line, prefix=prefix: log(f"{prefix} {line.partition('] ')[2]}")
            )
            self.write_summary()
        return self.summary()

    def refresh(
        self,
        seeds: Sequence[int],
        policies: Sequence[str] | None = None,
        values: Sequence[Any] | None = None,
    ) -> dict[str, Any]:
        """Rewrite every summary (each value's and the sweep's) from the finished cells, running
        nothing: e.g. after sweep processes of an older version wrote to them."""
        todo: dict[Any, list[Cell]] = {}
        for value, cell in self.cells(seeds, policies, values):
            todo.setdefault(value, []).append(cell)
        for value, value_cells in todo.items():
            self.grids[value].refresh(value_cells)
        return self.write_summary()

    def summary(self) -> dict[str, Any]:
        """Every value's finished cells, those other sweep processes wrote since included."""
        rows, records = [], {}
        for value, grid in self.grids.items():
            grid.take_saved()
            summary = grid.summary()
            records[value] = [r for r in summary["cells"] if r["task"] == self.task]
            for group in summary["groups"]:
                if group["task"] == self.task:
                    rows.append({"value": value, **group})
        for row in rows:
            row["vs_default"] = self.paired_with_default(records, row["value"], row["policy"])
        return {
            "sweep": self.name,
            "key": self.sweep.key,
            "label": self.sweep.label,
            "task": self.task,
            "values": list(self.sweep.values),
            "default": self.default,
            "rows": rows,
            "goals": sweep_goal_checks(records, self.sweep.goals),
            "grids": {str(v): str(g.summary_path) for v, g in self.grids.items()},
        }

    def paired_with_default(
        self, records: dict[Any, Sequence[dict[str, Any]]], value: Any, policy: str
    ) -> dict[str, Any] | None:
        """``policy`` at ``value`` minus ``policy`` at the default value, paired on the training
        and evaluation seeds both have; ``None`` at the default itself or with no shared seed."""
        if self.default is None or value == self.default:
            return None
        paired = paired_between(
            records_of(records, value, policy), records_of(records, self.default, policy)
        )
        if paired is None:
            return None
        keys = ("training_seeds", "pairs", "mean_difference", "ci95_low", "ci95_high")
        return {k: paired[k] for k in keys}

    def write_summary(self) -> dict[str, Any]:
        """Rewrite the sweep's summary files and return the summary."""
        summary = self.summary()
        write_atomic(self.summary_path, json.dumps(summary, indent=2) + "\n")
        write_atomic(self.summary_path.with_suffix(".md"), sweep_markdown(summary))
        save_sweep_figure(summary, self.summary_path.with_suffix(".png"))
        return summary


def records_of(
    records: dict[Any, Sequence[dict[str, Any]]], value: Any, policy: str
) -> list[dict[str, Any]]:
    """``policy``'s finished cell records at ``value``."""
    return [r for r in records.get(value, []) if r["policy"] == policy]


def sweep_goal_checks(
    records: dict[Any, Sequence[dict[str, Any]]], goals: Sequence[SweepGoal]
) -> list[dict[str, Any]]:
    """Each goal on the training seeds both of its points have (``records``: each value's finished
    cell records): both means, the paired difference on the same evaluation seeds, whether it
    holds, and ``complete`` once both points have :data:`MIN_SEEDS` seeds."""
    out = []
    for goal in goals:
        mine = {r["seed"]: r for r in records_of(records, goal.value, goal.policy)}
        theirs = {r["seed"]: r for r in records_of(records, goal.baseline_value, goal.baseline)}
        paired = paired_between(list(mine.values()), list(theirs.values()))
        if paired is None:
            continue
        seeds = paired["training_seeds"]
        measured = sum(mine[s]["success_rate"] for s in seeds) / len(seeds)
        baseline = sum(theirs[s]["success_rate"] for s in seeds) / len(seeds)
        out.append(
            {
                "goal": goal.label,
                "measured": measured,
                "baseline": baseline,
                "target": baseline + goal.margin,
                "seeds": seeds,
                "pairs": paired["pairs"],
                "mean_difference": paired["mean_difference"],
                "ci95_low": paired["ci95_low"],
                "ci95_high": paired["ci95_high"],
                "holds": measured >= baseline + goal.margin - 1e-9,
                "complete": len(seeds) >= MIN_SEEDS,
            }
        )
    return out


def vs_default_cell(row: dict[str, Any], default: Any) -> str:
    """A row's paired difference from its policy at the default value, for a markdown table."""
    if row["value"] == default:
        return "(default)"
    paired = row.get("vs_default")
    if paired is None:
        return ""
    seeds = ", ".join(map(str, paired["training_seeds"]))
    return (
        f"{paired['mean_difference']:+.1%} [{paired['ci95_low']:+.2f}, "
        f"{paired['ci95_high']:+.2f}] (seeds {seeds})"
    )


def sweep_markdown(summary: dict[str, Any]) -> str:
    default = summary.get("default")
    paired = [] if default is None else [f"paired vs {default} [95% CI]"]
    table = markdown_table(
        [summary["key"], "policy", *GROUP_COLUMNS, *paired],
        [
            [r["value"], r["policy"], *group_cells(r)]
            + ([] if default is None else [vs_default_cell(r, default)])
            for r in summary["rows"]
        ],
    )
    measured = {str(r["value"]) for r in summary["rows"]}
    grids = "\n".join(
        f"- `{v}`: [{Path(p).parent.name}/{Path(p).name}]({Path(p).parent.name}/{Path(p).name})"
        for v, p in summary["grids"].items()
        if v in measured
    )
    goals = ""
    if summary.get("goals"):
        goal_table = markdown_table(
            ["goal", "measured", "target", "training seeds", "paired difference [95% CI]", "holds"],
            [
                [
                    g["goal"],
                    f"{g['measured']:.1%}",
                    f"{g['target']:.1%}",
                    ", ".join(map(str, g["seeds"])),
                    f"{g['mean_difference']:+.1%} [{g['ci95_low']:+.2f}, {g['ci95_high']:+.2f}]",
                    ("yes" if g["holds"] else "**no**") + ("" if g["complete"] else " so far"),
                ]
                for g in summary["goals"]
            ],
        )
        goals = f"Goals, on the training seeds both points have:\n\n{goal_table}\n\n"
    note = (
        ""
        if default is None
        else f"Paired: the same policy at {summary['key']}={default} (the recipe's default) on the "
        "training and evaluation seeds both have, one pair per episode; normal-approximation "
        "interval.\n\n"
    )
    return (
        f"# {summary['task']}: success against {summary['label']} (`{summary['key']}`)\n\n"
        f"{table}\n\n{note}{goals}Each value's cells, commands and machines:\n\n{grids}\n"
    )


def save_sweep_figure(summary: dict[str, Any], path: Path) -> None:
    """Pooled success (Wilson interval, dots: training seeds) against the swept value."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    values = summary["values"]
    fig, ax = plt.subplots(figsize=(4.8, 3.4))
    for j, policy in enumerate(sorted({r["policy"] for r in summary["rows"]}, reverse=True)):
        rows = [r for r in summary["rows"] if r["policy"] == policy]
        x = [values.index(r["value"]) for r in rows]
        rate = [r["successes"] / r["episodes"] for r in rows]
        err = [
            [p - r["ci95_low"] for p, r in zip(rate, rows, strict=True)],
            [r["ci95_high"] - p for p, r in zip(rate, rows, strict=True)],
        ]
        ax.errorbar(x, rate, err, color=f"C{j}", marker="o", capsize=3, label=policy.upper())
        for xi, r in zip(x, rows, strict=True):
            ax.scatter([xi] * len(r["per_seed"]), r["per_seed"], color=f"C{j}", s=8, alpha=0.5)
    ax.set_xticks(range(len(values)), [str(v) for v in values])
    ax.set_xlabel(summary["label"])
    ax.set_ylabel("success (pooled over seeds)")
    ax.set_ylim(0, 1.05)
    ax.set_title(f"{summary['task']}: success vs {summary['label']}")
    ax.grid(alpha=0.3)
    if summary["rows"]:
        ax.legend(loc="lower left")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
