"""Collect scripted demonstrations into a robomimic HDF5 file.

    python -m rcp_modules.data.collect env=Lift n=100 out=demos/lift.hdf5 [cameras=[agentview]]
        [image_size=84] [seed=0] [workers=1] [horizon=null] [max_attempts=null]
        [action_space=joint_position|osc_delta] [operators=scripted|mixed]

Only successful episodes are kept; attempts continue (seeds ``seed, seed+1, ...``) until ``n``
are recorded or ``max_attempts`` (default ``2*n + 10``) is spent. Demo seeds start at ``seed``;
evaluation uses seeds from :data:`~rcp_modules.seeds.EVAL_SEED_OFFSET` on, which demos never reach.
``operators=mixed`` demonstrates each seed with one of six operator profiles in turn
(:mod:`~rcp_modules.data.operators`); each demo records its profile in its attributes and is
listed under its skill's and its operator's filter keys (``mask/okay``, ``mask/operator_okay_1``).
"""

from __future__ import annotations

import multiprocessing as mp
import sys
from collections.abc import Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
from omegaconf import OmegaConf
from tqdm import tqdm

from rcp_modules.data.env_meta import ANCHORS, anchor_definition, make_env_args
from rcp_modules.data.experts import EXPERTS, make_expert
from rcp_modules.data.operators import OPERATORS, OperatorProfile, operator_for, operator_sets
from rcp_modules.data.robomimic import Episode, RobomimicWriter
from rcp_modules.envs import RobosuiteEnv
from rcp_modules.envs.robosuite_env import default_horizon, robot_count
from rcp_modules.keys import ACTION, OBSERVATION
from rcp_modules.seeds import EVAL_SEED_OFFSET

__all__ = [
    "CollectConfig",
    "collect",
    "demonstrator_attrs",
    "env_args",
    "file_meta",
    "main",
    "make_env",
    "parse_config",
    "record_episode",
    "replay_episode",
    "restore_state",
]


@dataclass
class CollectConfig:
    env: str = "Lift"
    n: int = 100
    out: str = "demos/lift.hdf5"
    robot: str = "Panda"
    action_space: str = "joint_position"
    cameras: list[str] = field(default_factory=list)
    image_size: int = 84
    fast_render: bool = False  # cameras without reflections (simplify_rendering)
    seed: int = 0
    workers: int = 1
    horizon: int | None = None
    max_attempts: int | None = None
    valid_fraction: float = 0.1
    operators: str = "scripted"  # scripted | mixed (rcp_modules.data.operators)
    progress: bool = True

    def __post_init__(self) -> None:
        if self.env not in EXPERTS:
            raise ValueError(
                f"no scripted expert for env={self.env!r}; choose one of {sorted(EXPERTS)}"
            )
        if self.action_space not in ANCHORS:
            raise ValueError(
                f"action_space={self.action_space!r}; expected one of {sorted(ANCHORS)}"
            )
        if self.operators not in OPERATORS:
            raise ValueError(f"operators={self.operators!r}; expected one of {operator_sets()}")
        if self.n < 1:
            raise ValueError(f"n must be >= 1, got {self.n}")
        if self.workers < 1:
            raise ValueError(f"workers must be >= 1, got {self.workers}")
        if self.seed + 4 * self.n + 10 >= EVAL_SEED_OFFSET:
            raise ValueError(
                f"demo seeds must stay below the evaluation seeds ({EVAL_SEED_OFFSET})"
            )


def make_env(config: CollectConfig) -> RobosuiteEnv:
    """The env a collection records in: its task, robot, action space, cameras and horizon."""
    return RobosuiteEnv(
        config.env,
        robot=config.robot,
        action_space=config.action_space,
        cameras=config.cameras,
        image_size=config.image_size,
        horizon=config.horizon or default_horizon(config.env),
        fast_render=config.fast_render,
    )


def record_episode(
    env: RobosuiteEnv, seed: int, operator: OperatorProfile | None = None
) -> Episode | None:
    """One expert episode from the seeded reset (as ``operator`` demonstrates it, if given);
    ``None`` when it does not succeed."""
    env.set_seed(seed)
    start = env.reset()
    expert = make_expert(env, np.random.default_rng(seed), operator)
    expert.reset()
    states = []

    def act(td):
        states.append(env.get_state())
        td[ACTION] = torch.as_tensor(expert.act(), dtype=torch.float32)
        return td

    rollout = env.rollout(
        env.horizon, act, auto_reset=False, tensordict=start, break_when_any_done=True
    )
    if not rollout["next", "success"][-1].item():
        return None
    to_numpy = lambda td: {k: v.numpy() for k, v in td.items()}  # noqa: E731
    return Episode(
        obs=to_numpy(rollout[OBSERVATION]),
        next_obs=to_numpy(rollout["next", OBSERVATION]),
        actions=rollout[ACTION].numpy(),
        rewards=rollout["next", "reward"].squeeze(-1).numpy(),
        dones=rollout["next", "done"].squeeze(-1).numpy().astype(np.int64),
        states=np.stack(states),
        model_file=env.robosuite_env.sim.model.get_xml(),
        attrs={"seed": seed, **demonstrator_attrs(expert)},
    )


def demonstrator_attrs(expert) -> dict:
    """What a demo records of its operator: the profile, the strategy, the missed grasps and
    pauses it made (nothing for the scripted experts' own draws)."""
    if expert.operator is None:
        return {}
    return {
        **expert.operator.to_attrs(),
        "strategy": expert.strategy,
        "missed_grasps": expert.missed_grasps,
        "pauses": expert.pauses,
    }


def restore_state(env: RobosuiteEnv, state: np.ndarray) -> None:
    """Set a flattened MuJoCo state, and the robot controllers' view of it.

    robosuite's controllers cache the joint positions, velocities and mass matrix they last read
    and refresh them only after they have run once: without the refresh, the first simulation
    substep after a state is set would be driven from the state of the previous reset.
    """
    sim = env.robosuite_env.sim
    sim.set_state_from_flattened(state)
    sim.forward()
    for robot in env.robosuite_env.robots:
        for controller in robot.composite_controller.part_controllers.values():
            controller.update(force=True)


def replay_episode(env: RobosuiteEnv, states: np.ndarray, actions: np.ndarray) -> bool:
    """Execute recorded actions open loop from the recorded initial MuJoCo state; did it succeed?"""
    td = env.reset()
    restore_state(env, states[0])
    for action in actions:
        td[ACTION] = torch.as_tensor(action)
        td = env.step(td)["next"]
        if td["success"].item():
            return True
    return False


def _record_seeds(config: CollectConfig, seeds: Sequence[int]) -> list[Episode | None]:
    env = make_env(config)
    try:
        return [record_episode(env, s, operator_for(config.operators, s)) for s in seeds]
    finally:
        env.close()


def _attempts(config: CollectConfig) -> Iterator[tuple[int, Episode | None]]:
    """(seed, episode or None) in seed order, from one process or a pool of workers."""
    limit = config.max_attempts or 2 * config.n + 10
    seeds = range(config.seed, config.seed + limit)
    if config.workers == 1:
        env = make_env(config)
        try:
            for s in seeds:
                yield s, record_episode(env, s, operator_for(config.operators, s))
        finally:
            env.close()
        return
    chunk = 4
    batches = [list(seeds[i : i + chunk]) for i in range(0, len(seeds), chunk)]
    with ProcessPoolExecutor(config.workers, mp_context=mp.get_context("spawn")) as pool:
        for batch, episodes in zip(
            batches, pool.map(_record_seeds, [config] * len(batches), batches), strict=True
        ):
            yield from zip(batch, episodes, strict=True)


def env_args(config: CollectConfig) -> dict:
    """robomimic's ``env_args``: ``robosuite.make``'s arguments of the env the demos ran in."""
    return make_env_args(
        config.env,
        config.robot,
        config.action_space,
        config.cameras,
        config.image_size,
        config.horizon or default_horizon(config.env),
    )


def file_meta(config: CollectConfig) -> dict:
    """The project's metadata of a demo file (``data.attrs["rcp"]``)."""
    return {
        "collect": asdict(config),
        "action_space": config.action_space,
        "anchor": anchor_definition(config.action_space, robot_count(config.env)),
        "fast_render": config.fast_render,
    }


def collect(config: CollectConfig) -> Path:
    """Record ``config.n`` successful demos and write them to ``config.out``."""
    out = Path(config.out)
    bar = tqdm(total=config.n, desc=f"{config.env} demos", unit="demo", disable=not config.progress)
    attempts = 0
    with RobomimicWriter(out, env_args(config), config.valid_fraction, file_meta(config)) as writer:
        kept = 0
        for seed, episode in _attempts(config):
            attempts += 1
            if episode is not None:
                operator = operator_for(config.operators, seed)
                writer.add(episode, filter_keys=operator.filter_keys if operator else ())
                kept += 1
                bar.update(1)
            bar.set_postfix(attempts=attempts, success=f"{kept / attempts:.0%}")
            if kept == config.n:
                break
        bar.close()
        if kept < config.n:
            raise RuntimeError(
                f"only {kept} of {config.n} {config.env} demos succeeded in {attempts} attempts; "
                "raise max_attempts or check the expert"
            )
    return out


def parse_config(argv: Sequence[str]) -> CollectConfig:
    """``key=value`` arguments (hydra style) merged over the defaults of :class:`CollectConfig`."""
    base = OmegaConf.structured(CollectConfig)
    return CollectConfig(
        **OmegaConf.to_container(OmegaConf.merge(base, OmegaConf.from_dotlist(list(argv))))
    )


def main(argv: Sequence[str] | None = None) -> None:
    config = parse_config(sys.argv[1:] if argv is None else argv)
    path = collect(config)
    print(f"wrote {config.n} demos to {path}")


if __name__ == "__main__":
    main()
