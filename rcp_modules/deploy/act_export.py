"""The ACT baseline at inference as one ONNX graph: TorchRL's ``ACTModel`` with its CVAE latent at
the prior mean (``z = 0``: no CVAE encoder in the graph), as ``ACTPolicy`` runs it.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn
from torchrl.modules.models import ACTModel

from rcp_modules.baselines.act import ACTPolicy
from rcp_modules.benchmarking import TIMING_PROTOCOL, interleaved_median_ms, machine
from rcp_modules.deploy.onnx_export import (
    BATCH_AXIS,
    EXPORTER,
    OPSET,
    export_graph,
    random_observations,
)
from rcp_modules.deploy.onnx_parity import check_tolerance, parity_entry
from rcp_modules.files import write_atomic
from rcp_modules.keys import ACTION_CHUNK, flat_name

__all__ = ["ACTChunk", "act_metadata", "export_act", "export_act_for_acting"]


class ACTChunk(nn.Module):
    """An ``ACTModel``'s inference chunk: flat observation ``[B, obs_dim]`` to ``[B, chunk_size, A]``."""

    def __init__(self, model: ACTModel) -> None:
        super().__init__()
        self.model = model

    def forward(self, observation: Tensor) -> Tensor:
        chunk, _, _ = self.model(observation)  # [B, H, A]; mu = log_var = z = 0
        return chunk


def act_metadata(policy: ACTPolicy) -> dict[str, Any]:
    """The facts an ACT graph carries (``metadata_props``): every row is a consecutive action."""
    return {
        "policy": "act",
        "horizon": policy.horizon,
        "action_dim": policy.action_dim,
        "output_timesteps": list(range(policy.horizon)),
    }


def export_act(policy: ACTPolicy, path: str | os.PathLike) -> Path:
    """Write ``policy`` (put in eval mode) at inference to ``path``: raw observations named after
    their keys (``flat_name``, ``in_keys`` order, dynamic batch) to the raw ``action_chunk``
    ``[B, chunk_size, A]``; :class:`~rcp_modules.deploy.onnx_policy.OnnxPolicy` runs it."""
    return export_graph(
        policy,
        random_observations(policy.eval(), 2),
        path,
        [flat_name(key) for key in policy.in_keys],
        flat_name(ACTION_CHUNK),
        act_metadata(policy),
    )


def export_act_for_acting(
    policy: ACTPolicy,
    path: str | os.PathLike,
    quantize: str | None = None,
    tolerance: float = 1e-4,
    n_observations: int = 100,
    timing_calls: int = 20,
) -> dict[str, Any]:
    """``eval.backend=onnx``'s graph of an ACT policy (:func:`export_act`), checked against eager
    on ``n_observations`` random observations in batches of 1 and 8 and timed against it at
    batch 1; the record, also written to ``<path without .onnx>.json``; raises ``ValueError``
    beyond ``tolerance`` (raw action units), after writing the record."""
    from rcp_modules.deploy.onnx_policy import OnnxPolicy

    if quantize is not None:
        raise ValueError(f"eval.quantize={quantize}: ACT's graph is exported in fp32 only")
    path = export_act(policy, path)
    runtime = OnnxPolicy(path)
    observations = random_observations(policy, n_observations, torch.Generator().manual_seed(0))
    with torch.inference_mode():
        expected = policy(*observations).numpy()  # [N, chunk_size, A]
    by_batch = {}
    for batch in (1, 8):
        errors = [
            np.abs(runtime.run(*(x[i : i + batch].numpy() for x in observations)) - expected[i : i + batch]).max()
            for i in range(0, n_observations, batch)
        ]  # fmt: skip
        by_batch[batch] = float(max(errors))
    sources = {"random": {"n": n_observations, "max_abs_err_by_batch": by_batch}}
    record = {
        "model": path.name,
        **act_metadata(policy),
        "inputs": runtime.input_descriptions(),
        "output": {
            "name": flat_name(ACTION_CHUNK),
            "shape": [BATCH_AXIS, policy.horizon, policy.action_dim],
            "dtype": "float32",
        },
        **parity_entry(sources, tolerance),
        "opset": OPSET,
        "exporter": EXPORTER,
        "torch": torch.__version__,
        "latency_batch1": _latency(policy, runtime, timing_calls),
    }
    write_atomic(path.with_suffix(".json"), json.dumps(record, indent=2))
    check_tolerance(record, path, tolerance)
    return record


def _latency(policy: ACTPolicy, runtime: Any, calls: int) -> dict[str, Any]:
    """Median ms per chunk at batch 1, eager and onnxruntime timed in one interleaved run."""
    inputs = random_observations(policy, 1)
    arrays = [x.numpy() for x in inputs]
    with torch.inference_mode():
        timed = interleaved_median_ms(
            {"torch_eager_ms": lambda: policy(*inputs), "onnxruntime_ms": lambda: runtime.run(*arrays)},
            calls=calls,
        )  # fmt: skip
    eager, ort = timed["torch_eager_ms"]["median_ms"], timed["onnxruntime_ms"]["median_ms"]
    return {
        "torch_eager_ms": eager,
        "onnxruntime_ms": ort,
        "speedup": eager / ort,
        "timed_calls": timed["torch_eager_ms"]["timed_calls"],
        "torch_threads": torch.get_num_threads(),
        "onnxruntime_intra_op_threads": runtime.threads,
        "method": f"{TIMING_PROTOCOL}; torch eager under inference_mode, onnxruntime "
        "CPUExecutionProvider with every graph optimisation; both in one run",
        "machine": machine(),
    }
