"""robomimic HDF5 files: writer and reader.

Layout (robomimic's): ``data`` (attrs ``total``, ``env_args`` as JSON) holding ``demo_N``
groups (attrs ``num_samples``, ``model_file``) with ``obs/<key>``, ``next_obs/<key>``,
``actions``, ``states``, ``rewards``, ``dones``; ``mask/train`` and ``mask/valid`` list demo names.
Images are stored robomimic-style as uint8 ``[T, H, W, 3]``, upright; the reader returns them
as ``[T, 3, H, W]``, the data contract's layout. Observations are named as robomimic names them
in files and as robosuite names them everywhere else (``data/env_meta.py`` holds the map): the
writer takes and the reader returns robosuite's names.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import h5py
import numpy as np

from rcp_modules.data.anchors import derive_anchor
from rcp_modules.data.env_meta import FORMAT_VERSION, RCP_ATTR, DatasetEnv, dataset_env, robot_names
from rcp_modules.data.errors import DatasetError, dataset_error, open_demo_file, read_dataset
from rcp_modules.data.obs_names import env_obs_name, file_obs_name
from rcp_modules.data.validate import checked_actions, checked_values
from rcp_modules.files import AtomicTarget
from rcp_modules.keys import ANCHOR_NAME, IMAGE_SUFFIX

__all__ = [
    "Episode",
    "RobomimicWriter",
    "demo_names",
    "from_file_layout",
    "observation_names",
    "read_dataset_env",
    "read_env_args",
    "read_masks",
    "read_meta",
    "read_robomimic",
]


@dataclass
class Episode:
    """One demonstration: per-step arrays, all of length ``T``; images ``[T, 3, H, W]`` uint8."""

    obs: dict[str, np.ndarray]
    actions: np.ndarray
    rewards: np.ndarray
    dones: np.ndarray
    states: np.ndarray | None = None
    next_obs: dict[str, np.ndarray] | None = None
    model_file: str | None = None
    name: str = ""
    attrs: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.actions)


def _to_file_layout(name: str, value: np.ndarray) -> np.ndarray:
    return (
        np.ascontiguousarray(np.moveaxis(value, -3, -1)) if name.endswith(IMAGE_SUFFIX) else value
    )


def from_file_layout(name: str, value: np.ndarray) -> np.ndarray:
    """An array as stored to the data contract's layout (images ``[..., 3, H, W]``)."""
    return (
        np.ascontiguousarray(np.moveaxis(value, -1, -3)) if name.endswith(IMAGE_SUFFIX) else value
    )


class RobomimicWriter:
    """Write episodes to a robomimic HDF5 file; the file appears at ``path`` only on :meth:`close`.

    Use as a context manager. ``valid_fraction`` of the demos (the last ones) go to ``mask/valid``.
    ``env_args`` is robomimic's (see ``data/env_meta.py``); ``meta``, the project's metadata,
    goes to ``data.attrs["rcp"]`` with the format version. ``masks`` (filter key -> demo names,
    e.g. another file's, :func:`read_masks`) replaces the split by ``valid_fraction``.
    """

    def __init__(
        self,
        path: str | os.PathLike,
        env_args: Mapping,
        valid_fraction: float = 0.1,
        meta: Mapping | None = None,
        masks: Mapping[str, Sequence[str]] | None = None,
    ) -> None:
        if not 0.0 <= valid_fraction < 1.0:
            raise ValueError(f"valid_fraction must be in [0, 1), got {valid_fraction}")
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._target = AtomicTarget(self.path)
        self._file = h5py.File(self._target.tmp, "w")
        self._data = self._file.create_group("data")
        self._data.attrs["env_args"] = json.dumps(dict(env_args))
        self._data.attrs[RCP_ATTR] = json.dumps({**(meta or {}), "format_version": FORMAT_VERSION})
        self.valid_fraction = valid_fraction
        self.masks = None if masks is None else {k: list(v) for k, v in masks.items()}
        self._names: list[str] = []
        self._filter_keys: dict[str, list[str]] = {}
        self._total = 0

    def add(
        self, episode: Episode, name: str | None = None, filter_keys: Sequence[str] = ()
    ) -> str:
        """Write ``episode`` as ``name`` (default ``demo_<number of demos so far>``), listed also
        under each of ``filter_keys`` (``mask/<key>``, beside the train/valid split)."""
        if len(episode) == 0:
            raise ValueError("cannot write an empty episode")
        name = f"demo_{len(self._names)}" if name is None else name
        if name in self._data:
            raise ValueError(f"demo {name!r} is written already")
        group = self._data.create_group(name)
        group.attrs["num_samples"] = len(episode)
        if episode.model_file is not None:
            group.attrs["model_file"] = episode.model_file
        for key, value in episode.attrs.items():
            group.attrs[key] = value
        for section, obs in (("obs", episode.obs), ("next_obs", episode.next_obs)):
            if obs is None:
                continue
            sub = group.create_group(section)
            for key, value in obs.items():
                key = file_obs_name(key)
                compression = (
                    {"compression": "gzip", "compression_opts": 4}
                    if key.endswith(IMAGE_SUFFIX)
                    else {}
                )
                sub.create_dataset(key, data=_to_file_layout(key, np.asarray(value)), **compression)
        group.create_dataset("actions", data=np.asarray(episode.actions, dtype=np.float32))
        group.create_dataset("rewards", data=np.asarray(episode.rewards, dtype=np.float32))
        group.create_dataset("dones", data=np.asarray(episode.dones, dtype=np.int64))
        if episode.states is not None:
            group.create_dataset("states", data=np.asarray(episode.states, dtype=np.float64))
        self._names.append(name)
        for key in filter_keys:
            self._filter_keys.setdefault(key, []).append(name)
        self._total += len(episode)
        return name

    def close(self) -> None:
        if self._file is None:
            return
        self._data.attrs["total"] = self._total
        masks = self.masks
        if masks is None:
            split = len(self._names) - round(len(self._names) * self.valid_fraction)
            masks = {"train": self._names[:split], "valid": self._names[split:]}
        masks = {**masks, **self._filter_keys}
        unknown = sorted({n for names in masks.values() for n in names} - set(self._names))
        if unknown:
            self.abort()
            raise ValueError(f"masks name demos that were not written: {unknown}")
        group = self._file.create_group("mask")
        for key, names in masks.items():
            group.create_dataset(key, data=np.array(names, dtype="S"))
        self._file.close()
        self._file = None
        self._target.commit()

    def abort(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None
        self._target.discard()

    def __enter__(self) -> RobomimicWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()


def _sorted_demos(names) -> list[str]:
    """Numerically: ``demo_10`` after ``demo_9``, as robomimic sorts them."""
    return sorted(names, key=lambda n: (len(n), n))


def _data_attr(path: str | os.PathLike, name: str) -> dict:
    with open_demo_file(path) as f:
        if "data" not in f:
            raise dataset_error(path, None, "data", "missing group 'data'")
        raw = f["data"].attrs.get(name)
        try:
            return json.loads(raw) if raw is not None else {}
        except json.JSONDecodeError as error:
            raise dataset_error(
                path, None, f"data.attrs[{name!r}]", f"not JSON ({error})"
            ) from None


def read_env_args(path: str | os.PathLike) -> dict:
    """robomimic's ``env_args`` of the file (``{}`` when it has none)."""
    return _data_attr(path, "env_args")


def read_meta(path: str | os.PathLike) -> dict:
    """The project's metadata of a file written here (``{}`` for other files)."""
    return _data_attr(path, RCP_ATTR)


def read_masks(path: str | os.PathLike) -> dict[str, list[str]]:
    """The file's ``mask`` group: filter key (``train``, ``valid``, ...) -> demo names."""
    with open_demo_file(path) as f:
        if "mask" not in f:
            return {}
        return {
            key: [n.decode() if isinstance(n, bytes) else str(n) for n in f["mask"][key][()]]
            for key in f["mask"]
        }


def read_dataset_env(path: str | os.PathLike) -> DatasetEnv | None:
    """The env the file's ``env_args`` describe, or ``None`` when it has no ``env_args``."""
    env_args = read_env_args(path)
    if not env_args:
        return None
    try:
        return dataset_env(env_args)
    except ValueError as error:
        raise dataset_error(path, None, "env_args", str(error)) from None


def observation_names(path: str | os.PathLike) -> list[str]:
    """The observations of the file's first demo, by robosuite's names (``object-state``)."""
    names = demo_names(path)
    if not names:
        raise dataset_error(path, None, "data", "no demos")
    with open_demo_file(path) as f:
        group = f["data"][names[0]]
        if "obs" not in group:
            raise dataset_error(path, names[0], "obs", "missing group 'obs'")
        return sorted(env_obs_name(key) for key in group["obs"].keys())


def demo_names(path: str | os.PathLike, split: str | None = None) -> list[str]:
    """Demo names of the file, or of its ``mask/<split>`` (``"train"``, ``"valid"``)."""
    with open_demo_file(path) as f:
        if "data" not in f:
            raise dataset_error(path, None, "data", "missing group 'data'")
        if split is None:
            return _sorted_demos(f["data"].keys())
        if "mask" not in f or split not in f["mask"]:
            raise dataset_error(path, None, f"mask/{split}", f"missing split 'mask/{split}'")
        return [n.decode() if isinstance(n, bytes) else str(n) for n in f["mask"][split][()]]


def read_robomimic(
    path: str | os.PathLike,
    obs_keys: Sequence[str] | None = None,
    split: str | None = None,
    action_space_name: str | None = None,
    with_states: bool = False,
) -> list[Episode]:
    """Read and validate the episodes of a robomimic file.

    Args:
        path: the HDF5 file (ours or a user's robomimic dataset).
        obs_keys: observations to load, by robosuite's name or the file's (``object-state``
            and ``object`` both read ``obs/object``); ``None`` loads them all. Episodes hold
            them by robosuite's names.
        split: ``"train"`` or ``"valid"`` to read only that mask; ``None`` reads every demo.
        action_space_name: when the file has no ``obs/anchor``, derive it for this action space
            (``joint_position``: joint positions + the gripper state; ``osc_delta``: zeros +
            the gripper state, see ``gripper_state``). Without it, files lacking the anchor
            are read without one.
        with_states: also load ``states`` (MuJoCo states, for replay).

    Raises:
        DatasetError: no demos in the file (an empty ``split`` reads as ``[]``), a missing
            group or key, an empty demo, NaN/inf actions or observations, lengths that
            disagree; the message names the file, the demo and the key.
    """
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"{path}: no such file")
    names = demo_names(path, split)
    if not names and (split is None or not demo_names(path)):
        raise dataset_error(path, None, "data", "no demos")  # an empty split reads as []
    robots = len(robot_names(read_env_args(path).get("env_kwargs", {})))
    episodes = []
    with open_demo_file(path) as f:
        data = f["data"]
        for name in names:
            if name not in data:
                raise dataset_error(path, name, None, "listed in the mask but missing from 'data'")
            episodes.append(
                _read_demo(path, data[name], name, obs_keys, action_space_name, with_states, robots)
            )
    return episodes


def _read_demo(path, group, name, obs_keys, action_space_name, with_states, robots) -> Episode:
    for key in ("obs", "actions"):
        if key not in group:
            raise dataset_error(
                path, name, key, f"missing {'group' if key == 'obs' else 'dataset'} {key!r}"
            )
    actions = checked_actions(path, group, name)
    n = len(actions)
    obs = _read_observations(path, group, name, obs_keys, action_space_name, n)
    wants_anchor = obs_keys is None or ANCHOR_NAME in {env_obs_name(k) for k in obs_keys}
    if wants_anchor and ANCHOR_NAME not in obs and action_space_name is not None:
        obs[ANCHOR_NAME] = derive_anchor(
            path, name, group["obs"], actions, action_space_name, robots
        )
    rewards = (
        checked_values(path, name, "rewards", group["rewards"][()], n)
        if "rewards" in group
        else np.zeros(n, np.float32)
    )
    dones = (
        checked_values(path, name, "dones", group["dones"][()], n)
        if "dones" in group
        else np.zeros(n, np.int64)
    )
    states = None
    if with_states:
        if "states" not in group:
            raise dataset_error(path, name, "states", "missing dataset 'states'")
        stored = read_dataset(path, name, "states", group["states"])
        states = checked_values(path, name, "states", stored, n, keep_precision=True)
    model = group.attrs.get("model_file")
    return Episode(
        obs=obs,
        actions=actions,
        rewards=np.asarray(rewards, np.float32),
        dones=np.asarray(dones, np.int64),
        states=states,
        model_file=model if isinstance(model, str) or model is None else model.decode(),
        name=name,
        attrs={
            key: value.item() if isinstance(value, np.generic) else value
            for key, value in group.attrs.items()
            if key not in ("model_file", "num_samples")
        },
    )


def _read_observations(path, group, name, obs_keys, action_space_name, n) -> dict:
    """A demo's observations ``obs_keys`` (all with ``None``) by robosuite's names, each checked
    against the ``n`` steps; the anchor may be missing when it can be derived."""
    stored = {env_obs_name(key): key for key in group["obs"].keys()}  # env name -> file name
    keys = list(stored) if obs_keys is None else [env_obs_name(key) for key in obs_keys]
    obs = {}
    for key in keys:
        if key in stored:
            stored_key = f"obs/{stored[key]}"
            value = read_dataset(path, name, stored_key, group["obs"][stored[key]])
            obs[key] = checked_values(path, name, stored_key, from_file_layout(key, value), n)
        elif not (key == ANCHOR_NAME and action_space_name is not None):
            raise dataset_error(
                path,
                name,
                f"obs/{file_obs_name(key)}",
                f"missing observation; the demo has {sorted(group['obs'].keys())}",
            )
    return obs
