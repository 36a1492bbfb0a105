"""robosuite as a TorchRL environment (and a gymnasium one).

Importing this package sets ``MUJOCO_GL=egl`` when it is unset, so rendering works headless.
"""

import os

os.environ.setdefault("MUJOCO_GL", "egl")

from rcp_modules.envs.action_spaces import ACTION_SPACES, ActionSpace  # noqa: E402
from rcp_modules.envs.robosuite_env import RobosuiteEnv, make_robosuite  # noqa: E402

__all__ = ["ACTION_SPACES", "ActionSpace", "RobosuiteEnv", "make_robosuite"]
