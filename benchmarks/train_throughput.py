"""Training throughput on Lift (state): samples/s and seconds per 1000 steps, per preset.

    python benchmarks/train_throughput.py [--demos PATH] [--steps 100] [--presets small base]

Uses the recipe's defaults (batch 64, AdamW, segment/cascade draw with ratio 0.8, grad-norm
clipping) on the Lift demos of ``recipes/bc_rcp.py env=Lift`` (collected into ``--demos`` when
absent); times ``--steps`` optimiser steps after 10 warm-up steps with ``Trainer.train_step``.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import torch

from rcp_modules.benchmarking import machine
from rcp_modules.data.buffer import load_windows, make_replay_buffer
from rcp_modules.data.collect import CollectConfig, collect
from rcp_modules.keys import ANCHOR_NAME
from rcp_modules.policy.presets import preset
from rcp_modules.train.trainer import PolicySpec, TrainConfig, Trainer, fit_normalization

ROOT = Path(__file__).resolve().parents[1]
STATE = ["robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos", "object-state"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--demos", type=Path, default=ROOT / "outputs" / "demos" / "Lift_100_state_seed0.hdf5"
    )
    parser.add_argument("--steps", type=int, default=100)
    parser.add_argument("--presets", nargs="+", default=["small", "base"])
    args = parser.parse_args()
    if not args.demos.is_file():
        collect(CollectConfig(env="Lift", n=100, out=str(args.demos), valid_fraction=0.1))
    config = TrainConfig()
    print(
        f"{machine()}; torch {torch.__version__}, {torch.get_num_threads()} threads; "
        f"batch {config.batch_size}; {args.steps} timed steps after 10 warm-up\n"
    )
    print("| preset | params | steps/s | samples/s | s per 1000 steps |")
    print("|---|---|---|---|---|")
    for name in args.presets:
        model = preset(name)
        windows = load_windows(args.demos, model.horizon, "train", [*STATE, ANCHOR_NAME])
        spec = PolicySpec.from_data(model, windows, STATE, [])
        trainer = Trainer(
            spec,
            config,
            make_replay_buffer(windows, config.batch_size),
            None,
            ROOT / "outputs" / "throughput" / "unused.pt",
        )
        fit_normalization(trainer.policy, windows)
        trainer.policy.train()
        for _ in range(10):
            trainer.train_step()
        start = time.perf_counter()
        for _ in range(args.steps):
            trainer.train_step()
        seconds = time.perf_counter() - start
        rate = args.steps / seconds
        n_params = sum(p.numel() for p in trainer.policy.parameters())
        print(
            f"| {name} | {n_params / 1e6:.1f} M | {rate:.2f} | {rate * config.batch_size:.0f} | "
            f"{1000 / rate:.0f} |",
            flush=True,
        )


if __name__ == "__main__":
    main()
