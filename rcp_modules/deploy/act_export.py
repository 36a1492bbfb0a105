"""The ACT baseline at inference as one ONNX graph: TorchRL's ``ACTModel`` with its CVAE latent at
the prior mean (``z = 0``: no CVAE encoder in the graph), as ``ACTPolicy`` runs it.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import torch
from torch import Tensor, nn
from torchrl.modules.models import ACTModel

from rcp_modules.baselines.act import ACTPolicy
from rcp_modules.deploy.onnx_export import export_graph, random_observations
from rcp_modules.deploy.onnx_parity import (
    baseline_record,
    batch1_latency,
    max_abs_error,
    parity_entry,
)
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
    by_batch = max_abs_error(policy, runtime.run, observations, None)
    sources = {"random": {"n": n_observations, "max_abs_err_by_batch": by_batch}}
    return baseline_record(
        path,
        runtime,
        act_metadata(policy),
        (policy.horizon, policy.action_dim),
        parity_entry(sources, tolerance),
        (lambda: _latency(policy, runtime, timing_calls)) if timing_calls else None,
        tolerance,
    )


def _latency(policy: ACTPolicy, runtime: Any, calls: int) -> dict[str, Any]:
    inputs = random_observations(policy, 1)
    arrays = [x.numpy() for x in inputs]
    return batch1_latency(
        lambda: policy(*inputs), lambda: runtime.run(*arrays), runtime.threads, calls
    )
