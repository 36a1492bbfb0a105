"""Success grids: tasks x policies x training seeds, each cell one run of the recipe's own command.

A cell runs ``python recipes/<recipe>.py env=<task> seed=<seed> ...`` (its policy family's recipe) in its own run
directory, with its log beside it. A cell with a ``results.json`` from the same command is
reused; one stopped during training resumes from its ``checkpoint.pt``. A changed default
leaves the command alone, so each run's settings are compared with those the command has now:
a cell that acted otherwise is evaluated again from its checkpoint, one trained otherwise is
trained again (its old run directory kept beside it as ``<name>.superseded``). The summary
(JSON, markdown, figure: :mod:`~rcp_modules.experiments.grid_report`) is rewritten after every
cell, so a crash loses no finished cell. The summary keeps every cell's record, so a grid also
resumes from it where the run directories are gone (a fresh clone with the committed
``docs/results/<name>.json``); records trained or evaluated otherwise than their commands now
do stay in it apart (``"outdated"``), outside its tables and goals, until their cells run again.
"""

from __future__ import annotations

import json
import shlex
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from omegaconf import OmegaConf

from rcp_modules.benchmarking import machine
from rcp_modules.experiments.cells import Cell, cell_record, run_subprocess
from rcp_modules.experiments.failure_stages import failure_taxonomy
from rcp_modules.experiments.grid_report import (
    recorded_evaluation,
    save_success_figure,
    saved_records,
    summary_markdown,
)
from rcp_modules.experiments.recipe_configs import RecipeConfigs, changed_settings
from rcp_modules.experiments.statistics import (
    goal_checks,
    paired_against_baselines,
    summarize,
)
from rcp_modules.files import write_atomic
from rcp_modules.seeds import EVAL_SEED_OFFSET
from rcp_modules.train.run_config import resolved_architecture, training_settings

__all__ = ["Grid"]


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

    ``configs`` are the recipes' configs the cells' commands run with (a checkout's
    ``recipes/config``): what a cell trains with and how it acts now is read from them.

    ``targets`` (policy: task: its least mean success, e.g. ``benchmarks/success.py``'s
    ``TARGETS``) adds the goals to the summary: each target, and RCP's mean at least each other
    policy's on the training seeds both have; a goal is complete once ``goal_seeds`` are in.
    ``tasks`` orders the goals and the figure.
    """

    def __init__(
        self,
        root: Path,
        out_dir: Path,
        summary_path: Path,
        configs: RecipeConfigs,
        episodes: int = 50,
        seed_offset: int = EVAL_SEED_OFFSET,
        overrides: Sequence[str] = (),
        runner: Callable[[list[str], Path, Path, int | None], int] = run_subprocess,
        title: str = "Success grid",
        threads: int | None = None,
        checkpoints_from: Path | str | None = None,
        reuse_from: Grid | None = None,
        targets: dict[str, dict[str, float]] | None = None,
        goal_seeds: Sequence[int] = (),
        tasks: Sequence[str] = (),
    ) -> None:
        self.configs = configs
        self.threads, self.reuse_from, self.targets = threads, reuse_from, targets
        self.goal_seeds, self.tasks = tuple(goal_seeds), tuple(tasks)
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
        """How this grid's cells of ``policy`` act
        (:meth:`~rcp_modules.experiments.recipe_configs.RecipeConfigs.evaluation_for` its overrides)."""
        return self.configs.evaluation_for(self.overrides, policy)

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

    def marker(self, cell: Cell) -> dict[str, Any] | None:
        """The ``cell.json`` of the run in the cell's run directory (its command), if any."""
        marker = self.root / self.run_dir(cell) / "cell.json"
        return json.loads(marker.read_text()) if marker.is_file() else None

    def existing(self, cell: Cell) -> dict[str, Any] | None:
        """The record of the cell's finished run of this command, from its run directory or the
        summary, however it was trained and evaluated; raises on a run of another command."""
        command = self.command(cell)
        results = self.root / self.run_dir(cell) / "results.json"
        run = self.marker(cell)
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
        return self.configs.training_for(cell.policy, self.argv(cell)[1:])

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
            trained = training_settings(OmegaConf.load(config))
        elif record is not None and record.get("training") is not None:
            trained = record["training"]
        else:
            return [] if record is None else ["unrecorded settings"]
        current = self.training(cell)
        changed = changed_settings(trained, current)
        if {"env", "model", "obs"} <= trained.keys():  # what the architecture is built from
            changed += changed_settings(  # e.g. a task default added since the record
                resolved_architecture(trained), resolved_architecture(current), "architecture."
            )
        return changed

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
        mine, theirs = (
            g.configs.architecture_for(cell.policy, g.argv(cell)[1:]) for g in (self, other)
        )
        if mine != theirs:  # every key, not only the shared ones
            return None
        theirs_run = other.marker(cell)
        if theirs_run is not None and theirs_run["command"] != other.command(cell):
            return None  # e.g. the report grid's cell, evaluated on other seeds than this grid's
        return other.finished(cell)

    def record(self, cell: Cell) -> dict[str, Any]:
        """The record of a cell that has just run."""
        run_dir = self.root / self.run_dir(cell)
        run = json.loads((run_dir / "cell.json").read_text())
        results = json.loads((run_dir / "results.json").read_text())
        config = run_dir / ".hydra" / "config.yaml"
        if "training" not in results and config.is_file():  # a run from before the field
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
        running nothing: e.g. after grid processes of an older version wrote to it. A grid with
        no finished cell and no summary yet gets none."""
        for cell in grid:
            record = self.finished(cell)
            if record is not None:
                self.records[cell.name] = record
                self.handled.add(cell.name)
        if not self.records and not self.summary_path.is_file():
            return self.summary()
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
            "paired": paired_against_baselines(records),
            "failures": failure_taxonomy(records, self.tasks),
            **({"goals": self.goals(records)} if self.targets is not None else {}),
            "cells": records,
            "outdated": outdated,
        }

    def goals(self, records: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
        """:func:`~rcp_modules.experiments.statistics.goal_checks` of ``records`` on ``targets``:
        RCP's (with its comparisons), then each other policy's own targets."""
        checks = goal_checks(records, self.targets.get("rcp", {}), self.goal_seeds, self.tasks)
        for policy, targets in self.targets.items():
            if policy != "rcp":
                checks += goal_checks(
                    records, targets, self.goal_seeds, self.tasks, policy, baselines=()
                )
        return checks

    def take_saved(self) -> None:
        """Take the records another grid process wrote to the summary file since, for the cells
        this process has not run or reused itself."""
        if self.summary_path.is_file():
            for record in saved_records(self.summary_path):
                if record["name"] not in self.handled:
                    self.records[record["name"]] = record

    def write_summary(self) -> dict[str, Any]:
        """Rewrite the summary files (and return the summary); cells another grid process wrote
        to them since are kept."""
        self.take_saved()
        summary = self.summary()
        write_atomic(self.summary_path, json.dumps(summary, indent=2) + "\n")
        write_atomic(self.summary_path.with_suffix(".md"), summary_markdown(summary))
        save_success_figure(summary, self.summary_path.with_suffix(".png"), self.tasks)
        return summary
