"""int8 variants of trained RCP checkpoints against their fp32 graph, on dataset observations.

    python benchmarks/int8_variants.py outputs/success/PickPlaceCan_rcp_seed1 [more run dirs ...] \
        [--n 400] [--threads 1]

For each run directory (a finished ``recipes/bc_rcp.py`` run): export the fp32 graph at the
model's depth, quantize it with each named quantization
(``rcp_modules.deploy.quantize.QUANTIZATION_ARGS``: ``int8``, ``int8_channel``), and run fp32
and every int8 graph at batch 1 (as the evaluation acts; dynamic quantization takes each activation's range over the batch) on
``n`` observations spread over the run's demos. Per variant: the joint targets' largest and mean
error (radians), the gripper command's mean error and the share of chunk steps whose gripper
command has the other sign than fp32's (a grasp opened or closed at another step), and the time
per chunk, all graphs timed interleaved in one run. No environment is stepped and no evaluation
seed is used, so choosing a variant here leaves the reporting seeds unseen. Writes
docs/results/int8_variants.{json,md}.
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

import numpy as np
import torch
from omegaconf import OmegaConf

from rcp_modules.benchmarking import TIMING_PROTOCOL, interleaved_median_ms, machine, markdown_table
from rcp_modules.deploy.onnx_export import export_onnx
from rcp_modules.deploy.onnx_policy import OnnxPolicy
from rcp_modules.deploy.quantize import QUANTIZATION_ARGS, chunk_differences, quantize_int8
from rcp_modules.train.recipe import dataset_observations
from rcp_modules.train.spec import load_policy

ROOT = Path(__file__).resolve().parents[1]


def run_chunks(graph: OnnxPolicy, observations: list[torch.Tensor]) -> np.ndarray:
    """``[n, H, action_dim]`` chunks, one observation per call (batch 1)."""
    arrays = [o.numpy() for o in observations]
    n = len(arrays[0])
    return np.concatenate([graph.run(*(a[i : i + 1] for a in arrays)) for i in range(n)])


def compare(run: Path, n: int, threads: int, timing_calls: int, workdir: Path) -> list[dict]:
    policy, payload = load_policy(run / "checkpoint.pt")
    cfg = OmegaConf.create(payload["config"])
    observations = dataset_observations(cfg, policy.in_keys, n)
    fp32_path = export_onnx(policy, workdir / f"{run.name}.onnx", policy.config.depth)
    graphs = {"fp32": OnnxPolicy(fp32_path, threads)}
    quantizations = {}
    for name, kwargs in QUANTIZATION_ARGS.items():
        path = workdir / f"{run.name}_{name}.onnx"
        quantizations[name] = quantize_int8(fp32_path, path, **kwargs, name=name)
        graphs[name] = OnnxPolicy(path, threads)
    chunks = {name: run_chunks(graph, observations) for name, graph in graphs.items()}
    first = [o[:1].numpy() for o in observations]
    times = interleaved_median_ms(
        {name: (lambda g=graph: g.run(*first)) for name, graph in graphs.items()},
        calls=timing_calls,
        progress=True,
    )
    rows = []
    for name in graphs:
        row = {
            "run": str(run),
            "task": cfg.env.name,
            "variant": name,
            "ms_per_chunk": times[name]["median_ms"],
            "speedup_over_fp32": times["fp32"]["median_ms"] / times[name]["median_ms"],
        }
        if name != "fp32":
            row |= chunk_differences(chunks["fp32"], chunks[name])
            row["quantization"] = quantizations[name]
        rows.append(row)
    return rows


def table(rows: list[dict]) -> str:
    columns = [
        "task",
        "variant",
        "joint max err (rad)",
        "joint mean err (rad)",
        "gripper mean err",
        "gripper sign flips",
        "ms / chunk",
        "x fp32",
    ]
    cells = [
        [
            r["task"],
            r["variant"],
            *(
                (
                    f"{r['joint_max_abs_err']:.1e}",
                    f"{r['joint_mean_abs_err']:.1e}",
                    f"{r['gripper_mean_abs_err']:.3f}",
                    f"{r['gripper_sign_flips']:.2%}",
                )
                if "joint_max_abs_err" in r
                else ("", "", "", "")
            ),
            f"{r['ms_per_chunk']:.2f}",
            f"{r['speedup_over_fp32']:.2f}",
        ]
        for r in rows
    ]
    return markdown_table(columns, cells)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", type=Path, nargs="+")
    parser.add_argument("--n", type=int, default=400, help="dataset observations per run")
    parser.add_argument("--threads", type=int, default=1, help="onnxruntime threads")
    parser.add_argument("--timing-calls", type=int, default=200)
    parser.add_argument("--out-dir", type=Path, default=ROOT / "docs" / "results")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    rows = []
    with tempfile.TemporaryDirectory(prefix="rcp-int8-variants-") as workdir:
        for run in args.runs:
            rows += compare(run, args.n, args.threads, args.timing_calls, Path(workdir))
            print(table(rows), flush=True)
    method = (
        f"{machine()}; onnxruntime, {args.threads} thread(s), batch 1; errors against the fp32 "
        f"graph on {args.n} observations spread over each run's demos (every chunk step); "
        f"times: {TIMING_PROTOCOL}, {args.timing_calls} timed calls per graph"
    )
    args.out_dir.mkdir(parents=True, exist_ok=True)
    record = {"method": method, "variants": QUANTIZATION_ARGS, "rows": rows}
    (args.out_dir / "int8_variants.json").write_text(json.dumps(record, indent=2) + "\n")
    header = "# int8 variants on dataset observations (`python benchmarks/int8_variants.py`)\n\n"
    (args.out_dir / "int8_variants.md").write_text(f"{header}{method}.\n\n{table(rows)}\n")
    print(f"wrote {args.out_dir / 'int8_variants.md'}")


if __name__ == "__main__":
    main()
