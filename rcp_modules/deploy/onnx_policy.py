"""An exported policy (a cascade from ``export/to_onnx.py``, ACT's chunk, Diffusion Policy's
denoising chain) as a TorchRL actor running on ONNX Runtime."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey

from rcp_modules.baselines.diffusion_schedule import draw_noise
from rcp_modules.keys import ACTION_CHUNK, key_name, nested_key
from rcp_modules.policy.validation import check_batch, check_input, missing_keys_error

__all__ = ["METADATA_PREFIX", "ONNX_DTYPES", "OnnxPolicy", "session_options"]

ONNX_DTYPES = {"tensor(float)": torch.float32, "tensor(uint8)": torch.uint8}
METADATA_PREFIX = "rcp."


def session_options(threads: int | None = None):
    """onnxruntime options: every graph optimisation, ``threads`` intra-op threads (None: torch's)."""
    import onnxruntime as ort

    options = ort.SessionOptions()
    options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    options.intra_op_num_threads = threads or torch.get_num_threads()
    options.inter_op_num_threads = 1
    options.log_severity_level = 3
    return options


class OnnxPolicy(TensorDictModuleBase):
    """Raw observations from a TensorDict to ``"action_chunk"`` ``[..., H, A]``.

    Same keys as :class:`~rcp_modules.policy.cascade.CascadeActor`, so the executors
    (:class:`~rcp_modules.policy.execution.TemporalEnsembleActor`, ``chunk_executor``) wrap it alike.
    Inputs of the wrong shape or dtype raise ``ValueError`` naming the key; any leading batch
    shape is flattened into the graph's batch axis and restored on the output. A graph whose
    metadata names a ``noise`` input (Diffusion Policy's chain) gets it drawn from torch's
    generator on each call, as the eager policy draws it; it is not one of the ``in_keys``.
    """

    def __init__(
        self,
        path: str | os.PathLike,
        threads: int | None = None,
        out_key: NestedKey = ACTION_CHUNK,
    ) -> None:
        super().__init__()
        import onnxruntime as ort

        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"{path}: no such ONNX model")
        try:
            self.session = ort.InferenceSession(
                str(path), session_options(threads), providers=["CPUExecutionProvider"]
            )
        except Exception as error:  # onnxruntime raises its own, unrelated exception types
            raise ValueError(f"{path}: not a loadable ONNX model ({error})") from error
        self.path = path
        self.threads = threads or torch.get_num_threads()
        meta = self.session.get_modelmeta().custom_metadata_map
        self.metadata: dict[str, Any] = {
            k.removeprefix(METADATA_PREFIX): json.loads(v)
            for k, v in meta.items()
            if k.startswith(METADATA_PREFIX)
        }
        inputs = self.session.get_inputs()
        self._names = [i.name for i in inputs]
        noise = self.metadata.get("noise", {}).get("input")
        self.noise_shape = next((tuple(i.shape[1:]) for i in inputs if i.name == noise), None)
        """``[draws, ...]`` of the noise input the policy draws itself; ``None``: none."""
        observed = [i for i in inputs if i.name != noise]
        self.in_keys = [nested_key(i.name) for i in observed]
        self.out_keys = [out_key]
        self.input_shapes = {}
        for key, spec in zip(self.in_keys, observed, strict=True):
            if spec.type not in ONNX_DTYPES:
                raise ValueError(f"{path}: input {spec.name} has unsupported type {spec.type}")
            self.input_shapes[key] = (tuple(spec.shape[1:]), ONNX_DTYPES[spec.type])

    @property
    def horizon(self) -> int:
        """Rows of the output chunk (the horizon, or the coarse anchors below full depth)."""
        return self.session.get_outputs()[0].shape[1]

    @property
    def action_horizon(self) -> int:
        """Consecutive actions per chunk; refused below the model's depth (coarse anchors)."""
        depth, model_depth = self.metadata.get("depth"), self.metadata.get("model_depth")
        if depth != model_depth:
            raise ValueError(
                f"{self.path}: exported at depth {depth} of {model_depth}; its chunk holds "
                "coarse anchors, not consecutive actions: export the full depth to act"
            )
        return self.horizon

    def input_descriptions(self) -> list[dict[str, Any]]:
        return [
            {
                "name": spec.name,
                "shape": list(spec.shape),
                "dtype": str(ONNX_DTYPES[spec.type]).removeprefix("torch."),
            }
            for spec in self.session.get_inputs()
        ]

    def run(self, *arrays: np.ndarray) -> np.ndarray:
        """The chunk ``[B, H, A]`` for numpy inputs ``[B, ...]`` ordered as ``in_keys``, then the
        noise where the graph has a noise input."""
        if len(arrays) != len(self._names):
            raise ValueError(
                f"expected {len(self._names)} inputs {self.in_keys}, got {len(arrays)}"
            )
        return self.session.run(None, dict(zip(self._names, arrays, strict=True)))[0]

    def check(self, *inputs: torch.Tensor) -> torch.Size:
        """Validate tensors ordered as ``in_keys``; returns their common leading batch shape."""
        batch_shapes = []
        for key, x in zip(self.in_keys, inputs, strict=True):
            shape, dtype = self.input_shapes[key]
            check_input(key, x, shape, dtype=dtype)
            batch_shapes.append(x.shape[: x.ndim - len(shape)])
        check_batch(self.in_keys, batch_shapes)
        return batch_shapes[0]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        missing = [key for key in self.in_keys if tensordict.get(key, None) is None]
        if missing:
            raise missing_keys_error(missing, self.input_shapes, tensordict)
        inputs = [tensordict.get(key) for key in self.in_keys]
        batch = self.check(*inputs)
        arrays = [
            x.detach().cpu().reshape(-1, *self.input_shapes[key][0]).numpy()
            for key, x in zip(self.in_keys, inputs, strict=True)
        ]
        if self.noise_shape is not None:
            draws, *shape = self.noise_shape
            arrays.append(draw_noise(draws, (arrays[0].shape[0], *shape)).numpy())
        chunk = torch.from_numpy(self.run(*arrays))  # [B, H, A]
        device = inputs[0].device
        tensordict.set(self.out_keys[0], chunk.reshape(*batch, *chunk.shape[1:]).to(device))
        return tensordict

    def __repr__(self) -> str:
        keys = ", ".join(key_name(k) for k in self.in_keys)
        return f"{type(self).__name__}({self.path.name}, in_keys=[{keys}], horizon={self.horizon})"
