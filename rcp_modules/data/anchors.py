"""The anchor of a demo file that does not store one, as the env computes it: per robot, its state
in the action space and the gripper state that the previous commands left. For actions of a
robot we have no simulator for (:data:`RECORDED`), the previous action."""

from __future__ import annotations

import numpy as np

from rcp_modules.data.errors import dataset_error
from rcp_modules.envs.action_spaces import GRIPPER_OPEN, action_space, gripper_state

__all__ = ["RECORDED", "derive_anchor", "previous_actions", "previous_gripper_states"]

RECORDED = "recorded"
"""``env.action_space`` of a dataset with no simulator behind it: the actions as recorded, of a
robot whose state in them we cannot compute, so the anchor is the previous action."""


def previous_actions(actions: np.ndarray) -> np.ndarray:
    """The action before each step ``[T, A]``: zeros before the first."""
    return np.concatenate([np.zeros_like(actions[:1]), actions[:-1]])


def previous_gripper_states(commands: np.ndarray) -> list[float]:
    """The gripper state before each step of a demo, from its gripper commands ``[T]``."""
    states = [GRIPPER_OPEN]
    for command in commands[:-1]:
        states.append(gripper_state(command, states[-1]))
    return states


def derive_anchor(
    path, demo, obs_group, actions: np.ndarray, action_space_name: str, robots: int = 1
) -> np.ndarray:
    """The anchor of a file that does not store one: per robot, its state + the gripper state
    that the previous commands left (:func:`gripper_state`, as the env computes it); for
    :data:`RECORDED` actions, :func:`previous_actions`."""
    if action_space_name == RECORDED:
        return previous_actions(actions)
    space = action_space(action_space_name)
    width = actions.shape[1] // robots  # each robot's arm + gripper
    anchors = []
    for robot in range(robots):
        prefix = f"robot{robot}_"
        grippers = previous_gripper_states(actions[:, (robot + 1) * width - 1])
        if action_space_name != "joint_position":
            anchors.append(np.stack([space.anchor({}, g) for g in grippers]))
            continue
        key = f"{prefix}joint_pos"
        if key not in obs_group:
            raise dataset_error(
                path, demo, f"obs/{key}", "needed to derive the joint-position anchor"
            )
        joints = obs_group[key][()]
        anchors.append(
            np.stack(
                [space.anchor({key: q}, g, prefix) for q, g in zip(joints, grippers, strict=True)]
            )
        )
    return np.concatenate(anchors, axis=-1)  # [T, robots * width]
