"""Success of a trained policy on the same evaluation seeds with PyTorch and with ONNX Runtime
(fp32, and int8 with ``--backends torch onnx onnx-int8 onnx-int8-channel``).

    python benchmarks/onnx_success.py outputs/results/lift_state_small [more run dirs ...] \
        [--data outputs/demos/Lift_100_state_seed0.hdf5 ...] [--backends torch onnx onnx-int8]

For each run directory (a finished ``recipes/bc_rcp.py`` run), evaluates its checkpoint once per
backend through the recipe (``resume=`` the finished run, so no training step is taken):
``eval.backend=torch``, ``eval.backend=onnx``, and ``eval.backend=onnx eval.quantize=int8``
(``int8_channel`` for ``onnx-int8-channel``),
with the run's own evaluation settings and seeds (an evaluation newer than the checkpoint is
reused; ``--rerun`` runs it again). Prints successes, per-seed disagreements
(each backend against the first, int8 also against fp32) and wall time; each results.json
lands in ``<run>/eval_<backend>``.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import torch

from rcp_modules.benchmarking import markdown_table

ROOT = Path(__file__).resolve().parents[1]
BACKENDS = {
    "torch": ["eval.backend=torch"],
    "onnx": ["eval.backend=onnx"],
    "onnx-int8": ["eval.backend=onnx", "eval.quantize=int8"],
    "onnx-int8-channel": ["eval.backend=onnx", "eval.quantize=int8_channel"],
}
LABELS = {
    "torch": "torch",
    "onnx": "onnxruntime",
    "onnx-int8": "onnxruntime int8",
    "onnx-int8-channel": "onnxruntime int8 per channel",
}


def evaluate(run: Path, backend: str, data: Path | None, rerun: bool = False) -> dict:
    """The run's evaluation with ``backend``: reused from ``<run>/eval_<backend>`` when that is
    newer than the checkpoint (unless ``rerun``), else run through the recipe."""
    out = run / f"eval_{backend.replace('-', '_')}"
    finished = out / "results.json"
    checkpoint = run / "checkpoint.pt"
    if not rerun and finished.is_file() and finished.stat().st_mtime > checkpoint.stat().st_mtime:
        print(f"{run}: {LABELS[backend]} reused from {finished}")
        return json.loads(finished.read_text())
    config = torch.load(checkpoint, weights_only=True)["config"]
    command = [
        sys.executable,
        str(ROOT / "recipes" / "bc_rcp.py"),
        f"env={config['env']['name']}",
        f"obs={config['obs']['name']}",
        f"model={config['model']['preset']}",
        f"train.steps={config['train']['steps']}",
        f"resume={run / 'checkpoint.pt'}",
        *BACKENDS[backend],
        "progress=false",
        f"hydra.run.dir={out}",
    ]
    command += [f"+model.overrides.{k}={v}" for k, v in config["model"]["overrides"].items()]
    if data is not None:
        command.append(f"data.path={data}")
    subprocess.run(command, check=True)
    return json.loads((out / "results.json").read_text())


def quantized(backends: list[str]) -> list[str]:
    """The int8 backends among ``backends``."""
    return [b for b in backends if b.startswith("onnx-int8")]


def differing_seeds(a: dict, b: dict) -> list[int]:
    """Seeds whose outcome differs between two evaluations of the same seeds."""
    if a["episodes"]["seeds"] != b["episodes"]["seeds"]:
        raise ValueError("the evaluations ran different seeds")
    pairs = zip(a["episodes"]["success"], b["episodes"]["success"], strict=True)
    return [s for s, (x, y) in zip(a["episodes"]["seeds"], pairs, strict=True) if x != y]


def row(results: dict[str, dict]) -> list[object]:
    """One table row: successes per backend, seeds that differ, wall times, parity."""
    backends = list(results)
    first = results[backends[0]]
    cells: list[object] = [first["env"], first["obs"]]
    cells += [f"{sum(r['episodes']['success'])}/{r['n_episodes']}" for r in results.values()]
    cells += [len(differing_seeds(first, results[b])) for b in backends[1:]]
    if "onnx" in results:
        cells += [len(differing_seeds(results["onnx"], results[b])) for b in quantized(backends)]
    cells += [f"{r['eval_wall_s']:.0f}" for r in results.values()]
    cells += [f"{r['onnx']['max_abs_err']:.1e}" for r in results.values() if "onnx" in r]
    return cells


def columns(backends: list[str]) -> list[str]:
    names = ["task", "obs", *(LABELS[b] for b in backends)]
    names += [f"seeds that differ, {LABELS[b]} vs {LABELS[backends[0]]}" for b in backends[1:]]
    if "onnx" in backends:
        names += [f"seeds that differ, {LABELS[b]} vs fp32" for b in quantized(backends)]
    names += [f"{LABELS[b]} eval s" for b in backends]
    names += [f"max abs err {LABELS[b]}" for b in backends if b != "torch"]
    return names


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", type=Path, nargs="+")
    parser.add_argument(
        "--data", type=Path, nargs="*", help="demo file per run (default: the run's)"
    )
    parser.add_argument("--backends", nargs="+", choices=list(BACKENDS), default=["torch", "onnx"])
    parser.add_argument(
        "--rerun", action="store_true", help="evaluate again where a finished evaluation exists"
    )
    args = parser.parse_args()
    data = args.data or [None] * len(args.runs)
    backends = list(dict.fromkeys(args.backends))
    rows = []
    for run, demos in zip(args.runs, data, strict=True):
        results = {backend: evaluate(run, backend, demos, args.rerun) for backend in backends}
        rows.append(row(results))
        for backend in backends[1:]:
            seeds = differing_seeds(results[backends[0]], results[backend])
            print(f"{run}: {LABELS[backend]} vs {LABELS[backends[0]]} differ on seeds {seeds}")
        if "onnx" in results:
            for backend in quantized(backends):
                seeds = differing_seeds(results["onnx"], results[backend])
                print(f"{run}: {LABELS[backend]} vs onnxruntime fp32 differ on seeds {seeds}")
    print(markdown_table(columns(backends), rows))


if __name__ == "__main__":
    main()
