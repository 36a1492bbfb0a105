"""The success grid: cells run the recipe's command, finished cells are reused, a crash loses none."""

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from omegaconf import OmegaConf

from rcp_modules.experiments.cells import Cell, cells
from rcp_modules.experiments.grid import Grid
from rcp_modules.experiments.grid_report import recorded_evaluation, summary_markdown
from rcp_modules.experiments.statistics import (
    goal_checks,
    paired_against_baselines,
    paired_between,
    paired_differences,
    summarize,
)
from rcp_modules.train.run_config import training_settings
from tests.helpers import RECIPE_CONFIGS, load_script
from tests.test_recipe import ROOT, SHORT_RUN, TINY

REPORT_SEEDS = (0, 1, 2)


def record(task, policy, seed, success, first=1_000_000, train_s=10.0):
    return {
        "name": f"{task}_{policy}_seed{seed}",
        "task": task,
        "policy": policy,
        "seed": seed,
        "success_rate": sum(success) / len(success),
        "train_wall_s": train_s,
        "eval_seeds": list(range(first, first + len(success))),
        "success": success,
        "command": "python ...",
    }


class FakeRecipe:
    """Stands in for the recipe: writes results.json (and a checkpoint) into the cell's run dir."""

    def __init__(
        self, root: Path, fail: set[str] = frozenset(), evaluation=None, steps=None
    ) -> None:
        self.root, self.fail, self.calls = root, set(fail), []
        self.evaluation = evaluation  # None: as the recipe acts with argv's overrides
        self.steps = steps  # None: as the recipe trains with argv's overrides

    def __call__(self, argv, log, cwd, threads):
        self.calls.append(argv)
        self.threads = threads
        run_dir = (
            Path(cwd) / next(a for a in argv if a.startswith("hydra.run.dir=")).split("=", 1)[1]
        )
        (run_dir / "checkpoint.pt").write_bytes(b"")
        if run_dir.name in self.fail:
            return 1
        seed = int(next(a for a in argv if a.startswith("seed=")).split("=")[1])
        success = [True, seed % 2 == 0, "rcp" in argv[0]]
        policy = "rcp" if "rcp" in argv[0] else "act"
        training = RECIPE_CONFIGS.training_for(policy, argv[1:])
        if self.steps is not None:
            training = {**training, "train": {**training["train"], "steps": self.steps}}
        results = {
            "evaluation": self.evaluation or RECIPE_CONFIGS.evaluation_for(argv[1:], policy),
            "training": training,
            "success_rate": sum(success) / 3,
            "n_episodes": 3,
            "train_wall_s": 5.0,
            "eval_wall_s": 1.0,
            "episodes": {"seeds": [7, 8, 9], "success": success, "length": [1, 2, 3]},
        }
        (run_dir / "results.json").write_text(json.dumps(results))
        return 0


def make_grid(tmp_path, runner, **kwargs):
    return Grid(
        tmp_path,
        Path("runs"),
        tmp_path / "docs" / "grid.json",
        RECIPE_CONFIGS,
        episodes=3,
        runner=runner,
        **kwargs,
    )


def test_cells_are_seed_major_and_policies_checked():
    grid = cells(["Lift", "Stack"], ["rcp", "act"], [0, 1])
    assert [c.name for c in grid[:4]] == [
        "Lift_rcp_seed0",
        "Lift_act_seed0",
        "Stack_rcp_seed0",
        "Stack_act_seed0",
    ]
    with pytest.raises(ValueError, match=r"unknown policies \['bc'\]"):
        cells(["Lift"], ["bc"], [0])


def test_a_task_variant_runs_its_env_with_its_demos():
    """``Square-MH``: Square on the six operators' demos, trained as the recipe composes it."""
    square_mh = Cell("Square-MH", "dp", 0)
    argv = square_mh.command("runs/x", 50, 1_000_000)
    assert argv[:3] == ["recipes/bc_diffusion.py", "env=Square", "data=mh"]
    assert Cell("Lift", "rcp", 0).command("runs/y", 50, 1)[1] == "env=Lift"
    training = RECIPE_CONFIGS.training_for("dp", argv[1:])
    assert training["data"]["operators"] == "mixed" and training["train"]["steps"] == 6000


def test_a_cell_runs_the_recipes_own_command():
    argv = Cell("Square", "act", 2).command(
        "outputs/g/Square_act_seed2", 50, 2_000_000, ["train.lr=1e-4"]
    )
    assert argv == [
        "recipes/bc_act.py",
        "env=Square",
        "seed=2",
        "eval.episodes=50",
        "eval.seed_offset=2000000",
        "progress=false",
        "hydra.run.dir=outputs/g/Square_act_seed2",
        "train.lr=1e-4",
    ]


def test_summary_pools_seeds_and_pairs_episodes_on_the_same_seeds():
    records = [
        record("Lift", "rcp", 0, [True, True, False, True]),
        record("Lift", "rcp", 1, [True, True, True, True]),
        record("Lift", "act", 0, [True, False, False, True]),
        record("Lift", "act", 1, [False, True, True, True]),
    ]
    (act, rcp) = summarize(records)
    assert (rcp["policy"], rcp["per_seed"], rcp["mean_success"]) == ("rcp", [0.75, 1.0], 0.875)
    assert (rcp["successes"], rcp["episodes"]) == (7, 8)
    assert rcp["ci95_low"] < 7 / 8 < rcp["ci95_high"]
    assert act["mean_train_wall_s"] == 10.0
    (pair,) = paired_differences(records)
    # differences per episode: seed 0: 0, +1, 0, 0; seed 1: +1, 0, 0, 0
    assert (pair["pairs"], pair["rcp_only"], pair["act_only"]) == (8, 2, 0)
    assert pair["mean_difference"] == pytest.approx(0.25)
    assert pair["ci95_low"] < 0.25 < pair["ci95_high"]
    unpaired = [record("Lift", "rcp", 0, [True]), record("Lift", "act", 0, [True], first=5)]
    assert paired_differences(unpaired) == []


def test_finished_cells_are_reused_and_a_failed_cell_resumes(tmp_path):
    grid_cells = cells(["Lift"], ["rcp", "act"], [0, 1])
    crashing = FakeRecipe(tmp_path, fail={"Lift_act_seed0"})
    with pytest.raises(RuntimeError, match=r"cell Lift_act_seed0 failed \(exit status 1\)"):
        make_grid(tmp_path, crashing).run(grid_cells, log=lambda _: None)
    saved = json.loads((tmp_path / "docs" / "grid.json").read_text())
    assert [c["name"] for c in saved["cells"]] == ["Lift_rcp_seed0"]  # the finished cell is kept

    recipe, lines = FakeRecipe(tmp_path), []
    summary = make_grid(tmp_path, recipe).run(grid_cells, log=lines.append)
    assert [argv[6] for argv in recipe.calls] == [
        "hydra.run.dir=runs/Lift_act_seed0",
        "hydra.run.dir=runs/Lift_rcp_seed1",
        "hydra.run.dir=runs/Lift_act_seed1",
    ]
    assert recipe.calls[0][-1] == "resume=runs/Lift_act_seed0/checkpoint.pt"
    assert "[1/4] Lift_rcp_seed0: 3/3 (100%), train 5 s, reused" in lines
    assert len(summary["cells"]) == 4 and {g["policy"] for g in summary["groups"]} == {"rcp", "act"}
    markdown = (tmp_path / "docs" / "grid.md").read_text()
    assert "python recipes/bc_act.py env=Lift seed=1" in markdown and "| Lift | rcp |" in markdown
    assert f"temporal ensembling, m = {RECIPE_CONFIGS.evaluation_for()['decay']})" in markdown
    assert (tmp_path / "docs" / "grid.png").stat().st_size > 0

    # A fresh clone: no run directories, only the committed summary.
    for path in sorted((tmp_path / "runs").rglob("*"), reverse=True):
        path.rmdir() if path.is_dir() else path.unlink()
    idle = FakeRecipe(tmp_path)
    make_grid(tmp_path, idle).run(grid_cells, log=lambda _: None)
    assert idle.calls == []
    # Other overrides make other commands: those cells run again.
    make_grid(tmp_path, idle, overrides=["train.lr=1e-4"]).run(grid_cells[:1], log=lambda _: None)
    assert idle.calls[0][-1] == "train.lr=1e-4"


def test_a_cell_evaluated_with_another_default_is_evaluated_again(tmp_path):
    """A changed eval default (e.g. eval.decay) leaves the command alone: the record's
    "evaluation" tells, and the cell is evaluated again from its own checkpoint."""
    lift = cells(["Lift"], ["rcp"], [0])
    old = {**RECIPE_CONFIGS.evaluation_for(), "decay": RECIPE_CONFIGS.evaluation_for()["decay"] / 2}
    make_grid(tmp_path, FakeRecipe(tmp_path, evaluation=old)).run(lift, log=lambda _: None)
    recipe = FakeRecipe(tmp_path)
    (record,) = make_grid(tmp_path, recipe).run(lift, log=lambda _: None)["cells"]
    assert recipe.calls[0][-1] == "resume=runs/Lift_rcp_seed0/checkpoint.pt"
    assert record["evaluation"] == RECIPE_CONFIGS.evaluation_for()
    make_grid(tmp_path, recipe).run(lift, log=lambda _: None)
    assert len(recipe.calls) == 1  # now it is reused
    # a record from before results.json said how it acted: the defaults of then
    legacy = {"execution": "ensemble", "success": [True], "command": "python ..."}
    assert recorded_evaluation(legacy) == {
        "execution": "ensemble",
        "decay": 0.01,
        "replan_every": 8,
    }
    chosen = RECIPE_CONFIGS.evaluation_for(
        ["eval.decay=0.5", "train.lr=1e-4", "eval.execution=receding"]
    )
    assert (chosen["decay"], chosen["execution"]) == (0.5, "receding")


def test_a_grid_with_shaped_rewards_records_and_summarises_each_episodes_maximum(tmp_path):
    """``eval.reward_shaping=true`` is recorded as how the cells were evaluated (a record without
    it is evaluated again); the records keep each episode's maximum, the table gets its mean."""
    shaped = RECIPE_CONFIGS.evaluation_for(["eval.reward_shaping=true"])
    assert shaped == {**RECIPE_CONFIGS.evaluation_for(), "reward_shaping": True}

    class ShapedRecipe(FakeRecipe):
        def __call__(self, argv, log, cwd, threads):
            status = super().__call__(argv, log, cwd, threads)
            run_dir = next(a for a in argv if a.startswith("hydra.run.dir=")).split("=", 1)[1]
            path = Path(cwd) / run_dir / "results.json"
            results = json.loads(path.read_text())
            results["episodes"]["max_reward"] = [1.0, 0.25, 0.5]
            path.write_text(json.dumps(results))
            return status

    grid = make_grid(tmp_path, ShapedRecipe(tmp_path), overrides=["eval.reward_shaping=true"])
    summary = grid.run(cells(["Lift"], ["rcp"], [0]), log=lambda _: None)
    (cell,) = summary["cells"]
    assert cell["max_reward"] == [1.0, 0.25, 0.5]
    (group,) = summary["groups"]
    assert group["mean_max_reward"] == pytest.approx(1.75 / 3)
    table = (tmp_path / "docs" / "grid.md").read_text()
    assert "mean max shaped reward |" in table and "| 0.583 |" in table
    # without shaping a reward's maximum is the success again: neither kept nor shown
    plain = [record("Lift", "rcp", 0, [True, False])]
    assert "mean_max_reward" not in summarize(plain)[0]
    markdown = summary_markdown(
        {"title": "t", "machines": [], "episodes_per_cell": 2, "eval_seed_offset": 1,
         "groups": summarize(plain), "paired": [], "cells": []}
    )  # fmt: skip
    assert "shaped" not in markdown


def test_the_decay_is_resolved_for_each_runs_chunk_length():
    """``eval.decay=null`` records ``1.6 / H``: 0.1 at the default H = 16, as the report grid's
    records say, so none of them is evaluated again; another H acts (and records) otherwise."""
    report = {"execution": "ensemble", "decay": 0.1, "replan_every": 8}
    assert (
        RECIPE_CONFIGS.evaluation_for() == report
        and RECIPE_CONFIGS.evaluation_for(["model=base"], "rcp") == report
    )
    assert RECIPE_CONFIGS.evaluation_for(["env=Square"], "act") == report
    for policy in ("rcp", "act"):
        assert RECIPE_CONFIGS.evaluation_for(["model.horizon=64"], policy)["decay"] == 0.025
        assert RECIPE_CONFIGS.evaluation_for(["model.horizon=100"], policy)["decay"] == 0.016
    assert (
        RECIPE_CONFIGS.evaluation_for(["model=large"])["decay"] == 0.025
    )  # large is a depth-3 tree, H = 64
    assert RECIPE_CONFIGS.evaluation_for(["model.horizon=64", "eval.decay=0.1"])["decay"] == 0.1
    saved = json.loads((ROOT / "docs" / "results" / "success.json").read_text())
    for cell in saved["cells"]:  # RCP's and ACT's as ``report``; DP's its own (open loop, DDIM-10)
        assert recorded_evaluation(cell) == RECIPE_CONFIGS.evaluation_for((), cell["policy"])


def test_a_cell_trained_with_another_default_is_trained_again(tmp_path):
    """A changed training default (e.g. env.proprio_keys) leaves the command alone: the run's
    recorded settings tell, and the cell trains from scratch, its old run kept beside it."""
    lift = cells(["Lift"], ["rcp"], [0])
    make_grid(tmp_path, FakeRecipe(tmp_path, steps=7)).run(lift, log=lambda _: None)
    recipe, lines = FakeRecipe(tmp_path), []
    (record,) = make_grid(tmp_path, recipe).run(lift, log=lines.append)["cells"]
    assert not any(a.startswith("resume=") for a in recipe.calls[0])  # not from the old weights
    assert lines[0] == (
        "[1/1] Lift_rcp_seed0: trained otherwise than its command trains now (train.steps): "
        "training it again (its old run: runs/Lift_rcp_seed0.superseded)"
    )
    assert (
        record["training"]["train"]["steps"] == RECIPE_CONFIGS.training_for("rcp")["train"]["steps"]
    )
    old = json.loads((tmp_path / "runs/Lift_rcp_seed0.superseded/results.json").read_text())
    assert old["training"]["train"]["steps"] == 7
    make_grid(tmp_path, recipe).run(lift, log=lambda _: None)
    assert len(recipe.calls) == 1  # now it is reused

    # A run stopped during training: its hydra config says how its checkpoint was trained.
    stack = Cell("Stack", "rcp", 0)
    grid = make_grid(tmp_path, recipe)
    run_dir = tmp_path / grid.run_dir(stack)
    (run_dir / ".hydra").mkdir(parents=True)
    (run_dir / "checkpoint.pt").write_bytes(b"")
    (run_dir / "cell.json").write_text(json.dumps({"command": grid.command(stack)}))
    (run_dir / ".hydra" / "config.yaml").write_text("env:\n  proprio_keys: [robot0_eef_pos]\n")
    assert grid.changed_training(stack, None) == ["env.proprio_keys"]
    grid.run([stack], log=lambda _: None)
    assert not any(a.startswith("resume=") for a in recipe.calls[-1])
    assert (tmp_path / "runs/Stack_rcp_seed0.superseded/checkpoint.pt").is_file()

    # A record from before runs recorded their settings, with no run directory to read.
    unrecorded = {k: v for k, v in record.items() if k != "training"}
    assert grid.changed_training(Cell("Square", "rcp", 0), unrecorded) == ["unrecorded settings"]


def test_the_checkpoint_interval_is_not_a_training_setting(tmp_path):
    """train.ckpt_every leaves the weights alone: a record saved at another interval (the old
    default 500) stands for its cell, and a command that sets one trains as the default."""
    assert RECIPE_CONFIGS.training_for(
        "rcp", ["train.ckpt_every=50"]
    ) == RECIPE_CONFIGS.training_for("rcp")
    assert "ckpt_every" not in RECIPE_CONFIGS.training_for("act")["train"]
    (record,) = make_grid(tmp_path, FakeRecipe(tmp_path)).run(
        cells(["Lift"], ["rcp"], [0]), log=lambda _: None
    )["cells"]
    train = {**record["training"]["train"], "ckpt_every": 500, "steps": 1}
    older = {**record, "training": {**record["training"], "train": train}}
    grid = make_grid(tmp_path, FakeRecipe(tmp_path))
    assert grid.changed_training(Cell("Lift", "rcp", 0), older) == ["train.steps"]


def test_a_record_from_before_its_task_set_an_rcp_default_is_outdated(tmp_path):
    """``env.rcp_defaults`` is a key the old record lacks, so the settings alone do not tell;
    the architecture they build does, for RCP, and ACT's cell of the task stays finished."""
    records = make_grid(tmp_path, FakeRecipe(tmp_path)).run(
        cells(["TwoArmLift"], ["rcp", "act"], [0]), log=lambda _: None
    )["cells"]
    grid = make_grid(tmp_path, FakeRecipe(tmp_path))
    changed = {}
    for record in records:
        env = {k: v for k, v in record["training"]["env"].items() if k != "rcp_defaults"}
        older = {**record, "training": {**record["training"], "env": env}}
        cell = Cell("TwoArmLift", record["policy"], 0)
        assert grid.changed_training(cell, record) == []
        changed[record["policy"]] = grid.changed_training(cell, older)
    assert changed == {
        "rcp": [
            "architecture.RCPConfig.residual_dims",
            "architecture.RCPConfig.start_residual",
        ],
        "act": [],
    }


def test_a_cell_training_again_beside_an_older_summary_record_is_not_finished(tmp_path):
    """Another process (a sweep reusing the report grid's cells) must not take the summary's
    record of the old training for the run now in the cell's directory."""
    lift = Cell("Lift", "rcp", 0)
    make_grid(tmp_path, FakeRecipe(tmp_path, steps=7)).run([lift], log=lambda _: None)
    grid = make_grid(tmp_path, FakeRecipe(tmp_path))
    run_dir = tmp_path / grid.run_dir(lift)
    (run_dir / "results.json").unlink()  # training again with the current settings
    (run_dir / ".hydra").mkdir()
    (run_dir / ".hydra" / "config.yaml").write_text(OmegaConf.to_yaml(grid.training(lift)))
    assert grid.changed_training(lift, None) == []  # the run in progress resumes
    assert grid.existing(lift)["training"]["train"]["steps"] == 7  # the summary's old record
    assert grid.finished(lift) is None
    recipe = FakeRecipe(tmp_path)
    make_grid(tmp_path, recipe).run([lift], log=lambda _: None)
    assert any(a.startswith("resume=") for a in recipe.calls[0])
    assert not (tmp_path / "runs/Lift_rcp_seed0.superseded").exists()


def test_rcp_is_paired_and_compared_with_every_other_policy_and_each_policy_with_its_targets():
    records = [
        record("Square", "rcp", 0, [True] * 45 + [False] * 5),
        record("Square", "act", 0, [True] * 40 + [False] * 10),
        record("Square", "dp", 0, [True] * 47 + [False] * 3),
        record("Lift", "dp", 0, [True] * 46 + [False] * 4),
    ]
    paired = paired_against_baselines(records)
    assert [(p["task"], p["baseline"]) for p in paired] == [("Square", "act"), ("Square", "dp")]
    assert paired[0]["mean_difference"] == pytest.approx(0.1)
    assert paired[1]["mean_difference"] == pytest.approx(-0.04) and paired[1]["dp_only"] == 2
    grid = make_grid(Path("unused"), FakeRecipe(Path("unused")), targets={"dp": {"Lift": 0.95}})
    checks = {(g["task"], g["goal"]): g for g in grid.goals(records)}
    assert checks["Square", "RCP >= ACT"]["holds"] and not checks["Square", "RCP >= DP"]["holds"]
    assert checks["Lift", "DP >= 95%"]["measured"] == pytest.approx(0.92)
    assert not checks["Lift", "DP >= 95%"]["holds"] and ("Square", "DP >= ACT") not in checks
    text = summary_markdown(
        {"title": "t", "machines": [], "episodes_per_cell": 50, "eval_seed_offset": 1,
         "groups": [], "paired": paired, "cells": [], "goals": list(checks.values())}
    )  # fmt: skip
    assert "| only RCP solved | only ACT solved |" in text and "| RCP - DP |" in text
    assert "| Square | 0 | 50 | -4.0% |" in text and "| Lift | DP >= 95% | 92.0% |" in text


def test_a_record_trained_otherwise_is_left_out_of_the_goals_until_it_runs_again(tmp_path):
    """A default changed since a cell ran: its record is listed apart, kept through rewrites by
    other grid processes, and replaced when the cell runs again."""
    lift_rcp, lift_act = Cell("Lift", "rcp", 0), Cell("Lift", "act", 0)
    make_grid(tmp_path, FakeRecipe(tmp_path, steps=7)).run([lift_act], log=lambda _: None)
    shutil.rmtree(tmp_path / "runs")  # a fresh clone: the summary's records only
    grid = make_grid(tmp_path, FakeRecipe(tmp_path), targets={"rcp": {"Lift": 1.0}})
    grid.run([lift_rcp], log=lambda _: None)
    summary = json.loads((tmp_path / "docs" / "grid.json").read_text())
    assert [c["name"] for c in summary["cells"]] == ["Lift_rcp_seed0"]
    (old,) = summary["outdated"]
    assert old["name"] == "Lift_act_seed0" and old["outdated_by"] == ["train.steps"]
    assert summary["paired"] == [] and {g["policy"] for g in summary["groups"]} == {"rcp"}
    assert (
        "- Lift_act_seed0: 67%, trained or evaluated otherwise"
        in (tmp_path / "docs" / "grid.md").read_text()
    )
    refreshed = make_grid(tmp_path, FakeRecipe(tmp_path)).refresh([lift_rcp, lift_act])
    assert [c["name"] for c in refreshed["outdated"]] == ["Lift_act_seed0"]  # nothing ran
    recipe = FakeRecipe(tmp_path)
    make_grid(tmp_path, recipe).run([lift_act], log=lambda _: None)
    assert len(recipe.calls) == 1
    summary = json.loads((tmp_path / "docs" / "grid.json").read_text())
    assert sorted(c["name"] for c in summary["cells"]) == ["Lift_act_seed0", "Lift_rcp_seed0"]
    assert summary["outdated"] == []


def test_a_run_directory_of_another_command_is_refused(tmp_path):
    make_grid(tmp_path, FakeRecipe(tmp_path)).run(cells(["Lift"], ["rcp"], [0]), log=lambda _: None)
    (tmp_path / "docs" / "grid.json").unlink()
    other = make_grid(tmp_path, FakeRecipe(tmp_path), overrides=["train.steps=10"])
    with pytest.raises(ValueError, match="holds a run of another command"):
        other.run(cells(["Lift"], ["rcp"], [0]), log=lambda _: None)


def test_a_grid_of_evaluation_overrides_starts_from_another_grids_checkpoints(tmp_path):
    trained = make_grid(tmp_path, FakeRecipe(tmp_path))
    trained.run(cells(["Lift"], ["rcp"], [0]), log=lambda _: None)
    recipe = FakeRecipe(tmp_path)
    receding = Grid(
        tmp_path,
        Path("receding"),
        tmp_path / "docs" / "receding.json",
        RECIPE_CONFIGS,
        episodes=3,
        runner=recipe,
        overrides=["eval.execution=receding"],
        checkpoints_from=Path("runs"),
    )
    receding.run(cells(["Lift"], ["rcp"], [0]), log=lambda _: None)
    assert recipe.calls[0][-2:] == [
        "eval.execution=receding",
        "resume=runs/Lift_rcp_seed0/checkpoint.pt",
    ]  # its own stopped checkpoint is not resumed: the evaluation restarts from the trained one
    assert "resume=runs/Lift_rcp_seed0/checkpoint.pt" in receding.command(Cell("Lift", "rcp", 0))
    receding.run(cells(["Lift"], ["rcp"], [0]), log=lambda _: None)
    assert len(recipe.calls) == 1  # reused
    with pytest.raises(FileNotFoundError, match=r"Lift_act_seed0 starts from runs/Lift_act_seed0"):
        receding.run(cells(["Lift"], ["act"], [0]), log=lambda _: None)


@pytest.mark.slow  # 74 s: real recipe cells through benchmarks/success.py
def test_the_grid_command_runs_a_real_cell_and_reuses_it(tmp_path):
    command = [
        sys.executable,
        str(ROOT / "benchmarks" / "success.py"),
        "--tasks", "Lift", "--policies", "rcp", "--seeds", "0", "--episodes", "2",
        "--name", "tiny", "--out", str(tmp_path / "runs"), "--docs", str(tmp_path / "docs"),
        f"data.cache_dir={tmp_path / 'demos'}", "eval.horizon=30", *TINY, *SHORT_RUN,
    ]  # fmt: skip
    done = subprocess.run(command, cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-3000:]
    assert "[1/1] Lift_rcp_seed0: running" in done.stdout
    summary = json.loads((tmp_path / "docs" / "tiny.json").read_text())
    (cell,) = summary["cells"]
    assert cell["eval_seeds"] == [1_000_000, 1_000_001] and cell["train_steps"] == 4
    assert (tmp_path / "runs" / "tiny" / "Lift_rcp_seed0" / "cell.log").is_file()
    hydra_config = OmegaConf.load(tmp_path / "runs" / "tiny" / "Lift_rcp_seed0/.hydra/config.yaml")
    assert cell["training"] == training_settings(hydra_config) and "eval" not in cell["training"]
    again = subprocess.run(command, cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert again.returncode == 0 and "reused" in again.stdout

    # The same weights evaluated again with another execution, without a training step.
    name = command.index("tiny")
    receding = [*command[:name], "tiny_receding", *command[name + 1 :]]
    receding += ["--checkpoints-from", "tiny", "eval.execution=receding", "eval.replan_every=2"]
    done = subprocess.run(receding, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-3000:]
    (evaluated,) = json.loads((tmp_path / "docs" / "tiny_receding.json").read_text())["cells"]
    assert evaluated["train_steps"] == 4 and evaluated["eval_seeds"] == cell["eval_seeds"]
    rows = (tmp_path / "runs" / "tiny_receding" / "Lift_rcp_seed0" / "metrics.csv").read_text()
    assert rows == (tmp_path / "runs" / "tiny" / "Lift_rcp_seed0" / "metrics.csv").read_text()


def test_two_grid_processes_on_one_summary_keep_each_others_cells(tmp_path):
    rcp = make_grid(tmp_path, FakeRecipe(tmp_path))
    act = make_grid(tmp_path, FakeRecipe(tmp_path))  # loaded the summary before rcp's cell
    rcp.run(cells(["Lift"], ["rcp"], [0]), log=lambda _: None)
    act.run(cells(["Lift"], ["act"], [0]), log=lambda _: None)
    saved = json.loads((tmp_path / "docs" / "grid.json").read_text())
    assert sorted(c["name"] for c in saved["cells"]) == ["Lift_act_seed0", "Lift_rcp_seed0"]


def test_a_cell_run_again_by_one_grid_process_is_not_overwritten_by_the_other(tmp_path):
    """Both processes loaded the summary's stale record of the cell; the one that ran it again
    wins, though the other writes the summary after it."""
    stale = {**record("Lift", "rcp", 0, [False] * 3), "command": "python an older command"}
    summary = tmp_path / "docs" / "grid.json"
    summary.parent.mkdir(parents=True, exist_ok=True)
    summary.write_text(json.dumps({"cells": [stale]}))
    rcp = make_grid(tmp_path, FakeRecipe(tmp_path))
    act = make_grid(tmp_path, FakeRecipe(tmp_path))
    rcp.run(cells(["Lift"], ["rcp"], [0]), log=lambda _: None)
    act.run(cells(["Lift"], ["act"], [0]), log=lambda _: None)
    saved = {c["name"]: c for c in json.loads(summary.read_text())["cells"]}
    assert saved["Lift_rcp_seed0"]["command"] == rcp.command(Cell("Lift", "rcp", 0))
    assert saved["Lift_act_seed0"]["command"] == act.command(Cell("Lift", "act", 0))


def test_a_run_from_before_the_training_record_gets_it_from_its_hydra_config(tmp_path):
    """The summary keeps the settings of such a run, so a fresh clone (no run directories)
    still reuses it instead of training it again as 'unrecorded settings'."""
    lift = Cell("Lift", "rcp", 0)
    grid = make_grid(tmp_path, FakeRecipe(tmp_path))
    grid.run([lift], log=lambda _: None)
    run_dir = tmp_path / grid.run_dir(lift)
    results = json.loads((run_dir / "results.json").read_text())
    del results["training"]
    (run_dir / "results.json").write_text(json.dumps(results))
    assert "training" not in grid.record(lift)
    (run_dir / ".hydra").mkdir()
    (run_dir / ".hydra" / "config.yaml").write_text("train:\n  steps: 7\n")
    assert grid.record(lift)["training"] == {"train": {"steps": 7}}
    grid.run([lift], log=lambda _: None)  # trained otherwise: it trains again
    summary = json.loads((tmp_path / "docs" / "grid.json").read_text())
    assert summary["cells"][0]["training"] == RECIPE_CONFIGS.training_for(
        "rcp", grid.argv(lift)[1:]
    )


def test_goals_compare_rcp_with_its_targets_and_with_act_on_shared_seeds():
    records = [
        record("Stack", "rcp", 0, [True] * 49 + [False]),
        record("Stack", "rcp", 1, [True] * 48 + [False] * 2),
        record("Stack", "act", 0, [True] * 50),
        record("Lift", "rcp", 0, [True] * 50),
    ]
    checks = {
        (g["task"], g["goal"]): g
        for g in goal_checks(records, {"Stack": 0.98, "Lift": 1.0}, REPORT_SEEDS)
    }
    stack = checks["Stack", "RCP >= 98%"]
    assert stack["seeds"] == [0, 1] and stack["measured"] == pytest.approx(0.97)
    assert not stack["holds"] and not stack["complete"]
    versus = checks["Stack", "RCP >= ACT"]  # seed 1 has no ACT cell: seed 0 only
    assert versus["seeds"] == [0] and versus["target"] == 1.0 and not versus["holds"]
    lift = checks["Lift", "RCP >= 100%"]
    assert lift["holds"] and ("Lift", "RCP >= ACT") not in checks
    full = [record("Lift", p, s, [True] * 50) for p in ("rcp", "act") for s in (0, 1, 2)]
    assert all(g["holds"] and g["complete"] for g in goal_checks(full, {"Lift": 1.0}, REPORT_SEEDS))

    grid = summary_markdown(
        {
            "title": "t",
            "machines": [],
            "episodes_per_cell": 50,
            "eval_seed_offset": 1,
            "groups": summarize(records),
            "paired": [],
            "cells": records[1:3],
            "goals": list(checks.values()),
        }
    )
    assert "| Stack | RCP >= 98% | 97.0% | 98.0% | 0, 1 | no (so far) |" in grid
    assert "failed: 1000048, 1000049;" in grid and "failed: none;" in grid
    assert "Paired differences" not in grid  # no task has both policies' cells
    both = summary_markdown(
        {"title": "t", "machines": [], "episodes_per_cell": 50, "eval_seed_offset": 1,
         "groups": [], "paired": paired_differences(records), "cells": []}
    )  # fmt: skip
    assert "Paired differences" in both and "| Stack | 0 | 50 | -2.0% |" in both


def test_the_figure_takes_a_record_whose_interval_rounds_below_its_rate(tmp_path):
    from rcp_modules.experiments.grid_report import save_success_figure

    # success.json before wilson_interval kept the rate inside its interval (rounding at 100/100)
    group = {"task": "Lift", "policy": "act", "successes": 100, "episodes": 100}
    group |= {"ci95_low": 0.963, "ci95_high": 0.9999999999999999, "per_seed": [1.0, 1.0]}
    summary = {"groups": [group], "title": "success", "episodes_per_cell": 50}
    save_success_figure(summary, tmp_path / "success.png")
    assert (tmp_path / "success.png").stat().st_size > 0


def test_paired_between_pairs_two_grids_on_shared_training_and_evaluation_seeds():
    def record(seed, success, eval_seeds=(1, 2, 3)):
        return {"task": "Square", "policy": "rcp", "seed": seed, "eval_seeds": list(eval_seeds),
                "success": success}  # fmt: skip

    null = [record(0, [True, False, True]), record(1, [False, False, True]), record(2, [True] * 3)]
    latents = [record(0, [True, True, True]), record(1, [True, False, False], (3, 2, 1))]
    paired = paired_between(null, latents)  # training seed 2 has no partner
    assert paired["training_seeds"] == [0, 1] and paired["pairs"] == 6
    # seed 0: episode 2 only with latents; seed 1 pairs by evaluation seed, not by position
    # (by position episodes 1 and 3 would differ), so its three episodes agree
    assert (paired["a_only"], paired["b_only"]) == (0, 1)
    assert paired["mean_difference"] == pytest.approx(-1 / 6)
    assert paired_between(null[2:], latents) is None


def test_rows_that_solve_nothing_pair_their_episodes_shaped_rewards(tmp_path):
    """``measure="max_reward"`` pairs each episode's largest shaped reward by evaluation seed;
    ``benchmarks/paired.py --measure max_reward`` prints it and refuses grids without them."""

    def record(seed, rewards, eval_seeds=(1, 2, 3)):
        return {"task": "TwoArmHandover", "policy": "rcp", "seed": seed,
                "eval_seeds": list(eval_seeds), "success": [False] * 3, "max_reward": rewards}  # fmt: skip

    longer = [record(0, [0.75, 0.25, 0.5])]
    default = [record(0, [0.5, 0.25, 0.125], (3, 2, 1))]  # seed 1: 0.125, seed 3: 0.5
    paired = paired_between(longer, default, measure="max_reward")
    assert paired["pairs"] == 3 and (paired["a_only"], paired["b_only"]) == (1, 0)
    assert paired["mean_difference"] == pytest.approx(0.625 / 3)
    assert paired_between(longer, default)["mean_difference"] == 0.0  # success: both nothing
    paths = []
    for name, records in (("longer", longer), ("default", default)):
        paths.append(tmp_path / f"{name}.json")
        paths[-1].write_text(json.dumps({"cells": records}))
    script = [sys.executable, str(ROOT / "benchmarks" / "paired.py"), *map(str, paths)]
    done = subprocess.run([*script, "--measure", "max_reward"], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert "| TwoArmHandover | rcp | 0 | 3 | +0.208 |" in done.stdout
    del default[0]["max_reward"]
    paths[1].write_text(json.dumps({"cells": default}))
    done = subprocess.run([*script, "--measure", "max_reward"], capture_output=True, text=True)
    assert done.returncode == 2 and "eval.reward_shaping=true" in done.stderr


@pytest.mark.slow  # 16 s: benchmarks/paired.py twice; its pairing runs by default above
def test_paired_script_pairs_one_policy_with_another_and_refuses_grids_that_share_nothing(
    tmp_path,
):
    """An ACT row against an RCP row of the same task pairs the two policies; grids with no
    task and training seed in common exit 2 naming both files."""

    def record(policy, seed, success, task="TwoArmLift"):
        return {"task": task, "policy": policy, "seed": seed, "eval_seeds": [1, 2, 3, 4],
                "success": success}  # fmt: skip

    grids = {
        "act_row": [record("act", 0, [True, True, True, False])],
        "rcp_row": [record("rcp", 0, [True, False, False, False])],
        "other_task": [record("rcp", 0, [True] * 4, task="Square")],
    }
    for name, records in grids.items():
        (tmp_path / f"{name}.json").write_text(json.dumps({"cells": records}))
    script = [sys.executable, str(ROOT / "benchmarks" / "paired.py")]
    done = subprocess.run(
        [*script, str(tmp_path / "act_row.json"), str(tmp_path / "rcp_row.json")],
        capture_output=True,
        text=True,
    )
    assert done.returncode == 0, done.stderr
    assert "| TwoArmLift | act - rcp | 0 | 4 | +50.0% | [" in done.stdout
    assert done.stdout.rstrip().endswith("| 2 | 0 |")  # two episodes only ACT solved
    done = subprocess.run(
        [*script, str(tmp_path / "act_row.json"), str(tmp_path / "other_task.json")],
        capture_output=True,
        text=True,
    )
    assert done.returncode == 2 and done.stdout == ""
    assert "no cells pair" in done.stderr and "other_task.json" in done.stderr


def test_paired_script_reads_a_recipe_runs_results_as_one_cell(tmp_path):
    """Two runs of one checkpoint acting two ways, paired from their results.json alone."""
    paired = load_script("benchmarks/paired.py")
    for name, success in (("a", [1, 1, 0, 1]), ("b", [1, 0, 0, 0])):
        (tmp_path / name).mkdir()
        results = {
            "env": "NutAssemblySquare", "policy": "dp", "training": {"seed": 0},
            "evaluation": {"reward_shaping": False},
            "episodes": {"seeds": [10, 11, 12, 13], "success": success, "length": [5] * 4},
        }  # fmt: skip
        (tmp_path / name / "results.json").write_text(json.dumps(results))
    (a,), (b,) = (paired.load_cells(tmp_path / n) for n in ("a", "b"))
    assert (a["task"], a["policy"], a["seed"], a["eval_seeds"]) == (
        "NutAssemblySquare",
        "dp",
        0,
        [10, 11, 12, 13],
    )
    pair = paired_between([a], [b])
    assert pair["mean_difference"] == 0.5 and (pair["a_only"], pair["b_only"]) == (2, 0)
