"""The robosuite env for gymnasium users: ``gymnasium.make("rcp/Lift-v0")`` after ``import rcp_modules.envs``."""

from __future__ import annotations

from typing import ClassVar

import gymnasium
import numpy as np
import torch
from gymnasium import spaces
from tensordict import TensorDict

from rcp_modules.envs.robosuite_env import RobosuiteEnv
from rcp_modules.keys import ACTION, OBSERVATION, SUCCESS

__all__ = ["TASKS", "RobosuiteGymEnv", "register_gym_envs"]

TASKS = (
    "Lift",
    "Stack",
    "PickPlaceCan",
    "NutAssemblySquare",
    "TwoArmLift",
    "TwoArmHandover",
    "TwoArmTransport",
)


def _box(spec) -> spaces.Box:
    if spec.dtype == torch.uint8:
        return spaces.Box(0, 255, shape=tuple(spec.shape), dtype=np.uint8)
    return spaces.Box(-np.inf, np.inf, shape=tuple(spec.shape), dtype=np.float32)


class RobosuiteGymEnv(gymnasium.Env):
    """:class:`RobosuiteEnv` behind the gymnasium API; observations are a dict of numpy arrays."""

    metadata: ClassVar[dict] = {"render_modes": []}

    def __init__(self, task: str = "Lift", **kwargs) -> None:
        self.env = RobosuiteEnv(task, **kwargs)
        obs_spec = self.env.observation_spec[OBSERVATION]
        self.observation_space = spaces.Dict({key: _box(obs_spec[key]) for key in obs_spec.keys()})
        bounds = self.env.action_spec.space
        self.action_space = spaces.Box(bounds.low.numpy(), bounds.high.numpy(), dtype=np.float32)

    def _observation(self, td: TensorDict) -> dict[str, np.ndarray]:
        return {key: value.numpy() for key, value in td[OBSERVATION].items()}

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is not None:
            self.env.set_seed(seed)
        td = self.env.reset()
        return self._observation(td), {SUCCESS: False}

    def step(self, action):
        td = TensorDict(
            {ACTION: torch.as_tensor(np.asarray(action), dtype=torch.float32)}, batch_size=[]
        )
        out = self.env.step(td)["next"]
        return (
            self._observation(out),
            float(out["reward"].item()),
            bool(out["terminated"].item()),
            bool(out["truncated"].item()),
            {SUCCESS: bool(out[SUCCESS].item())},
        )

    def close(self) -> None:
        self.env.close(raise_if_closed=False)


def register_gym_envs() -> None:
    """Register ``rcp/<Task>-v0`` for the tasks that have scripted experts."""
    for task in TASKS:
        env_id = f"rcp/{task}-v0"
        if env_id not in gymnasium.registry:
            gymnasium.register(env_id, entry_point=RobosuiteGymEnv, kwargs={"task": task})
