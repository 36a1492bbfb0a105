"""What exporting Diffusion Policy's acting chain costs: per chain (DDPM-100, DDIM-10), the seconds to
trace one denoising step and to export the whole assembled chain, the graph's nodes and size,
onnxruntime's session creation at its basic and full optimisation levels, and parity with eager.

    python benchmarks/diffusion_export.py                  # the small preset; --preset paper
    python benchmarks/diffusion_export.py --out /tmp/dp_export.json

Random weights, Lift's state keys and the anchor over two observed steps, one torch thread and
one onnxruntime thread (so that a run beside another job measures its own core).
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import onnx
import onnxruntime as ort
import torch

from rcp_modules.baselines.diffusion import DiffusionPolicy
from rcp_modules.benchmarking import machine
from rcp_modules.deploy.benchmark_models import ACTION_DIM, state_dp
from rcp_modules.deploy.diffusion_export import DenoisingChain, chain_errors, export_chain
from rcp_modules.deploy.onnx_export import export_graph, random_observations
from rcp_modules.deploy.onnx_policy import OnnxPolicy

CHAINS = {"DP-100": ("ddpm", None), "DP-10": ("ddim", 10)}
LEVELS = {
    "basic": ort.GraphOptimizationLevel.ORT_ENABLE_BASIC,
    "all": ort.GraphOptimizationLevel.ORT_ENABLE_ALL,
}


def policy_for(preset: str, sampler: str, steps: int | None) -> DiffusionPolicy:
    return state_dp(16, preset, sampler=sampler, inference_steps=steps)


def step_trace_s(chain: DenoisingChain, folder: Path) -> float:
    """Seconds to trace and export one denoising step: what each step would cost if the
    unrolled chain were traced whole."""
    policy = chain.policy
    x = torch.randn(2, policy.config.horizon, ACTION_DIM)
    with torch.no_grad():
        cond = chain.start(*random_observations(policy, 2))
    t, coefficients, _ = chain.steps()[0]
    example = [x, cond, torch.tensor(t), coefficients, torch.randn_like(x)]
    start = time.perf_counter()
    export_graph(chain.step, example, folder / "step.onnx", ["x", "cond", "t", "c", "f"], "y",
                 static_inputs=(2, 3))  # fmt: skip
    return time.perf_counter() - start


def session_s(path: Path, level) -> float:
    options = ort.SessionOptions()
    options.graph_optimization_level = level
    options.intra_op_num_threads = 1
    start = time.perf_counter()
    ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
    return time.perf_counter() - start


def measure(preset: str, name: str, folder: Path) -> dict:
    sampler, steps = CHAINS[name]
    policy = policy_for(preset, sampler, steps)
    chain = DenoisingChain(policy)
    start = time.perf_counter()
    path = export_chain(policy, folder / f"{name}.onnx")
    export_s = time.perf_counter() - start
    model = onnx.load(path)
    observations = random_observations(policy, 4, torch.Generator().manual_seed(0))
    runtime = OnnxPolicy(path, threads=1)
    return {
        "chain": name,
        "steps": len(chain.timesteps),
        "one_step_trace_s": step_trace_s(chain, folder),
        "export_s": export_s,
        "nodes": len(model.graph.node),
        "mb": path.stat().st_size / 2**20,
        **{f"session_{level}_s": session_s(path, value) for level, value in LEVELS.items()},
        "max_abs_err_batch1": float(chain_errors(chain, runtime.run, observations, 1).max()),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="small", choices=["small", "paper"])
    parser.add_argument("--out", type=Path, default=None, help="also write the record here")
    args = parser.parse_args()
    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory() as tmp:
        rows = [measure(args.preset, name, Path(tmp)) for name in CHAINS]
    record = {"machine": machine(), "torch": torch.__version__, "onnxruntime": ort.__version__,
              "preset": args.preset, "rows": rows}  # fmt: skip
    print(f"{record['machine']}; Diffusion Policy {args.preset}, one thread")
    print("| chain | steps | one step traced (s) | chain exported (s) | nodes | MB | "
          "session basic (s) | session all (s) | max abs err |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['chain']} | {r['steps']} | {r['one_step_trace_s']:.1f} | {r['export_s']:.1f} | "
              f"{r['nodes']} | {r['mb']:.1f} | {r['session_basic_s']:.1f} | "
              f"{r['session_all_s']:.1f} | {r['max_abs_err_batch1']:.1e} |")  # fmt: skip
    if args.out:
        args.out.write_text(json.dumps(record, indent=2))


if __name__ == "__main__":
    main()
