"""robosuite as a TorchRL environment (and a gymnasium one).

Importing this package sets ``MUJOCO_GL=egl`` when it is unset, so rendering works headless.
"""

import logging
import os

os.environ.setdefault("MUJOCO_GL", "egl")

import robosuite  # noqa: F401  (import-time notices about optional robots print here)

logging.getLogger("robosuite_logs").setLevel(logging.ERROR)

from rcp_modules.envs.action_spaces import ACTION_SPACES, ActionSpace  # noqa: E402
from rcp_modules.envs.gym import RobosuiteGymEnv, register_gym_envs  # noqa: E402
from rcp_modules.envs.robosuite_env import (  # noqa: E402
    RobosuiteEnv,
    default_horizon,
    make_robosuite,
    robot_count,
)

register_gym_envs()

__all__ = [
    "ACTION_SPACES",
    "ActionSpace",
    "RobosuiteEnv",
    "RobosuiteGymEnv",
    "default_horizon",
    "make_robosuite",
    "register_gym_envs",
    "robot_count",
]
