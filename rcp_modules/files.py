"""Files that appear whole or not at all: a reader never sees half a checkpoint, graph or summary."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from types import TracebackType

__all__ = ["AtomicTarget", "write_atomic"]


class AtomicTarget:
    """A hidden temporary file beside ``path`` that replaces ``path`` on :meth:`commit`.

    Write to :attr:`tmp` (any writer that takes a path: ``torch.save``, ``onnx.save_model``,
    ``h5py.File``), then :meth:`commit` (flushed to disk, then ``os.replace``) or
    :meth:`discard`. As a context manager it yields :attr:`tmp` and commits unless the block
    raised.
    """

    def __init__(self, path: str | os.PathLike) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(
            prefix=f".{self.path.name}.", suffix=".tmp", dir=self.path.parent
        )
        os.close(fd)
        self.tmp = Path(tmp)

    def commit(self) -> Path:
        with open(self.tmp, "rb") as f:
            os.fsync(f.fileno())
        os.replace(self.tmp, self.path)
        return self.path

    def discard(self) -> None:
        self.tmp.unlink(missing_ok=True)

    def __enter__(self) -> Path:
        return self.tmp

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        if exc_type is None:
            self.commit()
        else:
            self.discard()


def write_atomic(path: str | os.PathLike, content: str | bytes) -> Path:
    """Write ``content`` (text or bytes) to ``path`` through an :class:`AtomicTarget`."""
    with AtomicTarget(path) as tmp:
        if isinstance(content, bytes):
            tmp.write_bytes(content)
        else:
            tmp.write_text(content)
    return Path(path)
