"""The recipe's config resolved into what a run builds: its policy family and architecture, its
train and eval configs, its observations, demo file and env arguments.

Pure config resolution: nothing here opens a file or builds an env, and importing it loads no
simulator, so benchmarks and export scripts that never step an env use it too.
"""

from __future__ import annotations

import json
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf

from rcp_modules.baselines.registry import family
from rcp_modules.data.obs_names import env_obs_name
from rcp_modules.keys import ANCHOR_NAME, camera_name
from rcp_modules.policy.family import PolicyFamily
from rcp_modules.train.acting import EvalConfig
from rcp_modules.train.trainer import TrainConfig

__all__ = [
    "CAMERA_WORKERS",
    "NOT_TRAINING",
    "demo_file",
    "env_kwargs",
    "eval_config",
    "executed_steps",
    "fast_render",
    "model_config",
    "policy_family",
    "policy_observations",
    "resolved_architecture",
    "train_config",
    "training_settings",
    "workers",
]

NOT_TRAINING = (
    "resume",
    "eval",
    "progress",
    "logger",
    "data.cache_dir",
    "data.workers",
    "train.ckpt_every",
    "train.threads",
)
"""Config entries that leave the trained weights alone: evaluation, logging, checkpointing, where
files live."""
CAMERA_WORKERS = 2
"""Processes for demo collection and evaluation with cameras, when not set: rendering dominates."""


def policy_family(cfg: DictConfig) -> PolicyFamily:
    """The family of ``model.policy`` (``"rcp"`` when unset)."""
    return family(cfg.model.get("policy", "rcp"))


def training_settings(cfg: DictConfig) -> dict[str, Any]:
    """What a run trains with: ``cfg`` as composed (unresolved) without :data:`NOT_TRAINING`."""
    settings = OmegaConf.to_container(cfg, resolve=False)
    for key in NOT_TRAINING:
        *parents, leaf = key.split(".")
        node = settings
        for parent in parents:
            node = node.get(parent, {})
        node.pop(leaf, None)
    return settings


def resolved_architecture(settings: dict[str, Any]) -> dict[str, Any]:
    """The architecture a run with these :func:`training_settings` builds (:func:`model_config`:
    preset, horizon, task defaults and camera settings resolved), by class, as JSON holds it."""
    architecture = model_config(OmegaConf.create(settings))
    return {type(architecture).__name__: json.loads(json.dumps(asdict(architecture)))}


def model_config(cfg: DictConfig) -> Any:
    """The run's architecture: the family of ``model.policy`` at ``model.preset``, with
    ``model.horizon`` (actions per chunk: the family's ``horizon_field``) when set and the
    family's :attr:`~rcp_modules.policy.family.PolicyFamily.run_defaults` for the task and
    observation set; ``model.overrides`` win over both."""
    chosen = policy_family(cfg)
    overrides = OmegaConf.to_container(cfg.model.overrides)
    if cfg.model.get("horizon") is not None:
        field = chosen.horizon_field
        if overrides.setdefault(field, cfg.model.horizon) != cfg.model.horizon:
            raise ValueError(
                f"model.horizon={cfg.model.horizon} and model.overrides.{field}="
                f"{overrides[field]} disagree: give one"
            )
    if chosen.run_defaults is not None:
        env, obs = (OmegaConf.to_container(cfg[group], resolve=True) for group in ("env", "obs"))
        for key, value in chosen.run_defaults(env, obs).items():
            overrides.setdefault(key, value)
    return chosen.preset(cfg.model.preset, **overrides)


def train_config(cfg: DictConfig) -> TrainConfig:
    """The ``train`` group as a :class:`~rcp_modules.train.trainer.TrainConfig`."""
    fields = TrainConfig.__dataclass_fields__
    return TrainConfig(
        **{k: v for k, v in OmegaConf.to_container(cfg.train).items() if k in fields}
    )


def eval_config(cfg: DictConfig) -> EvalConfig:
    """The ``eval`` group as an :class:`~rcp_modules.train.acting.EvalConfig`: null entries take
    their defaults, ``eval.workers`` its :func:`workers` default, and the ensembling decay is
    resolved for the run's horizon, as ``results.json`` records it."""
    options = OmegaConf.to_container(cfg.eval)
    options["workers"] = workers(cfg, options.get("workers"), options["episodes"])
    fields = EvalConfig.__dataclass_fields__
    config = EvalConfig(**{k: v for k, v in options.items() if k in fields and v is not None})
    return replace(config, decay=config.decay_for(executed_steps(cfg)))


def executed_steps(cfg: DictConfig) -> int:
    """Consecutive actions per call of the run's policy (its family's
    :meth:`~rcp_modules.policy.family.PolicyFamily.executed_steps`): what ensembling decays over."""
    return policy_family(cfg).executed_steps(model_config(cfg))


def fast_render(cfg: DictConfig) -> bool:
    """Whether the run's cameras render without reflections (``obs.fast_render``)."""
    return bool(cfg.obs.get("fast_render", False))


def workers(cfg: DictConfig, configured: int | None, at_most: int | None = None) -> int:
    """``configured``, or by default :data:`CAMERA_WORKERS` (at most ``at_most``) with cameras
    and 1 without."""
    if configured is not None:
        return int(configured)
    default = CAMERA_WORKERS if cfg.obs.cameras else 1
    return default if at_most is None else max(1, min(default, at_most))


def policy_observations(cfg: DictConfig) -> tuple[list[str], list[str]]:
    """The low-dimensional and camera observation names the run's policy reads, by robosuite's
    names (a file's ``object`` is ``object-state``); the anchor is among the low-dimensional ones
    for families that read it as state (RCP reads it on its own: it starts the cascade)."""
    state = list(cfg.env.proprio_keys) + (list(cfg.env.object_keys) if cfg.obs.object_state else [])
    state = [env_obs_name(name) for name in state]
    if policy_family(cfg).anchor_as_state:
        state.append(ANCHOR_NAME)
    return state, [camera_name(camera) for camera in cfg.obs.cameras]


def demo_file(cfg: DictConfig) -> Path:
    """The demos to train on: ``data.path``, or scripted demos cached by everything that shapes them."""
    if cfg.data.path:
        return Path(cfg.data.path)
    cams = "-".join(cfg.obs.cameras) or "state"
    images = f"_{cfg.obs.image_size}px" + ("_fast" if fast_render(cfg) else "")
    images = images if cfg.obs.cameras else ""
    space = "" if cfg.env.action_space == "joint_position" else f"_{cfg.env.action_space}"
    operators = cfg.data.get("operators", "scripted")
    demos = f"{cfg.data.n_demos}" + ("" if operators == "scripted" else f"_{operators}")
    name = f"{cfg.env.name}_{cfg.env.robot}{space}_{demos}_{cams}{images}_h{cfg.env.horizon}_valid{cfg.data.valid_fraction}_seed{cfg.data.seed}"
    return Path(cfg.data.cache_dir) / f"{name}.hdf5"


def env_kwargs(cfg: DictConfig, evaluation: bool = False) -> dict[str, Any]:
    """``RobosuiteEnv`` arguments of the run; for ``evaluation``, ``eval.horizon`` replaces the
    horizon and ``eval.reward_shaping`` turns robosuite's shaped reward on.

    A run on a dataset file also passes the file's control frequency, controller config and
    other ``robosuite.make`` arguments
    (:func:`~rcp_modules.train.dataset_config.configure_from_dataset` puts them in ``env``).
    """
    evaluating = cfg.get("eval") if evaluation else None
    horizon = cfg.env.horizon
    if evaluating is not None and evaluating.get("horizon"):
        horizon = evaluating.horizon
    kwargs = {
        "task": cfg.env.name,
        "robot": cfg.env.robot,
        "action_space": cfg.env.action_space,
        "cameras": list(cfg.obs.cameras),
        "image_size": cfg.obs.image_size,
        "horizon": horizon,
        "fast_render": fast_render(cfg),
    }
    if cfg.env.get("control_freq") is not None:
        kwargs["control_freq"] = int(cfg.env.control_freq)
    if cfg.env.get("controller_configs") is not None:
        kwargs["controller_configs"] = OmegaConf.to_container(cfg.env.controller_configs)
    if cfg.env.get("robosuite_kwargs"):
        kwargs.update(OmegaConf.to_container(cfg.env.robosuite_kwargs))
    if evaluating is not None and evaluating.get("reward_shaping"):
        kwargs["reward_shaping"] = True  # over a dataset's own reward_shaping=False
    return kwargs
