"""Where onnxruntime spends a chunk's time: kernel time per operator type, from its profiler.

    python benchmarks/onnx_profile.py outputs/onnx/rcp_base_state_Lift_depth2.onnx [--calls 300]

Runs the model at batch 1 on random inputs with onnxruntime's profiling on (which slows every
node, so the shares matter more than the absolute times) and prints the kernels' share of the
session's run time, then one row per operator type.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from rcp_modules.deploy.profiling import onnx_op_profile


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("model", type=Path)
    parser.add_argument("--calls", type=int, default=300)
    parser.add_argument("--threads", type=int, default=None)
    args = parser.parse_args()
    profile = onnx_op_profile(args.model, args.calls, args.threads)
    print(
        f"{args.model.name}: {args.calls} calls; per call {profile.run_ms:.2f} ms run, "
        f"{profile.kernel_ms:.2f} ms in kernels ({profile.kernel_share:.0%}; the rest is the "
        "executor between nodes)"
    )
    print("| operator | nodes per call | share of kernel time |")
    print("|---|---|---|")
    for op, nodes, share in profile.rows:
        print(f"| {op} | {nodes} | {share:.0%} |")


if __name__ == "__main__":
    main()
