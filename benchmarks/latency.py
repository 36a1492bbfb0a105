"""Latency per action chunk at batch 1: RCP (torch eager, onnxruntime) against TorchRL's ACT and
Diffusion policies, the paper's Table B.2 protocol on this CPU.

    python benchmarks/latency.py                 # writes docs/results/latency.{json,md,png}
    python benchmarks/latency.py --quick         # H=16 only, fewer calls (a smoke run)

Random weights, dummy observations in the Lift layout (state: end-effector pose, gripper, object
state and the anchor; camera: one 224x224 image plus proprioception), batch 1, 50 warm-up and
200 timed calls per model, median, every model in interleaved blocks (a pause before each
block) so that machine drift hits all alike.

- RCP base (k=4), L=1/2/3 for H=4/16/64: eager, and onnxruntime on its export.
- TorchRL ``ACTModel`` at the paper's ACT size (hidden 512, 8 heads, 4 encoder / 7 decoder
  layers, FFN 3200), chunk H, inference path (no CVAE encoder). It takes one flat vector: for
  the camera variant, the same ResNet-18 trunk with global average pooling, timed with it.
- TorchRL ``DiffusionActor``, 100 DDPM steps, denoising the flattened chunk with an MLP
  (3 hidden layers of 2048, about RCP base's size without the ResNet); same camera features.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch
from tensordict import TensorDict
from torch import nn

from rcp_modules.benchmarking import (
    LIFT_PROPRIO,
    LIFT_STATE,
    TIMING_PROTOCOL,
    count_flops,
    interleaved_median_ms,
    machine,
    sgemm_peak_gflops,
)
from rcp_modules.deploy.onnx_export import export_onnx, random_observations
from rcp_modules.deploy.onnx_policy import OnnxPolicy
from rcp_modules.deploy.profiling import onnx_op_profile
from rcp_modules.keys import camera_key, observation_key
from rcp_modules.policy.cascade import RecursiveCascadePolicy
from rcp_modules.policy.encoders import resnet18_trunk
from rcp_modules.policy.presets import preset

ROOT = Path(__file__).resolve().parents[1]
ACTION_DIM = 8
IMAGE = (224, 224)
DEPTHS = {4: 1, 16: 2, 64: 3}
FLOPS_NOTE = (
    "GFLOP/s counts matrix products, attention and convolutions as `torch.utils.flop_counter` "
    "does (direct-convolution FLOPs): onnxruntime's convolution kernels do fewer operations, so "
    "camera rows can show more than 100% of the sgemm peak. ACT and Diffusion rows have no "
    "FLOP count."
)


def params(*modules: nn.Module) -> int:
    return sum(p.numel() for m in modules for p in m.parameters())


class ImageFeatures(nn.Module):
    """uint8 ``[B, 3, H, W]`` to ResNet-18 features ``[B, 512]`` (trunk + global average pool)."""

    def __init__(self) -> None:
        super().__init__()
        self.trunk = resnet18_trunk()

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        return self.trunk(image.float() / 255.0).mean(dim=(-2, -1))


def flat_observation(camera: bool):
    """A flat observation vector (and the feature module that makes it) for ACT and Diffusion."""
    if not camera:
        dim = ACTION_DIM + sum(LIFT_STATE.values())  # the anchor plus every state entry
        obs = torch.randn(1, dim)
        return dim, (lambda: obs), None
    features = ImageFeatures().eval()
    proprio = torch.randn(1, ACTION_DIM + sum(LIFT_STATE[k] for k in LIFT_PROPRIO))
    image = torch.randint(0, 256, (1, 3, *IMAGE), dtype=torch.uint8)
    return proprio.shape[-1] + 512, lambda: torch.cat([proprio, features(image)], -1), features


def rcp_policy(depth: int, camera: bool) -> RecursiveCascadePolicy:
    names = LIFT_PROPRIO if camera else tuple(LIFT_STATE)
    state = {observation_key(n): LIFT_STATE[n] for n in names}
    cameras = {camera_key("agentview"): IMAGE} if camera else {}
    return RecursiveCascadePolicy(preset("base", depth=depth), ACTION_DIM, state, cameras).eval()


def build(horizon: int, camera: bool, out_dir: Path) -> tuple[dict, dict]:
    """Runners and their facts (params, FLOPs, ONNX path) for one horizon and observation."""
    from torchrl.modules import DiffusionActor
    from torchrl.modules.models import ACTModel

    obs_name = "camera" if camera else "state"
    runners, facts = {}, {}
    policy = rcp_policy(DEPTHS[horizon], camera)
    inputs = random_observations(policy, 1)
    path = export_onnx(
        policy, out_dir / f"latency_rcp_base_{obs_name}_h{horizon}.onnx", DEPTHS[horizon]
    )
    runtime = OnnxPolicy(path)
    arrays = [x.numpy() for x in inputs]
    flops = count_flops(lambda: policy(*inputs))
    for backend, run in (
        ("torch eager", lambda: policy(*inputs)),
        ("onnxruntime", lambda: runtime.run(*arrays)),
    ):
        key = f"RCP base | {backend} | {obs_name} | {horizon}"
        runners[key] = run
        facts[key] = {"params": params(policy), "flops": flops, "onnx": str(path)}

    obs_dim, observation, features = flat_observation(camera)
    extra = (features,) if features is not None else ()
    act = ACTModel(
        obs_dim,
        ACTION_DIM,
        horizon,
        hidden_dim=512,
        nheads=8,
        num_encoder_layers=4,
        num_decoder_layers=7,
        dim_feedforward=3200,
    ).eval()
    key = f"ACT | torch eager | {obs_name} | {horizon}"
    runners[key] = lambda: act(observation())
    facts[key] = {"params": params(act, *extra)}

    chunk = horizon * ACTION_DIM
    width = 2048
    denoiser = nn.Sequential(
        nn.Linear(chunk + obs_dim + 1, width),
        nn.SiLU(),
        nn.Linear(width, width),
        nn.SiLU(),
        nn.Linear(width, width),
        nn.SiLU(),
        nn.Linear(width, chunk),
    )
    diffusion = DiffusionActor(action_dim=chunk, score_network=denoiser, num_steps=100).eval()
    key = f"Diffusion (100 steps) | torch eager | {obs_name} | {horizon}"
    runners[key] = lambda: diffusion(TensorDict({"observation": observation()}, batch_size=[1]))
    facts[key] = {"params": params(diffusion, *extra)}
    return runners, facts


def goals(rows: dict, peak: float) -> list[tuple[str, float, bool]]:
    def ms(model: str, backend: str, obs: str, h: int) -> float:
        return rows[f"{model} | {backend} | {obs} | {h}"]["median_ms"]

    rcp = lambda obs, h: ms("RCP base", "onnxruntime", obs, h)  # noqa: E731
    out = []
    if ("RCP base | onnxruntime | state | 16") in rows:
        out.append(("RCP state H=16 <= 3 ms", rcp("state", 16), rcp("state", 16) <= 3))
        act16 = ms("ACT", "torch eager", "state", 16) / rcp("state", 16)
        out.append(("RCP >= 2x faster than ACT at H=16 (state)", act16, act16 >= 2))
        diff16 = ms("Diffusion (100 steps)", "torch eager", "state", 16) / rcp("state", 16)
        out.append(("RCP >= 30x faster than Diffusion at H=16 (state)", diff16, diff16 >= 30))
    if ("RCP base | onnxruntime | state | 4") in rows:
        act4 = ms("ACT", "torch eager", "state", 4) / rcp("state", 4)
        out.append(("RCP >= 2x faster than ACT at H=4 (state)", act4, act4 >= 2))
    if ("RCP base | onnxruntime | state | 64") in rows:
        out.append(("RCP state H=64 <= 10 ms", rcp("state", 64), rcp("state", 64) <= 10))
        share = rows["RCP base | onnxruntime | state | 64"]["gflops"] / peak
        out.append(("RCP state H=64 >= 25% of the sgemm peak", share, share >= 0.25))
    if ("RCP base | onnxruntime | camera | 16") in rows:
        out.append(("RCP camera H=16 <= 15 ms", rcp("camera", 16), rcp("camera", 16) <= 15))
    return out


def plot(rows: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4), sharey=True)
    for ax, obs in zip(axes, ("state", "camera"), strict=True):
        series = {}
        for key, row in rows.items():
            model, backend, row_obs, h = key.split(" | ")
            if row_obs == obs:
                series.setdefault(f"{model} ({backend})", []).append((int(h), row["median_ms"]))
        for label, points in sorted(series.items()):
            ax.plot(*zip(*sorted(points), strict=True), marker="o", label=label)
        ax.set_xscale("log", base=4)
        ax.set_yscale("log")
        ax.set_xlabel("chunk length H")
        ax.set_title(f"{obs} observations, batch 1")
        ax.grid(alpha=0.3, which="both")
    axes[0].set_ylabel("ms per chunk (median)")
    axes[1].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="H=16, 40 timed calls (smoke run)")
    parser.add_argument("--out-dir", type=Path, default=ROOT / "docs" / "results")
    args = parser.parse_args()
    horizons = [16] if args.quick else [4, 16, 64]
    calls, warmup = (40, 5) if args.quick else (200, 13)  # warm-up per block; 4 blocks
    onnx_dir = ROOT / "outputs" / "onnx"
    runners, facts = {}, {}
    for camera in (False, True):
        for horizon in horizons:
            r, f = build(horizon, camera, onnx_dir)
            runners.update(r)
            facts.update(f)
    peak = sgemm_peak_gflops()
    timed = interleaved_median_ms(runners, calls=calls, warmup=warmup)
    rows = {}
    for key, t in timed.items():
        h = int(key.split(" | ")[-1])
        row = {**facts[key], **t}
        row["ms_per_action"] = t["median_ms"] / h
        row["hz_per_chunk"] = 1e3 / t["median_ms"]
        if "flops" in row:
            row["gflops"] = row["flops"] / (t["median_ms"] * 1e-3) / 1e9
        rows[key] = row
    results = {
        "machine": machine(),
        "torch": torch.__version__,
        "threads": torch.get_num_threads(),
        "sgemm_peak_gflops": peak,
        "protocol": f"batch 1, random weights, dummy observations; {TIMING_PROTOCOL}",
        "rows": rows,
        "goals": [{"goal": g, "measured": m, "holds": ok} for g, m, ok in goals(rows, peak)],
    }
    missed = any(not g["holds"] for g in results["goals"] if "RCP state" in g["goal"])
    profile_key = "RCP base | onnxruntime | state | 16"
    if missed and profile_key in rows:
        results["profile_h16"] = [
            {"op": op, "nodes": n, "share": share}
            for op, n, share in onnx_op_profile(rows[profile_key]["onnx"])[:8]
        ]
    args.out_dir.mkdir(parents=True, exist_ok=True)
    (args.out_dir / "latency.json").write_text(json.dumps(results, indent=2))
    plot(rows, args.out_dir / "latency.png")
    lines = [
        "# Latency per chunk (`python benchmarks/latency.py`)",
        "",
        f"{results['machine']}; torch {results['torch']}, {results['threads']} threads (onnxruntime "
        f"the same); {results['protocol']}; {calls} timed and {warmup * 4} warm-up calls per model. "
        f"fp32 sgemm peak (2048x2048 `torch.mm`): {peak:.0f} GFLOP/s.",
        "",
        "| model | runtime | obs | H | ms / chunk | ms / action | Hz / chunk | params | GFLOP/s (share of peak) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for key, row in rows.items():
        model, backend, obs, h = key.split(" | ")
        rate = f"{row['gflops']:.0f} ({row['gflops'] / peak:.0%})" if "gflops" in row else ""
        lines.append(
            f"| {model} | {backend} | {obs} | {h} | {row['median_ms']:.2f} | "
            f"{row['ms_per_action']:.3f} | {row['hz_per_chunk']:.0f} | {row['params'] / 1e6:.1f} M | {rate} |"
        )
    lines += ["", FLOPS_NOTE]
    lines += ["", "| goal | measured | holds |", "|---|---|---|"]
    for g in results["goals"]:
        value = f"{g['measured']:.1%}" if "peak" in g["goal"] else f"{g['measured']:.2f}"
        lines.append(f"| {g['goal']} | {value} | {'yes' if g['holds'] else 'no'} |")
    if "profile_h16" in results:
        lines += [
            "",
            "Where RCP's H=16 onnxruntime time goes (onnxruntime profiler, kernel time):",
            "",
        ]
        lines += ["| operator | nodes | share |", "|---|---|---|"]
        lines += [
            f"| {p['op']} | {p['nodes']} | {p['share']:.0%} |" for p in results["profile_h16"]
        ]
    lines += ["", "![latency](latency.png)", ""]
    (args.out_dir / "latency.md").write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
