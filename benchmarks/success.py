"""Success of RCP, ACT and DP: tasks x policies x training seeds, each cell the recipe's own command.

Run from the repository root (hours on the 2-core machine; it resumes where it stopped):

    nohup python benchmarks/success.py > outputs/success.log 2>&1 &
    python benchmarks/success.py --tasks Lift --seeds 0 --dry-run     # the commands only
    python benchmarks/success.py --hard --policies rcp act dp   # Square-MH, PickPlaceCan-MH, two-arm
    python benchmarks/success.py --eval-seeds tuning --name tuning_lr1e-4 train.lr=1e-4
    python benchmarks/success.py --eval-seeds tuning --name tuning_receding \
        --checkpoints-from tuning eval.execution=receding     # the same weights, evaluated again

Writes docs/results/<name>.{json,md,png} after every cell and keeps each cell's run directory
and log under outputs/<name>/; ``--summary-only`` rewrites them from the finished cells and runs
none. ``--eval-seeds report`` (default) evaluates on the seeds from 1,000,000, ``tuning`` on
those from 2,000,000: choose hyperparameters on the tuning seeds.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from rcp_modules.baselines.registry import policy_names
from rcp_modules.experiments.cells import cells
from rcp_modules.experiments.grid import Grid
from rcp_modules.experiments.recipe_configs import RecipeConfigs
from rcp_modules.seeds import SEED_OFFSETS

ROOT = Path(__file__).resolve().parents[1]
CONFIG_DIR = ROOT / "recipes" / "config"
TASKS = ("Lift", "Stack", "PickPlaceCan", "Square", "TwoArmLift")
"""The report grid's tasks, in the order its tables list them."""
HARD_TASKS = ("Square-MH", "PickPlaceCan-MH", "TwoArmHandover", "TwoArmTransport")
"""The hard set (``--hard``): long-horizon two-arm work and demos of mixed skill."""
HARD_OVERRIDES = ("eval.reward_shaping=true",)
"""The hard set's cells record each episode's largest shaped reward: where each failure stopped."""
SEEDS = (0, 1, 2)
"""The report grid's training seeds: a goal is complete once all of them are in."""
POLICIES = ("rcp", "act")
"""The report grid's policies (``--policies`` adds any registered one, e.g. ``dp``)."""
TARGETS = {
    "rcp": {"Lift": 1.0, "Stack": 0.98, "PickPlaceCan": 0.98, "Square": 0.85, "TwoArmLift": 0.9},
    "dp": {"Lift": 0.95},  # Chi et al.'s DP solves Lift: the check that ours is implemented right
}
"""The report grid's goals for each policy's mean success over training seeds, beside RCP >= each
other policy."""
HARD_TARGETS = {"rcp": {"TwoArmHandover": 0.5, "TwoArmTransport": 0.4, "Square-MH": 0.8}}
"""The hard set's goals, beside RCP >= each other policy."""


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("overrides", nargs="*", help="hydra overrides given to every cell")
    parser.add_argument("--tasks", nargs="+", default=None, help="default: TASKS (HARD_TASKS)")
    parser.add_argument(
        "--hard",
        action="store_true",
        help="the hard set: HARD_TASKS with shaped rewards recorded, summary docs/results/hard.*",
    )
    parser.add_argument("--policies", nargs="+", default=list(POLICIES), choices=policy_names())
    parser.add_argument("--seeds", nargs="+", type=int, default=list(SEEDS))
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--eval-seeds", choices=sorted(SEED_OFFSETS), default="report")
    parser.add_argument("--name", default=None, help="default: success (report) or tuning")
    parser.add_argument(
        "--out", type=Path, default=Path("outputs"), help="run directories: OUT/NAME/"
    )
    parser.add_argument(
        "--docs", type=Path, default=ROOT / "docs" / "results", help="DOCS/NAME.json, .md, .png"
    )
    parser.add_argument(
        "--threads", type=int, default=None, help="torch threads per cell (OMP_NUM_THREADS)"
    )
    parser.add_argument(
        "--checkpoints-from",
        metavar="NAME",
        default=None,
        help="evaluate the trained cells of grid NAME (OUT/NAME/<cell>) instead of training",
    )
    parser.add_argument(
        "--config-dir", type=Path, default=CONFIG_DIR, help="the recipes' hydra configs"
    )
    parser.add_argument("--dry-run", action="store_true", help="print the commands, run nothing")
    parser.add_argument(
        "--summary-only",
        action="store_true",
        help="rewrite the summary from the finished cells, run nothing",
    )
    args = parser.parse_intermixed_args()  # overrides may come before or after the options
    default_name = "hard" if args.hard else "success"
    name = args.name or (default_name if args.eval_seeds == "report" else f"{default_name}_tuning")
    name = "tuning" if name == "success_tuning" else name
    report = name == default_name and args.eval_seeds == "report" and not args.overrides
    tasks = HARD_TASKS if args.hard else TASKS
    grid = Grid(
        ROOT,
        args.out / name,
        args.docs / f"{name}.json",
        RecipeConfigs(args.config_dir),
        episodes=args.episodes,
        seed_offset=SEED_OFFSETS[args.eval_seeds],
        overrides=[*(HARD_OVERRIDES if args.hard else ()), *args.overrides],
        title=f"{' vs '.join(p.upper() for p in args.policies)} ({name})",
        threads=args.threads,
        checkpoints_from=args.out / args.checkpoints_from if args.checkpoints_from else None,
        targets=(HARD_TARGETS if args.hard else TARGETS) if report else None,
        goal_seeds=SEEDS,
        tasks=tasks,
    )
    todo = cells(args.tasks or list(tasks), args.policies, args.seeds)
    if args.dry_run:
        for cell in todo:
            state = "finished" if grid.finished(cell) else "to run"
            print(f"{cell.name} ({state}): {grid.command(cell)}")
        return
    if args.summary_only:
        summary = grid.refresh(todo)
    else:
        summary = grid.run(todo, log=lambda line: print(line, flush=True))
    print(f"wrote {grid.summary_path} (.md, .png): {len(summary['cells'])} cells")


if __name__ == "__main__":
    main()
