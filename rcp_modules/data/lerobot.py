"""LeRobot datasets (format v3.0) in and out, through LeRobot's own ``LeRobotDataset``.

LeRobot's dataset class reads and writes a local directory (``meta/info.json``, parquet data,
images or mp4 videos, these decoded by :class:`~rcp_modules.data.video.VideoFrames`) without the
Hugging Face hub; TorchRL 0.14's ``LeRobotExperienceReplay`` reads hub snapshots only (its on-disk
reader starts from ``snapshot_download(repo_id)``), so a user's local directory goes through
LeRobot's class. The ``lerobot`` package pins torch < 2.11:
``bash scripts/install_lerobot.sh`` installs it without its dependencies, then the ones its
dataset class needs.

Names: a LeRobot feature ``observation.<name>`` is our observation ``<name>`` (``observation.state``
is ``state``), ``observation.images.<camera>`` our ``<camera>_image``, and ``action`` the actions.
Written by :func:`write_lerobot`, each of our observations keeps its own feature, and
``meta/robosuite.json`` keeps the file's ``env_args`` and filter keys, so that the env the demos
came from can be rebuilt.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image

from rcp_modules.data.errors import DatasetError
from rcp_modules.data.robomimic import (
    Episode,
    RobomimicWriter,
    read_env_args,
    read_masks,
    read_robomimic,
)
from rcp_modules.data.video import VideoFrames
from rcp_modules.keys import IMAGE_SUFFIX

__all__ = [
    "ROBOSUITE_META",
    "as_robomimic",
    "feature_name",
    "is_lerobot_dataset",
    "lerobot_dataset_class",
    "observation_of_feature",
    "read_lerobot",
    "write_lerobot",
]

ROBOSUITE_META = "meta/robosuite.json"
"""Where a dataset converted from a robomimic file keeps its ``env_args`` and filter keys."""
_IMAGES = "observation.images."


def lerobot_dataset_class() -> Any:
    """LeRobot's ``LeRobotDataset``, or an ImportError that says how to install it."""
    try:
        from lerobot.datasets.lerobot_dataset import LeRobotDataset
    except ImportError as error:
        raise ImportError(
            f"LeRobot datasets need the lerobot package ({error}): bash scripts/install_lerobot.sh"
        ) from None
    return LeRobotDataset


def is_lerobot_dataset(path: str | os.PathLike) -> bool:
    """Is ``path`` a LeRobot dataset directory (one with ``meta/info.json``)?"""
    return (Path(path) / "meta" / "info.json").is_file()


def feature_name(observation: str) -> str:
    """The LeRobot feature of one of our observations (``agentview_image``: an image)."""
    if observation.endswith(IMAGE_SUFFIX):
        return _IMAGES + observation[: -len(IMAGE_SUFFIX)]
    return f"observation.{observation}"


def observation_of_feature(feature: str) -> str | None:
    """Our observation name of a LeRobot feature; ``None`` for one that is not an observation."""
    if feature.startswith(_IMAGES):
        return feature[len(_IMAGES) :] + IMAGE_SUFFIX
    if feature.startswith("observation."):
        return feature[len("observation.") :]
    return None


def _features(episode: Episode) -> dict[str, dict]:
    features = {}
    for name, value in episode.obs.items():
        if name.endswith(IMAGE_SUFFIX):
            _, channels, height, width = value.shape  # [T, 3, H, W]
            shape, names = (height, width, channels), ["height", "width", "channels"]
            features[feature_name(name)] = {"dtype": "image", "shape": shape, "names": names}
        else:
            features[feature_name(name)] = {
                "dtype": "float32",
                "shape": value.shape[1:],
                "names": None,
            }
    features["action"] = {"dtype": "float32", "shape": episode.actions.shape[1:], "names": None}
    return features


def _frame(episode: Episode, t: int, task: str) -> dict[str, Any]:
    frame = {"action": np.asarray(episode.actions[t], np.float32), "task": task}
    for name, value in episode.obs.items():
        step = value[t]
        if name.endswith(IMAGE_SUFFIX):
            frame[feature_name(name)] = np.ascontiguousarray(np.moveaxis(step, 0, -1))  # [H, W, 3]
        else:
            frame[feature_name(name)] = np.asarray(step, np.float32)
    return frame


def write_lerobot(
    source: str | os.PathLike, out_dir: str | os.PathLike, repo_id: str | None = None
) -> Path:
    """The robomimic file ``source`` as a LeRobot dataset in ``out_dir`` (which must not exist):
    one episode per demo in file order, at the env's control frequency, the task's name as the
    task; ``meta/robosuite.json`` keeps ``env_args`` and the filter keys (by episode index)."""
    source, out_dir = Path(source), Path(out_dir)
    if out_dir.exists():
        raise FileExistsError(f"{out_dir} exists; LeRobot writes a new dataset directory")
    episodes = read_robomimic(source)
    env_args = read_env_args(source)
    kwargs = env_args.get("env_kwargs", {})
    robots = kwargs.get("robots", ["Panda"])
    dataset = lerobot_dataset_class().create(
        repo_id=repo_id or f"local/{source.stem}",
        fps=int(kwargs.get("control_freq", 20)),
        features=_features(episodes[0]),
        root=out_dir,
        robot_type="_".join(robots) if isinstance(robots, list) else str(robots),
        use_videos=False,
    )
    task = env_args.get("env_name", source.stem)
    for episode in episodes:
        for t in range(len(episode)):
            dataset.add_frame(_frame(episode, t, task))
        dataset.save_episode()
    dataset.finalize()
    index = {episode.name: i for i, episode in enumerate(episodes)}
    masks = {key: [index[n] for n in names] for key, names in read_masks(source).items()}
    (out_dir / ROBOSUITE_META).write_text(
        json.dumps({"env_args": env_args, "filter_keys": masks, "source": source.name}, indent=2)
    )
    return out_dir


def read_lerobot(root: str | os.PathLike, episodes: Sequence[int] | None = None) -> list[Episode]:
    """The episodes of the LeRobot dataset at ``root`` (all, or those ``episodes``) as
    :class:`~rcp_modules.data.robomimic.Episode` s named ``episode_<index>``; rewards and dones
    are zeros where the dataset has none."""
    root = Path(root)
    if not is_lerobot_dataset(root):
        raise DatasetError(f"{root}: not a LeRobot dataset (no meta/info.json)")
    info = json.loads((root / "meta" / "info.json").read_text())
    dataset = lerobot_dataset_class()(info.get("repo_id", f"local/{root.name}"), root=root)
    frames = dataset.hf_dataset.with_format(
        "arrow"
    )  # datasets' numpy formatter needs torchvision's VideoReader
    videos = set(dataset.meta.video_keys)
    features = {name: observation_of_feature(name) for name in dataset.meta.features}
    observations = {f: o for f, o in features.items() if o is not None and f not in videos}
    decoder = VideoFrames(dataset.meta.fps)
    out = []
    for row in range(dataset.meta.total_episodes):
        meta = dataset.meta.episodes[row]
        index = int(meta["episode_index"])
        if episodes is not None and index not in episodes:
            continue
        span = frames[int(meta["dataset_from_index"]) : int(meta["dataset_to_index"])]  # pyarrow
        obs = {name: _column(span, feature) for feature, name in observations.items()}
        timestamps = np.asarray(span.column("timestamp").to_pylist())
        for feature in sorted(videos):
            path = root / dataset.meta.get_video_file_path(index, feature)
            start = float(meta[f"videos/{feature}/from_timestamp"])
            obs[features[feature]] = decoder.at(path, start + timestamps)  # [T, 3, H, W]
        actions = _column(span, "action").astype(np.float32)
        n = len(actions)
        out.append(
            Episode(
                obs=obs,
                actions=actions,
                rewards=np.zeros(n, np.float32),
                dones=np.r_[np.zeros(n - 1, np.int64), 1],
                name=f"episode_{index}",
            )
        )
    return out


def _column(table: Any, feature: str) -> np.ndarray:
    """One feature of a pyarrow table of frames: ``[T, ...]``; images decoded to ``[T, 3, H, W]``
    uint8."""
    import pyarrow as pa  # with LeRobot's dependencies (scripts/install_lerobot.sh)

    column = table.column(feature)
    if pa.types.is_struct(column.type):  # an image: {"bytes", "path"}
        images = [np.asarray(Image.open(io.BytesIO(row["bytes"]))) for row in column.to_pylist()]
        return np.ascontiguousarray(np.moveaxis(np.stack(images), -1, -3)).astype(np.uint8)
    return np.asarray(column.to_pylist())


def as_robomimic(
    root: str | os.PathLike, cache_dir: str | os.PathLike, valid_fraction: float = 0.1
) -> Path:
    """The LeRobot dataset at ``root`` as a robomimic file in ``cache_dir`` (written once per
    version of its ``meta/info.json``), so that the recipes read it as any demo file: its
    ``env_args`` and filter keys from ``meta/robosuite.json``; without that file, no env (a
    dataset with no simulator behind it) and the last ``valid_fraction`` of the episodes for
    validation."""
    root = Path(root)
    info = (root / "meta" / "info.json").read_bytes()
    robosuite = root / ROBOSUITE_META
    meta = json.loads(robosuite.read_text()) if robosuite.is_file() else {}
    key = info + json.dumps([meta, valid_fraction], sort_keys=True).encode()
    out = Path(cache_dir) / f"lerobot_{root.name}_{hashlib.sha1(key).hexdigest()[:10]}.hdf5"
    if out.is_file():
        return out
    episodes = read_lerobot(root)
    names = [episode.name for episode in episodes]
    masks = None
    if meta.get("filter_keys"):
        masks = {key: [names[i] for i in rows] for key, rows in meta["filter_keys"].items()}
    out.parent.mkdir(parents=True, exist_ok=True)
    with RobomimicWriter(
        out, meta.get("env_args", {}), valid_fraction, {"lerobot": str(root)}, masks
    ) as writer:
        for episode in episodes:
            writer.add(episode, episode.name)
    return out
