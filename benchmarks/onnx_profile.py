"""Where onnxruntime spends a chunk's time: kernel time per operator type, from its profiler.

    python benchmarks/onnx_profile.py outputs/onnx/rcp_base_state_Lift_depth2.onnx [--calls 300]

Runs the model at batch 1 on random inputs with onnxruntime's profiling on (which slows every
node, so the shares matter more than the absolute times) and prints one row per operator type.
"""

from __future__ import annotations

import argparse
import json
import shutil
import tempfile
from collections import Counter
from pathlib import Path

import numpy as np
import onnxruntime as ort

from rcp_modules.onnx_policy import session_options


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("model", type=Path)
    parser.add_argument("--calls", type=int, default=300)
    parser.add_argument("--threads", type=int, default=None)
    args = parser.parse_args()
    options = session_options(args.threads)
    options.enable_profiling = True
    workdir = Path(tempfile.mkdtemp(prefix="rcp-ort-profile-"))
    options.profile_file_prefix = str(workdir / "profile")
    session = ort.InferenceSession(str(args.model), options, providers=["CPUExecutionProvider"])
    rng = np.random.default_rng(0)
    feed = {}
    for spec in session.get_inputs():
        shape = [1, *spec.shape[1:]]
        if spec.type == "tensor(uint8)":
            feed[spec.name] = rng.integers(0, 256, shape, dtype=np.uint8)
        else:
            feed[spec.name] = rng.standard_normal(shape).astype(np.float32)
    for _ in range(args.calls):
        session.run(None, feed)
    profile = Path(session.end_profiling())
    events = json.loads(profile.read_text())
    shutil.rmtree(workdir, ignore_errors=True)
    kernel_us, nodes = Counter(), Counter()
    for event in events:
        if event.get("cat") == "Node" and event["name"].endswith("_kernel_time"):
            kernel_us[event["args"]["op_name"]] += event["dur"]
            nodes[event["args"]["op_name"]] += 1
    total = sum(kernel_us.values())
    print(
        f"{args.model.name}: {args.calls} calls, {session_options(args.threads).intra_op_num_threads} threads"
    )
    print("| operator | nodes per call | share of kernel time |")
    print("|---|---|---|")
    for op, us in kernel_us.most_common():
        print(f"| {op} | {nodes[op] // args.calls} | {us / total:.0%} |")


if __name__ == "__main__":
    main()
