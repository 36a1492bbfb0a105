"""Success of a trained policy on the same evaluation seeds with PyTorch and with ONNX Runtime.

    python benchmarks/onnx_success.py outputs/results/lift_state_small [more run dirs ...] \
        [--data outputs/demos/Lift_100_state_seed0.hdf5 ...]

For each run directory (a finished ``recipes/bc_rcp.py`` run), evaluates its checkpoint twice
through the recipe (``resume=`` the finished run, so no training step is taken): once with
``eval.backend=torch`` and once with ``eval.backend=onnx``, with the run's own evaluation
settings. Prints successes, per-seed disagreements and wall time; the two results.json files
land in ``<run>/eval_torch`` and ``<run>/eval_onnx``.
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


def evaluate(run: Path, backend: str, data: Path | None) -> dict:
    config = torch.load(run / "checkpoint.pt", weights_only=True)["config"]
    out = run / f"eval_{backend}"
    command = [
        sys.executable,
        str(ROOT / "recipes" / "bc_rcp.py"),
        f"env={config['env']['name']}",
        f"obs={config['obs']['name']}",
        f"model={config['model']['preset']}",
        f"train.steps={config['train']['steps']}",
        f"resume={run / 'checkpoint.pt'}",
        f"eval.backend={backend}",
        "progress=false",
        f"hydra.run.dir={out}",
    ]
    command += [f"+model.overrides.{k}={v}" for k, v in config["model"]["overrides"].items()]
    if data is not None:
        command.append(f"data.path={data}")
    subprocess.run(command, check=True)
    return json.loads((out / "results.json").read_text())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", type=Path, nargs="+")
    parser.add_argument(
        "--data", type=Path, nargs="*", help="demo file per run (default: the run's)"
    )
    args = parser.parse_args()
    data = args.data or [None] * len(args.runs)
    rows = []
    for run, demos in zip(args.runs, data, strict=True):
        results = {backend: evaluate(run, backend, demos) for backend in ("torch", "onnx")}
        t, o = results["torch"], results["onnx"]
        assert t["episodes"]["seeds"] == o["episodes"]["seeds"]
        differ = [
            s
            for s, a, b in zip(
                t["episodes"]["seeds"],
                t["episodes"]["success"],
                o["episodes"]["success"],
                strict=True,
            )
            if a != b
        ]
        rows.append(
            [
                t["env"],
                t["obs"],
                f"{sum(t['episodes']['success'])}/{t['n_episodes']}",
                f"{sum(o['episodes']['success'])}/{o['n_episodes']}",
                len(differ),
                f"{t['eval_wall_s']:.0f}",
                f"{o['eval_wall_s']:.0f}",
                f"{o['onnx']['max_abs_err']:.1e}",
            ]
        )
    columns = ["task", "obs", "torch", "onnxruntime", "seeds that differ"]
    columns += ["torch eval s", "onnx eval s", "max abs err"]
    print(markdown_table(columns, rows))


if __name__ == "__main__":
    main()
