"""One demo's camera images rendered from its MuJoCo states, each state checked against the
stored observations first (:func:`render_demo`); :mod:`~rcp_modules.data.render` renders whole files."""

from __future__ import annotations

import os
import xml.etree.ElementTree as ET
from collections.abc import Mapping, Sequence
from dataclasses import replace

import h5py
import numpy as np

from rcp_modules.data.collect import restore_state
from rcp_modules.data.env_meta import per_robot
from rcp_modules.data.errors import dataset_error, open_demo_file
from rcp_modules.data.obs_names import env_obs_name, file_obs_name
from rcp_modules.data.robomimic import Episode, from_file_layout
from rcp_modules.envs import RobosuiteEnv
from rcp_modules.envs.robosuite_env import make_render_current, simplify_rendering, upright
from rcp_modules.keys import camera_name

__all__ = [
    "ATOL",
    "CHECK_KEYS",
    "default_check_keys",
    "model_cameras",
    "read_demo",
    "render_demo",
    "reset_to_model",
]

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


def _stored_obs(group: h5py.Group) -> dict[str, np.ndarray]:
    """A demo's ``obs`` or ``next_obs`` by robosuite's names, images ``[T, 3, H, W]``."""
    return {env_obs_name(key): from_file_layout(key, value[()]) for key, value in group.items()}


def read_demo(path: str | os.PathLike, name: str) -> Episode:
    """One demo as stored, with the ``states`` and ``model_file`` that rendering needs."""
    with open_demo_file(path) as f:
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


def reset_to_demo_model(env: RobosuiteEnv, path: str | os.PathLike, demo: Episode) -> None:
    """Reset ``env`` to the demo's model file, after checking that the model has the env's
    cameras and that the demo's states are of this model."""
    missing = [c for c in env.cameras if c not in model_cameras(demo.model_file)]
    if missing:
        raise dataset_error(
            path,
            demo.name,
            "model_file",
            f"has no camera {missing}; it has {model_cameras(demo.model_file)}",
        )
    reset_to_model(env, demo.model_file)
    width = len(env.get_state())
    if demo.states.shape[1] != width:
        raise dataset_error(
            path,
            demo.name,
            "states",
            f"states have {demo.states.shape[1]} entries, the model's state {width}: "
            "the states are not of this model_file",
        )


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
    reset_to_demo_model(env, path, demo)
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
