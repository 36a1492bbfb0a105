"""The ACT baseline at inference as one ONNX graph: TorchRL's ``ACTModel`` with its CVAE latent at
the prior mean (``z = 0``: no CVAE encoder in the graph), as ``ACTPolicy`` runs it.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from torch import Tensor, nn
from torchrl.modules.models import ACTModel

from rcp_modules.baselines.act import ACTPolicy
from rcp_modules.deploy.onnx_export import export_graph, random_observations
from rcp_modules.keys import ACTION_CHUNK, flat_name

__all__ = ["ACTChunk", "act_metadata", "export_act"]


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
