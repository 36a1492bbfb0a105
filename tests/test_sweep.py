"""Sweeps: one success grid per value, every command carrying ``key=value``, one summary."""

import json
from dataclasses import replace
from pathlib import Path

import pytest

from rcp_modules.experiments.cells import cells
from rcp_modules.experiments.grid import Grid
from rcp_modules.experiments.sweep import SweepGoal, SweepRun, default_value, sweep_markdown
from tests.helpers import RECIPE_CONFIGS, load_script
from tests.test_grid import FakeRecipe

SWEEPS = load_script("benchmarks/sweep.py").SWEEPS


def make_sweep(tmp_path, runner, name="horizon", values=(16, 64), run_name=None, **kwargs):
    sweep = replace(SWEEPS[name], values=values)
    run_name = run_name or f"sweep_{name}"
    return SweepRun(
        sweep,
        run_name,
        "Square",
        tmp_path,
        "runs",
        tmp_path / "docs",
        RECIPE_CONFIGS,
        3,
        runner=runner,
        **kwargs,
    )


def report_grid(tmp_path, **kwargs):
    """The report grid's cells under ``runs/success``, its summary under ``docs``."""
    return Grid(
        tmp_path, Path("runs/success"), tmp_path / "docs" / "success.json", RECIPE_CONFIGS,
        episodes=3, **kwargs,
    )  # fmt: skip


def test_every_value_runs_its_own_grid_and_the_summary_has_a_row_per_value(tmp_path):
    runner = FakeRecipe(tmp_path)
    lines = []
    summary = make_sweep(tmp_path, runner).run([0, 1], log=lines.append)
    assert len(runner.calls) == 8  # 2 values x 2 policies x 2 seeds
    assert all(
        argv[-1] == f"model.horizon={value}"
        and f"hydra.run.dir=runs/sweep_horizon/{value}/" in " ".join(argv)
        for argv, value in zip(runner.calls, [16, 16, 64, 64] * 2, strict=True)
    )
    assert lines[0].startswith("[1/8] model.horizon=16 Square_rcp_seed0: running")
    rows = {(r["value"], r["policy"]): r for r in summary["rows"]}
    assert sorted(rows) == [(16, "act"), (16, "rcp"), (64, "act"), (64, "rcp")]
    # the fake solves episode 1 always, 2 on even seeds, 3 for RCP: 5 of 6 for RCP over 2 seeds
    assert rows[16, "rcp"]["successes"] == 5 and rows[64, "act"]["successes"] == 3
    assert rows[16, "rcp"]["per_seed"] == [1.0, 2 / 3]
    saved = json.loads((tmp_path / "docs" / "sweep_horizon.json").read_text())
    assert saved["rows"] == summary["rows"] and saved["key"] == "model.horizon"
    for suffix in (".md", ".png"):
        assert (tmp_path / "docs" / f"sweep_horizon{suffix}").is_file()
    assert (tmp_path / "docs" / "sweep_horizon" / "64.json").is_file()  # each value's grid


def test_a_rerun_reuses_finished_cells_and_resumes_the_rest(tmp_path):
    failing = FakeRecipe(tmp_path, fail={"Square_act_seed0"})
    with pytest.raises(RuntimeError, match="cell Square_act_seed0 failed"):
        make_sweep(tmp_path, failing).run([0])
    assert len(failing.calls) == 2  # value 16: rcp ran, act failed
    again = FakeRecipe(tmp_path)
    make_sweep(tmp_path, again).run([0])
    assert [a[0] for a in again.calls] == [
        "recipes/bc_act.py",
        "recipes/bc_rcp.py",
        "recipes/bc_act.py",
    ]
    assert any(a.startswith("resume=") for a in again.calls[0])  # its checkpoint


def test_two_sweep_processes_on_other_values_keep_each_others_rows(tmp_path):
    """Both started before either ran (so neither read the other's value from disk): the summary
    the last one writes still has the first one's value."""
    first, second = (make_sweep(tmp_path, FakeRecipe(tmp_path)) for _ in range(2))
    second.run([0], values=[64], log=lambda _: None)
    first.run([0], values=[16], log=lambda _: None)
    saved = json.loads((tmp_path / "docs" / "sweep_horizon.json").read_text())
    assert sorted((r["value"], r["policy"]) for r in saved["rows"]) == [
        (16, "act"),
        (16, "rcp"),
        (64, "act"),
        (64, "rcp"),
    ]
    assert {r["value"] for r in first.summary()["rows"]} == {16, 64}
    (tmp_path / "docs" / "sweep_horizon.json").unlink()
    runner = FakeRecipe(tmp_path)
    make_sweep(tmp_path, runner).refresh([0])  # --summary-only: the summary again, nothing run
    assert runner.calls == []
    saved = json.loads((tmp_path / "docs" / "sweep_horizon.json").read_text())
    assert len(saved["rows"]) == 4
    make_sweep(tmp_path, runner, values=(16, 64, 100)).refresh([0], values=[16, 100])
    assert not (tmp_path / "docs" / "sweep_horizon" / "100.json").exists()  # never run


def test_policies_outside_a_sweep_are_refused(tmp_path):
    run = make_sweep(tmp_path, FakeRecipe(tmp_path), "segment_ratio", (0.5, 1.0))
    assert {cell.policy for _, cell in run.cells([0])} == {"rcp"}
    with pytest.raises(ValueError, match=r"runs \['rcp'\], not \['act'\]"):
        run.cells([0], ["act"])


def test_the_default_value_reuses_the_report_grids_cells(tmp_path):
    """``model.horizon=16`` trains and acts as the report grid's command: its cells are reused,
    and only the other values train."""
    report = report_grid(tmp_path, runner=FakeRecipe(tmp_path))
    report.run(cells(["Square"], ["rcp", "act"], [0]), log=lambda _: None)
    runner, lines = FakeRecipe(tmp_path), []
    run = make_sweep(tmp_path, runner, reuse_from=report)
    summary = run.run([0], log=lines.append)
    assert [a[-1] for a in runner.calls] == ["model.horizon=64", "model.horizon=64"]
    assert lines[0] == (
        "[1/4] model.horizon=16 Square_rcp_seed0: 3/3 (100%), train 5 s, "
        "reused from runs/success/Square_rcp_seed0"
    )
    rows = {(r["value"], r["policy"]): r for r in summary["rows"]}
    assert rows[16, "rcp"]["successes"] == 3 and rows[16, "act"]["successes"] == 2
    assert not (tmp_path / "runs" / "sweep_horizon" / "16").exists()
    run.run([0], log=lambda _: None)
    assert len(runner.calls) == 2  # a rerun reuses both values' cells

    # A value that only adds a key (mask_padding, absent from the defaults) trains its own.
    unmasked = make_sweep(
        tmp_path,
        runner,
        values=(16,),
        run_name="sweep_unmasked",
        reuse_from=report,
        overrides=["+model.overrides.mask_padding=false"],
    )
    unmasked.run([0], ["act"], log=lambda _: None)
    assert runner.calls[-1][-1] == "+model.overrides.mask_padding=false" and len(runner.calls) == 3


def test_the_summary_checks_the_sweeps_goals_on_shared_training_seeds(tmp_path):
    """Horizon's goals: RCP at 64 within 5 points of RCP at 16, and at least ACT at 64, paired
    on the same evaluation seeds; final once both points have two training seeds."""
    runner = FakeRecipe(tmp_path)
    first = make_sweep(tmp_path, runner).run([0], log=lambda _: None)
    goals = {g["goal"]: g for g in first["goals"]}
    assert sorted(goals) == ["RCP at 64 >= ACT at 64", "RCP at 64 >= RCP at 16 - 5%"]
    assert all(not g["complete"] and g["seeds"] == [0] for g in goals.values())
    summary = make_sweep(tmp_path, runner).run([0, 1], log=lambda _: None)
    within, ahead = (
        {g["goal"]: g for g in summary["goals"]}[name]
        for name in ("RCP at 64 >= RCP at 16 - 5%", "RCP at 64 >= ACT at 64")
    )
    # the fake's RCP solves 5 of 6 at every value, its ACT 3 of 6
    assert within["measured"] == pytest.approx(5 / 6) and within["target"] == pytest.approx(
        5 / 6 - 0.05
    )
    assert within["holds"] and within["complete"] and within["mean_difference"] == 0
    assert ahead["baseline"] == pytest.approx(0.5) and ahead["pairs"] == 6
    assert ahead["mean_difference"] == pytest.approx(2 / 6) and ahead["holds"]
    markdown = (tmp_path / "docs" / "sweep_horizon.md").read_text()
    assert "| RCP at 64 >= ACT at 64 | 83.3% | 50.0% | 0, 1 | +33.3% [" in markdown

    behind = replace(SWEEPS["horizon"], values=(16, 64), goals=(SweepGoal("act", 64, "rcp", 16),))
    run = SweepRun(
        behind, "sweep_horizon", "Square", tmp_path, "runs", tmp_path / "docs", RECIPE_CONFIGS, 3
    )
    (goal,) = run.summary()["goals"]
    assert not goal["holds"] and goal["measured"] == pytest.approx(0.5)
    assert "| ACT at 64 >= RCP at 16 | 50.0% | 83.3% | 0, 1 |" in sweep_markdown(run.summary())
    assert "**no**" in sweep_markdown(run.summary())


def test_a_subset_of_values_runs_only_those_and_the_summary_keeps_the_others(tmp_path):
    runner = FakeRecipe(tmp_path)
    make_sweep(tmp_path, runner).run([0], values=[64], log=lambda _: None)
    assert [a[-1] for a in runner.calls] == ["model.horizon=64", "model.horizon=64"]
    summary = make_sweep(tmp_path, runner).run([0], values=[16], log=lambda _: None)
    assert {(r["value"], r["policy"]) for r in summary["rows"]} == {
        (16, "rcp"), (16, "act"), (64, "rcp"), (64, "act"),
    }  # fmt: skip
    assert len(runner.calls) == 4 and len(summary["goals"]) == 2
    with pytest.raises(ValueError, match=r"has \[16, 64\], not \[32\]"):
        make_sweep(tmp_path, runner).cells([0], values=[32])


def test_each_sweeps_default_is_the_recipes_own_value():
    defaults = {
        name: default_value(sweep, "Square", RECIPE_CONFIGS) for name, sweep in SWEEPS.items()
    }
    assert defaults == {
        "horizon": 16,
        "demos": 100,
        "preset": "small",
        "segment_ratio": 0.8,
        "budget": 6000,
    }  # Square trains 6000 steps (train/state/Square.yaml): its budget sweep's 1x
    assert (
        default_value(replace(SWEEPS["horizon"], values=(32, 64)), "Square", RECIPE_CONFIGS) is None
    )


class WorseAt64(FakeRecipe):
    """The fake recipe, but every cell at ``model.horizon=64`` also fails its first episode."""

    def __call__(self, argv, log, cwd, threads):
        status = super().__call__(argv, log, cwd, threads)
        if status == 0 and "model.horizon=64" in argv:
            run_dir = Path(cwd) / next(a for a in argv if a.startswith("hydra.run.dir="))[14:]
            results = json.loads((run_dir / "results.json").read_text())
            results["episodes"]["success"][0] = False
            results["success_rate"] = sum(results["episodes"]["success"]) / 3
            (run_dir / "results.json").write_text(json.dumps(results))
        return status


def test_each_row_is_paired_with_its_policy_at_the_default_value(tmp_path):
    summary = make_sweep(tmp_path, WorseAt64(tmp_path)).run([0, 1], log=lambda _: None)
    assert summary["default"] == 16
    rows = {(r["value"], r["policy"]): r for r in summary["rows"]}
    assert rows[16, "rcp"]["vs_default"] is None
    for policy in ("rcp", "act"):
        paired = rows[64, policy]["vs_default"]  # episode 7 lost at both training seeds
        assert paired["pairs"] == 6 and paired["training_seeds"] == [0, 1]
        assert paired["mean_difference"] == pytest.approx(-2 / 6)
        assert paired["ci95_low"] < paired["mean_difference"] < paired["ci95_high"]
    markdown = (tmp_path / "docs" / "sweep_horizon.md").read_text()
    assert "paired vs 16 [95% CI]" in markdown and "(default)" in markdown
    assert "| 64 | rcp | 50% |" in markdown and "-33.3% [" in markdown

    no_default = make_sweep(tmp_path, WorseAt64(tmp_path), values=(32, 64), run_name="other")
    summary = no_default.run([0], ["rcp"], log=lambda _: None)
    assert summary["default"] is None and summary["rows"][0]["vs_default"] is None
    assert "paired vs" not in (tmp_path / "docs" / "other.md").read_text()


def test_a_sweep_on_other_seeds_trains_its_own_default_cell(tmp_path):
    """The report grid's run of a cell, evaluated on the report seeds, is not reused (nor an
    error) for a sweep on the tuning seeds: the sweep trains its own."""
    report_grid(tmp_path, runner=FakeRecipe(tmp_path)).run(
        cells(["Square"], ["rcp"], [0]), log=lambda _: None
    )
    on_tuning_seeds = report_grid(tmp_path, seed_offset=2_000_000)
    runner = FakeRecipe(tmp_path)
    run = make_sweep(
        tmp_path, runner, values=(16,), reuse_from=on_tuning_seeds, seed_offset=2_000_000
    )
    run.run([0], ["rcp"], log=lambda _: None)
    assert len(runner.calls) == 1
