"""TensorDict keys shared by the policy, the datasets and the envs (DESIGN.md, "Data contract")."""

from __future__ import annotations

OBSERVATION = "observation"
ANCHOR_NAME = "anchor"
ANCHOR = (OBSERVATION, ANCHOR_NAME)
"""The robot's current state expressed in the action space (paper Alg. 3, ``q0``)."""
ACTION = "action"
ACTION_CHUNK = "action_chunk"
ACTION_IS_PAD = "action_is_pad"
OBS_TOKENS = "obs_tokens"
SUCCESS = "success"
IMAGE_SUFFIX = "_image"


def observation_key(name: str) -> tuple[str, str]:
    """The nested key of a low-dimensional observation, e.g. ``("observation", "object-state")``."""
    return (OBSERVATION, name)


def camera_name(camera: str) -> str:
    """The observation name of a camera's image, e.g. ``"agentview_image"``."""
    return f"{camera}{IMAGE_SUFFIX}"


def camera_key(camera: str) -> tuple[str, str]:
    """The nested key of a camera image, e.g. ``("observation", "agentview_image")``."""
    return (OBSERVATION, camera_name(camera))


def key_name(key: str | tuple[str, ...]) -> str:
    """How a key is written in messages: as the user would type it, e.g. ``('observation', 'x')``."""
    return repr(key)
