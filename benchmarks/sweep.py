"""Success against one hyperparameter on one task: horizon, demos, preset or segment ratio.

    python benchmarks/sweep.py horizon --task Square [--seeds 0 1] [--policies rcp act]
        [--values 16 64] [--eval-seeds report|tuning] [--threads 1] [--dry-run | --summary-only]
        [override ...]

Sweeps (:data:`SWEEPS` below): ``horizon`` (model.horizon 16, 32, 64, 100; RCP
and ACT), ``demos`` (data.n_demos 25, 50, 100, 200; RCP and ACT), ``preset`` (model=small,
base, large; RCP), ``segment_ratio`` (train.segment_ratio 0.5, 0.8, 1.0; RCP), ``budget``
(train.steps 1500, 3000, 6000, 12000: 1/4 to 2x Square's budget, the warm-up kept; RCP, ACT and
DP: whether the budget favours one policy, on the tuning seeds). Each value is a
success grid of the recipe's own commands (``benchmarks/success.py``) under
``outputs/<name>/<value>/``; the sweep writes docs/results/<name>.{json,md,png} after every
cell, and a rerun resumes it; ``--summary-only`` rewrites them from the finished cells and
runs none (several sweep processes of one sweep keep each other's cells). ``--eval-seeds
report`` (default) evaluates on the seeds from 1,000,000, ``tuning`` on those from 2,000,000.
A cell that trains and acts exactly as a finished cell of the report grid (``--reuse-from
success``: ``outputs/success/``, the recipe's defaults, so the sweep's default value) is reused
from it, not trained again.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from rcp_modules.experiments.grid import Grid
from rcp_modules.experiments.recipe_configs import RecipeConfigs
from rcp_modules.experiments.sweep import Sweep, SweepGoal, SweepRun
from rcp_modules.seeds import SEED_OFFSETS

ROOT = Path(__file__).resolve().parents[1]
CONFIG_DIR = ROOT / "recipes" / "config"

SWEEPS = {
    "horizon": Sweep(
        "model.horizon",
        (16, 32, 64, 100),
        ("rcp", "act"),
        "actions per chunk H",
        (SweepGoal("rcp", 64, "rcp", 16, margin=-0.05), SweepGoal("rcp", 64, "act", 64)),
    ),
    "demos": Sweep(
        "data.n_demos",
        (25, 50, 100, 200),
        ("rcp", "act"),
        "demos",
        (SweepGoal("rcp", 50, "act", 100),),
    ),
    "preset": Sweep("model", ("small", "base", "large"), ("rcp",), "RCP preset"),
    "segment_ratio": Sweep("train.segment_ratio", (0.5, 0.8, 1.0), ("rcp",), "segment ratio"),
    "budget": Sweep(
        "train.steps", (1500, 3000, 6000, 12000), ("rcp", "act", "dp"), "training steps"
    ),
}
"""The paper's experiments on our tasks (docs/results/studies/sweeps.md), each with the goals its summary checks."""


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("sweep", choices=sorted(SWEEPS))
    parser.add_argument("overrides", nargs="*", help="hydra overrides given to every cell")
    parser.add_argument("--task", default="Square")
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1])
    parser.add_argument("--policies", nargs="+", default=None)
    parser.add_argument("--values", nargs="+", default=None, help="a subset of the sweep's values")
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--eval-seeds", choices=sorted(SEED_OFFSETS), default="report")
    parser.add_argument("--name", default=None, help="default: sweep_<sweep>_<task>[_tuning]")
    parser.add_argument("--out", type=Path, default=Path("outputs"))
    parser.add_argument("--docs", type=Path, default=ROOT / "docs" / "results")
    parser.add_argument("--threads", type=int, default=None, help="torch threads per cell")
    parser.add_argument(
        "--config-dir", type=Path, default=CONFIG_DIR, help="the recipes' hydra configs"
    )
    parser.add_argument(
        "--reuse-from",
        metavar="NAME",
        default="success",
        help="reuse the finished cells of grid NAME (OUT/NAME/) that train and act as a sweep cell "
        "would; 'none': train every cell",
    )
    parser.add_argument("--dry-run", action="store_true", help="print the commands, run nothing")
    parser.add_argument(
        "--summary-only",
        action="store_true",
        help="rewrite the summaries from the finished cells, run nothing",
    )
    args = parser.parse_args()
    sweep, values = SWEEPS[args.sweep], None
    if args.values:
        known = {str(v): v for v in sweep.values}
        unknown = [v for v in args.values if v not in known]
        if unknown:
            parser.error(f"--values {unknown}: the {args.sweep} sweep has {list(known)}")
        values = [known[v] for v in args.values]
    suffix = "" if args.eval_seeds == "report" else f"_{args.eval_seeds}"
    name = args.name or f"sweep_{args.sweep}_{args.task}{suffix}"
    configs = RecipeConfigs(args.config_dir)
    reuse_from = None
    if args.reuse_from != "none":
        reuse_from = Grid(
            ROOT,
            args.out / args.reuse_from,
            args.docs / f"{args.reuse_from}.json",
            configs,
            episodes=args.episodes,
            seed_offset=SEED_OFFSETS[args.eval_seeds],
        )
    run = SweepRun(
        sweep,
        name,
        args.task,
        ROOT,
        args.out,
        args.docs,
        configs,
        episodes=args.episodes,
        seed_offset=SEED_OFFSETS[args.eval_seeds],
        overrides=args.overrides,
        threads=args.threads,
        reuse_from=reuse_from,
    )
    todo = run.cells(args.seeds, args.policies, values)
    if args.dry_run:
        for value, cell in todo:
            grid = run.grids[value]
            record = grid.finished(cell)
            state = "to run" if record is None else f"finished: {record['run_dir']}"
            print(f"{sweep.override(value)} {cell.name} ({state}): {grid.command(cell)}")
        return
    if args.summary_only:
        summary = run.refresh(args.seeds, args.policies, values)
    else:
        summary = run.run(
            args.seeds, args.policies, values, log=lambda line: print(line, flush=True)
        )
    print(f"wrote {run.summary_path} (.md, .png): {len(summary['rows'])} rows")


if __name__ == "__main__":
    main()
