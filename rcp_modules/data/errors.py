"""The error of a demo file that cannot be used, naming the file, the demo and the key."""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager

import h5py
import numpy as np

__all__ = ["DatasetError", "dataset_error", "open_demo_file", "read_dataset"]


class DatasetError(ValueError):
    """A robomimic file that cannot be used; the message names the file, the demo and the key."""


def dataset_error(path, demo: str | None, key: str | None, problem: str) -> DatasetError:
    where = ", ".join(
        p for p in (f"demo {demo!r}" if demo else "", f"key {key!r}" if key else "") if p
    )
    return DatasetError(f"{path}: {where + ': ' if where else ''}{problem}")


@contextmanager
def open_demo_file(path: str | os.PathLike) -> Iterator[h5py.File]:
    """``path`` opened read-only; a file HDF5 cannot open (truncated, corrupt, not HDF5) is a
    :class:`DatasetError` that names it and says what to do."""
    try:
        f = h5py.File(path, "r")
    except FileNotFoundError:
        raise DatasetError(f"{path}: no such file") from None
    except OSError as error:
        raise DatasetError(
            f"{path}: not a readable HDF5 file ({error}); it may be truncated or corrupt: "
            "copy or collect it again"
        ) from None
    with f:
        yield f


def read_dataset(path, demo: str, key: str, dataset: h5py.Dataset) -> np.ndarray:
    """All of ``dataset`` (``demo``'s ``key``); a read that fails part-way (a damaged chunk) is a
    :class:`DatasetError` naming the file, the demo and the key."""
    try:
        return dataset[()]
    except OSError as error:
        raise dataset_error(
            path, demo, key, f"cannot be read ({error}): the file is damaged"
        ) from None
