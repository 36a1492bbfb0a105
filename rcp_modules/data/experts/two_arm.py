"""What the two-arm experts share: one grip-site target and orientation per arm, followed together."""

from __future__ import annotations

import numpy as np
from robosuite.utils.control_utils import orientation_error

from rcp_modules.data.experts.base import ScriptedExpert, yaw_matrix
from rcp_modules.data.operators import OperatorProfile

__all__ = ["ALIGNED", "TwoArmExpert"]

ALIGNED = np.radians(5.0)
"""A waypoint is reached only once every gripper is this close to its target orientation."""


class TwoArmExpert(ScriptedExpert):
    """Follows waypoints whose ``position()`` is one grip-site target per robot, ``[2, 3]``.

    Each arm turns to its own yaw (``self.yaws``, from its reset orientation, ``self.downs``);
    a waypoint is reached once every arm is within its tolerance and turned. A waypoint's
    ``orientations`` replace those targets while it lasts. The action is robosuite's: ``[arm0,
    gripper0, arm1, gripper1]``, the grippers at the waypoint's command (one for both, or one
    per arm).
    """

    def __init__(
        self, env, rng: np.random.Generator, operator: OperatorProfile | None = None
    ) -> None:
        super().__init__(env, rng, operator)
        self.controllers = [robot.part_controllers["right"] for robot in env.robosuite_env.robots]
        self.downs = self.orientations()
        self.yaws = np.zeros(len(self.controllers))

    def reset(self) -> None:
        self.downs = self.orientations()
        super().reset()

    def orientations(self) -> list[np.ndarray]:
        """Each grip site's current orientation, ``[3, 3]`` per arm."""
        for controller in self.controllers:
            controller.update(force=True)
        return [controller.ref_ori_mat.copy() for controller in self.controllers]

    def act(self) -> np.ndarray:
        wp = self.waypoint
        current = self.orientations()
        grippers = np.broadcast_to(wp.gripper, len(self.controllers))
        targets = wp.orientations
        if targets is None:
            targets = [yaw_matrix(y) @ down for y, down in zip(self.yaws, self.downs, strict=True)]
        errors = wp.position() - np.stack([c.ref_pos for c in self.controllers])  # [arms, 3]
        turned = all(
            np.linalg.norm(orientation_error(target, now)) < ALIGNED
            for target, now in zip(targets, current, strict=True)
        )
        self.advance(turned and np.linalg.norm(errors, axis=-1).max() < wp.tolerance)
        return np.concatenate(
            [
                np.concatenate([self.arm_command(c, self.cartesian_step(e), m), [g]])
                for c, e, m, g in zip(self.controllers, errors, targets, grippers, strict=True)
            ]
        )
