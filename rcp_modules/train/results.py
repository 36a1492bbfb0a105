"""What a recipe run reports (``results.json``): success with its interval, the episodes, how the
policy was trained and acted, and the ONNX record of a run that acted on onnxruntime; for a run
on a dataset with no simulator behind it, the validation errors and the exported graph."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from rcp_modules.train.acting import evaluation_settings
from rcp_modules.train.outcomes import EvalResult

if TYPE_CHECKING:
    from rcp_modules.train.recipe import Demos, RunPlan
    from rcp_modules.train.trainer import Trainer

__all__ = ["OfflineResults", "RunResults", "shaped_reward_summary"]


@dataclass
class RunResults:
    """One run's ``results.json``, field for field, in the order it is written."""

    success_rate: float
    ci95_low: float
    ci95_high: float
    n_episodes: int
    mean_episode_length: float
    mean_max_reward: float
    train_steps: int
    train_wall_s: float
    eval_wall_s: float
    env: str
    obs: str
    policy: str
    model: str
    execution: str
    evaluation: dict[str, Any]
    training: dict[str, Any]
    backend: str
    quantize: str | None
    world_size: int
    global_batch_size: int
    demos: str
    n_train_windows: int
    episodes: dict[str, list]
    onnx: dict[str, Any] | None = field(default=None)
    """Only for ``eval.backend=onnx``: the graph, its parity and batch-1 latency."""

    @classmethod
    def of_run(
        cls,
        plan: RunPlan,
        demos: Demos,
        trainer: Trainer,
        result: EvalResult,
        eval_wall_s: float,
        world_size: int,
        export: dict[str, Any] | None,
        onnx_path: Path | None,
    ) -> RunResults:
        cfg, evaluation = plan.cfg, plan.evaluation
        return cls(
            success_rate=result.success_rate,
            ci95_low=result.ci95_low,
            ci95_high=result.ci95_high,
            n_episodes=result.n_episodes,
            mean_episode_length=result.mean_episode_length,
            mean_max_reward=result.mean_max_reward,
            train_steps=trainer.step,
            train_wall_s=round(trainer.wall_s, 1),
            eval_wall_s=round(eval_wall_s, 1),
            env=cfg.env.name,
            obs=cfg.obs.name,
            policy=demos.spec.policy,
            model=cfg.model.preset,
            execution=evaluation.execution,
            evaluation=evaluation_settings(evaluation),
            training=plan.training,
            backend=evaluation.backend,
            quantize=evaluation.quantize,
            world_size=world_size,
            global_batch_size=plan.train.batch_size * world_size,
            demos=str(demos.path),
            n_train_windows=len(demos.train),
            episodes={
                "seeds": result.seeds,
                "success": result.successes,
                "length": result.lengths,
                "max_reward": result.max_rewards,
            },
            onnx=None if export is None else onnx_record(export, onnx_path, evaluation.quantize),
        )

    def to_dict(self) -> dict[str, Any]:
        """``results.json``'s content (no ``onnx`` entry for a torch run)."""
        record = asdict(self)
        if record["onnx"] is None:
            del record["onnx"]
        return record

    def summary(self) -> str:
        """The line the recipe prints at the end."""
        quantize = f"+{self.quantize}" if self.quantize else ""
        return (
            f"{self.env} obs={self.obs} policy={self.policy} model={self.model} "
            f"backend={self.backend}{quantize}: success {self.success_rate:.0%} "
            f"({sum(self.episodes['success'])}/{self.n_episodes}, 95% CI "
            f"[{self.ci95_low:.2f}, {self.ci95_high:.2f}]), mean episode length "
            f"{self.mean_episode_length:.1f}{shaped_reward_summary(self.to_dict())}; "
            f"{self.train_steps} steps in {self.train_wall_s:.0f} s, "
            f"evaluation {self.eval_wall_s:.0f} s"
        )


@dataclass
class OfflineResults:
    """``results.json`` of a run with no simulator to evaluate in: trained and exported only."""

    evaluated: bool
    not_evaluated_because: str
    obs: str
    policy: str
    model: str
    train_steps: int
    train_wall_s: float
    validation: dict[str, float]
    """The loss's inference-path errors on the validation split (RCP: ``l1_level<i>`` per
    cascade level, z-scored actions, and their weighted sum ``l1_cascade``)."""
    training: dict[str, Any]
    demos: str
    n_train_windows: int
    n_valid_windows: int
    onnx: dict[str, Any] | None

    @classmethod
    def of_run(
        cls,
        plan: RunPlan,
        demos: Demos,
        trainer: Trainer,
        validation: dict[str, float],
        export: dict[str, Any] | None,
        onnx_path: Path | None,
    ) -> OfflineResults:
        cfg = plan.cfg
        return cls(
            evaluated=False,
            not_evaluated_because=f"{cfg.data.path} names no simulator env (no env_args)",
            obs=cfg.obs.name,
            policy=demos.spec.policy,
            model=cfg.model.preset,
            train_steps=trainer.step,
            train_wall_s=round(trainer.wall_s, 1),
            validation=validation,
            training=plan.training,
            demos=str(demos.path),
            n_train_windows=len(demos.train),
            n_valid_windows=0 if demos.valid is None else len(demos.valid),
            onnx=None
            if export is None
            else onnx_record(export, onnx_path, plan.evaluation.quantize),
        )

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    def summary(self) -> str:
        """The lines the recipe prints at the end."""
        errors = ", ".join(f"{name} {value:.4f}" for name, value in self.validation.items())
        graph = (
            "no ONNX export for this policy"
            if self.onnx is None
            else f"ONNX {self.onnx['model']} (max abs err {self.onnx['max_abs_err']:.1e})"
        )
        return (
            f"NOTHING WAS EVALUATED: {self.not_evaluated_because}.\n"
            f"policy={self.policy} model={self.model} obs={self.obs}: {self.train_steps} steps "
            f"in {self.train_wall_s:.0f} s; validation ({self.n_valid_windows} windows): "
            f"{errors or 'no validation split'}; {graph}"
        )


def onnx_record(export: dict[str, Any], onnx_path: Path | None, quantize: str | None) -> dict:
    """``results.json``'s ``onnx`` entry from :func:`~rcp_modules.deploy.onnx_parity.export_and_check`'s record."""
    latency = export["latency_batch1"]
    record = {
        "model": str(onnx_path),
        "quantization": quantize,
        "max_abs_err": export["max_abs_err"],
        **{k: latency[k] for k in ("torch_eager_ms", "onnxruntime_ms")},
    }
    if quantize:
        record["fp32_max_abs_err"] = export["fp32_max_abs_err"]
        record["onnxruntime_fp32_ms"] = latency["onnxruntime_fp32_ms"]
    return record


def shaped_reward_summary(results: dict[str, Any]) -> str:
    """``, mean max shaped reward ...`` for a run evaluated with ``eval.reward_shaping``."""
    if not results.get("evaluation", {}).get("reward_shaping"):
        return ""
    return f", mean max shaped reward {results['mean_max_reward']:.3f}"
