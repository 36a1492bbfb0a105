"""A fixed-depth cascade as one ONNX graph and its record (:mod:`~rcp_modules.deploy.onnx_parity`
checks it against PyTorch and times both).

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
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from torch import Tensor, nn

from rcp_modules.deploy.onnx_policy import METADATA_PREFIX
from rcp_modules.files import AtomicTarget
from rcp_modules.keys import ACTION_CHUNK, flat_name
from rcp_modules.policy.cascade import RecursiveCascadePolicy
from rcp_modules.policy.normalize import MinMax, ZScore

if TYPE_CHECKING:
    import onnx

__all__ = [
    "BATCH_AXIS",
    "EXPORTER",
    "OPSET",
    "FixedDepthCascade",
    "RunOnnx",
    "export_graph",
    "export_onnx",
    "export_record",
    "graph_metadata",
    "output_timesteps",
    "quantized_path",
    "random_observations",
    "save_checked",
]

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
    """``n`` raw observations per input (``in_keys`` order), drawn around the policy's statistics
    (normal around a z-score's mean, or its min-max range's centre, one spread wide).

    ``policy``: a ``RecursiveCascadePolicy`` or a flat-state baseline (``input_shapes()``,
    ``normalizers`` and ``action_normalizer``)."""
    normalizers = policy.normalizers
    inputs = []
    for key, (shape, dtype) in policy.input_shapes().items():
        if dtype == torch.uint8:
            inputs.append(
                torch.randint(0, 256, (n, *shape), dtype=torch.uint8, generator=generator)
            )
            continue
        centre, spread = _centre_and_spread(normalizers.get(key, policy.action_normalizer))
        inputs.append(centre + spread * torch.randn(n, *shape, generator=generator))
    return inputs


def _centre_and_spread(normalizer: ZScore | MinMax) -> tuple[Tensor, Tensor]:
    if isinstance(normalizer, MinMax):
        return normalizer.low + normalizer.span / 2, normalizer.span / 2
    return normalizer.mean, normalizer.std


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


def _batch_axes(module: nn.Module, n_inputs: int, batch, static: Sequence[int] = ()) -> tuple:
    """``dynamic_shapes`` with axis 0 of each input as ``batch`` (but the ``static`` ones), for
    ``forward(*inputs)`` or ``forward(a, b, ...)``."""
    axes = tuple(None if i in static else {0: batch} for i in range(n_inputs))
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
    static_inputs: Sequence[int] = (),
) -> Path:
    """Write ``module`` (put in eval mode) called on ``example`` to ``path`` as one checked graph.

    Every input's first axis is the dynamic batch axis, but those of the inputs at the positions
    ``static_inputs``; ``example`` should hold a batch of 2 (``torch.export`` specialises 0 and
    1). ``metadata`` lands in ``metadata_props`` under the ``rcp.`` prefix, JSON-encoded.
    """
    batch = torch.export.Dim(BATCH_AXIS, min=1, max=65536)
    for name in ("onnx_ir", "onnxscript"):  # per-initializer and per-rewrite INFO lines
        logging.getLogger(name).setLevel(logging.WARNING)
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
            dynamic_shapes=_batch_axes(module, len(input_names), batch, static_inputs),
            opset_version=OPSET,
            external_data=False,
            verbose=False,
        )
    return save_checked(program.model_proto, path, metadata)


def save_checked(
    model: onnx.ModelProto, path: str | os.PathLike, metadata: dict[str, Any] | None = None
) -> Path:
    """Write ``model`` to ``path`` (atomically) with ``metadata`` in ``metadata_props`` (the
    ``rcp.`` prefix, JSON values), after ``onnx.checker``'s full check."""
    import onnx

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    for key, value in (metadata or {}).items():
        entry = model.metadata_props.add()
        entry.key, entry.value = METADATA_PREFIX + key, json.dumps(value)
    onnx.checker.check_model(model, full_check=True)
    with AtomicTarget(path) as tmp:
        onnx.save_model(model, str(tmp))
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
