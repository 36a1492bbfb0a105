"""Success grids: tasks x policies x training seeds, each cell one run of the recipe's own command.

A cell runs ``python recipes/bc_<policy>.py env=<task> seed=<seed> ...`` in its own run
directory, with its log beside it. A cell with a ``results.json`` from the same command is
reused; one stopped during training resumes from its ``checkpoint.pt``. A changed default
leaves the command alone, so each run's settings are compared with those the command has now:
a cell that acted otherwise is evaluated again from its checkpoint, one trained otherwise is
trained again (its old run directory kept beside it as ``<name>.superseded``). The summary (JSON,
markdown, figure) is rewritten after every cell, so a crash loses no finished cell. The
summary keeps every cell's record, so a grid also resumes from it where the run directories
are gone (a fresh clone with the committed ``docs/results/<name>.json``); records trained or
evaluated otherwise than their commands now do stay in it apart (``"outdated"``), outside its
tables and goals, until their cells run again.
"""

from __future__ import annotations

import json
import math
import os
import shlex
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any

from omegaconf import DictConfig

from rcp_modules.benchmarking import machine, markdown_table
from rcp_modules.data.collect import EVAL_SEED_OFFSET
from rcp_modules.train.evaluation import ensemble_decay, evaluation_settings, wilson_interval
from rcp_modules.train.recipe import training_settings
from rcp_modules.train.trainer import POLICIES

TASKS = ("Lift", "Stack", "PickPlaceCan", "Square", "TwoArmLift")
SEEDS = (0, 1, 2)
RCP_TARGETS = {"Lift": 1.0, "Stack": 0.98, "PickPlaceCan": 0.98, "Square": 0.85, "TwoArmLift": 0.9}
"""The report grid's goals for RCP's mean success over training seeds, beside RCP >= ACT."""
RECIPE_CONFIG = Path(__file__).resolve().parents[2] / "recipes" / "config" / "bc_rcp.yaml"
LEGACY_EVALUATION = {"decay": 0.01, "replan_every": 8}
"""How cells acted before ``results.json`` recorded it (``"evaluation"``): the defaults of then."""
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


@dataclass(frozen=True)
class Cell:
    """One run of the grid: a task (``env=`` config name), a policy and a training seed."""

    task: str
    policy: str
    seed: int

    @property
    def name(self) -> str:
        return f"{self.task}_{self.policy}_seed{self.seed}"

    def command(
        self, run_dir: Path | str, episodes: int, seed_offset: int, overrides=()
    ) -> list[str]:
        """The recipe's command line for this cell (without the interpreter)."""
        return [
            f"recipes/bc_{self.policy}.py",
            f"env={self.task}",
            f"seed={self.seed}",
            f"eval.episodes={episodes}",
            f"eval.seed_offset={seed_offset}",
            "progress=false",
            f"hydra.run.dir={run_dir}",
            *overrides,
        ]


def cells(
    tasks: Sequence[str] = TASKS, policies: Sequence[str] = POLICIES, seeds: Sequence[int] = SEEDS
) -> list[Cell]:
    """Every cell, seed-major: all tasks and policies of seed 0 first, so partial grids pair up."""
    unknown = sorted(set(policies) - set(POLICIES))
    if unknown:
        raise ValueError(f"unknown policies {unknown}; expected some of {list(POLICIES)}")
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


def write_atomic(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    with os.fdopen(fd, "w") as f:
        f.write(text)
    os.replace(tmp, path)


def evaluation_for(overrides: Sequence[str] = (), policy: str = "rcp") -> dict[str, Any]:
    """How ``recipes/bc_<policy>.py`` run with ``overrides`` acts, as the recipe records it: the
    composed ``eval`` config (``bc_act`` keeps ``bc_rcp``'s) with the decay resolved for the
    run's chunk length (``eval.decay=null``); ``hydra.*`` overrides are ignored."""
    from rcp_modules.train.recipe import model_config

    cfg = _recipe_config(policy, overrides)
    settings = evaluation_settings(cfg.eval)
    return {**settings, "decay": ensemble_decay(settings["decay"], model_config(cfg).horizon)}


def training_for(policy: str, overrides: Sequence[str] = ()) -> dict[str, Any]:
    """What ``recipes/bc_<policy>.py`` run with ``overrides`` trains with, as the recipe records
    it (:func:`~rcp_modules.train.recipe.training_settings`); ``hydra.*`` overrides are ignored."""
    return training_settings(_recipe_config(policy, overrides))


def architecture_for(policy: str, overrides: Sequence[str] = ()) -> dict[str, Any]:
    """:func:`training_for` with ``model`` as the architecture the recipe builds from it (the
    preset and ``model.horizon`` resolved), so ``model.horizon=16`` equals the small preset's 16."""
    from dataclasses import asdict

    from rcp_modules.train.recipe import model_config

    cfg = _recipe_config(policy, overrides)
    architecture = model_config(cfg)
    return {**training_settings(cfg), "model": {type(architecture).__name__: asdict(architecture)}}


def _recipe_config(policy: str, overrides: Sequence[str]) -> DictConfig:
    """:func:`_composed` for a command line's overrides, ``hydra.*`` left out."""
    return _composed(policy, tuple(o for o in overrides if not o.startswith("hydra.")))


@lru_cache(maxsize=256)
def _composed(policy: str, overrides: tuple[str, ...]) -> DictConfig:
    """The recipe's config as hydra composes it for ``overrides`` (read-only: it is shared)."""
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    with initialize_config_dir(str(RECIPE_CONFIG.parent), version_base=None):
        cfg = compose(f"bc_{policy}", list(overrides))
    OmegaConf.set_readonly(cfg, True)
    return cfg


def changed_settings(
    recorded: dict[str, Any], current: dict[str, Any], prefix: str = ""
) -> list[str]:
    """The dotted keys whose values differ; a key one side lacks (added since, with a default
    that keeps the old behaviour) is not compared."""
    changed = []
    for key in sorted(recorded.keys() & current.keys()):
        old, new = recorded[key], current[key]
        if isinstance(old, dict) and isinstance(new, dict):
            changed += changed_settings(old, new, f"{prefix}{key}.")
        elif old != new:
            changed.append(f"{prefix}{key}")
    return changed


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
    }


class Grid:
    """Runs cells in order under ``out_dir`` (relative to ``root``), reusing finished ones.

    ``runner(argv, log, cwd, threads) -> exit status`` runs one recipe command (a subprocess
    by default); ``threads`` (``OMP_NUM_THREADS``) caps each cell's torch threads, so that a
    grid can leave cores to other work: it is recorded with each cell, as its machine.

    ``checkpoints_from`` (another grid's ``out_dir``): each cell starts from that grid's trained
    cell of the same name (``resume=``, part of the cell's command), so a grid of evaluation
    overrides (``eval.execution=receding``, ...) scores the same weights without training them
    again.

    ``reuse_from`` (another grid): a cell with no run directory here takes that grid's finished
    run of the same cell where that grid's command trains and acts exactly as this one's, on
    the same evaluation seeds; so a sweep's default value (``model.horizon=16``, ...) reuses the
    report grid's cells instead of training them again.

    ``targets`` (task: RCP's least mean success, e.g. :data:`RCP_TARGETS`) adds the goals to the
    summary: each target, and RCP's mean at least ACT's on the training seeds both have.
    """

    def __init__(
        self,
        root: Path,
        out_dir: Path,
        summary_path: Path,
        episodes: int = 50,
        seed_offset: int = EVAL_SEED_OFFSET,
        overrides: Sequence[str] = (),
        runner: Callable[[list[str], Path, Path, int | None], int] = run_subprocess,
        title: str = "Success grid",
        threads: int | None = None,
        checkpoints_from: Path | str | None = None,
        reuse_from: Grid | None = None,
        targets: dict[str, float] | None = None,
    ) -> None:
        self.threads, self.reuse_from, self.targets = threads, reuse_from, targets
        self.checkpoints_from = Path(checkpoints_from) if checkpoints_from is not None else None
        self.root, self.out_dir, self.summary_path = Path(root), Path(out_dir), Path(summary_path)
        self.episodes, self.seed_offset = episodes, seed_offset
        self.overrides, self.runner, self.title = list(overrides), runner, title
        self.records: dict[str, dict[str, Any]] = {}
        self.handled: set[str] = set()  # cells this process ran or reused: its records are newest
        if self.summary_path.is_file():
            self.records = {r["name"]: r for r in saved_records(self.summary_path)}

    def run_dir(self, cell: Cell) -> Path:
        return self.out_dir / cell.name

    def evaluation(self, policy: str) -> dict[str, Any]:
        """How this grid's cells of ``policy`` act (:func:`evaluation_for` its overrides)."""
        return evaluation_for(self.overrides, policy)

    def source_checkpoint(self, cell: Cell) -> Path | None:
        """The trained checkpoint this cell starts from (``checkpoints_from``), if any."""
        if self.checkpoints_from is None:
            return None
        return self.checkpoints_from / cell.name / "checkpoint.pt"

    def argv(self, cell: Cell) -> list[str]:
        source = self.source_checkpoint(cell)
        overrides = [*self.overrides, *([f"resume={source}"] if source else [])]
        return cell.command(self.run_dir(cell), self.episodes, self.seed_offset, overrides)

    def command(self, cell: Cell) -> str:
        return "python " + shlex.join(self.argv(cell))

    def existing(self, cell: Cell) -> dict[str, Any] | None:
        """The record of the cell's finished run of this command, from its run directory or the
        summary, however it was trained and evaluated; raises on a run of another command."""
        command = self.command(cell)
        results = self.root / self.run_dir(cell) / "results.json"
        marker = self.root / self.run_dir(cell) / "cell.json"
        run = json.loads(marker.read_text()) if marker.is_file() else None
        if run is not None and run["command"] != command:
            raise ValueError(
                f"{self.run_dir(cell)} holds a run of another command:\n  {run['command']}\n"
                f"not\n  {command}\nchoose another output directory (--out) or remove that one"
            )
        if results.is_file() and run is not None:
            return self.record(cell)
        record = self.records.get(cell.name)
        return record if record is not None and record["command"] == command else None

    def training(self, cell: Cell) -> dict[str, Any]:
        """What the cell's command trains with now."""
        return training_for(cell.policy, self.argv(cell)[1:])

    def changed_training(self, cell: Cell, record: dict[str, Any] | None) -> list[str]:
        """The settings ``record``'s run (with no record: the run in the cell's run directory,
        finished or not) was trained with otherwise than its command would train now (dotted
        keys), or ``["unrecorded settings"]`` for a record that does not say.

        The run directory's config speaks for a record only where that directory holds the
        record's run (its ``results.json``): one being trained again beside a summary's older
        record says nothing of how that record was trained."""
        run_dir = self.root / self.run_dir(cell)
        config = run_dir / ".hydra" / "config.yaml"
        if config.is_file() and (record is None or (run_dir / "results.json").is_file()):
            from omegaconf import OmegaConf

            trained = training_settings(OmegaConf.load(config))
        elif record is not None and record.get("training") is not None:
            trained = record["training"]
        else:
            return [] if record is None else ["unrecorded settings"]
        return changed_settings(trained, self.training(cell))

    def finished(self, cell: Cell) -> dict[str, Any] | None:
        """The cell's record if it ran to the end with this command, trained and evaluated as
        the command would now; raises on a run of another command."""
        record = self.existing(cell)
        if record is None:
            return self.borrowed(cell)
        return None if self.outdated(record) else record  # evaluated otherwise: from its checkpoint

    def borrowed(self, cell: Cell) -> dict[str, Any] | None:
        """``reuse_from``'s finished run of the cell, if its command trains and acts as this
        grid's would, on the same seeds, and this grid has no run of its own."""
        other = self.reuse_from
        if other is None or (self.root / self.run_dir(cell)).exists():
            return None
        same_seeds = (other.episodes, other.seed_offset) == (self.episodes, self.seed_offset)
        if not same_seeds or other.evaluation(cell.policy) != self.evaluation(cell.policy):
            return None
        mine, theirs = (architecture_for(cell.policy, g.argv(cell)[1:]) for g in (self, other))
        if mine != theirs:  # every key, not only the shared ones
            return None
        return other.finished(cell)

    def record(self, cell: Cell) -> dict[str, Any]:
        """The record of a cell that has just run."""
        run_dir = self.root / self.run_dir(cell)
        run = json.loads((run_dir / "cell.json").read_text())
        results = json.loads((run_dir / "results.json").read_text())
        config = run_dir / ".hydra" / "config.yaml"
        if "training" not in results and config.is_file():  # a run from before the field
            from omegaconf import OmegaConf

            results["training"] = training_settings(OmegaConf.load(config))
        return cell_record(cell, run, str(self.run_dir(cell)), results)

    def set_aside(self, cell: Cell) -> Path:
        """Move the cell's run directory to a free ``<name>.superseded[-N]`` beside it."""
        run_dir = self.root / self.run_dir(cell)
        kept, n = run_dir.with_name(f"{run_dir.name}.superseded"), 1
        while kept.exists():
            n += 1
            kept = run_dir.with_name(f"{run_dir.name}.superseded-{n}")
        run_dir.rename(kept)
        return kept.relative_to(self.root)

    def run_cell(self, cell: Cell) -> dict[str, Any]:
        run_dir = self.root / self.run_dir(cell)
        run_dir.mkdir(parents=True, exist_ok=True)
        run = {"command": self.command(cell), "machine": machine(), "threads": self.threads}
        write_atomic(run_dir / "cell.json", json.dumps(run, indent=2) + "\n")
        argv = self.argv(cell)
        source = self.source_checkpoint(cell)
        if source is not None and not (self.root / source).is_file():
            raise FileNotFoundError(
                f"cell {cell.name} starts from {source}, which does not exist: train that cell "
                f"first (the grid of {self.checkpoints_from})"
            )
        if source is None and (run_dir / "checkpoint.pt").is_file():
            argv.append(f"resume={self.run_dir(cell) / 'checkpoint.pt'}")
        log = run_dir / "cell.log"
        status = self.runner(argv, log, self.root, self.threads)
        if status != 0 or not (run_dir / "results.json").is_file():
            raise RuntimeError(
                f"cell {cell.name} failed (exit status {status}); its log: {log}\n"
                f"rerun the grid to resume it from its last checkpoint"
            )
        return self.record(cell)

    def run(self, grid: Sequence[Cell], log: Callable[[str], None] = print) -> dict[str, Any]:
        """Every cell of ``grid``: reused or run, the summary rewritten after each one."""
        for index, cell in enumerate(grid, 1):
            record = self.finished(cell)
            source = record.get("run_dir") if record is not None else None
            verb = (
                f"reused from {source}"
                if source not in (None, str(self.run_dir(cell)))
                else "reused"
            )
            if record is None:
                run_dir = self.root / self.run_dir(cell)
                stopped = run_dir.exists() and not (run_dir / "results.json").is_file()
                changed = self.changed_training(cell, None if stopped else self.existing(cell))
                if changed:
                    self.records.pop(cell.name, None)
                    kept = self.set_aside(cell) if run_dir.exists() else None
                    log(
                        f"[{index}/{len(grid)}] {cell.name}: trained otherwise than its command "
                        f"trains now ({', '.join(changed)}): training it again"
                        + (f" (its old run: {kept})" if kept else "")
                    )
                log(
                    f"[{index}/{len(grid)}] {cell.name}: running (log: {self.run_dir(cell)}/cell.log)"
                )
                start = time.perf_counter()
                record = self.run_cell(cell)
                verb = f"ran in {time.perf_counter() - start:.0f} s"
            self.records[cell.name] = record
            self.handled.add(cell.name)
            self.write_summary()
            wins = sum(record["success"])
            log(
                f"[{index}/{len(grid)}] {cell.name}: {wins}/{len(record['success'])} "
                f"({record['success_rate']:.0%}), train {record['train_wall_s']:.0f} s, {verb}"
            )
        return self.summary()

    def outdated(self, record: dict[str, Any]) -> list[str]:
        """Why a finished record no longer stands for its cell's command: the settings it was
        trained with otherwise (dotted keys), and ``"evaluation"`` if it acted otherwise. A
        record borrowed from ``reuse_from`` (another run directory) was checked when it was
        taken (:meth:`borrowed`)."""
        cell = Cell(record["task"], record["policy"], record["seed"])
        own = record.get("run_dir", str(self.run_dir(cell))) == str(self.run_dir(cell))
        changed = self.changed_training(cell, record) if own else []
        if recorded_evaluation(record) != self.evaluation(cell.policy):
            changed.append("evaluation")
        return changed

    def refresh(self, grid: Sequence[Cell]) -> dict[str, Any]:
        """Rewrite the summary from ``grid``'s finished cells (their run directories first),
        running nothing: e.g. after grid processes of an older version wrote to it."""
        for cell in grid:
            record = self.finished(cell)
            if record is not None:
                self.records[cell.name] = record
                self.handled.add(cell.name)
        return self.write_summary()

    def summary(self) -> dict[str, Any]:
        """The finished cells as the commands train and act now; the records of cells trained or
        evaluated otherwise (a default changed since, the cell not run again yet) apart, as
        ``"outdated"``, so that no goal or difference is computed from them."""
        records, outdated = [], []
        for record in sorted(
            self.records.values(), key=lambda r: (r["task"], r["policy"], r["seed"])
        ):
            changed = self.outdated(record)
            if changed:
                outdated.append({**record, "outdated_by": changed})
            else:
                records.append(record)
        return {
            "title": self.title,
            "machines": sorted({r.get("machine", "unknown") for r in records}),
            "episodes_per_cell": self.episodes,
            "eval_seed_offset": self.seed_offset,
            "overrides": self.overrides,
            "groups": summarize(records),
            "paired": paired_differences(records),
            **({"goals": goal_checks(records, self.targets)} if self.targets is not None else {}),
            "cells": records,
            "outdated": outdated,
        }

    def write_summary(self) -> dict[str, Any]:
        """Rewrite the summary files (and return the summary); cells another grid process wrote
        to them since are kept."""
        if self.summary_path.is_file():
            for record in saved_records(self.summary_path):
                if record["name"] not in self.handled:
                    self.records[record["name"]] = record
        summary = self.summary()
        write_atomic(self.summary_path, json.dumps(summary, indent=2) + "\n")
        write_atomic(self.summary_path.with_suffix(".md"), summary_markdown(summary))
        save_success_figure(summary, self.summary_path.with_suffix(".png"))
        return summary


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
            }
        )
    return out


def paired_differences(
    records: Sequence[dict[str, Any]], policy: str = "rcp", baseline: str = "act"
) -> list[dict[str, Any]]:
    """Per task: ``policy`` minus ``baseline`` on the same evaluation seeds of the same training seed.

    Each pair is one evaluation episode of both policies (same training seed, same env seed):
    the mean difference of success with a normal-approximation 95% interval, and the
    discordant pairs (episodes only one of the two solved).
    """
    by_key = {(r["task"], r["policy"], r["seed"]): r for r in records}
    out = []
    for task in sorted({r["task"] for r in records}):
        diffs, seeds = [], []
        for seed in sorted({r["seed"] for r in records if r["task"] == task}):
            a, b = by_key.get((task, policy, seed)), by_key.get((task, baseline, seed))
            if a is None or b is None:
                continue
            paired = dict(zip(b["eval_seeds"], b["success"], strict=True))
            common = [
                (s, ok) for s, ok in zip(a["eval_seeds"], a["success"], strict=True) if s in paired
            ]
            diffs += [int(ok) - int(paired[s]) for s, ok in common]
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
                f"{policy}_only": diffs.count(1),
                f"{baseline}_only": diffs.count(-1),
            }
        )
    return out


def paired_between(
    records: Sequence[dict[str, Any]], baseline: Sequence[dict[str, Any]]
) -> dict[str, Any] | None:
    """:func:`paired_differences` of two sets of one task's records (e.g. one policy at two sweep
    values, or one checkpoint acting two ways), on the training and evaluation seeds both have;
    ``None`` when they share no training seed. ``a_only``/``b_only``: episodes only one solved."""
    seeds = {r["seed"] for r in records} & {r["seed"] for r in baseline}
    relabelled = [
        {**r, "policy": side}
        for side, group in (("a", records), ("b", baseline))
        for r in group
        if r["seed"] in seeds
    ]
    paired = paired_differences(relabelled, policy="a", baseline="b")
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
    table = markdown_table(
        ["task", "policy", *GROUP_COLUMNS],
        [[g["task"], g["policy"], *group_cells(g)] for g in summary["groups"]],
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
