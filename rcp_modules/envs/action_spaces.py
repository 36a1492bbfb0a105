"""Action spaces of the robosuite env and the anchor each one implies.

- ``joint_position`` (default, the paper's): absolute joint targets + gripper command, tracked by
  a stiff joint-position controller (kp 1000). Anchor: the current joint positions + the last
  gripper command.
- ``osc_delta``: robosuite's native OSC_POSE controller, 6-D end-effector deltas + gripper.
  The current pose is the zero delta, so the anchor is zeros + the gripper state.

The gripper command is -1 (open) .. 1 (closed); before the first step it is -1 (robosuite
resets the gripper open). With two robots (``TwoArmLift``), actions and anchors are robosuite's
concatenation in robot order, each robot's arm then its gripper: ``[arm0, gripper0, arm1,
gripper1]``.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

__all__ = [
    "ACTION_SPACES",
    "GRIPPER_OPEN",
    "JOINT_KP",
    "ActionSpace",
    "action_space",
    "gripper_state",
]

GRIPPER_OPEN = -1.0
JOINT_KP = 1000


def gripper_state(command: float, previous: float = GRIPPER_OPEN) -> float:
    """The anchor's gripper entry after a step that sent ``command``: its sign, -1 or 1.

    robosuite's grippers move by ``sign(command)`` each step, so the sign is all of a command
    the gripper acts on. Demos command exactly -1 or 1, while temporal ensembling executes
    averages such as 0.3: taking the sign gives the anchor the same values in training and at
    evaluation. A zero command moves nothing and keeps ``previous``.
    """
    return float(np.sign(command)) or previous


@dataclass(frozen=True)
class ActionSpace:
    name: str
    description: str

    def controller_config(self, robot: str) -> dict:
        """The composite controller config that makes robosuite accept these actions."""
        from robosuite.controllers import load_composite_controller_config

        config = copy.deepcopy(load_composite_controller_config(controller="BASIC", robot=robot))
        arm = config["body_parts"]["right"]
        config["body_parts"] = {"right": arm}  # single-arm robots: no torso, head, base or left arm
        if self.name == "joint_position":
            config["body_parts"]["right"] = {
                "type": "JOINT_POSITION",
                "input_max": 1,
                "input_min": -1,
                "output_max": 0.05,
                "output_min": -0.05,
                "kp": JOINT_KP,
                "damping_ratio": 1,
                "impedance_mode": "fixed",
                "kp_limits": [0, 300],
                "damping_ratio_limits": [0, 10],
                "qpos_limits": None,
                "interpolation": None,
                "ramp_ratio": 0.2,
                "input_type": "absolute",
                "gripper": arm.get("gripper", {"type": "GRIP"}),
            }
        return config

    def anchor(
        self, observation: Mapping[str, np.ndarray], gripper_command: float, prefix: str = "robot0_"
    ) -> np.ndarray:
        """The robot's current state in this action space."""
        if self.name == "joint_position":
            arm = np.asarray(observation[f"{prefix}joint_pos"], dtype=np.float32)
        else:
            arm = np.zeros(6, dtype=np.float32)
        return np.concatenate([arm, np.float32([gripper_command])])

    def anchors(
        self, observation: Mapping[str, np.ndarray], gripper_commands: Sequence[float]
    ) -> np.ndarray:
        """The anchor of every robot, robot 0 first, laid out as the actions are."""
        return np.concatenate(
            [
                self.anchor(observation, command, f"robot{i}_")
                for i, command in enumerate(gripper_commands)
            ]
        )


ACTION_SPACES = {
    "joint_position": ActionSpace(
        "joint_position", "absolute joint positions + gripper (the paper's)"
    ),
    "osc_delta": ActionSpace("osc_delta", "robosuite OSC_POSE end-effector deltas + gripper"),
}


def action_space(name: str) -> ActionSpace:
    if name not in ACTION_SPACES:
        raise ValueError(f"unknown action space {name!r}; expected one of {sorted(ACTION_SPACES)}")
    return ACTION_SPACES[name]
