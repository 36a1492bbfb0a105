"""An exported graph checked against PyTorch: the chunks' largest differences on named sets of
observations, batch-1 latency of eager and every graph in one interleaved run, and the records
beside each graph; :func:`export_and_check` does all of it for a policy."""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

from rcp_modules.benchmarking import TIMING_PROTOCOL, interleaved_median_ms, machine
from rcp_modules.deploy.onnx_export import (
    BATCH_AXIS,
    EXPORTER,
    OPSET,
    RunOnnx,
    export_onnx,
    export_record,
    quantized_path,
    random_observations,
)
from rcp_modules.files import write_atomic
from rcp_modules.keys import ACTION_CHUNK, flat_name
from rcp_modules.policy.cascade import RecursiveCascadePolicy

__all__ = [
    "baseline_record",
    "batch1_latency",
    "check_tolerance",
    "chunk_errors",
    "export_and_check",
    "export_for_acting",
    "latency_entries",
    "max_abs_error",
    "median_ms",
    "parity",
    "parity_entry",
    "write_records",
]


def chunk_errors(
    policy: nn.Module,
    run_onnx: RunOnnx,
    observations: Sequence[Tensor],
    depth: int | None,
    batch: int,
) -> np.ndarray:
    """|onnxruntime - eager| of each raw chunk ``[N, rows, A]`` for ``observations``
    (``in_keys`` order, ``[N, ...]``) run in batches of ``batch``; ``depth``: a cascade's
    (``None``: a policy called on its observations alone, e.g. ACT).

    Each runtime runs all its batches in turn: interleaving them makes each one's idle worker
    threads spin against the other's.
    """
    policy.eval()
    n = observations[0].shape[0]
    batches = [[x[i : i + batch] for x in observations] for i in range(0, n, batch)]
    with torch.inference_mode():
        depth_kwarg = {} if depth is None else {"depth": depth}
        expected = [policy(*inputs, **depth_kwarg).numpy() for inputs in batches]
    got = [run_onnx(*(x.numpy() for x in inputs)) for inputs in batches]
    return np.concatenate([np.abs(g - e) for g, e in zip(got, expected, strict=True)])


def max_abs_error(
    policy: nn.Module,
    run_onnx: RunOnnx,
    observations: Sequence[Tensor],
    depth: int | None,
    batch_sizes: Sequence[int] = (1, 8),
) -> dict[int, float]:
    """Largest |onnxruntime - eager| over ``observations`` (``in_keys`` order, ``[N, ...]``), per batch size."""
    return {
        batch: float(chunk_errors(policy, run_onnx, observations, depth, batch).max())
        for batch in batch_sizes
    }


def parity(
    policy: RecursiveCascadePolicy,
    run_onnx: RunOnnx,
    observations: dict[str, Sequence[Tensor]],
    depth: int,
    batch_sizes: Sequence[int] = (1, 8),
) -> dict[str, dict[str, Any]]:
    """Per named set of observations: its size, the largest raw-action error per batch size and
    per action dimension (over every batch size), and that per-dimension error over the action's
    training spread (``action_normalizer.std``)."""
    std = policy.action_normalizer.std.numpy()
    out = {}
    for source, obs in observations.items():
        errors = {b: chunk_errors(policy, run_onnx, obs, depth, b) for b in batch_sizes}
        per_dim = np.max([e.max(axis=(0, 1)) for e in errors.values()], axis=0)  # [A]
        out[source] = {
            "n": int(obs[0].shape[0]),
            "max_abs_err_by_batch": {b: float(e.max()) for b, e in errors.items()},
            "max_abs_err_by_action_dim": per_dim.tolist(),
            "max_err_over_action_std": float((per_dim / std).max()),
        }
    return out


def median_ms(
    policy: RecursiveCascadePolicy,
    runtimes: dict[str, RunOnnx],
    depth: int,
    calls: int = 200,
) -> dict[str, float]:
    """Median milliseconds per chunk at batch 1 for torch eager (``torch_eager_ms``) and each
    named onnxruntime run (``<name>_ms``), and the call counts, on one random observation, timed
    together with :func:`~rcp_modules.benchmarking.interleaved_median_ms`."""
    policy.eval()
    inputs = random_observations(policy, 1)
    arrays = [x.numpy() for x in inputs]
    runners = {"torch_eager_ms": lambda: policy(*inputs, depth=depth)}
    for name, run in runtimes.items():
        runners[f"{name}_ms"] = lambda run=run: run(*arrays)
    timed = interleaved_median_ms(runners, calls=calls)
    medians = {name: t["median_ms"] for name, t in timed.items()}
    counts = timed["torch_eager_ms"]
    return {**medians, "timed_calls": counts["timed_calls"], "warmup_calls": counts["warmup_calls"]}


def parity_entry(
    sources: dict[str, dict[str, Any]],
    tolerance: float | None,
    against: str = "PyTorch eager (fp32)",
) -> dict[str, Any]:
    """A record's ``max_abs_err`` and ``parity`` entries from each source's errors by batch."""
    worst = max(e for p in sources.values() for e in p["max_abs_err_by_batch"].values())
    return {
        "max_abs_err": worst,
        "parity": {
            "tolerance": tolerance,
            "units": "raw action",
            "against": against,
            "sources": sources,
        },
    }


def check_tolerance(record: dict[str, Any], path: Path, tolerance: float | None) -> None:
    """Raise ``ValueError`` when the record's ``max_abs_err`` exceeds ``tolerance`` (``None``: no bound)."""
    if tolerance is not None and record.get("max_abs_err", 0.0) > tolerance:
        raise ValueError(
            f"{path}: onnxruntime differs from PyTorch by {record['max_abs_err']:.3g} "
            f"(> {tolerance:g}) in raw action units; see {path.with_suffix('.json')}"
        )


def baseline_record(
    path: Path,
    runtime: Any,
    metadata: dict[str, Any],
    output_shape: tuple[int, int],
    parity_record: dict[str, Any],
    latency: Callable[[], dict[str, Any]] | None,
    tolerance: float | None,
) -> dict[str, Any]:
    """A baseline graph's export record (its ``metadata``, inputs, output ``[batch, rows, A]``,
    :func:`parity_entry`, exporter and ``latency()``'s timing), written beside it as
    ``<graph>.json``; raises ``ValueError`` beyond ``tolerance``, after writing it."""
    record = {
        "model": path.name,
        **metadata,
        "inputs": runtime.input_descriptions(),
        "output": {
            "name": flat_name(ACTION_CHUNK),
            "shape": [BATCH_AXIS, *output_shape],
            "dtype": "float32",
        },
        **parity_record,
        "opset": OPSET,
        "exporter": EXPORTER,
        "torch": torch.__version__,
    }
    if latency is not None:
        record["latency_batch1"] = latency()
    write_atomic(path.with_suffix(".json"), json.dumps(record, indent=2))
    check_tolerance(record, path, tolerance)
    return record


def batch1_latency(
    eager: Callable[[], object], onnx: Callable[[], object], onnx_threads: int, calls: int
) -> dict[str, Any]:
    """A baseline graph's ``latency_batch1`` record: one eager and one onnxruntime call at batch
    1, timed against each other in one interleaved run."""
    with torch.inference_mode():
        timed = interleaved_median_ms(
            {"torch_eager_ms": eager, "onnxruntime_ms": onnx}, calls=calls
        )
    eager_ms, ort_ms = timed["torch_eager_ms"]["median_ms"], timed["onnxruntime_ms"]["median_ms"]
    return {
        "torch_eager_ms": eager_ms,
        "onnxruntime_ms": ort_ms,
        "speedup": eager_ms / ort_ms,
        "timed_calls": timed["torch_eager_ms"]["timed_calls"],
        "torch_threads": torch.get_num_threads(),
        "onnxruntime_intra_op_threads": onnx_threads,
        "method": f"{TIMING_PROTOCOL}; torch eager under inference_mode, onnxruntime "
        "CPUExecutionProvider with every graph optimisation; both in one run",
        "machine": machine(),
    }


def latency_entries(
    policy: RecursiveCascadePolicy, runtimes: dict[str, Any], depth: int, calls: int
) -> dict[str, dict[str, Any]]:
    """Each runtime's ``latency_batch1`` record: eager and every graph timed in one interleaved
    run (:func:`median_ms`); the int8 graph's also holds the fp32 graph's time."""
    timing = median_ms(policy, {name: rt.run for name, rt in runtimes.items()}, depth, calls=calls)
    common = {
        "timed_calls": timing["timed_calls"],
        "warmup_calls": timing["warmup_calls"],
        "torch_threads": torch.get_num_threads(),
        "onnxruntime_intra_op_threads": runtimes["onnxruntime"].threads,
        "method": f"{TIMING_PROTOCOL}; torch eager under inference_mode, onnxruntime "
        "CPUExecutionProvider with every graph optimisation; every runtime in one run",
        "machine": machine(),
    }
    eager, fp32 = timing["torch_eager_ms"], timing["onnxruntime_ms"]
    entries = {
        "onnxruntime": {
            "torch_eager_ms": eager,
            "onnxruntime_ms": fp32,
            "speedup": eager / fp32,
            **common,
        }
    }
    if "onnxruntime_int8" in runtimes:
        int8 = timing["onnxruntime_int8_ms"]
        entries["onnxruntime_int8"] = {
            "torch_eager_ms": eager,
            "onnxruntime_fp32_ms": fp32,
            "onnxruntime_ms": int8,
            "speedup": eager / int8,
            "speedup_over_fp32": fp32 / int8,
            **common,
        }
    return entries


def write_records(
    policy: RecursiveCascadePolicy,
    runtimes: dict[str, Any],
    depth: int,
    extras: dict[str, dict[str, Any]],
    quantization: dict[str, Any] | None,
) -> dict[str, dict[str, Any]]:
    """Each graph's :func:`export_record` beside it (``<graph>.json``); the quantized graph's
    record also holds how it was made and the fp32 graph's parity."""
    records = {}
    for name, runtime in runtimes.items():
        extra = extras[name]
        if name != "onnxruntime":
            extra = {"quantization": quantization, **extra}
            fp32_record = records["onnxruntime"]
            if "max_abs_err" in fp32_record:
                extra["fp32_max_abs_err"] = fp32_record["max_abs_err"]
        record = export_record(policy, runtime.path, depth, runtime.input_descriptions(), **extra)
        write_atomic(runtime.path.with_suffix(".json"), json.dumps(record, indent=2))
        records[name] = record
    return records


def export_and_check(
    policy: RecursiveCascadePolicy,
    path: str | os.PathLike,
    depth: int,
    observations: dict[str, Sequence[Tensor]] | None = None,
    threads: int | None = None,
    timing_calls: int = 200,
    tolerance: float = 1e-4,
    quantize: str | None = None,
    quantized_tolerance: float | None = None,
) -> dict[str, Any]:
    """Export, check parity on each named set of ``observations``, time the runtimes, and write
    the record to ``<path without .onnx>.json``; returns the record.

    With ``quantize="int8"`` (or another of :data:`QUANTIZATIONS`) the fp32 graph is also quantized (:func:`quantize_int8`) to
    :func:`quantized_path`, checked against PyTorch alike and timed in the same interleaved run
    as eager and fp32; its own record (``<stem>_int8.json``, with a ``quantization`` entry) is
    the one returned. Raises ``ValueError`` when the fp32 graph differs from eager by more than
    ``tolerance``, or the quantized one by more than ``quantized_tolerance`` (None: no bound);
    the records are written first.
    """
    from rcp_modules.deploy.onnx_policy import OnnxPolicy
    from rcp_modules.deploy.quantize import QUANTIZATION_ARGS, QUANTIZATIONS, quantize_int8

    if quantize is not None and quantize not in QUANTIZATIONS:
        raise ValueError(f"quantize must be one of {QUANTIZATIONS} or None, got {quantize!r}")
    path = export_onnx(policy, path, depth)
    runtimes = {"onnxruntime": OnnxPolicy(path, threads)}
    quantization = None
    if quantize is not None:
        int8_path = quantized_path(path, quantize)
        quantization = quantize_int8(path, int8_path, **QUANTIZATION_ARGS[quantize], name=quantize)
        runtimes["onnxruntime_int8"] = OnnxPolicy(int8_path, threads)
    extras: dict[str, dict[str, Any]] = {name: {} for name in runtimes}
    if observations:
        for name, runtime in runtimes.items():
            sources = parity(policy, runtime.run, observations, depth)
            bound = tolerance if name == "onnxruntime" else quantized_tolerance
            extras[name].update(parity_entry(sources, bound))
    if timing_calls:
        latency = latency_entries(policy, runtimes, depth, timing_calls)
        for name, entry in latency.items():
            extras[name]["latency_batch1"] = entry
    records = write_records(policy, runtimes, depth, extras, quantization)
    check_tolerance(records["onnxruntime"], path, tolerance)
    if quantization is None:
        return records["onnxruntime"]
    check_tolerance(
        records["onnxruntime_int8"], runtimes["onnxruntime_int8"].path, quantized_tolerance
    )
    return records["onnxruntime_int8"]


def export_for_acting(
    policy: RecursiveCascadePolicy, path: str | os.PathLike, quantize: str | None = None
) -> dict[str, Any]:
    """``eval.backend=onnx``'s graph of a cascade: the full depth, checked on 100 random
    observations and timed (:func:`export_and_check`); the record of the graph that acts."""
    return export_and_check(
        policy,
        path,
        policy.config.depth,
        {"random": random_observations(policy, 100)},
        quantize=quantize,
    )
