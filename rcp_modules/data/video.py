"""Frames of the mp4 files of a LeRobot dataset's video features, decoded with PyAV.

LeRobot 0.4.4 decodes through torchcodec or torchvision's ``VideoReader``; neither is there beside
our torch pin (torchvision 0.29 has no ``VideoReader``), so we decode with PyAV (``av``, one of
the packages of ``scripts/install_lerobot.sh``) and look frames up by timestamp as LeRobot does.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from rcp_modules.data.errors import DatasetError

__all__ = ["VideoFrames"]


class VideoFrames:
    """Frames by timestamp from a dataset's mp4 files, one file decoded at a time.

    A LeRobot v3 file holds consecutive episodes, so reading the episodes in order decodes each
    file once. ``fps`` turns timestamps into frame numbers (LeRobot's frames sit at ``i / fps``).
    """

    def __init__(self, fps: float) -> None:
        self.fps = fps
        self.path: Path | None = None
        self.frames: dict[int, np.ndarray] = {}

    def at(self, path: Path, timestamps: np.ndarray) -> np.ndarray:
        """The frames of ``path`` at ``timestamps`` (seconds from the file's start):
        ``[T, 3, H, W]`` uint8 RGB."""
        if path != self.path:
            self.path, self.frames = path, self._decode(path)
        wanted = np.rint(np.asarray(timestamps, np.float64) * self.fps).astype(np.int64)
        missing = [int(n) for n in wanted if int(n) not in self.frames]
        if missing:
            raise DatasetError(
                f"{path}: no frame at {missing[0] / self.fps:.3f} s (frame {missing[0]}); the "
                f"file has frames {min(self.frames, default=0)}-{max(self.frames, default=-1)} "
                f"at {self.fps} fps"
            )
        return np.stack([self.frames[int(n)] for n in wanted])

    def _decode(self, path: Path) -> dict[int, np.ndarray]:
        try:
            import av
        except ImportError as error:
            raise ImportError(
                f"{path}: video features need PyAV ({error}): bash scripts/install_lerobot.sh"
            ) from None
        if not path.is_file():
            raise DatasetError(f"{path}: the dataset's video file is missing")
        frames = {}
        try:
            with av.open(str(path)) as container:
                for frame in container.decode(video=0):
                    rgb = frame.to_ndarray(format="rgb24")  # [H, W, 3]
                    frames[round(frame.time * self.fps)] = np.ascontiguousarray(
                        np.moveaxis(rgb, -1, 0)
                    )
        except av.error.FFmpegError as error:
            raise DatasetError(f"{path}: cannot decode the video ({error})") from None
        return frames
