"""TensorDict keys shared by the policy, the datasets and the envs (DESIGN.md, "Data contract")."""

from __future__ import annotations

__all__ = [
    "ACTION",
    "ACTION_CHUNK",
    "ACTION_IS_PAD",
    "ANCHOR",
    "ANCHOR_NAME",
    "FLAT_SEPARATOR",
    "IMAGE_SUFFIX",
    "OBSERVATION",
    "OBS_TOKENS",
    "SUCCESS",
    "camera_key",
    "camera_name",
    "flat_name",
    "key_name",
    "nested_key",
    "observation_key",
]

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


FLAT_SEPARATOR = "."


def flat_name(key: str | tuple[str, ...]) -> str:
    """A key as one string, e.g. ``"observation.robot0_eef_pos"`` (the ONNX input names)."""
    parts = (key,) if isinstance(key, str) else tuple(key)
    if any(FLAT_SEPARATOR in part for part in parts):
        raise ValueError(
            f"key {key!r}: a part contains {FLAT_SEPARATOR!r}, which flat names reserve"
        )
    return FLAT_SEPARATOR.join(parts)


def nested_key(name: str) -> str | tuple[str, ...]:
    """The inverse of :func:`flat_name`."""
    parts = tuple(name.split(FLAT_SEPARATOR))
    return parts[0] if len(parts) == 1 else parts
