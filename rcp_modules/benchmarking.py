"""Measurement helpers shared by the export tool and ``benchmarks/``: one timing protocol."""

from __future__ import annotations

import contextlib
import os
import platform
import time
from collections import Counter
from collections.abc import Callable, Mapping
from pathlib import Path

import numpy as np
import torch

LIFT_STATE = {
    "robot0_eef_pos": 3,
    "robot0_eef_quat": 4,
    "robot0_gripper_qpos": 2,
    "object-state": 10,
}
"""Lift's low-dimensional observation sizes (``RobosuiteEnv`` specs), for benchmarks without an env."""
LIFT_PROPRIO = ("robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos")


def markdown_table(columns: list[str], rows: list[list[object]]) -> str:
    """A markdown table of ``rows`` (cells formatted with ``str``) under ``columns``."""
    lines = [columns, ["---"] * len(columns), *rows]
    return "\n".join("| " + " | ".join(str(cell) for cell in line) + " |" for line in lines)


def machine() -> str:
    """A short description of this CPU, for benchmark records."""
    name = platform.processor() or platform.machine()
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                name = line.split(":", 1)[1].strip()
                break
    return f"{name}, {os.cpu_count()} logical cores, {platform.system()} {platform.machine()}"


ROUNDS, PAUSE_S = 4, 0.5
TIMING_PROTOCOL = (
    f"median of the timed calls; models alternate in {ROUNDS} blocks, each after a "
    f"{PAUSE_S} s pause and its warm-up calls"
)
"""How :func:`interleaved_median_ms` times (with its default rounds and pause), for records."""


def interleaved_median_ms(
    runners: Mapping[str, Callable[[], object]],
    calls: int = 200,
    warmup: int = 20,
    rounds: int = ROUNDS,
    pause_s: float = PAUSE_S,
) -> dict[str, dict[str, float]]:
    """Median milliseconds per call of each runner, timed in alternating blocks.

    Each of ``rounds`` rounds runs every runner once: a pause (so that the previous runner's
    idle worker threads stop spinning), ``warmup`` untimed calls, then ``calls / rounds`` timed
    ones. A machine that drifts slows every runner alike. Runs under ``torch.inference_mode``.
    """
    if calls < 1 or warmup < 0 or rounds < 1:
        raise ValueError(
            f"calls must be >= 1, warmup >= 0, rounds >= 1; got {calls}, {warmup}, {rounds}"
        )
    per_round = -(-calls // rounds)
    times: dict[str, list[float]] = {name: [] for name in runners}
    with torch.inference_mode():
        for _ in range(rounds):
            for name, run in runners.items():
                time.sleep(pause_s)
                for _ in range(warmup):
                    run()
                for _ in range(per_round):
                    start = time.perf_counter()
                    run()
                    times[name].append(time.perf_counter() - start)
    return {
        name: {
            "median_ms": float(np.median(t) * 1e3),
            "timed_calls": len(t),
            "warmup_calls": warmup * rounds,
        }
        for name, t in times.items()
    }


def count_flops(run: Callable[[], object]) -> int:
    """FLOPs of matrix products and attention in one call (``torch.utils.flop_counter``)."""
    from torch.utils.flop_counter import FlopCounterMode

    with FlopCounterMode(display=False) as counter:  # not under no_grad: it needs autograd hooks
        run()
    return counter.get_total_flops()


def sgemm_peak_gflops(n: int = 2048, calls: int = 20) -> float:
    """This machine's fp32 matrix-product rate: a median ``n x n`` ``torch.mm``, in GFLOP/s."""
    a, b = torch.randn(n, n), torch.randn(n, n)
    for _ in range(3):
        a @ b
    times = []
    for _ in range(calls):
        start = time.perf_counter()
        a @ b
        times.append(time.perf_counter() - start)
    return 2 * n**3 / float(np.median(times)) / 1e9


def random_feed(session, seed: int = 0) -> dict[str, np.ndarray]:
    """Batch-1 random inputs for an onnxruntime session: uint8 images, standard-normal floats."""
    rng = np.random.default_rng(seed)
    feed = {}
    for spec in session.get_inputs():
        shape = [1, *spec.shape[1:]]
        if spec.type == "tensor(uint8)":
            feed[spec.name] = rng.integers(0, 256, shape, dtype=np.uint8)
        else:
            feed[spec.name] = rng.standard_normal(shape).astype(np.float32)
    return feed


def optimized_node_counts(path: str | os.PathLike, threads: int | None = None) -> Counter:
    """Nodes per operator type of the graph onnxruntime runs (after its graph optimisations)."""
    import tempfile

    import onnx
    import onnxruntime as ort

    from rcp_modules.onnx_policy import session_options

    with tempfile.TemporaryDirectory(prefix="rcp-ort-optimized-") as workdir:
        options = session_options(threads)
        options.optimized_model_filepath = str(Path(workdir) / "optimized.onnx")
        ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
        graph = onnx.load(options.optimized_model_filepath).graph
    return Counter(node.op_type for node in graph.node)


def onnx_op_profile(path: str | os.PathLike, calls: int = 300, threads: int | None = None):
    """onnxruntime's profiler over ``calls`` batch-1 runs on random inputs: rows of
    ``(operator type, nodes per call, share of kernel time)``, largest share first."""
    import json
    import shutil
    import tempfile

    import onnxruntime as ort

    from rcp_modules.onnx_policy import session_options

    options = session_options(threads)
    options.enable_profiling = True
    workdir = Path(tempfile.mkdtemp(prefix="rcp-ort-profile-"))
    options.profile_file_prefix = str(workdir / "profile")
    try:
        session = ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
        feed = random_feed(session)
        for _ in range(calls):
            session.run(None, feed)
        events = json.loads(Path(session.end_profiling()).read_text())
    finally:
        shutil.rmtree(workdir, ignore_errors=True)
    kernel_us, nodes = Counter(), Counter()
    for event in events:
        if event.get("cat") == "Node" and event["name"].endswith("_kernel_time"):
            kernel_us[event["args"]["op_name"]] += event["dur"]
            nodes[event["args"]["op_name"]] += 1
    total = sum(kernel_us.values())
    return [(op, nodes[op] // calls, us / total) for op, us in kernel_us.most_common()]
