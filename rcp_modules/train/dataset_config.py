"""A run on a user's robomimic file: the env comes from the file, a contradicting config is refused.

``python recipes/bc_rcp.py data.path=FILE`` takes the task, robot, controller (hence the action
space), control frequency and horizon from the file's ``env_args``. What the command line sets
explicitly must agree with the file; defaults give way to it: the proprio keys repeat per robot
for a two-arm file, and observation keys and cameras the file lacks are left out (object state
altogether, when the file has none of its keys). What gave way is said once, in a
:class:`DefaultsGaveWay` warning. Every check runs before a demo is loaded or a step trained.

A file without ``env_args`` has no simulator behind it (:func:`has_simulator`): no env is set
(``env.name`` is ``None``), the actions are taken as recorded (:data:`RECORDED`, the anchor is
the previous action), the defaults' robosuite observation keys give way to every observation the
file has, and the recipe trains and exports but evaluates nothing.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Collection, Sequence
from pathlib import Path

from omegaconf import DictConfig, OmegaConf, open_dict

from rcp_modules.data.anchors import RECORDED
from rcp_modules.data.env_meta import DatasetEnv, per_robot
from rcp_modules.data.obs_names import env_obs_name, file_obs_name
from rcp_modules.data.robomimic import observation_names, read_dataset_env, read_meta
from rcp_modules.envs.robosuite_env import robot_count
from rcp_modules.keys import ANCHOR_NAME, IMAGE_SUFFIX, camera_name

__all__ = [
    "GROUP_KEYS",
    "ConfigError",
    "DefaultsGaveWay",
    "configure_from_dataset",
    "explicit_keys",
    "has_simulator",
]

GROUP_KEYS = {"env": "env.name", "obs": "obs.name", "model": "model.preset"}
"""A config group chosen on the command line (``env=Stack``) sets this key."""


class ConfigError(ValueError):
    """A run configuration that contradicts its dataset; the message names both sides."""


class DefaultsGaveWay(UserWarning):
    """Defaults the user did not set that a dataset replaced; the message says with what and why."""


def explicit_keys(overrides: Sequence[str]) -> set[str]:
    """The config keys a command line sets: ``env=Stack`` -> ``env.name``, ``+a.b=1`` -> ``a.b``."""
    keys = set()
    for override in overrides:
        key = override.split("=", 1)[0].lstrip("+~")
        keys.add(GROUP_KEYS.get(key, key))
    return keys


def _set(cfg: DictConfig, key: str, value) -> None:
    with open_dict(cfg):
        OmegaConf.update(cfg, key, value, merge=False)


def _take_env(
    cfg: DictConfig,
    described: DatasetEnv,
    path: Path,
    explicit: Collection[str],
    notes: list[str],
) -> list[str]:
    """Set ``cfg``'s env from the file's ``env_args`` where the user set nothing (what changed is
    added to ``notes``); the conflicts with what the user set."""
    problems = []
    source = f"{path} (data.attrs['env_args'])"
    for key, value in (
        ("env.name", described.task),
        ("env.robot", described.robot),
        ("env.action_space", described.action_space),
        ("env.horizon", described.env_kwargs()["horizon"]),
        ("env.control_freq", described.control_freq),
    ):
        current = OmegaConf.select(cfg, key)
        if current == value:
            continue
        if key == "env.horizon" and key in explicit:
            continue  # the evaluation's episode length: the user may give the policy longer
        if key in explicit:
            problems.append(f"{key}={current} contradicts {source}, which has {value}")
            continue
        _set(cfg, key, value)
        if current is not None:
            notes.append(f"{key}={value} from the file's env_args, not the default {current}")
    robots = robot_count(described.task)
    if "env.proprio_keys" not in explicit:
        _set(cfg, "env.proprio_keys", per_robot(cfg.env.proprio_keys, robots))
    _set(cfg, "env.controller_configs", described.controller_configs)
    _set(cfg, "env.robosuite_kwargs", described.robosuite_kwargs)
    return problems


def has_simulator(cfg: DictConfig) -> bool:
    """Whether the run has an env to evaluate in: not one on a dataset without ``env_args``."""
    return cfg.env.name is not None


def _take_recorded(cfg: DictConfig, path: Path, explicit: Collection[str]) -> list[str]:
    """Configure a run on a file with no simulator behind it (the module's docstring); what
    gave way to the file, and why."""
    reason = "the file names no env (no env_args)"
    stored = [name for name in observation_names(path) if name != ANCHOR_NAME]
    images = [name.removesuffix(IMAGE_SUFFIX) for name in stored if name.endswith(IMAGE_SUFFIX)]
    vectors = [name for name in stored if not name.endswith(IMAGE_SUFFIX)]
    notes = [f"env.name=null: {reason}, so nothing will be evaluated"]
    _set(cfg, "env.name", None)
    settings = {
        "env.action_space": RECORDED,
        "env.proprio_keys": vectors,
        "obs.object_state": False,
    }
    if cfg.obs.cameras:
        settings["obs.cameras"] = images
    for key, value in settings.items():
        if key in explicit or OmegaConf.select(cfg, key) == value:
            continue
        _set(cfg, key, value)
        notes.append(f"{key}={value}: {reason}")
    return notes


def _give_way(cfg: DictConfig, path: Path, explicit: Collection[str]) -> list[str]:
    """Leave the observation keys and cameras the file lacks out of the lists the user did not
    set; a list with none left stays (:func:`_missing_observations` refuses it), but object
    state, which the policy can do without, is turned off. What changed, and why."""
    stored = set(observation_names(path))
    named: dict[str, Callable[[str], str]] = {
        "env.proprio_keys": env_obs_name,
        "env.object_keys": env_obs_name,
        "obs.cameras": lambda camera: camera_name(camera),
    }
    notes = []
    for key, stored_name in named.items():
        if key in explicit or (key == "env.object_keys" and not cfg.obs.object_state):
            continue
        wanted = list(OmegaConf.select(cfg, key))
        kept = [name for name in wanted if stored_name(name) in stored]
        if kept == wanted:
            continue
        lacking = [name for name in wanted if name not in kept]
        if kept:
            _set(cfg, key, kept)
            notes.append(f"{key}={kept}: the default also names {lacking}, which the file lacks")
        elif key == "env.object_keys" and "obs.object_state" not in explicit:
            _set(cfg, "obs.object_state", False)
            notes.append(f"obs.object_state=false: the file has none of {key}'s default {wanted}")
    return notes


def _missing_observations(cfg: DictConfig, path: Path) -> list[str]:
    """The observations (and the anchor's joints) ``cfg`` asks for that the file lacks."""
    problems = []
    stored = observation_names(path)
    wanted = [("env.proprio_keys", name) for name in cfg.env.proprio_keys]
    if cfg.obs.object_state:
        wanted += [("env.object_keys", name) for name in cfg.env.object_keys]
    wanted += [("obs.cameras", camera_name(camera)) for camera in cfg.obs.cameras]
    for key, name in wanted:
        if env_obs_name(name) not in stored:
            alias = f" (in files: {file_obs_name(name)!r})" if file_obs_name(name) != name else ""
            hint = (
                " (render them: python -m rcp_modules.data.render)" if key == "obs.cameras" else ""
            )
            problems.append(
                f"{key} asks for {name!r}{alias}, but the demos of {path} have "
                f"{[file_obs_name(n) for n in stored]}{hint}"
            )
    joints = per_robot(["robot0_joint_pos"], robot_count(cfg.env.name))
    missing = [name for name in joints if name not in stored]
    if cfg.env.action_space == "joint_position" and ANCHOR_NAME not in stored and missing:
        problems.append(
            f"env.action_space=joint_position needs {missing} (or 'anchor') in {path} "
            "to form the anchor"
        )
    return problems


def configure_from_dataset(cfg: DictConfig, explicit: Collection[str] = ()) -> DictConfig:
    """``cfg`` with its env taken from ``data.path``'s ``env_args``, or :class:`ConfigError`.

    ``explicit`` are the keys the user set (:func:`explicit_keys`): those must agree with the
    file, the others take the file's values. Observation keys (``env.proprio_keys``,
    ``env.object_keys``, the cameras of ``obs``) must be in the file under either name; a
    default list drops the names the file lacks, as long as one is left. ``env.object_keys``
    come back by robosuite's names. A :class:`DefaultsGaveWay` warning lists what the file
    replaced.
    """
    path = Path(cfg.data.path)
    if not path.is_file():
        raise FileNotFoundError(f"data.path={path} does not exist")
    cfg = cfg.copy()
    described = read_dataset_env(path)
    problems, notes = [], []
    if described is not None:
        problems += _take_env(cfg, described, path, explicit, notes)
    else:
        notes += _take_recorded(cfg, path, explicit)

    rendered_fast = bool(read_meta(path).get("fast_render", False))  # robomimic's files: False
    if cfg.obs.cameras and bool(cfg.obs.get("fast_render", False)) != rendered_fast:
        if "obs.fast_render" in explicit:
            problems.append(
                f"obs.fast_render={cfg.obs.fast_render} contradicts {path}, whose images were "
                f"rendered with fast_render={rendered_fast}"
            )
        else:
            _set(cfg, "obs.fast_render", rendered_fast)

    notes += _give_way(cfg, path, explicit)
    problems += _missing_observations(cfg, path)
    if problems:
        raise ConfigError("the run does not fit its dataset:\n  " + "\n  ".join(problems))
    if notes:
        warnings.warn(
            DefaultsGaveWay(
                f"data.path={path}: defaults gave way to the file (set a key to insist on it):\n  "
                + "\n  ".join(notes)
            ),
            stacklevel=2,
        )
    _set(cfg, "env.object_keys", [env_obs_name(name) for name in cfg.env.object_keys])
    return cfg
