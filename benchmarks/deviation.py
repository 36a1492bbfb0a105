"""Deviation from held-out demos along the episode and along the chunk (paper Fig. 4 in spirit).

    python benchmarks/deviation.py outputs/success/Square_rcp_seed0/checkpoint.pt \
        outputs/success/Square_act_seed0/checkpoint.pt [--out docs/results/deviation_Square]
    python benchmarks/deviation.py outputs/success/Square_rcp_seed0/checkpoint.pt \
        --null-parent-latents --out outputs/deviation_null_latents

Each checkpoint's policy reads every step of its run's validation demos (the same file and
split as its training; no simulator) and is compared with the expert
(:mod:`rcp_modules.train.deviation`): the L2 deviation of the arm's action entries executed by
the run's temporal ensembling, per 5% of episode progress, and of each chunk entry. Writes
``OUT.json`` and ``OUT.png`` and prints a table. ``--null-parent-latents`` runs RCP's cascade
with the null latent at every level (``eval.parent_latents=false``); ``--decay null`` ensembles
with the recipe's decay now (1.6 / H) instead of the one each run was configured with.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch
from omegaconf import OmegaConf

from rcp_modules.baselines.registry import family_of
from rcp_modules.benchmarking import machine
from rcp_modules.data.buffer import load_windows
from rcp_modules.keys import ANCHOR_NAME
from rcp_modules.train.acting import RUN_DECAY, add_decay_option, chosen_decay
from rcp_modules.train.deviation import deviation
from rcp_modules.train.run_config import demo_file, policy_family, policy_observations
from rcp_modules.train.spec import load_policy, make_actor

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_OUT = ROOT / "docs" / "results" / "deviation"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoints", nargs="+", type=Path)
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT)
    parser.add_argument("--bins", type=int, default=20)
    parser.add_argument(
        "--null-parent-latents",
        action="store_true",
        help="RCP checkpoints act with the null latent at every level (eval.parent_latents=false)",
    )
    add_decay_option(parser)
    args = parser.parse_args()
    rows = []
    print("| run | policy | task | demos | executed L2 (mean) | chunk L2, first / last entry |")
    print("|---|---|---|---|---|---|")
    for path, name in zip(args.checkpoints, run_names(args.checkpoints), strict=True):
        policy, payload = load_policy(path)
        cfg = OmegaConf.create(payload["config"])
        if "parent_latents" in family_of(policy).acting_options:
            policy.parent_latents = not args.null_parent_latents
        state, cameras = policy_observations(cfg)
        keys = list(dict.fromkeys([*state, *cameras, ANCHOR_NAME]))
        windows = load_windows(demo_file(cfg), policy.horizon, "valid", keys, cfg.env.action_space)
        with torch.inference_mode():
            decay = chosen_decay(args.decay, cfg.eval.get("decay"), policy.horizon)
            result = deviation(make_actor(policy), windows, decay, args.bins)
        kind = policy_family(cfg).name
        rows.append(
            {
                "run": name,
                "checkpoint": str(path),
                "policy": kind,
                "task": cfg.env.name,
                "seed": cfg.seed,
                "parent_latents": getattr(policy, "parent_latents", None),
                "decay": decay,
                **result.to_dict(),
            }
        )
        chunk = result.by_chunk_step
        print(
            f"| {name} | {kind} | {cfg.env.name} | {result.episodes} | "
            f"{result.executed_mean:.4f} | {chunk[0]:.4f} / {chunk[-1]:.4f} |"
        )
    header = f"{machine()}; torch {torch.__version__}"
    command = "python benchmarks/deviation.py " + " ".join(str(p) for p in args.checkpoints)
    if args.null_parent_latents:
        command += " --null-parent-latents"
    if args.decay != RUN_DECAY:
        command += f" --decay {'null' if args.decay is None else args.decay}"
    if args.out != DEFAULT_OUT:
        command += f" --out {args.out}"
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.with_suffix(".json").write_text(
        json.dumps({"machine": header, "command": command, "rows": rows}, indent=2) + "\n"
    )
    save_figure(rows, args.out.with_suffix(".png"))
    print(f"\nwrote {args.out.with_suffix('.json')} and .png")


def run_names(paths: list[Path]) -> list[str]:
    """Each checkpoint's run directory name, with its grid's (``grid/run``) where two share one."""
    names = [path.parent.name for path in paths]
    return [
        f"{path.parent.parent.name}/{name}" if names.count(name) > 1 else name
        for path, name in zip(paths, names, strict=True)
    ]


def series_styles(rows: list[dict]) -> list[dict]:
    """Each row's line style: one colour per task, policy, horizon and grid (where runs' names
    need it: :func:`run_names`), its training seeds in the legend (on the series' first line
    only); ACT dashed."""
    series: dict[tuple[str, str, int, str], list[int]] = {}  # (task, policy, H, grid): seeds
    keys = [
        (row["task"], row["policy"], len(row["by_chunk_step"]), row["run"].rpartition("/")[0])
        for row in rows
    ]
    for key, row in zip(keys, rows, strict=True):
        series.setdefault(key, []).append(row["seed"])
    styles, labelled = [], set()
    for key in keys:
        task, policy, horizon, grid = key
        seeds = ", ".join(map(str, series[key]))
        label = f"{policy.upper()}, H={horizon}, {task} ({seeds}){f', {grid}' if grid else ''}"
        styles.append(
            {
                "color": f"C{list(series).index(key)}",
                "linestyle": "-" if policy == "rcp" else "--",
                "label": None if key in labelled else label,
            }
        )
        labelled.add(key)
    return styles


def save_figure(rows: list[dict], path: Path) -> None:
    """Left: executed deviation against episode progress; right: against the chunk entry, in
    :func:`series_styles`."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (left, right) = plt.subplots(1, 2, figsize=(9, 3.2))
    for row, style in zip(rows, series_styles(rows), strict=True):
        bins = len(row["by_progress"])
        left.plot([(i + 0.5) / bins for i in range(bins)], row["by_progress"], **style)
        right.plot(range(len(row["by_chunk_step"])), row["by_chunk_step"], **style)
    left.set_xlabel("episode progress")
    left.set_ylabel("L2 deviation, executed action (arm)")
    right.set_xlabel("chunk entry h")
    right.set_ylabel("L2 deviation of a_{t+h} (arm)")
    left.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    main()
