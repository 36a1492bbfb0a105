"""Replay buffers of training windows: each sample is one step's observation (with its anchor)
and the ``H`` actions that follow it, ``"action_chunk"`` ``[H, A]``.

Windows that run past an episode's end repeat its last action and flag those steps in
``"action_is_pad"`` (TorchRL's :class:`~torchrl.envs.ActionChunkTransform` builds them, once,
when the buffer is filled). Images stay uint8; each step is stored once.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import torch
from tensordict import TensorDict
from torch import Tensor
from torchrl.data import LazyMemmapStorage, LazyTensorStorage, RandomSampler, TensorDictReplayBuffer
from torchrl.envs import ActionChunkTransform

from rcp_modules.data.errors import dataset_error
from rcp_modules.keys import ACTION, ACTION_CHUNK, ACTION_IS_PAD, OBSERVATION

if TYPE_CHECKING:
    from rcp_modules.data.robomimic import Episode

__all__ = [
    "EPISODE",
    "STEP",
    "episode_tensordict",
    "load_observations",
    "load_windows",
    "make_replay_buffer",
    "past_steps",
    "window_dataset",
]

EPISODE = "episode"
STEP = "step"


def episode_tensordict(episode: Episode, index: int = 0) -> TensorDict:
    """One episode as a TensorDict ``[T]``: ``"observation"`` (nested), ``"action"``, episode/step ids."""
    n = len(episode)
    return TensorDict(
        {
            OBSERVATION: {key: torch.as_tensor(value) for key, value in episode.obs.items()},
            ACTION: torch.as_tensor(episode.actions, dtype=torch.float32),
            EPISODE: torch.full((n,), index, dtype=torch.int64),
            STEP: torch.arange(n),
        },
        batch_size=[n],
    )


def window_dataset(episodes: Sequence[Episode], horizon: int, history: int = 1) -> TensorDict:
    """Every step of every episode with its window of ``horizon`` actions: a TensorDict ``[N]``.

    With ``history > 1`` (Diffusion Policy's observation horizon) each observation holds its
    last ``history`` steps concatenated along its last axis, oldest first, the episode's first
    step repeated before it (TorchRL ``CatFrames``' ``padding="same"``), and the window starts at
    the oldest of them: ``a[t-history+1] .. a[t-history+horizon]``, the actions before the
    episode repeating its first one and marked in ``"action_is_pad"``.
    """
    if not episodes:
        raise ValueError("no episodes to build windows from")
    if horizon < 1:
        raise ValueError(f"horizon must be >= 1, got {horizon}")
    if not 1 <= history <= horizon:
        raise ValueError(f"history must be in [1, horizon={horizon}], got {history}")
    chunker = ActionChunkTransform(
        horizon, action_key=ACTION, chunk_key=ACTION_CHUNK, pad_key=ACTION_IS_PAD
    )
    return torch.cat(
        [_windows(episode_tensordict(ep, i), chunker, history) for i, ep in enumerate(episodes)]
    )


def past_steps(values: Tensor, history: int) -> Tensor:
    """``[T, F]`` to ``[T, history * F]``: each step's last ``history`` values, oldest first, the
    first step repeated before the start."""
    steps = torch.arange(len(values))[:, None] - (history - 1) + torch.arange(history)  # [T, h]
    return values[steps.clamp_min(0)].flatten(1)


def _windows(episode: TensorDict, chunker: ActionChunkTransform, history: int) -> TensorDict:
    if history == 1:
        return chunker(episode)
    observation = episode[OBSERVATION]
    images = [key for key, value in observation.items() if value.dim() != 2]
    if images:
        raise ValueError(f"an observation history of low-dimensional entries only, not {images}")
    n, early = len(episode), history - 1
    actions = torch.cat([episode[ACTION][:1].expand(early, -1), episode[ACTION]])  # [T + h - 1, A]
    chunks = chunker(TensorDict({ACTION: actions}, batch_size=[n + early]))[:n]
    before = torch.arange(chunks[ACTION_CHUNK].shape[1]) < early - torch.arange(n)[:, None]
    windows = episode.clone()
    windows[OBSERVATION] = observation.apply(lambda value: past_steps(value, history))
    windows[ACTION_CHUNK] = chunks[ACTION_CHUNK]
    windows[ACTION_IS_PAD] = chunks[ACTION_IS_PAD] | before  # [T, H]
    return windows


def make_replay_buffer(
    data: TensorDict,
    batch_size: int,
    storage: str = "tensor",
    scratch_dir: str | Path | None = None,
    device: str | torch.device = "cpu",
) -> TensorDictReplayBuffer:
    """A TorchRL replay buffer over ``data`` (from :func:`window_dataset`), sampling uniformly.

    ``storage="tensor"`` keeps everything in memory (``LazyTensorStorage``); ``"memmap"``
    writes it to memory-mapped files under ``scratch_dir`` (``LazyMemmapStorage``), for image
    datasets larger than memory.
    """
    if storage == "tensor":
        backend = LazyTensorStorage(len(data), device=device)
    elif storage == "memmap":
        backend = LazyMemmapStorage(len(data), scratch_dir=scratch_dir, device=device)
    else:
        raise ValueError(f"storage must be 'tensor' or 'memmap', got {storage!r}")
    buffer = TensorDictReplayBuffer(storage=backend, sampler=RandomSampler(), batch_size=batch_size)
    buffer.extend(data)
    return buffer


def load_windows(
    path: str | Path,
    horizon: int,
    split: str | None = "train",
    obs_keys: Sequence[str] | None = None,
    action_space_name: str | None = "joint_position",
    history: int = 1,
) -> TensorDict:
    """Read a robomimic file's ``split`` and build its windows (see :func:`window_dataset`);
    a split without demos is refused, naming the file and the mask."""
    from rcp_modules.data.robomimic import read_robomimic  # the demo files' env needs robosuite

    episodes = read_robomimic(path, obs_keys, split, action_space_name)
    if not episodes:
        raise dataset_error(path, None, f"mask/{split}", "no demos")
    return window_dataset(episodes, horizon, history)


def load_observations(
    path: str | Path,
    obs_keys: Sequence[str],
    n: int,
    split: str | None = None,
    action_space_name: str | None = "joint_position",
) -> TensorDict:
    """``n`` steps spread evenly over a robomimic file's ``split``: a TensorDict ``[n]`` of
    ``"observation"`` entries (the anchor included)."""
    from rcp_modules.data.robomimic import read_robomimic  # the demo files' env needs robosuite

    episodes = read_robomimic(path, obs_keys, split, action_space_name)
    steps = torch.cat([episode_tensordict(ep, i) for i, ep in enumerate(episodes)])
    if len(steps) < n:
        raise ValueError(f"{path}: {len(steps)} steps in split {split!r}, fewer than {n}")
    index = torch.linspace(0, len(steps) - 1, n).round().long()
    return steps[index].select(OBSERVATION)
