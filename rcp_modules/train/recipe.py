"""The behaviour-cloning recipe behind ``recipes/bc_<policy>.py``, as named steps: resolve the
config, make the demos, load the windows, train, export (for ``eval.backend=onnx``), evaluate,
and record the results. :func:`run` chains them; each step is callable on its own."""

from __future__ import annotations

import fcntl
import json
import random
import time
from collections.abc import Collection
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from hydra.utils import get_method
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDict
from torch import nn

from rcp_modules.baselines.registry import FAMILIES
from rcp_modules.data.buffer import load_observations, load_windows, make_replay_buffer
from rcp_modules.data.collect import CollectConfig, collect
from rcp_modules.data.lerobot import as_robomimic, is_lerobot_dataset
from rcp_modules.data.robomimic import demo_names
from rcp_modules.deploy.onnx_export import quantized_path
from rcp_modules.files import write_atomic
from rcp_modules.keys import ANCHOR_NAME
from rcp_modules.policy.family import PolicyFamily
from rcp_modules.train.acting import EvalConfig, apply_acting_options, check_acting_options
from rcp_modules.train.dataset_config import configure_from_dataset, explicit_keys, has_simulator
from rcp_modules.train.distributed import Distributed, init_distributed, shutdown_distributed
from rcp_modules.train.evaluation import evaluate_policy
from rcp_modules.train.metrics import MetricsLog, save_training_curve
from rcp_modules.train.outcomes import EvalResult, merge_results
from rcp_modules.train.results import OfflineResults, RunResults
from rcp_modules.train.run_config import (
    demo_file,
    env_kwargs,
    eval_config,
    fast_render,
    model_config,
    policy_family,
    policy_observations,
    train_config,
    training_settings,
    workers,
)
from rcp_modules.train.spec import PolicySpec, fit_normalization, load_backbone_weights
from rcp_modules.train.trainer import TrainConfig, Trainer

__all__ = [
    "Demos",
    "RunPlan",
    "acting_graph_path",
    "dataset_observations",
    "ensure_demos",
    "evaluate",
    "export_acting_graph",
    "export_for_evaluation",
    "finish_offline",
    "hydra_main",
    "load_demos",
    "plan_run",
    "run",
    "train_policy",
    "untrained_spec",
]


@dataclass
class RunPlan:
    """A run's config resolved and checked, before any demo is made or step trained."""

    cfg: DictConfig
    family: PolicyFamily
    model: Any
    train: TrainConfig
    evaluation: EvalConfig
    training: dict[str, Any]
    """The settings as composed, before a dataset file replaced any (``results.json``'s ``training``)."""


@dataclass
class Demos:
    """The demo file and its windows: the training split, the validation split (if any), the spec."""

    path: Path
    train: TensorDict
    valid: TensorDict | None
    spec: PolicySpec


def plan_run(cfg: DictConfig, explicit: Collection[str] = (), world_size: int = 1) -> RunPlan:
    """Resolve ``cfg`` (the env from ``data.path``'s file, where given: the keys in ``explicit``
    must agree with it) and check that its settings go together."""
    training = training_settings(cfg)
    if cfg.data.path and is_lerobot_dataset(cfg.data.path):
        cfg = cfg.copy()
        cfg.data.path = str(
            as_robomimic(cfg.data.path, cfg.data.cache_dir, cfg.data.valid_fraction)
        )
    if cfg.data.path:
        cfg = configure_from_dataset(cfg, explicit)
    chosen, train, evaluation = policy_family(cfg), train_config(cfg), eval_config(cfg)
    if has_simulator(cfg) and evaluation.episodes < world_size:
        raise ValueError(
            f"eval.episodes={evaluation.episodes} is fewer than the {world_size} processes"
        )
    if evaluation.backend == "onnx" and not chosen.onnx_backend:
        exported = " and ".join(n.upper() for n, f in FAMILIES.items() if f.onnx_backend)
        raise ValueError(
            f"eval.backend='onnx' exports {exported} policies only, not {chosen.name!r}"
        )
    check_acting_options(chosen.name, evaluation, train)
    return RunPlan(cfg, chosen, model_config(cfg), train, evaluation, training)


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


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
                    operators=cfg.data.get("operators", "scripted"),
                    progress=progress,
                )
            )
    return path


def load_demos(plan: RunPlan, path: Path) -> Demos:
    """The windows of ``plan.model.horizon`` actions of each split (with the observation history
    the family reads), and the policy spec they give."""
    cfg = plan.cfg
    state, cameras = policy_observations(cfg)
    keys = list(dict.fromkeys([*state, *cameras, ANCHOR_NAME]))
    horizon, history = plan.model.horizon, plan.family.observation_steps(plan.model)

    def windows(split: str) -> TensorDict:
        return load_windows(path, horizon, split, keys, cfg.env.action_space, history)

    train = windows("train")
    valid = windows("valid") if demo_names(path, "valid") else None
    return Demos(path, train, valid, PolicySpec.from_data(plan.model, train, state, cameras))


def make_trainer(
    plan: RunPlan, demos: Demos, out_dir: Path, dist: Distributed, metrics: MetricsLog | None
) -> Trainer:
    """The trainer of the run, resumed from ``resume`` or with fresh normalisation statistics."""
    cfg, train = plan.cfg, plan.train
    trainer = Trainer(
        demos.spec,
        train,
        make_replay_buffer(demos.train, train.batch_size),
        make_replay_buffer(demos.valid, train.batch_size) if demos.valid is not None else None,
        out_dir / "checkpoint.pt",
        extra={"config": OmegaConf.to_container(cfg, resolve=True), "world_size": dist.world_size},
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
        fit_normalization(trainer.policy, demos.train)
        if train.backbone_weights:
            load_backbone_weights(trainer.policy, train.backbone_weights)
    return trainer


def train_policy(
    plan: RunPlan, demos: Demos, out_dir: Path, dist: Distributed, progress: bool
) -> Trainer:
    """Train to ``train.steps`` (rank 0 logs ``metrics.csv`` and plots ``training_curve.png``)."""
    metrics = None
    if dist.is_main:
        logger = plan.cfg.logger
        metrics = MetricsLog(out_dir, logger.backend, logger.project, logger.get("mode", "offline"))
    trainer = make_trainer(plan, demos, out_dir, dist, metrics)
    trainer.fit(progress)
    if metrics:
        metrics.write()
        metrics.close()
        save_training_curve(metrics.rows, out_dir / "training_curve.png")
    return trainer


def export_for_evaluation(
    plan: RunPlan, policy: nn.Module, out_dir: Path, dist: Distributed
) -> tuple[Path | None, dict[str, Any] | None]:
    """With ``eval.backend=onnx``: ``policy.onnx`` (and its quantized graph) with its parity
    record (rank 0 exports); the graph evaluation acts with, and the record (``None`` on other
    ranks, and without the onnx backend)."""
    if plan.evaluation.backend != "onnx":
        return None, None
    onnx_path, export = acting_graph_path(plan, out_dir), None
    if dist.is_main:
        export = export_acting_graph(plan, policy, out_dir)
    dist.barrier()
    return onnx_path, export


def export_acting_graph(plan: RunPlan, policy: nn.Module, out_dir: Path) -> dict[str, Any]:
    """Write ``policy.onnx`` (and its quantized graph, with ``eval.quantize``) by the family's
    export; its parity record."""
    export = get_method(plan.family.onnx_export)
    return export(policy, out_dir / "policy.onnx", plan.evaluation.quantize)


def acting_graph_path(plan: RunPlan, out_dir: Path) -> Path:
    """The graph :func:`export_acting_graph` writes that the policy acts with."""
    quantize = plan.evaluation.quantize
    onnx_path = out_dir / "policy.onnx"
    return quantized_path(onnx_path, quantize) if quantize else onnx_path


def evaluate(
    plan: RunPlan,
    spec: PolicySpec,
    policy: nn.Module,
    out_dir: Path,
    dist: Distributed,
    progress: bool,
    onnx_path: Path | None,
) -> EvalResult | None:
    """Each rank's share of the evaluation seeds, gathered into rank 0's result (others: ``None``)."""
    evaluation = plan.evaluation
    part = evaluate_policy(
        spec.to_dict(),
        policy.state_dict(),
        env_kwargs(plan.cfg, evaluation=True),
        evaluation,
        progress,
        out_dir / "videos" if dist.is_main else None,
        onnx_path,
        seeds=dist.shard(evaluation.seeds),
    )
    parts = dist.all_gather(part)
    return merge_results(parts, evaluation.seeds) if dist.is_main else None


def run(
    cfg: DictConfig,
    out_dir: Path,
    distributed: Distributed | None = None,
    explicit: Collection[str] = (),
) -> RunResults | OfflineResults | None:
    """Generate or reuse demos, train, evaluate; write the outputs and return the results
    (``results.json``'s content). A dataset with no simulator behind it (no ``env_args``) is
    trained and exported, not evaluated (:func:`finish_offline`).

    With ``data.path``, the env comes from the file and the keys in ``explicit`` (those the
    command line set, :func:`~rcp_modules.train.dataset_config.explicit_keys`) must agree with it.

    Under torchrun (``distributed``): rank 0 collects the demos, logs and writes every output;
    each rank trains on its own samples and runs its share of the evaluation seeds; the
    episodes are gathered into rank 0's ``results.json`` (other ranks return ``None``).
    """
    dist = distributed or Distributed()
    plan = plan_run(cfg, explicit, dist.world_size)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    progress = bool(plan.cfg.get("progress", True)) and dist.is_main
    seed_everything(plan.cfg.seed)
    if dist.is_main:
        ensure_demos(plan.cfg, progress)
    dist.barrier()
    demos = load_demos(plan, ensure_demos(plan.cfg, progress))
    trainer = train_policy(plan, demos, out_dir, dist, progress)
    policy = apply_acting_options(trainer.acting_policy.cpu().eval(), plan.evaluation)
    if not has_simulator(plan.cfg):
        return finish_offline(plan, demos, trainer, policy, out_dir, dist)
    onnx_path, export = export_for_evaluation(plan, policy, out_dir, dist)
    start = time.perf_counter()
    result = evaluate(plan, demos.spec, policy, out_dir, dist, progress, onnx_path)
    if result is None:
        return None
    results = RunResults.of_run(
        plan,
        demos,
        trainer,
        result,
        time.perf_counter() - start,
        dist.world_size,
        export,
        onnx_path,
    )
    write_atomic(out_dir / "results.json", json.dumps(results.to_dict(), indent=2))
    return results


def finish_offline(
    plan: RunPlan,
    demos: Demos,
    trainer: Trainer,
    policy: nn.Module,
    out_dir: Path,
    dist: Distributed,
) -> OfflineResults | None:
    """The end of a run on a dataset with no simulator behind it: rank 0 measures the validation
    split, exports ``policy.onnx`` (for the families that export) and writes ``results.json``,
    which says that nothing was evaluated."""
    if not dist.is_main:
        return None
    onnx_path, export = None, None
    if plan.family.onnx_backend:
        onnx_path = acting_graph_path(plan, out_dir)
        export = export_acting_graph(plan, policy, out_dir)
    results = OfflineResults.of_run(plan, demos, trainer, trainer.validate(), export, onnx_path)
    write_atomic(out_dir / "results.json", json.dumps(results.to_dict(), indent=2))
    return results


def dataset_observations(
    cfg: DictConfig, in_keys: list, n: int, data: str | Path | None = None
) -> list[torch.Tensor]:
    """``n`` observations spread over the run's demos (or ``data``), one tensor per ``in_keys``
    entry, in that order: the inputs of an exported graph."""
    path = Path(data) if data is not None else demo_file(cfg)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no demo file to draw observations from (pass the data)")
    state, cameras = policy_observations(cfg)
    steps = load_observations(path, [*state, *cameras, ANCHOR_NAME], n, None, cfg.env.action_space)
    return [steps.get(key) for key in in_keys]


def untrained_spec(cfg: DictConfig) -> PolicySpec:
    """The policy spec of a run, with observation shapes read from the env (no demos needed)."""
    from rcp_modules.envs import RobosuiteEnv

    env = RobosuiteEnv(**env_kwargs(cfg))
    try:
        example = env.fake_tensordict()
    finally:
        env.close()
    return PolicySpec.from_data(model_config(cfg), example, *policy_observations(cfg))


def hydra_main(cfg: DictConfig) -> RunResults | OfflineResults | None:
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
            print(results.summary())
            print(f"outputs: {out_dir}")
    finally:
        shutdown_distributed()
    return results
