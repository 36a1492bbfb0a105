"""robomimic's playback of a demo: the env rebuilt from the file's ``env_args``, reset to the
demo's ``model_file`` and first state, the stored actions executed open loop.

This is what robomimic's ``EnvRobosuite`` and ``playback_dataset.py`` do with a file, kept here
so that our files can be checked against it without robomimic (whose 0.3.0 env wrapper imports
``mujoco_py``, which robosuite 1.5 no longer uses).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import robosuite

__all__ = ["ROBOMIMIC_FLAGS", "make_env_from_metadata", "play_back"]

ROBOMIMIC_FLAGS = {
    "has_renderer": False,
    "has_offscreen_renderer": False,
    "ignore_done": True,
    "use_object_obs": True,
    "use_camera_obs": False,
    "camera_depths": False,
}
"""The ``env_kwargs`` that robomimic's ``EnvRobosuite`` sets for a low-dimensional env."""


def make_env_from_metadata(env_args: Mapping[str, Any]):
    """``robosuite.make(env_name, **env_kwargs)`` with robomimic's flags, as ``EnvRobosuite`` does."""
    return robosuite.make(env_args["env_name"], **{**env_args["env_kwargs"], **ROBOMIMIC_FLAGS})


def play_back(env, model_file: str, states: np.ndarray, actions: np.ndarray) -> bool:
    """Reset ``env`` to the demo's model and ``states[0]``, execute ``actions``: did it succeed?"""
    env.reset()
    env.reset_from_xml_string(env.edit_model_xml(model_file))
    env.sim.reset()
    env.sim.set_state_from_flattened(states[0])
    env.sim.forward()
    for action in actions:
        env.step(action)
        if env._check_success():
            return True
    return False
