"""TensorDict keys shared by the policy, the datasets and the envs (DESIGN.md, "Data contract")."""

from __future__ import annotations

OBSERVATION = "observation"
ANCHOR = (OBSERVATION, "anchor")
"""The robot's current state expressed in the action space (paper Alg. 3, ``q0``)."""
ACTION = "action"
ACTION_CHUNK = "action_chunk"
ACTION_IS_PAD = "action_is_pad"
OBS_TOKENS = "obs_tokens"
SUCCESS = "success"


def observation_key(name: str) -> tuple[str, str]:
    """The nested key of a low-dimensional observation, e.g. ``("observation", "object-state")``."""
    return (OBSERVATION, name)


def camera_key(camera: str) -> tuple[str, str]:
    """The nested key of a camera image, e.g. ``("observation", "agentview_image")``."""
    return (OBSERVATION, f"{camera}_image")


def key_name(key: str | tuple[str, ...]) -> str:
    """How a key is written in messages: as the user would type it, e.g. ``('observation', 'x')``."""
    return repr(key)
