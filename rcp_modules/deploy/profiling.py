"""onnxruntime profiling for the export tool and ``benchmarks/``: what the runtime runs, and where its time goes."""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort

from rcp_modules.deploy.onnx_policy import session_options

__all__ = ["OnnxProfile", "onnx_op_profile", "optimized_node_counts", "random_feed"]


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
    with tempfile.TemporaryDirectory(prefix="rcp-ort-optimized-") as workdir:
        options = session_options(threads)
        options.optimized_model_filepath = str(Path(workdir) / "optimized.onnx")
        ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
        graph = onnx.load(options.optimized_model_filepath).graph
    return Counter(node.op_type for node in graph.node)


@dataclass(frozen=True)
class OnnxProfile:
    """onnxruntime's profile of a model: kernel time per operator type and per call."""

    rows: list[tuple[str, int, float]]  # (operator type, nodes per call, share of kernel time)
    kernel_ms: float  # per call, summed over the nodes' kernels
    run_ms: float  # per call, the session's whole run (kernels plus the executor between them)

    @property
    def kernel_share(self) -> float:
        """Share of the run spent inside kernels; the rest is the executor's per-node overhead."""
        return self.kernel_ms / self.run_ms


def onnx_op_profile(
    path: str | os.PathLike, calls: int = 300, threads: int | None = None
) -> OnnxProfile:
    """onnxruntime's profiler over ``calls`` batch-1 runs on random inputs; rows largest share first."""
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
    run_us = 0
    for event in events:
        if event.get("cat") == "Node" and event["name"].endswith("_kernel_time"):
            kernel_us[event["args"]["op_name"]] += event["dur"]
            nodes[event["args"]["op_name"]] += 1
        elif event.get("cat") == "Session" and event["name"] == "model_run":
            run_us += event["dur"]
    total = sum(kernel_us.values())
    rows = [(op, nodes[op] // calls, us / total) for op, us in kernel_us.most_common()]
    return OnnxProfile(rows, total / calls / 1e3, run_us / calls / 1e3)
