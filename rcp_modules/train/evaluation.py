"""Closed-loop evaluation of a chunking actor in the robosuite env on fixed seeds."""

from __future__ import annotations

import argparse
import math
import warnings
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, NamedTuple

import torch
from tensordict.nn import TensorDictModuleBase
from torch import nn
from tqdm import tqdm

from rcp_modules.data.collect import EVAL_SEED_OFFSET
from rcp_modules.envs import RobosuiteEnv
from rcp_modules.keys import OBSERVATION, SUCCESS, camera_name
from rcp_modules.policy.execution import TemporalEnsembleActor, chunk_executor

EXECUTIONS = ("ensemble", "open_loop", "receding")
BACKENDS = ("torch", "onnx")
QUANTIZATIONS = ("int8", "int8_channel")  # rcp_modules.deploy.quantize.QUANTIZATIONS


def wilson_interval(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """The Wilson score interval of a binomial proportion (95% for ``z=1.96``)."""
    if n <= 0:
        raise ValueError(f"n must be positive, got {n}")
    p = successes / n
    denom = 1 + z**2 / n
    centre = (p + z**2 / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z**2 / (4 * n**2)) / denom
    return max(0.0, min(p, centre - half)), min(1.0, max(p, centre + half))  # rounding: 100/100


class Episode(NamedTuple):
    """One evaluation episode: solved or not, its steps, and the largest reward of a step (with
    ``eval.reward_shaping``, robosuite's shaped reward: how far a failed episode got)."""

    success: bool
    length: int
    max_reward: float


@dataclass
class EvalResult:
    success_rate: float
    ci95_low: float
    ci95_high: float
    n_episodes: int
    mean_episode_length: float
    mean_max_reward: float
    successes: list[bool]
    lengths: list[int]
    max_rewards: list[float]
    seeds: list[int]

    @classmethod
    def from_episodes(cls, seeds: Sequence[int], episodes: Sequence[Episode]) -> EvalResult:
        n = len(episodes)
        successes = [bool(e.success) for e in episodes]
        low, high = wilson_interval(sum(successes), n)
        return cls(
            success_rate=sum(successes) / n,
            ci95_low=low,
            ci95_high=high,
            n_episodes=n,
            mean_episode_length=sum(e.length for e in episodes) / n,
            mean_max_reward=sum(e.max_reward for e in episodes) / n,
            successes=successes,
            lengths=[int(e.length) for e in episodes],
            max_rewards=[float(e.max_reward) for e in episodes],
            seeds=list(map(int, seeds)),
        )

    def episodes(self) -> list[Episode]:
        """The episodes, in seed order."""
        return list(map(Episode, self.successes, self.lengths, self.max_rewards))

    def to_dict(self) -> dict:
        return asdict(self)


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


def save_video(frames: torch.Tensor, path: Path, fps: int = 20) -> Path:
    """uint8 frames ``[T, 3, H, W]`` to an mp4 (imageio's ffmpeg)."""
    import imageio.v2 as imageio

    path.parent.mkdir(parents=True, exist_ok=True)
    imageio.mimwrite(path, frames.permute(0, 2, 3, 1).numpy(), fps=fps, macro_block_size=1)
    return path


class EpisodeRunner:
    """One env and one actor, built once, that run seeded episodes one at a time."""

    def __init__(
        self,
        make_env: Callable[[], RobosuiteEnv],
        make_actor: Callable[[], TensorDictModuleBase],
    ) -> None:
        from torchrl.envs import InitTracker, TransformedEnv

        self.env = TransformedEnv(make_env(), InitTracker())
        self.camera = (
            camera_name(self.env.base_env.cameras[0]) if self.env.base_env.cameras else None
        )
        self.actor = make_actor()

    def run(self, seed: int, video_dir: Path | None = None) -> Episode:
        """One episode from ``seed``; with ``video_dir`` and a camera, saves
        ``<video_dir>/episode_<seed>.mp4`` (the first camera's observation frames)."""
        self.env.set_seed(int(seed))
        if hasattr(self.actor, "reset"):
            self.actor.reset()
        with torch.no_grad():
            rollout = self.env.rollout(
                self.env.base_env.horizon, self.actor, break_when_any_done=True
            )
        if video_dir is not None and self.camera is not None:
            frames = torch.cat(
                [rollout[OBSERVATION, self.camera], rollout["next", OBSERVATION, self.camera][-1:]]
            )
            save_video(frames, Path(video_dir) / f"episode_{seed}.mp4")
        return Episode(
            bool(rollout["next", SUCCESS].any()),
            rollout.shape[0],
            rollout["next", "reward"].max().item(),
        )

    def close(self) -> None:
        self.env.close()


def run_episodes(
    make_env: Callable[[], RobosuiteEnv],
    make_actor: Callable[[], TensorDictModuleBase],
    seeds: Sequence[int],
    progress: bool = True,
    video_dir: Path | None = None,
    video_episodes: int = 3,
) -> list[Episode]:
    """Run one episode per seed, in order.

    With ``video_dir`` and a rendered camera, the first ``video_episodes`` episodes are saved as
    ``<video_dir>/episode_<seed>.mp4`` (the first camera's observation frames).
    """
    runner = EpisodeRunner(make_env, make_actor)
    episodes = []
    try:
        bar = tqdm(seeds, desc="evaluation", unit="episode", disable=not progress)
        for i, seed in enumerate(bar):
            episodes.append(runner.run(seed, video_dir if i < video_episodes else None))
            bar.set_postfix(success=f"{sum(e.success for e in episodes)}/{len(episodes)}")
    finally:
        runner.close()
    return episodes


DECAY_TIMES_HORIZON = 1.6
"""The temporal-ensembling decay ``m`` times the chunk's length ``H`` when ``eval.decay`` is not
given: ``m = 0.1`` at ``H = 16`` (chosen on Stack's tuning seeds), and for any ``H`` the newest of
the ``H`` predictions for a step weighs about the same share of the oldest, ``e^-m(H-1)``, near
``e^-1.6`` (chosen on Square's tuning seeds at ``H = 64``; docs/results.md)."""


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
    reward_shaping: bool = False  # robosuite's shaped reward: each episode's maximum, its stage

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

    @property
    def seeds(self) -> list[int]:
        return [self.seed_offset + i for i in range(self.episodes)]

    def decay_for(self, horizon: int) -> float:
        """The temporal-ensembling decay for chunks of ``horizon`` actions."""
        return ensemble_decay(self.decay, horizon)


EVALUATION_SETTINGS = ("execution", "decay", "replan_every")
"""The eval.* fields that decide how a checkpoint acts, beside its seeds and episodes."""
EVALUATION_OPTIONS = {"parent_latents": True, "reward_shaping": False}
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


def _make_actor(
    spec: dict, state_dict: dict, config: EvalConfig, onnx_path: Path | None, threads: int | None
) -> TensorDictModuleBase:
    if config.backend == "onnx":
        from rcp_modules.deploy.onnx_policy import OnnxPolicy

        chunker = OnnxPolicy(onnx_path, threads)
    else:
        from rcp_modules.train.trainer import PolicySpec, make_actor

        policy = PolicySpec(**spec).build()
        policy.load_state_dict(state_dict)
        apply_acting_options(policy, config)
        chunker = make_actor(policy.eval())
    horizon = chunker_horizon(chunker)
    return executor(
        chunker, config.execution, horizon, config.decay_for(horizon), config.replan_every
    )


def check_acting_options(
    policy: str, config: EvalConfig, segment_ratio: float | None = None
) -> None:
    """Raise on an acting option the ``policy`` kind (``rcp``, ``act``) does not have; given the
    run's ``segment_ratio`` (before training), warn when RCP would act with the latents of an
    aggregator it never trains."""
    if not config.parent_latents and policy != "rcp":
        raise ValueError(f"eval.parent_latents=false is an option of RCP policies, not {policy!r}")
    if policy == "rcp" and segment_ratio == 1.0 and config.parent_latents:
        warnings.warn(
            "train.segment_ratio=1.0 trains segment mode only, whose latent is the null token: "
            "the aggregator gets no gradient, and eval.parent_latents=true gives the children its "
            "untrained latents; eval.parent_latents=false gives them the null token",
            stacklevel=2,
        )


def apply_acting_options(policy: nn.Module, config: EvalConfig) -> nn.Module:
    """Set ``config``'s acting options on ``policy`` (before acting or exporting it)."""
    check_acting_options(
        "rcp" if hasattr(policy, "parent_latents") else type(policy).__name__, config
    )
    if hasattr(policy, "parent_latents"):
        policy.parent_latents = config.parent_latents
    return policy


def chunker_horizon(chunker: TensorDictModuleBase) -> int:
    """Consecutive actions per chunk of a :class:`CascadeActor`, ``ACTActor`` or ``OnnxPolicy``."""
    return chunker.action_horizon


_WORKER_RUNNER: EpisodeRunner | None = None


def _start_worker(spec, state_dict, env_kwargs, config, onnx_path) -> None:
    """A worker process's env and actor (one torch thread), built once for all its episodes."""
    global _WORKER_RUNNER
    torch.set_num_threads(1)
    _WORKER_RUNNER = EpisodeRunner(
        lambda: RobosuiteEnv(**env_kwargs),
        lambda: _make_actor(spec, state_dict, config, onnx_path, threads=1),
    )


def _worker_episode(seed: int, video_dir: Path | None) -> Episode:
    return _WORKER_RUNNER.run(seed, video_dir)


def evaluate_policy(
    spec: dict,
    state_dict: dict,
    env_kwargs: dict,
    config: EvalConfig,
    progress: bool = True,
    video_dir: Path | None = None,
    onnx_path: Path | None = None,
    seeds: Sequence[int] | None = None,
) -> EvalResult:
    """Evaluate a trained policy on ``seeds`` (default ``config.seeds``), in ``config.workers``
    processes (fewer when there are fewer seeds).

    With ``config.backend == "onnx"`` the actor runs ``onnx_path`` (an export of the same
    policy) on onnxruntime instead of PyTorch. Each worker builds its env and actor once and
    takes the next seed whenever it finishes an episode, so a long failed episode holds up no
    other worker; the progress bar counts finished episodes and successes. Results are in seed
    order, whichever worker ran them.
    """
    if config.backend == "onnx" and onnx_path is None:
        raise ValueError("eval.backend='onnx' needs the exported model (onnx_path)")
    seeds = list(config.seeds if seeds is None else seeds)
    if not seeds:
        raise ValueError("no evaluation seeds")
    state_dict = {name: value.cpu() for name, value in state_dict.items()}
    video_dir = video_dir if config.video else None
    workers = min(config.workers, len(seeds))
    if workers == 1:
        episodes = run_episodes(
            lambda: RobosuiteEnv(**env_kwargs),
            lambda: _make_actor(spec, state_dict, config, onnx_path, threads=None),
            seeds,
            progress,
            video_dir,
            config.video_episodes,
        )
        return EvalResult.from_episodes(seeds, episodes)
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor, as_completed
    from concurrent.futures.process import BrokenProcessPool

    by_seed = {}
    try:
        with ProcessPoolExecutor(
            workers,
            mp_context=mp.get_context("spawn"),
            initializer=_start_worker,
            initargs=(spec, state_dict, env_kwargs, config, onnx_path),
        ) as pool:
            episodes = {
                pool.submit(
                    _worker_episode, seed, video_dir if i < config.video_episodes else None
                ): seed
                for i, seed in enumerate(seeds)
            }
            bar = tqdm(total=len(seeds), desc="evaluation", unit="episode", disable=not progress)
            with bar:
                for done in as_completed(episodes):
                    by_seed[episodes[done]] = done.result()
                    bar.update()
                    bar.set_postfix(
                        success=f"{sum(e.success for e in by_seed.values())}/{len(by_seed)}"
                    )
    except BrokenProcessPool as error:
        raise RuntimeError(
            f"an evaluation worker process died ({error}); the {workers} workers were "
            f"running seeds {seeds[0]}..{seeds[-1]}; no result was written. Rerun with "
            "eval.workers=1 to see the failing episode's error in this process"
        ) from error
    return EvalResult.from_episodes(seeds, [by_seed[s] for s in seeds])


def merge_results(parts: Sequence[EvalResult], seeds: Sequence[int]) -> EvalResult:
    """One result over ``seeds`` from results on disjoint subsets of them (e.g. one per rank)."""
    by_seed = {}
    for part in parts:
        by_seed.update(zip(part.seeds, part.episodes(), strict=True))
    missing = sorted(set(seeds) - set(by_seed))
    if missing:
        raise ValueError(f"no result for evaluation seeds {missing[:5]}")
    return EvalResult.from_episodes(seeds, [by_seed[s] for s in seeds])
