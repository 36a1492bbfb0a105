"""The behaviour-cloning recipe behind ``recipes/bc_rcp.py``: demos, training, evaluation, outputs."""

from __future__ import annotations

import csv
import fcntl
import json
import random
import time
from collections import defaultdict
from collections.abc import Collection
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf

from rcp_modules.baselines.act import ACTConfig, act_preset
from rcp_modules.data.buffer import load_observations, load_windows, make_replay_buffer
from rcp_modules.data.collect import CollectConfig, collect
from rcp_modules.data.env_meta import env_obs_name
from rcp_modules.data.robomimic import demo_names
from rcp_modules.deploy.onnx_export import export_and_check, quantized_path, random_observations
from rcp_modules.keys import ANCHOR_NAME, camera_name
from rcp_modules.policy.presets import RCPConfig, preset
from rcp_modules.train.dataset_config import configure_from_dataset, explicit_keys
from rcp_modules.train.distributed import Distributed, init_distributed, shutdown_distributed
from rcp_modules.train.evaluation import (
    EvalConfig,
    apply_acting_options,
    check_acting_options,
    evaluate_policy,
    evaluation_settings,
    merge_results,
)
from rcp_modules.train.trainer import (
    POLICIES,
    PolicySpec,
    TrainConfig,
    Trainer,
    fit_normalization,
    load_backbone_weights,
)

TRAIN_KEYS = {f for f in TrainConfig.__dataclass_fields__}
EVAL_KEYS = {f for f in EvalConfig.__dataclass_fields__}
NOT_TRAINING = (
    "resume",
    "eval",
    "progress",
    "logger",
    "data.cache_dir",
    "data.workers",
    "train.ckpt_every",
)
"""Config entries that leave the trained weights alone: evaluation, logging, checkpointing, where
files live."""


def read_metrics(path: Path) -> dict[int, dict[str, float]]:
    """A run's ``metrics.csv``: step -> {name: value}."""
    rows: dict[int, dict[str, float]] = {}
    with open(path, newline="") as f:
        for row in csv.DictReader(f):
            step = int(row.pop("step"))
            rows[step] = {k: float(v) for k, v in row.items() if v != ""}
    return rows


class MetricsLog:
    """Scalars to a TorchRL logger (CSV or wandb) and to one wide ``metrics.csv``."""

    def __init__(
        self, out_dir: Path, backend: str, project: str = "rcp", mode: str = "offline"
    ) -> None:
        from torchrl.record.loggers import get_logger

        if backend not in ("csv", "wandb"):
            raise ValueError(f"logger.backend must be 'csv' or 'wandb', got {backend!r}")
        kwargs = {}
        if backend == "wandb":
            kwargs = {"wandb_kwargs": {"project": project, "mode": mode, "dir": str(out_dir)}}
        out_dir.mkdir(parents=True, exist_ok=True)
        self.logger = get_logger(
            backend, logger_name=str(out_dir / "logs"), experiment_name="rcp", **kwargs
        )
        self.rows: dict[int, dict[str, float]] = defaultdict(dict)
        self.path = out_dir / "metrics.csv"

    def __call__(self, name: str, value: float, step: int) -> None:
        self.logger.log_scalar(name, value, step=step)
        self.rows[step][name] = value

    def load(self, path: Path) -> None:
        """Earlier rows (a resumed run's ``metrics.csv``), so the file covers the whole run."""
        if path.is_file():
            for step, row in read_metrics(path).items():
                self.rows[step].update(row)

    def close(self) -> None:
        if hasattr(self.logger, "experiment") and hasattr(self.logger.experiment, "finish"):
            self.logger.experiment.finish()

    def write(self) -> None:
        names = sorted({n for row in self.rows.values() for n in row})
        with open(self.path, "w", newline="") as f:
            writer = csv.writer(f)
            writer.writerow(["step", *names])
            for step in sorted(self.rows):
                writer.writerow([step, *(self.rows[step].get(n, "") for n in names)])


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


def demo_file(cfg: DictConfig) -> Path:
    """The demos to train on: ``data.path``, or scripted demos cached by everything that shapes them."""
    if cfg.data.path:
        return Path(cfg.data.path)
    cams = "-".join(cfg.obs.cameras) or "state"
    images = f"_{cfg.obs.image_size}px" + ("_fast" if fast_render(cfg) else "")
    images = images if cfg.obs.cameras else ""
    space = "" if cfg.env.action_space == "joint_position" else f"_{cfg.env.action_space}"
    name = f"{cfg.env.name}_{cfg.env.robot}{space}_{cfg.data.n_demos}_{cams}{images}_h{cfg.env.horizon}_valid{cfg.data.valid_fraction}_seed{cfg.data.seed}"
    return Path(cfg.data.cache_dir) / f"{name}.hdf5"


def ensure_demos(cfg: DictConfig, progress: bool) -> Path:
    """The run's demo file, collected first when it is not cached.

    Runs that need the same demos at the same time (the grid's cells, say) collect them once:
    the first holds a lock file beside the cache entry, the others wait for it.
    """
    path = demo_file(cfg)
    if cfg.data.path and not path.is_file():
        raise FileNotFoundError(f"data.path={path} does not exist")
    if path.is_file():
        return path
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path.with_name(path.name + ".lock"), "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not path.is_file():
            collect(
                CollectConfig(
                    env=cfg.env.name,
                    n=cfg.data.n_demos,
                    out=str(path),
                    robot=cfg.env.robot,
                    action_space=cfg.env.action_space,
                    cameras=list(cfg.obs.cameras),
                    image_size=cfg.obs.image_size,
                    fast_render=fast_render(cfg),
                    seed=cfg.data.seed,
                    workers=workers(cfg, cfg.data.workers),
                    horizon=cfg.env.horizon,
                    valid_fraction=cfg.data.valid_fraction,
                    progress=progress,
                )
            )
    return path


def fast_render(cfg: DictConfig) -> bool:
    """Whether the run's cameras render without reflections (``obs.fast_render``)."""
    return bool(cfg.obs.get("fast_render", False))


CAMERA_WORKERS = 2
"""Processes for demo collection and evaluation with cameras, when not set: rendering dominates."""


def workers(cfg: DictConfig, configured: int | None, at_most: int | None = None) -> int:
    """``configured``, or by default :data:`CAMERA_WORKERS` (at most ``at_most``) with cameras
    and 1 without."""
    if configured is not None:
        return int(configured)
    default = CAMERA_WORKERS if cfg.obs.cameras else 1
    return default if at_most is None else max(1, min(default, at_most))


def policy_kind(cfg: DictConfig) -> str:
    """``model.policy`` of a run: ``"rcp"`` (the default) or ``"act"``."""
    kind = cfg.model.get("policy", "rcp")
    if kind not in POLICIES:
        raise ValueError(f"model.policy must be one of {POLICIES}, got {kind!r}")
    return kind


def observation_names(cfg: DictConfig) -> tuple[list[str], list[str]]:
    """The run's low-dimensional and camera observation names.

    RCP reads the anchor on its own (it starts the cascade); ACT gets it as one more state entry.
    Names are robosuite's (a file's ``object`` is ``object-state``).
    """
    state = list(cfg.env.proprio_keys) + (list(cfg.env.object_keys) if cfg.obs.object_state else [])
    state = [env_obs_name(name) for name in state]
    if policy_kind(cfg) == "act":
        state.append(ANCHOR_NAME)
    return state, [camera_name(camera) for camera in cfg.obs.cameras]


def dataset_observations(
    cfg: DictConfig, in_keys: list, n: int, data: str | Path | None = None
) -> list[torch.Tensor]:
    """``n`` observations spread over the run's demos (or ``data``), one tensor per ``in_keys``
    entry, in that order: the inputs of an exported graph."""
    path = Path(data) if data is not None else demo_file(cfg)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no demo file to draw observations from (pass the data)")
    state, cameras = observation_names(cfg)
    steps = load_observations(path, [*state, *cameras, ANCHOR_NAME], n, None, cfg.env.action_space)
    return [steps.get(key) for key in in_keys]


def env_kwargs(cfg: DictConfig, evaluation: bool = False) -> dict[str, Any]:
    """``RobosuiteEnv`` arguments of the run; for ``evaluation``, ``eval.horizon`` replaces the
    horizon and ``eval.reward_shaping`` turns robosuite's shaped reward on.

    A run on a dataset file also passes the file's control frequency, controller config and
    other ``robosuite.make`` arguments (:func:`configure_from_dataset` puts them in ``env``).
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


def model_config(cfg: DictConfig) -> RCPConfig | ACTConfig:
    """The run's architecture: ``model.policy`` (``rcp``, the default, or ``act``) at ``model.preset``,
    with ``model.horizon`` (actions per chunk; ACT's ``chunk_size``) when set and, for RCP, the
    task's :func:`task_defaults` and the ``obs`` group's :func:`camera_settings`."""
    overrides = OmegaConf.to_container(cfg.model.overrides)
    act = policy_kind(cfg) == "act"
    if cfg.model.get("horizon") is not None:
        field = "chunk_size" if act else "horizon"
        if overrides.setdefault(field, cfg.model.horizon) != cfg.model.horizon:
            raise ValueError(
                f"model.horizon={cfg.model.horizon} and model.overrides.{field}="
                f"{overrides[field]} disagree: give one"
            )
    if act:
        return act_preset(cfg.model.preset, **overrides)
    for key, value in {**task_defaults(cfg.env), **camera_settings(cfg.obs)}.items():
        overrides.setdefault(key, value)
    return preset(cfg.model.preset, **overrides)


def task_defaults(env: DictConfig) -> dict[str, Any]:
    """The RCPConfig fields a task sets for RCP (``env.rcp_defaults``), chosen on its tuning
    seeds; ``model.overrides`` give any of them otherwise."""
    defaults = env.get("rcp_defaults")
    return OmegaConf.to_container(defaults) if defaults else {}


def camera_settings(obs: DictConfig) -> dict[str, Any]:
    """What an ``obs=`` group sets in RCP's config: its centre crop, camera trunk and keypoints
    (``image_crop``, ``camera_trunk``, ``camera_keypoints``); nothing without cameras."""
    if not obs.cameras:
        return {}
    settings: dict[str, Any] = {}
    if obs.get("crop") is not None:
        if not 1 <= obs.crop <= obs.image_size:
            raise ValueError(f"obs.crop={obs.crop} must be in [1, obs.image_size={obs.image_size}]")
        settings["image_crop"] = int(obs.crop)
    if obs.get("trunk") is not None:
        settings["camera_trunk"] = str(obs.trunk)
    if obs.get("keypoints") is not None:
        settings["camera_keypoints"] = int(obs.keypoints)
    return settings


def untrained_spec(cfg: DictConfig) -> PolicySpec:
    """The policy spec of a run, with observation shapes read from the env (no demos needed)."""
    from rcp_modules.envs import RobosuiteEnv

    env = RobosuiteEnv(**env_kwargs(cfg))
    try:
        example = env.fake_tensordict()
    finally:
        env.close()
    return PolicySpec.from_data(model_config(cfg), example, *observation_names(cfg))


def save_training_curve(rows: dict[int, dict[str, float]], path: Path) -> None:
    """Training losses and validation L1 against step (log scale) from ``MetricsLog.rows``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    names = ("train/loss_segment", "train/loss_cascade", "train/l1_reconstruction")
    names += tuple(sorted({n for row in rows.values() for n in row if n.startswith("valid/")}))
    for name in names:
        points = [(s, r[name]) for s, r in sorted(rows.items()) if name in r]
        if points:
            ax.plot(
                *zip(*points, strict=True),
                label=name,
                marker="o" if name.startswith("valid") else None,
            )
    ax.set_xlabel("step")
    ax.set_ylabel("L1 (z-scored actions)")
    ax.set_yscale("log")
    ax.legend()
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def run(
    cfg: DictConfig,
    out_dir: Path,
    distributed: Distributed | None = None,
    explicit: Collection[str] = (),
) -> dict[str, Any] | None:
    """Generate or reuse demos, train, evaluate; write the outputs and return ``results.json``'s content.

    With ``data.path``, the env comes from the file and the keys in ``explicit`` (those the
    command line set, :func:`explicit_keys`) must agree with it (:func:`configure_from_dataset`).

    Under torchrun (``distributed``): rank 0 collects the demos, logs and writes every output;
    each rank trains on its own samples and runs its share of the evaluation seeds; the
    episodes are gathered into rank 0's ``results.json`` (other ranks return ``None``).
    """
    dist = distributed or Distributed()
    main = dist.is_main
    training = training_settings(cfg)
    if cfg.data.path:
        cfg = configure_from_dataset(cfg, explicit)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    progress = bool(cfg.get("progress", True)) and main
    train_cfg = TrainConfig(
        **{k: v for k, v in OmegaConf.to_container(cfg.train).items() if k in TRAIN_KEYS}
    )
    eval_options = OmegaConf.to_container(cfg.eval)
    eval_options["workers"] = workers(cfg, eval_options.get("workers"), eval_options["episodes"])
    eval_cfg = EvalConfig(
        **{k: v for k, v in eval_options.items() if k in EVAL_KEYS and v is not None}
    )
    if eval_cfg.episodes < dist.world_size:
        raise ValueError(
            f"eval.episodes={eval_cfg.episodes} is fewer than the {dist.world_size} processes"
        )
    model_cfg = model_config(cfg)
    eval_cfg = replace(eval_cfg, decay=eval_cfg.decay_for(model_cfg.horizon))  # as recorded
    if eval_cfg.backend == "onnx" and model_cfg.policy != "rcp":
        raise ValueError(f"eval.backend='onnx' exports RCP policies only, not {model_cfg.policy!r}")
    check_acting_options(model_cfg.policy, eval_cfg, train_cfg.segment_ratio)
    random.seed(cfg.seed)
    np.random.seed(cfg.seed)
    torch.manual_seed(cfg.seed)

    if main:
        ensure_demos(cfg, progress)
    dist.barrier()
    path = ensure_demos(cfg, progress)
    state, cameras = observation_names(cfg)
    keys = list(dict.fromkeys([*state, *cameras, ANCHOR_NAME]))
    windows = lambda split: load_windows(path, model_cfg.horizon, split, keys, cfg.env.action_space)  # noqa: E731
    train = windows("train")
    valid = windows("valid") if demo_names(path, "valid") else None
    spec = PolicySpec.from_data(model_cfg, train, state, cameras)
    metrics = None
    if main:
        logger = cfg.logger
        metrics = MetricsLog(out_dir, logger.backend, logger.project, logger.get("mode", "offline"))
    trainer = Trainer(
        spec,
        train_cfg,
        make_replay_buffer(train, train_cfg.batch_size),
        make_replay_buffer(valid, train_cfg.batch_size) if valid is not None else None,
        out_dir / "checkpoint.pt",
        extra={
            "config": OmegaConf.to_container(cfg, resolve=True),
            "world_size": dist.world_size,
        },
        log=metrics,
        on_checkpoint=metrics.write if metrics else None,
        distributed=dist,
    )
    if dist.enabled:
        torch.manual_seed(cfg.seed + dist.rank)  # each rank samples its own windows
    if cfg.get("resume"):
        trainer.restore(cfg.resume)
        if metrics:
            metrics.load(Path(cfg.resume).parent / "metrics.csv")
    else:
        fit_normalization(trainer.policy, train)
        if train_cfg.backbone_weights:
            load_backbone_weights(trainer.policy, train_cfg.backbone_weights)
    trainer.fit(progress)
    policy = apply_acting_options(trainer.acting_policy.cpu().eval(), eval_cfg)
    if metrics:
        metrics.write()
        metrics.close()
        save_training_curve(metrics.rows, out_dir / "training_curve.png")

    onnx_path, export = None, None
    if eval_cfg.backend == "onnx":
        onnx_path = out_dir / "policy.onnx"
        if main:
            export = export_and_check(
                policy,
                onnx_path,
                policy.config.depth,
                {"random": random_observations(policy, 100)},
                quantize=eval_cfg.quantize,
            )
        if eval_cfg.quantize:
            onnx_path = quantized_path(onnx_path, eval_cfg.quantize)
        dist.barrier()
    start = time.perf_counter()
    part = evaluate_policy(
        spec.to_dict(),
        policy.state_dict(),
        env_kwargs(cfg, evaluation=True),
        eval_cfg,
        progress,
        out_dir / "videos" if main else None,
        onnx_path,
        seeds=dist.shard(eval_cfg.seeds),
    )
    parts = dist.all_gather(part)
    if not main:
        return None
    result = merge_results(parts, eval_cfg.seeds)
    results = {
        "success_rate": result.success_rate,
        "ci95_low": result.ci95_low,
        "ci95_high": result.ci95_high,
        "n_episodes": result.n_episodes,
        "mean_episode_length": result.mean_episode_length,
        "mean_max_reward": result.mean_max_reward,
        "train_steps": trainer.step,
        "train_wall_s": round(trainer.wall_s, 1),
        "eval_wall_s": round(time.perf_counter() - start, 1),
        "env": cfg.env.name,
        "obs": cfg.obs.name,
        "policy": spec.policy,
        "model": cfg.model.preset,
        "execution": eval_cfg.execution,
        "evaluation": evaluation_settings(eval_cfg),
        "training": training,
        "backend": eval_cfg.backend,
        "quantize": eval_cfg.quantize,
        "world_size": dist.world_size,
        "global_batch_size": train_cfg.batch_size * dist.world_size,
        "demos": str(path),
        "n_train_windows": len(train),
        "episodes": {
            "seeds": result.seeds,
            "success": result.successes,
            "length": result.lengths,
            "max_reward": result.max_rewards,
        },
    }
    if export is not None:
        latency = export["latency_batch1"]
        results["onnx"] = {
            "model": str(onnx_path),
            "quantization": eval_cfg.quantize,
            "max_abs_err": export["max_abs_err"],
            **{k: latency[k] for k in ("torch_eager_ms", "onnxruntime_ms")},
        }
        if eval_cfg.quantize:
            results["onnx"]["fp32_max_abs_err"] = export["fp32_max_abs_err"]
            results["onnx"]["onnxruntime_fp32_ms"] = latency["onnxruntime_fp32_ms"]
    (out_dir / "results.json").write_text(json.dumps(results, indent=2))
    return results


def shaped_reward_summary(results: dict[str, Any]) -> str:
    """``, mean max shaped reward ...`` for a run evaluated with ``eval.reward_shaping``."""
    if not results.get("evaluation", {}).get("reward_shaping"):
        return ""
    return f", mean max shaped reward {results['mean_max_reward']:.3f}"


def summary(results: dict[str, Any]) -> str:
    return (
        f"{results['env']} obs={results['obs']} policy={results.get('policy', 'rcp')} "
        f"model={results['model']} "
        f"backend={results.get('backend', 'torch')}"
        f"{'+' + results['quantize'] if results.get('quantize') else ''}: success "
        f"{results['success_rate']:.0%} ({sum(results['episodes']['success'])}/{results['n_episodes']}, "
        f"95% CI [{results['ci95_low']:.2f}, {results['ci95_high']:.2f}]), mean episode length "
        f"{results['mean_episode_length']:.1f}"
        f"{shaped_reward_summary(results)}; {results['train_steps']} steps in {results['train_wall_s']:.0f} s, "
        f"evaluation {results['eval_wall_s']:.0f} s"
    )


def hydra_main(cfg: DictConfig) -> dict[str, Any] | None:
    """The body of the hydra recipes: run in hydra's output directory and print the summary.

    Under torchrun every rank uses rank 0's output directory (hydra's time-stamped default
    could differ by a second between ranks).
    """
    from hydra.core.hydra_config import HydraConfig

    dist = init_distributed(cfg.train.get("device", "cpu"))
    try:
        out_dir = Path(dist.broadcast(HydraConfig.get().runtime.output_dir))
        explicit = explicit_keys(HydraConfig.get().overrides.task)
        results = run(cfg, out_dir, dist, explicit)
        if results is not None:
            print(summary(results))
            print(f"outputs: {out_dir}")
    finally:
        shutdown_distributed()
    return results
