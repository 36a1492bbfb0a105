"""Figures for the docs from a trained run: the cascade's levels on one Lift step, training curves.

    python scripts/make_figures.py outputs/results/lift_state_small \
        --data outputs/demos/Lift_100_state_seed0.hdf5 [--step 20] [--out docs/figures]

``cascade_levels.png`` (like the paper's Fig. 6): on the first validation demo at ``--step``,
the demo's next ``H`` actions (dense), the level-0 anchors and the full-depth chunk the policy
predicts, for four action dimensions. ``training_curves.png``: the run's ``metrics.csv``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch
from omegaconf import OmegaConf

from rcp_modules.data.buffer import load_windows
from rcp_modules.data.robomimic import demo_names
from rcp_modules.keys import ACTION_CHUNK, ANCHOR_NAME
from rcp_modules.train.metrics import read_metrics, save_training_curve
from rcp_modules.train.run_config import demo_file, policy_observations
from rcp_modules.train.spec import load_policy

ROOT = Path(__file__).resolve().parents[1]
DIMENSIONS = {1: "joint 2", 3: "joint 4", 5: "joint 6", 7: "gripper"}


def cascade_levels(policy, cfg, data: Path, step: int, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    state, cameras = policy_observations(cfg)
    split = "valid" if demo_names(data, "valid") else None
    windows = load_windows(data, policy.tree.horizon, split, [*state, *cameras, ANCHOR_NAME])
    first_demo = windows[windows["episode"] == 0]
    if not 0 <= step < len(first_demo):
        raise ValueError(f"--step must be in [0, {len(first_demo)}) for this demo, got {step}")
    window = first_demo[step : step + 1]
    with torch.no_grad():
        levels = policy.levels(*(window.get(key) for key in policy.in_keys))
    demo = window[ACTION_CHUNK][0]  # [H, A]
    fig, axes = plt.subplots(1, len(DIMENSIONS), figsize=(4 * len(DIMENSIONS), 3.2))
    for ax, (dim, name) in zip(axes, DIMENSIONS.items(), strict=True):
        ax.plot(range(len(demo)), demo[:, dim], color="0.6", lw=3, label="demo actions")
        for level, waypoints in enumerate(levels):
            steps = policy.tree.timesteps(level)
            style = {"marker": "o", "ms": 9, "ls": ""} if level == 0 else {"marker": ".", "lw": 1}
            ax.plot(steps, waypoints[0, :, dim], label=f"level {level}", **style)
        ax.set_title(name)
        ax.set_xlabel("action step")
    axes[0].legend(fontsize=8)
    fig.suptitle(f"{cfg.env.name}: one step of the first validation demo (step {step})")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", type=Path)
    parser.add_argument("--data", type=Path, help="the run's demo file (default: its config's)")
    parser.add_argument("--step", type=int, default=20)
    parser.add_argument("--out", type=Path, default=ROOT / "docs" / "figures")
    args = parser.parse_args()
    policy, payload = load_policy(args.run / "checkpoint.pt")
    cfg = OmegaConf.create(payload["config"])
    data = args.data or demo_file(cfg)
    cascade_levels(policy, cfg, data, args.step, args.out / "cascade_levels.png")
    save_training_curve(read_metrics(args.run / "metrics.csv"), args.out / "training_curves.png")
    print(f"wrote {args.out / 'cascade_levels.png'} and {args.out / 'training_curves.png'}")


if __name__ == "__main__":
    main()
