"""The GPU check: RCP trained on CUDA, CUDA against CPU, and the paper's Table B.2 latencies in
torch eager on CUDA (RCP base, ACT and Diffusion Policy at H = 4, 16, 64, batch 1, each also
replayed as a CUDA graph), written as one JSON record.

    python scripts/prepare_gpu_check.py        # here: wheels and the Lift windows in .gpu_check/
    python benchmarks/gpu_check.py --out DIR   # on the GPU machine (docs/export.md "On a GPU")
    python benchmarks/gpu_check.py --device cpu --quick --out /tmp/gpu_check   # a dry run here

It needs PyTorch, h5py, numpy and tqdm, and the wheels ``prepare_gpu_check.py`` downloads
(tensordict, torchrl and theirs), not robosuite, hydra or onnxruntime: the GPU machine has PyTorch
and no network. The record is rewritten after every stage, so a run cut short keeps what it
measured. Every matrix product runs in fp32 (TF32 off), as on the CPU.
"""

from __future__ import annotations

import argparse
import copy
import json
import platform
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # the GPU machine runs it from a copy of the repo, not installed
    sys.path.insert(0, str(ROOT))

import torch  # noqa: E402
from tensordict import TensorDict  # noqa: E402

from rcp_modules.benchmarking import TIMING_PROTOCOL, interleaved_median_ms, machine  # noqa: E402
from rcp_modules.data.buffer import make_replay_buffer  # noqa: E402
from rcp_modules.deploy.benchmark_models import (  # noqa: E402
    ACTION_DIM,
    DEPTHS,
    STATE_DIM,
    act_chunk,
    state_dp,
    state_rcp,
)
from rcp_modules.deploy.onnx_export import random_observations  # noqa: E402
from rcp_modules.files import write_atomic  # noqa: E402
from rcp_modules.policy.presets import RCPConfig  # noqa: E402
from rcp_modules.train.spec import PolicySpec, fit_normalization  # noqa: E402
from rcp_modules.train.trainer import TrainConfig, Trainer  # noqa: E402

WINDOWS = ROOT / ".gpu_check" / "lift_windows.pt"
CHAINS = {"DP-100": ("ddpm", None), "DP-10": ("ddim", 10)}  # row -> sampler, inference steps
SIZES = {"paper": ("base", "paper", "paper"), "small": ("small", "small", "small")}
GOALS = {"ACT": 3.0, "DP-100": 30.0}  # RCP's speed-up per chunk in torch eager on a GPU (paper)
PARITY_TOLERANCE = 1e-4
Runner = Callable[[], object]


def load_windows_file(path: Path) -> tuple[TensorDict, TensorDict, dict[str, Any]]:
    """The train and validation windows and their facts, as ``prepare_gpu_check.py`` saved them."""
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no windows file; run python scripts/prepare_gpu_check.py")
    saved = torch.load(path, weights_only=True)
    train, valid = (
        TensorDict(saved[s], batch_size=[saved["sizes"][s]]) for s in ("train", "valid")
    )
    return train, valid, saved["meta"]


def train_check(
    windows: Path, device: torch.device, steps: int, work_dir: Path
) -> tuple[dict[str, Any], torch.nn.Module]:
    """Train RCP (the recipe's Lift model) for ``steps`` on ``device``; the loss curve's ends."""
    train, valid, meta = load_windows_file(windows)
    spec = PolicySpec.from_data(RCPConfig(**meta["model"]), train, meta["state"], [])
    config = TrainConfig(
        steps=steps, batch_size=64, warmup_steps=max(1, steps // 10), val_every=steps,
        ckpt_every=steps, log_every=1, device=str(device),
    )  # fmt: skip
    by_step: dict[int, float] = {}
    valid_l1: dict[str, float] = {}

    def log(name: str, value: float, step: int) -> None:
        if name.startswith("train/loss_"):  # the step's total, as the trainer's total_loss sums
            by_step[step] = by_step.get(step, 0.0) + value
        elif name.startswith("valid/"):
            valid_l1[name] = value

    buffers = (make_replay_buffer(train, 64), make_replay_buffer(valid, 64))
    trainer = Trainer(spec, config, *buffers, work_dir / "checkpoint.pt", log=log)
    fit_normalization(trainer.policy, train)
    start = time.perf_counter()
    trainer.fit(progress=True)
    wall = time.perf_counter() - start
    losses = [by_step[step] for step in sorted(by_step)]
    window = max(1, len(losses) // 10)
    first, last = (sum(part) / len(part) for part in (losses[:window], losses[-window:]))
    record = {
        "steps": steps,
        "batch_size": 64,
        "windows": {"train": len(train), "valid": len(valid), "source": meta["source"]},
        "model": meta["model"],
        "loss_first": first,
        "loss_last": last,
        "loss_fell": last < first,
        "averaged_over_steps": window,
        "validation": valid_l1,
        "wall_s": wall,
        "steps_per_s": steps / wall,
    }
    return record, trainer.policy.eval()


def parity_check(policy: torch.nn.Module, n: int = 64) -> dict[str, Any]:
    """The trained policy's chunks on ``policy``'s device against a CPU copy, ``n`` observations."""
    device = next(policy.parameters()).device
    on_cpu = copy.deepcopy(policy).cpu().eval()
    inputs = random_observations(on_cpu, n, torch.Generator().manual_seed(0))
    with torch.inference_mode():
        expected = on_cpu(*inputs)  # [n, H, A]
        got = policy(*(x.to(device) for x in inputs)).cpu()
    error = float((got - expected).abs().max())
    return {
        "device": str(device),
        "observations": n,
        "max_abs_err": error,
        "tolerance": PARITY_TOLERANCE,
        "units": "raw action",
        "passed": error <= PARITY_TOLERANCE,
    }


def synchronized(run: Runner, device: torch.device) -> Runner:
    """``run`` that returns once the device has finished it."""
    if device.type != "cuda":
        return run
    return lambda: (run(), torch.cuda.synchronize())


def cuda_graph(run: Runner) -> Runner:
    """``run`` captured once as a CUDA graph (after warm-up on a side stream), then replayed."""
    stream = torch.cuda.Stream()
    stream.wait_stream(torch.cuda.current_stream())
    with torch.inference_mode():
        with torch.cuda.stream(stream):
            for _ in range(3):
                run()
        torch.cuda.current_stream().wait_stream(stream)
        graph = torch.cuda.CUDAGraph()
        with torch.cuda.graph(graph):
            run()
    torch.cuda.synchronize()
    return lambda: (graph.replay(), torch.cuda.synchronize())


def models(horizon: int, size: str, device: torch.device) -> dict[str, tuple[Runner, int]]:
    """The Table B.2 models at ``horizon`` on ``device``: row name -> (one chunk, parameters)."""
    rcp_size, act_size, dp_size = SIZES[size]
    rcp = state_rcp(DEPTHS[horizon], rcp_size)
    rcp_inputs = [x.to(device) for x in random_observations(rcp, 1)]  # around its statistics
    rcp.to(device)
    act = act_chunk(horizon, act_size).to(device)
    act_input = torch.randn(1, STATE_DIM, device=device)
    dp = state_dp(horizon, dp_size)
    dp_inputs = [x.to(device) for x in random_observations(dp, 1)]
    dp.to(device)
    with torch.inference_mode():
        dp_observation, _ = dp.flat_observation(*dp_inputs)  # [1, obs_dim]
    out = {
        f"RCP {rcp_size}": (lambda: rcp(*rcp_inputs), _parameters(rcp)),
        "ACT" if act_size == "paper" else "ACT small": (lambda: act(act_input), _parameters(act)),
    }
    for chain, (sampler, steps) in CHAINS.items():
        noise = torch.randn(1, horizon, ACTION_DIM, device=device)

        def run(s: str = sampler, n: int | None = steps, z: torch.Tensor = noise) -> object:
            return dp.sample(dp_observation, z, s, n)

        out[chain if dp_size == "paper" else f"{chain} small"] = (run, _parameters(dp))
    return out


def _parameters(module: torch.nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


def latency(
    horizons: list[int],
    size: str,
    device: torch.device,
    calls: int,
    warmup: int,
    graphs: bool,
    on_rows: Callable[[dict[str, Any]], None],
) -> dict[str, Any]:
    """Median ms per chunk of every model, per horizon in one interleaved run in eager, then in
    one of the CUDA graphs that captured (``graphs``), with RCP's speed-up over each other
    model. ``on_rows`` gets the result so far after each run: a failed capture can leave the
    device unusable, so eager's rows are kept first."""
    result: dict[str, Any] = {"rows": [], "capture_errors": [], "speedups": []}
    for horizon in horizons:
        built = models(horizon, size, device)
        params = {name: n for name, (_, n) in built.items()}
        runs = [("eager", {name: synchronized(run, device) for name, (run, _) in built.items()})]
        if graphs:
            captured = {}
            for name, (run, _) in built.items():
                try:
                    captured[name] = cuda_graph(run)
                except Exception as error:  # e.g. a host-to-device copy inside the forward
                    result["capture_errors"].append(
                        {
                            "model": name,
                            "H": horizon,
                            "error": f"{type(error).__name__}: {error}"[:500],
                        }
                    )
            runs.append(("cuda graph", captured))
        for mode, runners in runs:
            if not runners:
                continue
            timed = interleaved_median_ms(runners, calls=calls, warmup=warmup, progress=True)
            for name, t in timed.items():
                row = {"model": name, "mode": mode, "H": horizon, "params": params[name], **t}
                result["rows"].append(row)
            result["speedups"] = speedups(result["rows"])
            on_rows(result)
    return result


def speedups(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """RCP's speed-up per chunk over each other model, per horizon and mode, and the goals'."""
    out = []
    by_key = {(r["model"], r["mode"], r["H"]): r["median_ms"] for r in rows}
    for (model, mode, horizon), rcp_ms in by_key.items():
        if not model.startswith("RCP"):
            continue
        for (other, other_mode, other_h), ms in by_key.items():
            if other.startswith("RCP") or (other_mode, other_h) != (mode, horizon):
                continue
            goal = GOALS.get(other) if mode == "eager" else None
            ratio = ms / rcp_ms
            entry = {"rcp": model, "over": other, "mode": mode, "H": horizon, "speedup": ratio}
            if goal is not None:
                entry.update(goal=goal, holds=ratio >= goal)
            out.append(entry)
    return out


def device_facts(device: torch.device) -> dict[str, Any]:
    facts: dict[str, Any] = {
        "device": str(device),
        "torch": torch.__version__,
        "python": platform.python_version(),
        "cpu": machine(),
    }
    if device.type == "cuda":
        props = torch.cuda.get_device_properties(device)
        facts.update(
            gpu=props.name,
            capability=f"{props.major}.{props.minor}",
            memory_gib=round(props.total_memory / 2**30, 1),
            multiprocessors=props.multi_processor_count,
            cuda=torch.version.cuda,
        )
    return facts


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, required=True, help="folder for gpu_check.json")
    parser.add_argument("--device", default="cuda", help="cuda (the check) or cpu (a dry run)")
    parser.add_argument("--quick", action="store_true", help="a dry run: small sizes, H=4")
    parser.add_argument("--windows", type=Path, default=WINDOWS)
    parser.add_argument("--steps", type=int, default=None, help="training steps (default 300)")
    parser.add_argument("--calls", type=int, default=None, help="timed calls per model (40)")
    parser.add_argument("--no-cuda-graphs", action="store_true")
    args = parser.parse_args()
    device = torch.device(args.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        parser.error("--device cuda: torch sees no CUDA device (a dry run: --device cpu --quick)")
    torch.backends.cuda.matmul.allow_tf32 = False
    torch.backends.cudnn.allow_tf32 = False
    steps = args.steps or (20 if args.quick else 300)
    calls, warmup = (args.calls or 2, 1) if args.quick else (args.calls or 40, 4)
    horizons, size = ([4], "small") if args.quick else ([4, 16, 64], "paper")
    graphs = device.type == "cuda" and not args.no_cuda_graphs
    args.out.mkdir(parents=True, exist_ok=True)
    path, start = args.out / "gpu_check.json", time.perf_counter()
    record: dict[str, Any] = {"check": "benchmarks/gpu_check.py", **device_facts(device)}
    record["command"] = " ".join(["python", *sys.argv])

    def save(stage: str) -> None:
        record.update(finished=stage, wall_s=time.perf_counter() - start)
        write_atomic(path, json.dumps(record, indent=2) + "\n")
        print(f"{stage}: {path} ({record['wall_s']:.0f} s)", flush=True)

    save("started")
    torch.manual_seed(0)
    with tempfile.TemporaryDirectory() as work:
        record["train"], policy = train_check(args.windows, device, steps, Path(work))
    save("train")
    record["parity"] = parity_check(policy)
    save("parity")
    method = (
        f"{TIMING_PROTOCOL}; batch 1, torch eager under inference_mode, each call followed by a "
        "device synchronisation; fp32 (TF32 off); random weights"
    )

    def timed_so_far(result: dict[str, Any]) -> None:
        record["latency"] = {"method": method, "sizes": size, **result}
        save("latency (part)")

    timed_so_far(latency(horizons, size, device, calls, warmup, graphs, timed_so_far))
    save("latency")
    holds = [s["holds"] for s in record["latency"]["speedups"] if "holds" in s]
    print(
        f"train: loss {record['train']['loss_first']:.3f} -> {record['train']['loss_last']:.3f}; "
        f"CUDA vs CPU max abs err {record['parity']['max_abs_err']:.2e}; "
        f"speed-up goals held {sum(holds)}/{len(holds)}"
    )


if __name__ == "__main__":
    main()
