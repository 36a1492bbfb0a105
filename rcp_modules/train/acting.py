"""How a trained policy acts: the ``eval`` config, chunk execution, the ensembling decay and the
acting options a policy family honours. Nothing here builds an env (:mod:`~rcp_modules.train.evaluation` does)."""

from __future__ import annotations

import argparse
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tensordict.nn import TensorDictModuleBase
from torch import nn

from rcp_modules.baselines.diffusion_schedule import SAMPLERS
from rcp_modules.baselines.registry import FAMILIES, family, family_of
from rcp_modules.deploy.quantize import QUANTIZATIONS
from rcp_modules.policy.execution import TemporalEnsembleActor, chunk_executor
from rcp_modules.seeds import EVAL_SEED_OFFSET
from rcp_modules.train.spec import PolicySpec, make_actor

__all__ = [
    "ACTING_OPTIONS",
    "BACKENDS",
    "DECAY_TIMES_HORIZON",
    "EVALUATION_OPTIONS",
    "EVALUATION_SETTINGS",
    "EXECUTIONS",
    "RUN_DECAY",
    "EvalConfig",
    "add_decay_option",
    "apply_acting_options",
    "check_acting_options",
    "chosen_decay",
    "chunker_horizon",
    "decay_argument",
    "ensemble_decay",
    "evaluation_settings",
    "executor",
    "make_chunk_actor",
]

EXECUTIONS = ("ensemble", "open_loop", "receding")
BACKENDS = ("torch", "onnx")


def executor(
    actor: TensorDictModuleBase, execution: str, horizon: int, decay: float, replan_every: int
):
    """The actor that writes ``"action"``: temporal ensembling, open-loop or receding-horizon chunks."""
    if execution == "ensemble":
        return TemporalEnsembleActor(actor, decay=decay)
    if execution == "open_loop":
        return chunk_executor(actor, horizon)
    if execution == "receding":
        return chunk_executor(actor, horizon, replan_every=replan_every)
    raise ValueError(f"execution must be one of {EXECUTIONS}, got {execution!r}")


DECAY_TIMES_HORIZON = 1.6
"""The temporal-ensembling decay ``m`` times the chunk's length ``H`` when ``eval.decay`` is not
given: ``m = 0.1`` at ``H = 16`` (chosen on Stack's tuning seeds), and for any ``H`` the newest of
the ``H`` predictions for a step weighs about the same share of the oldest, ``e^-m(H-1)``, near
``e^-1.6`` (chosen on Square's tuning seeds at ``H = 64``; docs/results/studies/tuning.md,
"Execution and decay (Stack)" and "Ensembling at longer chunks (Square, H=64)")."""


def ensemble_decay(decay: float | None, horizon: int) -> float:
    """``decay`` if given, else :data:`DECAY_TIMES_HORIZON` ``/ horizon`` (rounded to 6 places)."""
    return decay if decay is not None else round(DECAY_TIMES_HORIZON / horizon, 6)


RUN_DECAY = "run"
"""A script's ``--decay run``: act at the decay the checkpoint's run was configured with."""


def decay_argument(text: str) -> float | str | None:
    """An argparse ``type`` for a script's ``--decay``: :data:`RUN_DECAY`, ``null`` (``None``:
    :func:`ensemble_decay` for the policy's horizon) or a decay ``>= 0``."""
    if text in (RUN_DECAY, "null"):
        return None if text == "null" else text
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not value >= 0:  # NaN too
        raise argparse.ArgumentTypeError(f"expected 'run', 'null' or a decay >= 0, got {text!r}")
    return value


def add_decay_option(parser: argparse.ArgumentParser) -> None:
    """A script's ``--decay`` (:func:`decay_argument`), :data:`RUN_DECAY` by default."""
    parser.add_argument(
        "--decay",
        type=decay_argument,
        default=RUN_DECAY,
        help="temporal-ensembling decay m: 'run' (each run's own eval.decay, the default), "
        "'null' (the recipe's default now, 1.6 / H) or a number",
    )


def chosen_decay(option: float | str | None, configured: float | None, horizon: int) -> float:
    """The decay a script acts with: its ``--decay`` (:func:`decay_argument`), where that is
    :data:`RUN_DECAY` the run's ``configured`` one, resolved for ``horizon``."""
    return ensemble_decay(configured if option == RUN_DECAY else option, horizon)


@dataclass
class EvalConfig:
    episodes: int = 50
    seed_offset: int = EVAL_SEED_OFFSET
    execution: str = "ensemble"
    decay: float | None = None  # None: DECAY_TIMES_HORIZON / H (ensemble_decay)
    replan_every: int = 8
    workers: int = 1
    video: bool = False
    video_episodes: int = 3
    backend: str = "torch"
    quantize: str | None = None  # with backend onnx: act with the int8 graph
    parent_latents: bool = True  # RCP: False gives every level the null latent (segment_ratio=1.0)
    sampler: str | None = None  # DP: ddpm | ddim from the same weights; None: the model's
    inference_steps: int | None = None  # DP with ddim: denoising steps; None: the model's
    reward_shaping: bool = False  # robosuite's shaped reward: each episode's maximum, its stage
    compile: bool = False  # backend torch: torch.compile (inductor) the policy before it acts

    def __post_init__(self) -> None:
        if self.backend not in BACKENDS:
            raise ValueError(f"eval.backend must be one of {BACKENDS}, got {self.backend!r}")
        if self.quantize is not None and self.quantize not in QUANTIZATIONS:
            raise ValueError(
                f"eval.quantize must be null or one of {QUANTIZATIONS}, got {self.quantize!r}"
            )
        if self.quantize is not None and self.backend != "onnx":
            raise ValueError(
                f"eval.quantize={self.quantize} needs eval.backend=onnx, got {self.backend!r}"
            )
        if self.compile and self.backend != "torch":
            raise ValueError(f"eval.compile=true compiles the torch policy, not {self.backend!r}")
        if self.episodes < 1:
            raise ValueError(f"eval.episodes must be >= 1, got {self.episodes}")
        if self.workers < 1 or self.workers > self.episodes:
            raise ValueError(
                f"eval.workers must be in [1, eval.episodes={self.episodes}], got {self.workers}"
            )
        if self.execution not in EXECUTIONS:
            raise ValueError(f"eval.execution must be one of {EXECUTIONS}, got {self.execution!r}")
        if self.decay is not None and self.decay < 0:
            raise ValueError(f"eval.decay must be null or >= 0, got {self.decay}")
        if self.sampler is not None and self.sampler not in SAMPLERS:
            raise ValueError(
                f"eval.sampler must be null or one of {SAMPLERS}, got {self.sampler!r}"
            )
        if self.inference_steps is not None and (
            self.inference_steps < 1 or self.sampler == "ddpm"
        ):
            raise ValueError(
                f"eval.inference_steps={self.inference_steps}: must be >= 1, with a DDIM chain "
                "(eval.sampler=ddim or a model trained to act with DDIM); DDPM runs every timestep"
            )

    @property
    def seeds(self) -> list[int]:
        return [self.seed_offset + i for i in range(self.episodes)]

    def decay_for(self, horizon: int) -> float:
        """The temporal-ensembling decay for chunks of ``horizon`` actions."""
        return ensemble_decay(self.decay, horizon)


EVALUATION_SETTINGS = ("execution", "decay", "replan_every")
"""The eval.* fields that decide how a checkpoint acts, beside its seeds and episodes."""
EVALUATION_OPTIONS = {
    "parent_latents": True,
    "sampler": None,
    "inference_steps": None,
    "reward_shaping": False,
}
"""Later eval.* fields that decide how a checkpoint acts or what its episodes record, with their
defaults: recorded only when set otherwise, so a record written before a field existed reads as
evaluated with its default."""


def evaluation_settings(config: EvalConfig | Any) -> dict:
    """How ``config`` (an :class:`EvalConfig` or the recipe's ``eval`` config) executes chunks,
    as ``results.json`` records it (``"evaluation"``)."""
    settings = {name: getattr(config, name) for name in EVALUATION_SETTINGS}
    for name, default in EVALUATION_OPTIONS.items():
        if getattr(config, name, default) != default:
            settings[name] = getattr(config, name)
    return settings


ACTING_OPTIONS = {"parent_latents": True, "sampler": None, "inference_steps": None}
"""The ``eval.*`` options that only some policy families honour
(:attr:`~rcp_modules.policy.family.PolicyFamily.acting_options`), with their defaults: any other
value for a family that lacks the option raises."""


def check_acting_options(policy: str, config: EvalConfig, train: Any | None = None) -> None:
    """Raise on an acting option the ``policy`` family does not honour; given the run's
    :class:`~rcp_modules.train.trainer.TrainConfig` (before training), the family's own check of
    training and acting settings together (e.g. RCP warns when it would act with the latents of
    an aggregator it never trains)."""
    chosen = family(policy)
    for name, default in ACTING_OPTIONS.items():
        if getattr(config, name) != default and name not in chosen.acting_options:
            owners = " and ".join(n.upper() for n in _families_with(name))
            raise ValueError(
                f"eval.{name}={json.dumps(getattr(config, name))} is an option of {owners} "
                f"policies, not {policy!r}"
            )
    if train is not None and chosen.check_run is not None:
        chosen.check_run(train, config)


def _families_with(option: str) -> list[str]:
    return [name for name, f in FAMILIES.items() if option in f.acting_options]


def apply_acting_options(policy: nn.Module, config: EvalConfig) -> nn.Module:
    """Set ``config``'s acting options on ``policy`` (before acting or exporting it)."""
    chosen = family_of(policy)
    check_acting_options(chosen.name, config)
    for name in chosen.acting_options:
        setattr(policy, name, getattr(config, name))
    return policy


def chunker_horizon(chunker: TensorDictModuleBase) -> int:
    """Consecutive actions per chunk of a family's actor or an ``OnnxPolicy``."""
    return chunker.action_horizon


def make_chunk_actor(
    spec: dict, state_dict: dict, config: EvalConfig, onnx_path: Path | None, threads: int | None
) -> TensorDictModuleBase:
    """The actor that writes ``"action"`` for a trained policy (``spec`` and weights), as
    ``config`` executes it: in torch, or on onnxruntime from ``onnx_path``."""
    if config.backend == "onnx":
        from rcp_modules.deploy.onnx_policy import OnnxPolicy

        chunker = OnnxPolicy(onnx_path, threads)
    else:
        policy = PolicySpec(**spec).build()
        policy.load_state_dict(state_dict)
        apply_acting_options(policy, config)
        if config.compile:  # once per process: about a minute for RCP small on one core
            policy.compile(dynamic=False)
        chunker = make_actor(policy.eval())
    horizon = chunker_horizon(chunker)
    return executor(
        chunker, config.execution, horizon, config.decay_for(horizon), config.replan_every
    )
