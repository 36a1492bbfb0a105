"""The checks every demo of a file passes, on h5py and numpy alone: a bad file is refused in
seconds, before torch or a simulator is imported (``check_demo_file``, run by the recipes first),
and by the same checks again as the reader loads it."""

from __future__ import annotations

import os
from pathlib import Path

import h5py
import numpy as np

from rcp_modules.data.errors import dataset_error, open_demo_file, read_dataset
from rcp_modules.keys import IMAGE_SUFFIX

__all__ = ["check_demo_file", "checked_actions", "checked_values"]


def check_demo_file(path: str | os.PathLike | None) -> None:
    """Refuse a demo file HDF5 cannot open, one with no demos, or a demo whose actions or float
    observations are missing, empty, of the wrong length, NaN or inf; ``None`` (no file) and a
    LeRobot dataset directory pass."""
    if path is None:
        return
    if (Path(path) / "meta" / "info.json").is_file():
        return  # a LeRobot dataset: checked as the recipe converts it (rcp_modules.data.lerobot)
    with open_demo_file(path) as f:
        if "data" not in f:
            raise dataset_error(path, None, "data", "missing group 'data'")
        if not len(f["data"]):
            raise dataset_error(path, None, "data", "no demos")
        for name, group in f["data"].items():
            if "actions" not in group:
                raise dataset_error(path, name, "actions", "missing dataset 'actions'")
            n = len(checked_actions(path, group, name))
            for key, dataset in group.get("obs", {}).items():
                if dataset.dtype.kind == "f":
                    checked_values(
                        path, name, f"obs/{key}", read_dataset(path, name, f"obs/{key}", dataset), n
                    )


def checked_actions(path, group: h5py.Group, name: str) -> np.ndarray:
    """A demo's ``actions`` as float32 ``[T, A]``, checked: numeric, non-empty, finite, as long
    as its ``num_samples`` says."""
    actions = np.asarray(read_dataset(path, name, "actions", group["actions"]))
    if actions.dtype.kind not in "fiu":
        raise dataset_error(
            path, name, "actions", f"expected a float array, got dtype {actions.dtype}"
        )
    actions = actions.astype(np.float32)
    if actions.ndim != 2 or len(actions) == 0:
        raise dataset_error(
            path,
            name,
            "actions",
            f"expected a non-empty [T, A] array, got shape {list(actions.shape)}",
        )
    if not np.isfinite(actions).all():
        step = int(np.nonzero(~np.isfinite(actions).all(axis=1))[0][0])
        raise dataset_error(path, name, "actions", f"NaN or inf at step {step}")
    declared = group.attrs.get("num_samples")
    if declared is not None and int(declared) != len(actions):
        raise dataset_error(
            path,
            name,
            "num_samples",
            f"attribute says {int(declared)} steps, 'actions' has {len(actions)}",
        )
    return actions


def checked_values(
    path, demo: str, key: str, value: np.ndarray, n: int, keep_precision: bool = False
) -> np.ndarray:
    """``demo``'s ``key`` checked: numeric (uint8 for images), ``n`` steps long, finite; floats
    as float32 unless ``keep_precision``."""
    value = np.asarray(value)
    if key.endswith(IMAGE_SUFFIX) and value.dtype != np.uint8:
        raise dataset_error(path, demo, key, f"expected uint8 images, got dtype {value.dtype}")
    if value.dtype.kind not in "fiub":
        raise dataset_error(path, demo, key, f"expected a numeric array, got dtype {value.dtype}")
    if value.ndim == 0 or len(value) != n:
        raise dataset_error(
            path, demo, key, f"has {len(value) if value.ndim else 0} steps, 'actions' has {n}"
        )
    if value.dtype.kind == "f" and not np.isfinite(value).all():
        raise dataset_error(path, demo, key, "contains NaN or inf")
    if value.dtype.kind == "f" and not keep_precision:
        value = value.astype(np.float32)
    return value
