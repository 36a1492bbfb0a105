"""A fixed-depth cascade as one ONNX graph: export, parity against PyTorch, latency of both.

The graph holds the whole policy (normalisation, observation encoder, the cascade unrolled to
``depth``): raw observations in, named after their TensorDict keys (``flat_name``) with a
dynamic batch axis, raw ``action_chunk`` ``[B, H, A]`` out. Below the model's depth the output
holds the coarse anchors of that level, at the timesteps ``tree.timesteps``. Every shape in
the graph is static but the batch: a horizon that is not ``k**L`` cuts each level to the
segments inside it, fixed numbers per depth.
"""

from __future__ import annotations

import contextlib
import inspect
import io
import json
import logging
import os
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

from rcp_modules.benchmarking import TIMING_PROTOCOL, interleaved_median_ms, machine
from rcp_modules.deploy.onnx_policy import METADATA_PREFIX
from rcp_modules.keys import ACTION_CHUNK, flat_name
from rcp_modules.policy.cascade import RecursiveCascadePolicy

OPSET = 23  # the first with the Attention op (MultiHeadAttention exports to one node)
EXPORTER = "torch.onnx.export(dynamo=True)"
BATCH_AXIS = "batch"

RunOnnx = Callable[..., np.ndarray]
"""``OnnxPolicy.run``: numpy inputs ordered as ``in_keys`` to the chunk."""


class FixedDepthCascade(nn.Module):
    """The policy unrolled to ``depth``: raw inputs ordered as ``policy.in_keys`` to the raw chunk."""

    def __init__(self, policy: RecursiveCascadePolicy, depth: int) -> None:
        super().__init__()
        policy._check_depth(depth)
        self.policy = policy
        self.depth = depth

    def forward(self, *inputs: Tensor) -> Tensor:
        return self.policy(*inputs, depth=self.depth)  # [B, len(output_timesteps), A]


def random_observations(
    policy: nn.Module, n: int, generator: torch.Generator | None = None
) -> list[Tensor]:
    """``n`` raw observations per input (``in_keys`` order), drawn around the policy's statistics.

    ``policy``: a ``RecursiveCascadePolicy`` or an ``ACTPolicy`` (``input_shapes()``,
    ``normalizers`` and ``action_normalizer``)."""
    normalizers = policy.normalizers
    inputs = []
    for key, (shape, dtype) in policy.input_shapes().items():
        if dtype == torch.uint8:
            inputs.append(
                torch.randint(0, 256, (n, *shape), dtype=torch.uint8, generator=generator)
            )
            continue
        stats = normalizers.get(key, policy.action_normalizer)
        noise = torch.randn(n, *shape, generator=generator)
        inputs.append(stats.mean + stats.std * noise)
    return inputs


def output_timesteps(policy: RecursiveCascadePolicy, depth: int) -> list[int]:
    """The action step (0 = now) of each row of a depth-``depth`` chunk."""
    return policy.tree.timesteps(depth - 1).tolist()


def graph_metadata(policy: RecursiveCascadePolicy, depth: int) -> dict[str, Any]:
    """The facts a depth-``depth`` graph carries (``metadata_props``) and its record repeats."""
    return {
        "k": policy.config.k,
        "depth": depth,
        "model_depth": policy.config.depth,
        "horizon": policy.tree.horizon,
        "action_dim": policy.action_dim,
        "output_timesteps": output_timesteps(policy, depth),
        "parent_latents": policy.parent_latents,
    }


def _batch_axes(module: nn.Module, n_inputs: int, batch) -> tuple:
    """``dynamic_shapes`` with axis 0 of each input as ``batch``, for ``forward(*inputs)`` or
    ``forward(a, b, ...)``."""
    axes = tuple({0: batch} for _ in range(n_inputs))
    parameters = inspect.signature(module.forward).parameters.values()
    varargs = any(p.kind is inspect.Parameter.VAR_POSITIONAL for p in parameters)
    return (axes,) if varargs else axes


def export_graph(
    module: nn.Module,
    example: Sequence[Tensor],
    path: str | os.PathLike,
    input_names: Sequence[str],
    output_name: str,
    metadata: dict[str, Any] | None = None,
) -> Path:
    """Write ``module`` (put in eval mode) called on ``example`` to ``path`` as one checked graph.

    Every input's first axis is the dynamic batch axis; ``example`` should hold a batch of 2
    (``torch.export`` specialises 0 and 1). ``metadata`` lands in ``metadata_props`` under the
    ``rcp.`` prefix, JSON-encoded.
    """
    import onnx

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    batch = torch.export.Dim(BATCH_AXIS, min=1, max=65536)
    tmp = path.with_name(f".{path.name}.tmp")
    logging.getLogger("onnx_ir").setLevel(logging.WARNING)  # per-initializer INFO lines
    with (
        torch.no_grad(),
        contextlib.redirect_stdout(io.StringIO()),  # the exporter's progress lines
        warnings.catch_warnings(),
    ):
        warnings.filterwarnings("ignore", message=".*will not be used, since it shares")
        program = torch.onnx.export(
            module.eval(),
            tuple(example),
            dynamo=True,
            input_names=list(input_names),
            output_names=[output_name],
            dynamic_shapes=_batch_axes(module, len(input_names), batch),
            opset_version=OPSET,
            external_data=False,
            verbose=False,
        )
    model = program.model_proto
    for key, value in (metadata or {}).items():
        entry = model.metadata_props.add()
        entry.key, entry.value = METADATA_PREFIX + key, json.dumps(value)
    onnx.checker.check_model(model, full_check=True)
    try:
        onnx.save_model(model, tmp)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


def export_onnx(policy: RecursiveCascadePolicy, path: str | os.PathLike, depth: int) -> Path:
    """Write the depth-``depth`` cascade of ``policy`` (put in eval mode) to ``path``; checked."""
    module = FixedDepthCascade(policy, depth)
    return export_graph(
        module,
        random_observations(policy, 2),
        path,
        [flat_name(key) for key in policy.in_keys],
        flat_name(ACTION_CHUNK),
        graph_metadata(policy, depth),
    )


def chunk_errors(
    policy: RecursiveCascadePolicy,
    run_onnx: RunOnnx,
    observations: Sequence[Tensor],
    depth: int,
    batch: int,
) -> np.ndarray:
    """|onnxruntime - eager| of each raw chunk ``[N, k**depth, A]`` for ``observations``
    (``in_keys`` order, ``[N, ...]``) run in batches of ``batch``.

    Each runtime runs all its batches in turn: interleaving them makes each one's idle worker
    threads spin against the other's.
    """
    policy.eval()
    n = observations[0].shape[0]
    batches = [[x[i : i + batch] for x in observations] for i in range(0, n, batch)]
    with torch.inference_mode():
        expected = [policy(*inputs, depth=depth).numpy() for inputs in batches]
    got = [run_onnx(*(x.numpy() for x in inputs)) for inputs in batches]
    return np.concatenate([np.abs(g - e) for g, e in zip(got, expected, strict=True)])


def max_abs_error(
    policy: RecursiveCascadePolicy,
    run_onnx: RunOnnx,
    observations: Sequence[Tensor],
    depth: int,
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


def export_record(
    policy: RecursiveCascadePolicy, path: Path, depth: int, session_inputs, **extra: Any
) -> dict[str, Any]:
    """What ``<model>.json`` records: the graph's contract and how it was made."""
    import onnxruntime

    return {
        "model": path.name,
        **graph_metadata(policy, depth),
        "inputs": session_inputs,
        "output": {
            "name": flat_name(ACTION_CHUNK),
            "shape": [BATCH_AXIS, len(output_timesteps(policy, depth)), policy.action_dim],
            "dtype": "float32",
        },
        "opset": OPSET,
        "exporter": EXPORTER,
        "torch": torch.__version__,
        "onnxruntime": onnxruntime.__version__,
        **extra,
    }


def quantized_path(path: str | os.PathLike, quantization: str) -> Path:
    """Where the ``quantization`` (e.g. ``"int8"``) model of ``path`` goes: ``<stem>_int8.onnx``."""
    path = Path(path)
    return path.with_name(f"{path.stem}_{quantization}{path.suffix}")


def _parity_entry(sources: dict[str, dict[str, Any]], tolerance: float | None) -> dict[str, Any]:
    worst = max(e for p in sources.values() for e in p["max_abs_err_by_batch"].values())
    return {
        "max_abs_err": worst,
        "parity": {
            "tolerance": tolerance,
            "units": "raw action",
            "against": "PyTorch eager (fp32)",
            "sources": sources,
        },
    }


def _check_tolerance(record: dict[str, Any], path: Path, tolerance: float | None) -> None:
    if tolerance is not None and record.get("max_abs_err", 0.0) > tolerance:
        raise ValueError(
            f"{path}: onnxruntime differs from PyTorch by {record['max_abs_err']:.3g} "
            f"(> {tolerance:g}) in raw action units; see {path.with_suffix('.json')}"
        )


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
            extras[name].update(_parity_entry(sources, bound))
    if timing_calls:
        timing = median_ms(
            policy, {name: rt.run for name, rt in runtimes.items()}, depth, calls=timing_calls
        )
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
        extras["onnxruntime"]["latency_batch1"] = {
            "torch_eager_ms": eager,
            "onnxruntime_ms": fp32,
            "speedup": eager / fp32,
            **common,
        }
        if quantization is not None:
            int8 = timing["onnxruntime_int8_ms"]
            extras["onnxruntime_int8"]["latency_batch1"] = {
                "torch_eager_ms": eager,
                "onnxruntime_fp32_ms": fp32,
                "onnxruntime_ms": int8,
                "speedup": eager / int8,
                "speedup_over_fp32": fp32 / int8,
                **common,
            }
    records = {}
    for name, runtime in runtimes.items():
        extra = extras[name]
        if name != "onnxruntime":
            extra = {"quantization": quantization, **extra}
            fp32_record = records["onnxruntime"]
            if "max_abs_err" in fp32_record:
                extra["fp32_max_abs_err"] = fp32_record["max_abs_err"]
        record = export_record(policy, runtime.path, depth, runtime.input_descriptions(), **extra)
        runtime.path.with_suffix(".json").write_text(json.dumps(record, indent=2))
        records[name] = record
    _check_tolerance(records["onnxruntime"], path, tolerance)
    if quantization is None:
        return records["onnxruntime"]
    _check_tolerance(
        records["onnxruntime_int8"], runtimes["onnxruntime_int8"].path, quantized_tolerance
    )
    return records["onnxruntime_int8"]
