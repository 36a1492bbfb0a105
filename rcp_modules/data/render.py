"""Render camera observations into a robomimic HDF5 file from each demo's MuJoCo states.

    python -m rcp_modules.data.render IN.hdf5 OUT.hdf5 [cameras=[agentview,robot0_eye_in_hand]]
        [size=84] [workers=1] [progress=true] [atol=0.005] [check_keys=null] [fast_render=false]

robomimic's v1.5 datasets ship low-dim observations only; as its
``scripts/dataset_states_to_obs.py`` does, this rebuilds the env from IN's ``env_args``, resets it
to each demo's ``model_file``, sets each of the demo's ``states`` and renders the cameras.

OUT holds IN's demos under their names and in their order, with IN's stored observations plus
``obs/<camera>_image`` (uint8 ``[T, H, W, 3]`` on disk, upright). Where IN has ``next_obs``, OUT
has IN's plus ``next_obs/<camera>_image``: the images of step ``t + 1``, the last one rendered
after executing the last action from the last state, as robomimic does (an approximation where
the robot touches something: MuJoCo's solver warm start is not part of a state). Actions,
rewards, dones, states, model files, demo attributes and masks are copied as they are;
``env_args`` are IN's with the cameras turned on; the project's metadata gets a ``render`` entry
and ``fast_render`` (``fast_render=true`` renders without reflections, as
``obs=rgb``'s own demos are: a run on OUT then evaluates with the same rendering).

Every state is checked against the stored observations named by ``check_keys`` before its images
are kept: a ``model_file`` or ``states`` that does not reproduce the recorded scene is an error
naming the demo, key and step, not a file of images of another scene. OUT appears only when every
demo rendered.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import sys
import xml.etree.ElementTree as ET
from collections.abc import Iterator, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field, replace
from functools import partial
from pathlib import Path
from typing import Any

import h5py
import numpy as np
from omegaconf import OmegaConf
from tqdm import tqdm

from rcp_modules.data.collect import restore_state
from rcp_modules.data.env_meta import (
    dataset_env,
    env_obs_name,
    file_obs_name,
    make_env_args,
    per_robot,
)
from rcp_modules.data.robomimic import (
    DatasetError,
    Episode,
    RobomimicWriter,
    dataset_error,
    demo_names,
    from_file_layout,
    read_dataset_env,
    read_env_args,
    read_masks,
    read_meta,
)
from rcp_modules.envs import RobosuiteEnv
from rcp_modules.envs.robosuite_env import make_render_current, simplify_rendering, upright
from rcp_modules.keys import camera_name

CAMERAS = ("agentview", "robot0_eye_in_hand")
"""robomimic's image datasets' cameras."""
CHECK_KEYS = ("robot0_joint_pos", "robot0_eef_pos")
"""Robot observations compared where the file stores them; :func:`default_check_keys` adds objects."""
ATOL = 5e-3
"""Largest absolute difference (m, rad) between a re-simulated and a stored observation.

A state set with ``forward`` reproduces joint positions exactly, but robosuite reads body and
site positions during a step before MuJoCo integrates the last substep, so stored positions lag
their state by one substep (2 ms): 5e-3 is a speed of 2.5 m/s, faster than a Panda's hand
moves. Another demo's state or scene is off by
centimetres.
"""
USAGE = (
    "usage: python -m rcp_modules.data.render IN.hdf5 OUT.hdf5 "
    "[cameras=[agentview,robot0_eye_in_hand]] [size=84] [workers=1] [progress=true] "
    "[fast_render=false]"
)


@dataclass
class RenderConfig:
    source: str
    out: str
    cameras: list[str] = field(default_factory=lambda: list(CAMERAS))
    size: int = 84
    workers: int = 1
    progress: bool = True
    check_keys: list[str] | None = None  # None: default_check_keys; []: no check
    atol: float = ATOL
    fast_render: bool = False  # no reflections (simplify_rendering): about 2x cheaper env steps

    def __post_init__(self) -> None:
        source, out = Path(self.source), Path(self.out)
        if not source.is_file():
            raise FileNotFoundError(f"{source}: no such file (the robomimic file to render)")
        if out.resolve() == source.resolve() or (out.exists() and out.samefile(source)):
            raise ValueError(f"OUT {out} is IN: write the rendered demos to another file")
        if not self.cameras:
            raise ValueError(
                "cameras is empty: name the cameras to render, e.g. cameras=[agentview]"
            )
        if len(set(self.cameras)) != len(self.cameras):
            raise ValueError(f"cameras {list(self.cameras)} names a camera twice")
        if self.size < 1:
            raise ValueError(f"size must be >= 1, got {self.size}")
        if self.workers < 1:
            raise ValueError(f"workers must be >= 1, got {self.workers}")
        if not self.atol > 0:
            raise ValueError(f"atol must be > 0, got {self.atol}")


def model_cameras(model_file: str) -> list[str]:
    """The camera names of a MuJoCo model XML."""
    return [c.get("name") for c in ET.fromstring(model_file).iter("camera") if c.get("name")]


def reset_to_model(env: RobosuiteEnv, model_file: str) -> None:
    """Rebuild the env's scene from a demo's ``model_file`` (robomimic's ``reset_to``)."""
    raw = env.robosuite_env
    raw.reset_from_xml_string(raw.edit_model_xml(model_file))
    raw.sim.reset()
    if env.fast_render:  # the new sim has a new render context
        simplify_rendering(raw)


def rendered_env_args(env_args: Mapping[str, Any], cameras: Sequence[str], size: int) -> dict:
    """``env_args`` with ``cameras`` rendered at ``size`` x ``size``, as robomimic writes them."""
    kwargs = dict(env_args["env_kwargs"])
    if "action_space" in kwargs:  # format 1: the project's own arguments; write robosuite's
        env = dataset_env(env_args)
        return make_env_args(
            env.task, env.robot, env.action_space, cameras, size, env.horizon, env.control_freq
        )
    kwargs.update(
        camera_names=list(cameras),
        camera_heights=size,
        camera_widths=size,
        use_camera_obs=True,
        has_offscreen_renderer=True,
    )
    return {**env_args, "env_kwargs": kwargs}


def _stored_obs(group: h5py.Group) -> dict[str, np.ndarray]:
    """A demo's ``obs`` or ``next_obs`` by robosuite's names, images ``[T, 3, H, W]``."""
    return {env_obs_name(key): from_file_layout(key, value[()]) for key, value in group.items()}


def read_demo(path: str | os.PathLike, name: str) -> Episode:
    """One demo as stored, with the ``states`` and ``model_file`` that rendering needs."""
    with h5py.File(path, "r") as f:
        group = f["data"][name]
        for key in ("obs", "actions", "states"):
            if key not in group:
                raise dataset_error(
                    path, name, key, f"missing {key!r}: the demo cannot be re-simulated"
                )
        model = group.attrs.get("model_file")
        if model is None:
            raise dataset_error(
                path, name, "model_file", "missing attribute: the scene cannot be rebuilt"
            )
        actions = group["actions"][()]  # [T, A]
        states = group["states"][()]  # [T, 1 + nq + nv]
        if states.ndim != 2 or len(states) != len(actions):
            raise dataset_error(
                path,
                name,
                "states",
                f"shape {list(states.shape)} does not give one state per action ({len(actions)})",
            )
        n = len(actions)
        return Episode(
            obs=_stored_obs(group["obs"]),
            next_obs=_stored_obs(group["next_obs"]) if "next_obs" in group else None,
            actions=actions,
            rewards=group["rewards"][()] if "rewards" in group else np.zeros(n, np.float32),
            dones=group["dones"][()] if "dones" in group else np.zeros(n, np.int64),
            states=states,
            model_file=model if isinstance(model, str) else model.decode(),
            name=name,
            attrs={k: v for k, v in group.attrs.items() if k not in ("num_samples", "model_file")},
        )


def default_check_keys(env: RobosuiteEnv, stored: Sequence[str]) -> list[str]:
    """:data:`CHECK_KEYS` of every robot and each object's position (``cube_pos``), or ``object-state`` where
    ``stored`` has no object position (robomimic's files).

    Object positions come straight from the state. ``object-state`` also holds object-to-gripper
    features that robosuite computes from its observation cache: zeros in the first observation
    after a reset in some tasks (PickPlaceCan), so this project's files are checked without them.
    """
    objects = [f"{o.name}_pos" for o in env.robosuite_env.model.mujoco_objects]
    robots = per_robot(CHECK_KEYS, len(env.robosuite_env.robots))
    return [*robots, *([k for k in objects if k in stored] or ["object-state"])]


def _checked_keys(path, demo: Episode, raw: Mapping, check_keys: Sequence[str]) -> list[str]:
    """The ``check_keys`` that the demo stores, validated against the env's observations."""
    keys = [env_obs_name(k) for k in check_keys if env_obs_name(k) in demo.obs]
    if check_keys and not keys:
        raise dataset_error(
            path,
            demo.name,
            None,
            f"stores none of the check_keys {list(check_keys)} (obs has {sorted(demo.obs)}): "
            "set check_keys=[...] to observations the file has, or check_keys=[] to skip the check",
        )
    for key in keys:
        stored, simulated = demo.obs[key].shape[1:], np.shape(raw.get(key))
        if key not in raw or stored != simulated:
            problem = (
                "the env does not produce it"
                if key not in raw
                else f"the env gives shape {list(simulated)}, the file {list(stored)}"
            )
            raise dataset_error(path, demo.name, f"obs/{file_obs_name(key)}", problem)
    return keys


def _observe(env: RobosuiteEnv) -> dict[str, np.ndarray]:
    # robosuite refreshes observables while stepping; force_update reads them from the state set
    make_render_current(env.robosuite_env)
    return env.robosuite_env._get_observations(force_update=True)


def render_demo(
    env: RobosuiteEnv,
    path: str | os.PathLike,
    name: str,
    check_keys: Sequence[str] | None = None,
    atol: float = ATOL,
) -> Episode:
    """Demo ``name`` of ``path`` with the images of ``env.cameras`` rendered from its states.

    ``check_keys`` (default: :func:`default_check_keys`) are compared at every step.

    Raises:
        DatasetError: the demo lacks states or a model file, its model lacks a camera, or a
            re-simulated ``check_keys`` observation differs from the stored one by more than
            ``atol``; the message names the file, the demo, the key and the step.
    """
    demo = read_demo(path, name)
    missing = [c for c in env.cameras if c not in model_cameras(demo.model_file)]
    if missing:
        raise dataset_error(
            path,
            name,
            "model_file",
            f"has no camera {missing}; it has {model_cameras(demo.model_file)}",
        )
    reset_to_model(env, demo.model_file)
    width = len(env.get_state())
    if demo.states.shape[1] != width:
        raise dataset_error(
            path,
            name,
            "states",
            f"states have {demo.states.shape[1]} entries, the model's state {width}: "
            "the states are not of this model_file",
        )
    if check_keys is None:
        check_keys = default_check_keys(env, list(demo.obs))
    images = {camera_name(c): [] for c in env.cameras}
    keys = None
    for t, state in enumerate(demo.states):
        restore_state(env, state)
        raw = _observe(env)
        keys = _checked_keys(path, demo, raw, check_keys) if keys is None else keys
        for key in keys:
            error = float(np.abs(np.asarray(raw[key], np.float64) - demo.obs[key][t]).max())
            if not error <= atol:
                raise dataset_error(
                    path,
                    name,
                    f"obs/{file_obs_name(key)}",
                    f"step {t}: the re-simulated observation differs from the stored one by "
                    f"{error:.3g} (atol {atol:g}): the demo's states and model_file do not "
                    "reproduce its recorded scene",
                )
        for key, frames in images.items():
            frames.append(upright(raw[key]))  # [3, H, W]
    obs = {**demo.obs, **{key: np.stack(frames) for key, frames in images.items()}}
    next_obs = None
    if demo.next_obs is not None:
        raw, *_ = env.robosuite_env.step(np.asarray(demo.actions[-1], np.float64))
        next_obs = dict(demo.next_obs)
        for key in images:
            next_obs[key] = np.concatenate([obs[key][1:], upright(raw[key])[None]])  # [T, 3, H, W]
    return replace(demo, obs=obs, next_obs=next_obs)


_WORKER_ENV: dict[str, RobosuiteEnv] = {}
"""The env of a worker process, built on its first demo."""


def _render_in_worker(
    env_kwargs: dict, path: str, check_keys: Sequence[str] | None, atol: float, name: str
) -> Episode:
    if "env" not in _WORKER_ENV:
        _WORKER_ENV["env"] = RobosuiteEnv(**env_kwargs)
    return render_demo(_WORKER_ENV["env"], path, name, check_keys, atol)


def _rendered(config: RenderConfig, env_kwargs: dict, names: Sequence[str]) -> Iterator[Episode]:
    """The rendered demos in the order of ``names``, from one process or a pool of workers."""
    if config.workers == 1:
        env = RobosuiteEnv(**env_kwargs)
        try:
            for name in names:
                yield render_demo(env, config.source, name, config.check_keys, config.atol)
        finally:
            env.close()
        return
    task = partial(_render_in_worker, env_kwargs, config.source, config.check_keys, config.atol)
    pool = ProcessPoolExecutor(min(config.workers, len(names)), mp_context=mp.get_context("spawn"))
    try:
        yield from pool.map(task, names)
    finally:
        pool.shutdown(cancel_futures=True)


def render(config: RenderConfig) -> Path:
    """Render ``config.cameras`` into every demo of ``config.source``; write ``config.out``."""
    source, out = Path(config.source), Path(config.out)
    env = read_dataset_env(source)
    if env is None:
        raise DatasetError(
            f"{source}: no env_args: the file does not say which env its demos ran in, "
            "so their scenes cannot be rebuilt"
        )
    names = demo_names(source)
    if not names:
        raise DatasetError(f"{source}: no demos to render")
    known = model_cameras(read_demo(source, names[0]).model_file)
    unknown = [c for c in config.cameras if c not in known]
    if unknown:
        raise ValueError(f"unknown camera {unknown}; the model of {source} has cameras {known}")
    env_kwargs = {
        **env.env_kwargs(),
        "cameras": list(config.cameras),
        "image_size": config.size,
        "fast_render": config.fast_render,
    }
    meta = {k: v for k, v in read_meta(source).items() if k != "format_version"}
    meta["render"] = {
        "cameras": list(config.cameras),
        "size": config.size,
        "source": str(source.resolve()),
    }
    meta["fast_render"] = config.fast_render
    env_args = rendered_env_args(read_env_args(source), config.cameras, config.size)
    bar = tqdm(
        total=len(names), desc=f"render {source.name}", unit="demo", disable=not config.progress
    )
    episodes = _rendered(config, env_kwargs, names)
    try:
        with RobomimicWriter(out, env_args, meta=meta, masks=read_masks(source)) as writer:
            for episode in episodes:
                writer.add(episode, episode.name)
                bar.update(1)
    finally:
        episodes.close()
        bar.close()
    return out


def parse_config(argv: Sequence[str]) -> RenderConfig:
    """``IN OUT key=value ...``: the two paths, then options over :class:`RenderConfig`'s defaults."""
    paths = [a for a in argv if "=" not in a]
    options = [a for a in argv if "=" in a]
    if len(paths) != 2:
        raise ValueError(f"expected IN and OUT, got {paths}\n{USAGE}")
    merged = OmegaConf.merge(
        OmegaConf.structured(RenderConfig),
        {"source": paths[0], "out": paths[1]},
        OmegaConf.from_dotlist(options),
    )
    return RenderConfig(**OmegaConf.to_container(merged))


def main(argv: Sequence[str] | None = None) -> None:
    config = parse_config(sys.argv[1:] if argv is None else argv)
    path = render(config)
    print(
        f"rendered {', '.join(config.cameras)} at {config.size}x{config.size} "
        f"into {len(demo_names(path))} demos: {path}"
    )


if __name__ == "__main__":
    main()
