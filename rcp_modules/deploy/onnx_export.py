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
    policy: RecursiveCascadePolicy, n: int, generator: torch.Generator | None = None
) -> list[Tensor]:
    """``n`` raw observations per input (``in_keys`` order), drawn around the policy's statistics."""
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
    }


def export_onnx(policy: RecursiveCascadePolicy, path: str | os.PathLike, depth: int) -> Path:
    """Write the depth-``depth`` cascade of ``policy`` (put in eval mode) to ``path``; checked."""
    import onnx

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    module = FixedDepthCascade(policy, depth).eval()
    names = [flat_name(key) for key in policy.in_keys]
    batch = torch.export.Dim(BATCH_AXIS, min=1, max=65536)
    example = tuple(random_observations(policy, 2))  # batch 2: torch.export specialises 0 and 1
    tmp = path.with_name(f".{path.name}.tmp")
    logging.getLogger("onnx_ir").setLevel(logging.WARNING)  # per-initializer INFO lines
    with (
        torch.no_grad(),
        contextlib.redirect_stdout(io.StringIO()),  # the exporter's progress lines
        warnings.catch_warnings(),
    ):
        warnings.filterwarnings("ignore", message=".*will not be used, since it shares")
        program = torch.onnx.export(
            module,
            example,
            dynamo=True,
            input_names=names,
            output_names=[flat_name(ACTION_CHUNK)],
            dynamic_shapes=(tuple({0: batch} for _ in names),),
            opset_version=OPSET,
            external_data=False,
            verbose=False,
        )
    model = program.model_proto
    for key, value in graph_metadata(policy, depth).items():
        entry = model.metadata_props.add()
        entry.key, entry.value = METADATA_PREFIX + key, json.dumps(value)
    onnx.checker.check_model(model, full_check=True)
    try:
        onnx.save_model(model, tmp)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


def max_abs_error(
    policy: RecursiveCascadePolicy,
    run_onnx: RunOnnx,
    observations: Sequence[Tensor],
    depth: int,
    batch_sizes: Sequence[int] = (1, 8),
) -> dict[int, float]:
    """Largest |onnxruntime - eager| over ``observations`` (``in_keys`` order, ``[N, ...]``), per batch size.

    Each runtime
    runs all its batches in turn: interleaving them makes each one's idle worker threads spin
    against the other's.
    """
    policy.eval()
    n = observations[0].shape[0]
    errors = {}
    for batch in batch_sizes:
        batches = [[x[i : i + batch] for x in observations] for i in range(0, n, batch)]
        with torch.inference_mode():
            expected = [policy(*inputs, depth=depth).numpy() for inputs in batches]
        got = [run_onnx(*(x.numpy() for x in inputs)) for inputs in batches]
        errors[batch] = max(float(np.abs(g - e).max()) for g, e in zip(got, expected, strict=True))
    return errors


def median_ms(
    policy: RecursiveCascadePolicy, run_onnx: RunOnnx, depth: int, calls: int = 200
) -> dict[str, float]:
    """Median milliseconds per chunk at batch 1 for torch eager and onnxruntime (and the call
    counts), on one random observation, with :func:`~rcp_modules.benchmarking.interleaved_median_ms`."""
    policy.eval()
    inputs = random_observations(policy, 1)
    arrays = [x.numpy() for x in inputs]
    timed = interleaved_median_ms(
        {
            "torch_eager_ms": lambda: policy(*inputs, depth=depth),
            "onnxruntime_ms": lambda: run_onnx(*arrays),
        },
        calls=calls,
    )
    medians = {name: t["median_ms"] for name, t in timed.items()}
    counts = timed["onnxruntime_ms"]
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


def export_and_check(
    policy: RecursiveCascadePolicy,
    path: str | os.PathLike,
    depth: int,
    observations: dict[str, Sequence[Tensor]] | None = None,
    threads: int | None = None,
    timing_calls: int = 200,
    tolerance: float = 1e-4,
) -> dict[str, Any]:
    """Export, check parity on each named set of ``observations``, time both runtimes, and write
    the record to ``<path without .onnx>.json``; returns the record.

    Raises ``ValueError`` when onnxruntime and eager differ by more than ``tolerance``.
    """
    from rcp_modules.deploy.onnx_policy import OnnxPolicy

    path = export_onnx(policy, path, depth)
    runtime = OnnxPolicy(path, threads)
    extra: dict[str, Any] = {}
    if observations:
        parity = {
            source: {
                "n": int(obs[0].shape[0]),
                "max_abs_err_by_batch": max_abs_error(policy, runtime.run, obs, depth),
            }
            for source, obs in observations.items()
        }
        worst = max(e for p in parity.values() for e in p["max_abs_err_by_batch"].values())
        extra["max_abs_err"] = worst
        extra["parity"] = {"tolerance": tolerance, "units": "raw action", "sources": parity}
    if timing_calls:
        timing = median_ms(policy, runtime.run, depth, calls=timing_calls)
        extra["latency_batch1"] = {
            **timing,
            "speedup": timing["torch_eager_ms"] / timing["onnxruntime_ms"],
            "torch_threads": torch.get_num_threads(),
            "onnxruntime_intra_op_threads": runtime.threads,
            "method": f"{TIMING_PROTOCOL}; torch eager under inference_mode, onnxruntime "
            "CPUExecutionProvider with every graph optimisation",
            "machine": machine(),
        }
    record = export_record(policy, path, depth, runtime.input_descriptions(), **extra)
    path.with_suffix(".json").write_text(json.dumps(record, indent=2))
    if extra.get("max_abs_err", 0.0) > tolerance:
        raise ValueError(
            f"{path}: onnxruntime differs from PyTorch by {extra['max_abs_err']:.3g} "
            f"(> {tolerance:g}) in raw action units; see {path.with_suffix('.json')}"
        )
    return record
