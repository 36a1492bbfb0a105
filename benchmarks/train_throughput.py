"""Training throughput on Lift: steps/s per preset, observation set and precision, with loss curves.

    python benchmarks/train_throughput.py [--steps 100] [--presets small base] [--obs state rgb]
        [--trunks resnet18 conv] [--keypoints none 32] [--precisions fp32 bf16]
        [--out docs/results/train_throughput]

Uses the recipe's defaults (batch 64, AdamW, segment/cascade draw with ratio 0.8, grad-norm
clipping; for rgb the recipe's cameras, 84x84 with 76x76 crops) on scripted Lift demos (100
state demos, or 20 with cameras, collected under ``outputs/demos`` when absent). Each
(preset, obs) pair trains once per precision from the same seed and weights, so the loss
curves compare bf16 autocast with fp32 on the same batches; camera settings run once per
trunk (``--trunks``) and camera tokens (``--keypoints``: ``none``, the trunk's feature map, or K
spatial-softmax keypoints per camera); ``--steps`` optimiser steps are
timed after 10 warm-up steps with ``Trainer.train_step``. Prints a markdown table and writes
``OUT.json`` (rates and per-step losses) and ``OUT.png`` (the curves).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch
from omegaconf import OmegaConf

from rcp_modules.benchmarking import machine
from rcp_modules.data.buffer import load_windows, make_replay_buffer
from rcp_modules.data.collect import CollectConfig, collect
from rcp_modules.keys import ANCHOR_NAME, camera_name
from rcp_modules.policy.presets import CAMERA_TRUNKS, preset
from rcp_modules.train.spec import PolicySpec, fit_normalization
from rcp_modules.train.trainer import PRECISIONS, TrainConfig, Trainer

ROOT = Path(__file__).resolve().parents[1]
PROPRIO = list(OmegaConf.load(ROOT / "recipes" / "config" / "env" / "Lift.yaml").proprio_keys)
OBS = {
    "state": OmegaConf.load(ROOT / "recipes" / "config" / "obs" / "state.yaml"),
    "rgb": OmegaConf.load(ROOT / "recipes" / "config" / "obs" / "rgb.yaml"),
}


def demos(obs: str) -> Path:
    """Scripted Lift demos for an observation set (collected once)."""
    cfg = OBS[obs]
    n = 20 if cfg.cameras else 100
    path = ROOT / "outputs" / "demos" / f"throughput_Lift_{n}_{obs}.hdf5"
    if not path.is_file():
        collect(
            CollectConfig(
                env="Lift",
                n=n,
                out=str(path),
                cameras=list(cfg.cameras),
                image_size=cfg.image_size,
                workers=2 if cfg.cameras else 1,
            )
        )
    return path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=100)
    parser.add_argument("--presets", nargs="+", default=["small", "base"])
    parser.add_argument("--obs", nargs="+", default=["state", "rgb"], choices=sorted(OBS))
    parser.add_argument("--trunks", nargs="+", default=["resnet18", "conv"], choices=CAMERA_TRUNKS)
    parser.add_argument(
        "--keypoints",
        nargs="+",
        default=["none"],
        type=lambda v: None if v == "none" else int(v),
        help="camera tokens: none (the feature map's positions) or K keypoints per camera",
    )
    parser.add_argument("--precisions", nargs="+", default=list(PRECISIONS), choices=PRECISIONS)
    parser.add_argument("--out", type=Path, default=ROOT / "docs" / "results" / "train_throughput")
    args = parser.parse_args()
    header = (
        f"{machine()}; torch {torch.__version__}, {torch.get_num_threads()} threads; batch "
        f"{TrainConfig().batch_size}; {args.steps} timed steps after 10 warm-up"
    )
    print(header + "\n")
    print(
        "| preset | obs | trunk | camera tokens | precision | params | steps/s | samples/s "
        "| s per 1000 steps |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    rows = []
    for obs in args.obs:
        cfg = OBS[obs]
        state = PROPRIO + (["object-state"] if cfg.object_state else [])
        cameras = [camera_name(c) for c in cfg.cameras]
        settings = [
            (n, t, k)
            for n in args.presets
            for t in (args.trunks if cameras else ["-"])
            for k in (args.keypoints if cameras else [None])
        ]
        for name, trunk, keypoints in settings:
            tokens = (
                "-" if not cameras else "map" if keypoints is None else f"{keypoints} keypoints"
            )
            camera = (
                {"image_crop": cfg.crop, "camera_trunk": trunk, "camera_keypoints": keypoints}
                if cameras
                else {}
            )
            model = preset(name, **camera)
            windows = load_windows(
                demos(obs), model.horizon, "train", [*state, *cameras, ANCHOR_NAME]
            )
            spec = PolicySpec.from_data(model, windows, state, cameras)
            for precision in args.precisions:
                torch.manual_seed(0)
                config = TrainConfig(precision=precision)
                trainer = Trainer(
                    spec,
                    config,
                    make_replay_buffer(windows, config.batch_size),
                    None,
                    ROOT / "outputs" / "throughput" / "unused.pt",
                )
                fit_normalization(trainer.policy, windows)
                trainer.policy.train()
                losses = [trainer.train_step()[1].item() for _ in range(10)]
                start = time.perf_counter()
                losses += [trainer.train_step()[1].item() for _ in range(args.steps)]
                rate = args.steps / (time.perf_counter() - start)
                n_params = sum(p.numel() for p in trainer.policy.parameters())
                rows.append(
                    {
                        "preset": name,
                        "obs": obs,
                        "trunk": trunk,
                        "camera_tokens": tokens,
                        "precision": precision,
                        "params": n_params,
                        "steps_per_s": rate,
                        "losses": losses,
                    }
                )
                print(
                    f"| {name} | {obs} | {trunk} | {tokens} | {precision} | {n_params / 1e6:.1f} M | "
                    f"{rate:.2f} | {rate * config.batch_size:.0f} | {1000 / rate:.0f} |",
                    flush=True,
                )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.with_suffix(".json").write_text(
        json.dumps({"machine": header, "rows": rows}, indent=2) + "\n"
    )
    save_curves(rows, args.out.with_suffix(".png"))
    print(f"\nwrote {args.out.with_suffix('.json')} and .png")


def save_curves(rows: list[dict], path: Path) -> None:
    """The training loss per step of each run: fp32 and bf16 of one setting on one panel."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    setting_of = lambda r: (r["preset"], r["obs"], r["trunk"], r.get("camera_tokens", "-"))  # noqa: E731
    settings = sorted({setting_of(r) for r in rows})
    fig, axes = plt.subplots(1, len(settings), figsize=(4 * len(settings), 3), squeeze=False)
    for ax, setting in zip(axes[0], settings, strict=True):
        for row in rows:
            if setting_of(row) == setting:
                ax.plot(row["losses"], label=row["precision"], alpha=0.8)
        ax.set_title(", ".join(part for part in setting if part != "-"))
        ax.set_xlabel("step")
        ax.set_yscale("log")
        ax.legend()
    axes[0][0].set_ylabel("training loss")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    main()
