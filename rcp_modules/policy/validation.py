"""Input checks that name the bad entry, what was expected and what arrived."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict.utils import NestedKey
from torch import Tensor

from rcp_modules.keys import key_name

__all__ = ["check_batch", "check_input", "missing_keys_error"]


def _is_tracing() -> bool:
    return (
        torch.jit.is_tracing()
        or torch.onnx.is_in_onnx_export()
        or torch.compiler.is_compiling()
        or torch.compiler.is_exporting()
        or (torch.cuda.is_initialized() and torch.cuda.is_current_stream_capturing())
    )


def _shape(shape: Sequence[int | str]) -> str:
    return "[" + ", ".join(str(s) for s in shape) + "]"


def check_input(
    key: NestedKey, x: Tensor, trailing: Sequence[int], dtype: torch.dtype | None = None
) -> None:
    """Raise ``ValueError`` unless ``x`` is ``[..., *trailing]`` (of ``dtype``) and free of NaN.

    Checks are skipped while a graph is being traced, exported or captured (CUDA graphs): they
    are data-dependent.
    """
    if _is_tracing():
        return
    name = key_name(key)
    if not isinstance(x, Tensor):
        raise ValueError(f"observation {name}: expected a tensor, got {type(x).__name__}")
    n = len(trailing)
    if x.ndim < n or tuple(x.shape[x.ndim - n :]) != tuple(trailing):
        raise ValueError(
            f"observation {name}: expected shape {_shape(['...', *trailing])}, "
            f"got {_shape(list(x.shape))}"
        )
    if dtype is not None and x.dtype != dtype:
        raise ValueError(f"observation {name}: expected dtype {dtype}, got {x.dtype}")
    if x.is_floating_point() and torch.isnan(x).any():
        raise ValueError(f"observation {name}: contains NaN (shape {_shape(list(x.shape))})")


def check_batch(keys: Sequence[NestedKey], batch_shapes: Sequence[torch.Size]) -> None:
    """All inputs of one call must share their leading (batch) dimensions."""
    if _is_tracing() or len(set(batch_shapes)) <= 1:
        return
    listed = ", ".join(
        f"{key_name(k)}: {_shape(list(s))}" for k, s in zip(keys, batch_shapes, strict=True)
    )
    raise ValueError(f"observations disagree on their batch dimensions ({listed})")


def missing_keys_error(
    missing: Sequence[NestedKey],
    shapes: dict[NestedKey, tuple[tuple[int, ...], torch.dtype]],
    tensordict,
) -> ValueError:
    """The error for observations a policy needs and a tensordict lacks."""
    expected = {
        k: f"{_shape(['...', *shapes[k][0]])} {str(shapes[k][1]).removeprefix('torch.')}"
        for k in missing
    }
    present = sorted(tensordict.keys(include_nested=True, leaves_only=True), key=str)
    return ValueError(
        f"missing observation keys {list(missing)} (expected {expected}); "
        f"the tensordict has {present}"
    )
