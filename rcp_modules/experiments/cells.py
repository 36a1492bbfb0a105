"""A grid's cells: one task, policy and training seed each, run as the recipe's own command, and
the record the grid keeps of a finished one."""

from __future__ import annotations

import os
import shlex
import subprocess
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rcp_modules.baselines.registry import family, policy_names
from rcp_modules.experiments.grid_report import recorded_evaluation

__all__ = [
    "RECORD_KEYS",
    "TASK_VARIANTS",
    "Cell",
    "cell_record",
    "cells",
    "run_subprocess",
    "shaped_rewards",
    "task_overrides",
]

RECORD_KEYS = (
    "evaluation",
    "training",
    "success_rate",
    "n_episodes",
    "mean_episode_length",
    "train_steps",
    "train_wall_s",
    "eval_wall_s",
    "env",
    "model",
)
"""The entries of a cell's ``results.json`` that its record keeps."""


TASK_VARIANTS: dict[str, tuple[str, ...]] = {
    "Square-MH": ("env=Square", "data=mh"),
    "PickPlaceCan-MH": ("env=PickPlaceCan", "data=mh"),
}
"""Grid tasks that are an ``env=`` config with other demos: the recipe overrides each stands for
(``-MH``: robomimic's multi-human sets, here six scripted operators of mixed skill)."""


def task_overrides(task: str) -> list[str]:
    """The recipe overrides that select ``task``: its variant's, or ``env=<task>``."""
    return list(TASK_VARIANTS.get(task, (f"env={task}",)))


@dataclass(frozen=True)
class Cell:
    """One run of the grid: a task (an ``env=`` config name or a :data:`TASK_VARIANTS` name), a
    policy and a training seed."""

    task: str
    policy: str
    seed: int

    @property
    def name(self) -> str:
        return f"{self.task}_{self.policy}_seed{self.seed}"

    def command(
        self, run_dir: Path | str, episodes: int, seed_offset: int, overrides=()
    ) -> list[str]:
        """The recipe's command line for this cell (without the interpreter): the policy
        family's recipe script, relative to the checkout."""
        return [
            f"recipes/{family(self.policy).recipe}.py",
            *task_overrides(self.task),
            f"seed={self.seed}",
            f"eval.episodes={episodes}",
            f"eval.seed_offset={seed_offset}",
            "progress=false",
            f"hydra.run.dir={run_dir}",
            *overrides,
        ]


def cells(tasks: Sequence[str], policies: Sequence[str], seeds: Sequence[int]) -> list[Cell]:
    """Every cell, seed-major: all tasks and policies of seed 0 first, so partial grids pair up."""
    unknown = sorted(set(policies) - set(policy_names()))
    if unknown:
        raise ValueError(f"unknown policies {unknown}; expected some of {list(policy_names())}")
    return [Cell(t, p, s) for s in seeds for t in tasks for p in policies]


def run_subprocess(argv: list[str], log: Path, cwd: Path, threads: int | None = None) -> int:
    """Run ``python argv`` in ``cwd`` (torch on ``threads`` threads, if given), appending its
    output to ``log``; the exit status."""
    env = dict(os.environ, **({"OMP_NUM_THREADS": str(threads)} if threads else {}))
    with open(log, "a") as f:
        f.write(f"\n$ python {shlex.join(argv)}\n")
        f.flush()
        return subprocess.run(
            [sys.executable, *argv],
            cwd=cwd,
            env=env,
            stdout=f,
            stderr=subprocess.STDOUT,
            check=False,
        ).returncode


def cell_record(
    cell: Cell, run: dict[str, str], run_dir: str, results: dict[str, Any]
) -> dict[str, Any]:
    """What the summary keeps of a finished cell: enough to reuse it and to pair its episodes."""
    return {
        "name": cell.name,
        "task": cell.task,
        "policy": cell.policy,
        "seed": cell.seed,
        "command": run["command"],
        "machine": run["machine"],
        "threads": run.get("threads"),
        "run_dir": run_dir,
        **{k: results[k] for k in RECORD_KEYS if k in results},
        "execution": results.get("execution", "ensemble"),
        "eval_seeds": results["episodes"]["seeds"],
        "success": [bool(s) for s in results["episodes"]["success"]],
        **shaped_rewards(results),
    }


def shaped_rewards(results: dict[str, Any]) -> dict[str, list[float]]:
    """``{"max_reward": [...]}``, each episode's largest shaped reward, for a run evaluated with
    ``eval.reward_shaping`` (else nothing: a sparse reward's maximum is its success)."""
    if not recorded_evaluation(results).get("reward_shaping"):
        return {}
    return {"max_reward": results["episodes"]["max_reward"]}
