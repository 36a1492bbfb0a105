"""The error of a demo file that cannot be used, naming the file, the demo and the key."""

from __future__ import annotations

__all__ = ["DatasetError", "dataset_error"]


class DatasetError(ValueError):
    """A robomimic file that cannot be used; the message names the file, the demo and the key."""


def dataset_error(path, demo: str | None, key: str | None, problem: str) -> DatasetError:
    where = ", ".join(
        p for p in (f"demo {demo!r}" if demo else "", f"key {key!r}" if key else "") if p
    )
    return DatasetError(f"{path}: {where + ': ' if where else ''}{problem}")
