"""Latency per action chunk at batch 1: torch eager against onnxruntime, per preset/obs/depth.

    python benchmarks/onnx_latency.py                 # the table in docs/export.md
    python benchmarks/onnx_latency.py --only base/state/2
    python benchmarks/onnx_latency.py --only base/state/2 --quantize int8   # + int8 columns

Runs ``export/to_onnx.py --verify`` for each configuration (untrained weights: latency does not
depend on their values) and prints one markdown row per export from its ``.json`` record; with
``--quantize int8`` the int8 graph is timed in the same run and its record adds the columns.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

from rcp_modules.benchmarking import markdown_table

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = [
    ("small", "state", 1),
    ("small", "state", 2),
    ("base", "state", 1),
    ("base", "state", 2),
    ("large", "state", 3),
    ("small", "rgb", 2),
    ("base", "rgb224", 2),
]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", nargs="*", help="preset/obs/depth entries, e.g. base/state/2")
    parser.add_argument("--out-dir", type=Path, default=ROOT / "outputs" / "onnx")
    parser.add_argument(
        "--quantize", choices=["int8", "int8_channel"], help="also time the int8 graph"
    )
    args = parser.parse_args()
    configs = CONFIGS
    if args.only:
        configs = [(p, o, int(d)) for p, o, d in (entry.split("/") for entry in args.only)]
    rows = []
    for preset, obs, depth in configs:
        out = args.out_dir / f"rcp_{preset}_{obs}_Lift_depth{depth}.onnx"
        command = [
            sys.executable,
            str(ROOT / "export" / "to_onnx.py"),
            f"--preset={preset}",
            f"--obs={obs}",
            f"--depth={depth}",
            "--verify",
            f"--out={out}",
        ]
        if args.quantize:
            command.append(f"--quantize={args.quantize}")
        subprocess.run(command, check=True, capture_output=True, text=True)
        record = json.loads(out.with_suffix(".json").read_text())
        t = record["latency_batch1"]
        rows.append(
            [
                preset,
                obs,
                depth,
                record["output"]["shape"][1],
                f"{t['torch_eager_ms']:.2f}",
                f"{t['onnxruntime_ms']:.2f}",
                f"{t['speedup']:.2f}x",
                f"{record['max_abs_err']:.1e}",
            ]
        )
        if args.quantize:
            quantized = out.with_name(f"{out.stem}_{args.quantize}.json")
            q = json.loads(quantized.read_text())
            qt = q["latency_batch1"]
            rows[-1] += [
                f"{qt['onnxruntime_ms']:.2f}",
                f"{qt['speedup_over_fp32']:.2f}x",
                f"{q['max_abs_err']:.1e}",
            ]
        print(rows[-1], flush=True)
    print(
        f"\nmachine: {t['machine']}; threads: torch {t['torch_threads']}, onnxruntime "
        f"{t['onnxruntime_intra_op_threads']}; {t['timed_calls']} timed calls each; {t['method']}\n"
    )
    columns = ["preset", "obs", "depth", "chunk rows", "torch eager ms", "onnxruntime ms"]
    columns += ["speed-up", "max abs err (100 random obs)"]
    if args.quantize:
        columns += [
            f"{args.quantize} ms",
            f"{args.quantize} over fp32",
            f"{args.quantize} max abs err",
        ]
    print(markdown_table(columns, rows))


if __name__ == "__main__":
    main()
