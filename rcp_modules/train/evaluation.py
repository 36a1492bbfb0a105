"""Closed-loop evaluation of a chunking actor in the robosuite env on fixed seeds, in one process
or in worker processes that each take the next seed."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path

import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModuleBase
from torchrl.envs import CatFrames, Compose, InitTracker, Transform, TransformedEnv
from tqdm import tqdm

from rcp_modules.envs import RobosuiteEnv
from rcp_modules.keys import OBSERVATION, SUCCESS, camera_name, observation_key
from rcp_modules.train.acting import EvalConfig, make_chunk_actor
from rcp_modules.train.outcomes import EpisodeOutcome, EvalResult
from rcp_modules.train.spec import PolicySpec

__all__ = ["EpisodeRunner", "evaluate_policy", "history_transforms", "run_episodes", "save_video"]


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
        transforms: Sequence[Transform] = (),
    ) -> None:
        self.env = TransformedEnv(make_env(), Compose(InitTracker(), *transforms))
        self.camera = (
            camera_name(self.env.base_env.cameras[0]) if self.env.base_env.cameras else None
        )
        self.actor = make_actor()

    def rollout(self, seed: int) -> TensorDict:
        """The episode from ``seed``, step by step (the env's and torch's generators both
        seeded with it, so that the episode is the same in any process and order)."""
        self.env.set_seed(int(seed))
        torch.manual_seed(int(seed))  # a sampling policy's draws (DP's noise) follow the seed too
        if hasattr(self.actor, "reset"):
            self.actor.reset()
        with torch.no_grad():
            return self.env.rollout(self.env.base_env.horizon, self.actor, break_when_any_done=True)

    def run(self, seed: int, video_dir: Path | None = None) -> EpisodeOutcome:
        """One episode from ``seed`` (:meth:`rollout`); with ``video_dir`` and a camera, saves
        ``<video_dir>/episode_<seed>.mp4`` (the first camera's observation frames)."""
        rollout = self.rollout(seed)
        if video_dir is not None and self.camera is not None:
            frames = torch.cat(
                [rollout[OBSERVATION, self.camera], rollout["next", OBSERVATION, self.camera][-1:]]
            )
            save_video(frames, Path(video_dir) / f"episode_{seed}.mp4")
        return EpisodeOutcome(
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
    transforms: Sequence[Transform] = (),
) -> list[EpisodeOutcome]:
    """Run one episode per seed, in order, in the env with ``transforms`` appended.

    With ``video_dir`` and a rendered camera, the first ``video_episodes`` episodes are saved as
    ``<video_dir>/episode_<seed>.mp4`` (the first camera's observation frames).
    """
    runner = EpisodeRunner(make_env, make_actor, transforms)
    episodes = []
    try:
        bar = tqdm(seeds, desc="evaluation", unit="episode", disable=not progress)
        for i, seed in enumerate(bar):
            episodes.append(runner.run(seed, video_dir if i < video_episodes else None))
            bar.set_postfix(success=f"{sum(e.success for e in episodes)}/{len(episodes)}")
    finally:
        runner.close()
    return episodes


def history_transforms(spec: dict) -> list[Transform]:
    """The env transforms a trained policy (its spec) needs: for a family that reads several
    steps, TorchRL's ``CatFrames`` over its observations, oldest first and the reset step
    repeated, as :func:`~rcp_modules.data.buffer.window_dataset` built its training windows."""
    policy = PolicySpec(**spec)
    steps = policy.family.observation_steps(policy.family.config_class(**policy.model))
    if steps == 1:
        return []
    keys = [observation_key(name) for name in policy.state]
    return [CatFrames(N=steps, dim=-1, in_keys=keys, padding="same")]


_WORKER_RUNNER: EpisodeRunner | None = None


def _start_worker(spec, state_dict, env_kwargs, config, onnx_path) -> None:
    """A worker process's env and actor (one torch thread), built once for all its episodes."""
    global _WORKER_RUNNER
    torch.set_num_threads(1)
    _WORKER_RUNNER = EpisodeRunner(
        lambda: RobosuiteEnv(**env_kwargs),
        lambda: make_chunk_actor(spec, state_dict, config, onnx_path, threads=1),
        history_transforms(spec),
    )


def _worker_episode(seed: int, video_dir: Path | None) -> EpisodeOutcome:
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
            lambda: make_chunk_actor(spec, state_dict, config, onnx_path, threads=None),
            seeds,
            progress,
            video_dir,
            config.video_episodes,
            history_transforms(spec),
        )
        return EvalResult.from_episodes(seeds, episodes)
    worker_args = (spec, state_dict, env_kwargs, config, onnx_path)
    by_seed = run_in_workers(
        workers, worker_args, seeds, progress, video_dir, config.video_episodes
    )
    return EvalResult.from_episodes(seeds, [by_seed[s] for s in seeds])


def run_in_workers(
    workers: int,
    initargs: tuple,
    seeds: Sequence[int],
    progress: bool,
    video_dir: Path | None,
    video_episodes: int,
) -> dict[int, EpisodeOutcome]:
    """Each seed's episode in ``workers`` spawned processes, each started by
    ``_start_worker(*initargs)`` (the first ``video_episodes`` saved to ``video_dir``); a
    worker that dies fails the whole evaluation, naming it."""
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor, as_completed
    from concurrent.futures.process import BrokenProcessPool

    by_seed = {}
    try:
        with ProcessPoolExecutor(
            workers,
            mp_context=mp.get_context("spawn"),
            initializer=_start_worker,
            initargs=initargs,
        ) as pool:
            episodes = {
                pool.submit(_worker_episode, seed, video_dir if i < video_episodes else None): seed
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
    return by_seed
