"""TwoArmHandover: robot 0 lifts the hammer by its handle and holds it out over the middle of the
table; robot 1 grasps the handle's free end; robot 0 lets go.

The hammer lies on robot 0's side (robosuite's ``prehensile`` start) at any yaw; its body's z
axis runs along the handle, towards the head. Robot 0 grips the handle next to the head, from
above, and while it carries the hammer to the handover point turns it so that the free end
points towards robot 1 (within :data:`FREE_END_CONE` of the line between the robots: the
smallest turn that gets there). The handover point is the middle, at the edge of both arms'
reach, so there each hand tilts its fingertips towards the other robot by :data:`TILT`: that
pulls the wrists back towards their bases (robot 0's tilt raises the free end a little).
Robot 1 grips the free end; success is robot 1 alone holding the handle, the hammer above the
table.
"""

from __future__ import annotations

import numpy as np
from robosuite.utils.transform_utils import axisangle2quat, quat2mat

from rcp_modules.data.experts.base import CLOSE, OPEN, Waypoint, fold, yaw_matrix
from rcp_modules.data.experts.two_arm import TwoArmExpert
from rcp_modules.data.experts.two_arm_lift import grasp_yaw

__all__ = [
    "FREE_END_CONE",
    "GRIP_FROM_END",
    "TILT",
    "YAW_MARGIN",
    "TwoArmHandoverExpert",
    "planar",
    "turn_into_cone",
]

FREE_END_CONE = np.radians(25.0)
"""How far from the direction towards robot 1 the handle's free end may point at the handover."""
GRIP_FROM_END = 0.02
"""Metres from each end of the handle to the nearer grip point (the hands need the spacing)."""
TILT = np.radians(25.0)
"""How far each hand tilts its fingertips towards the other robot at the handover."""
YAW_MARGIN = 0.3
"""Radians kept from the last wrist joint's limits when an arm's yaw is chosen."""


def planar(angle: float) -> np.ndarray:
    return np.array([np.cos(angle), np.sin(angle), 0.0])


def turn_into_cone(angle: float, towards: float, cone: float) -> float:
    """The smallest rotation that brings direction ``angle`` within ``cone`` of ``towards``."""
    off = fold(angle - towards)
    return float(-np.sign(off) * max(abs(off) - cone, 0.0))


class TwoArmHandoverExpert(TwoArmExpert):
    def make_plan(self) -> list[Waypoint]:
        env = self.env.robosuite_env
        half = env.hammer.handle_length / 2 - GRIP_FROM_END
        self.use_hammer(env.hammer_body_id, env.hammer_handle_geom_id, (half, -half))
        return self.handover_plan(rest1=None)

    def use_hammer(self, body: int, handle: int, offsets: tuple[float, float]) -> None:
        """Hand over the hammer ``body`` by its ``handle`` geom, robot ``i`` gripping it
        ``offsets[i]`` metres along the handle's axis (towards the head) from its middle."""
        self.hammer, self.handle, self.offsets = body, handle, offsets

    def handover_plan(
        self, rest1: np.ndarray | None, lift_to: float | None = None
    ) -> list[Waypoint]:
        """Robot 0 picks the hammer up (to the height ``lift_to``, or a little off the table)
        and holds it out, robot 1 (waiting at ``rest1``, or where it is) takes it by the free
        end, robot 0 lets go and rises."""
        axis = self.body_mat(self.hammer)[:, 2]
        bases = [np.array(robot.base_pos) for robot in self.env.robosuite_env.robots]
        between = bases[1] - bases[0]
        towards = np.arctan2(between[1], between[0])  # robot 0 -> robot 1, in the plane
        free_end = np.arctan2(-axis[1], -axis[0])
        turn = turn_into_cone(free_end, towards, FREE_END_CONE) + self.rng.uniform(-0.15, 0.15)
        axis_after = planar(np.arctan2(axis[1], axis[0]) + turn)

        grip0 = self.grasp_then_turn(np.array([-axis[1], axis[0], 0.0]), turn)
        across_after = np.array([-axis_after[1], axis_after[0], 0.0])
        grip1 = grasp_yaw(self.downs[1], across_after)
        self.yaws = np.array([grip0, 0.0])
        turned = self.poses([grip0 + turn, 0.0], [0.0, 0.0], towards)
        carried = self.poses([grip0 + turn, 0.0], [TILT, 0.0], towards)
        both = self.poses([grip0 + turn, grip1], [TILT, TILT], towards)

        rest1 = self.grip_site(1) if rest1 is None else rest1
        height = self.rng.uniform(1.0, 1.06)  # the handle's height at the handover, metres
        handover = (bases[0] + bases[1]) / 2 + self.rng.uniform(-0.03, 0.03, 3) * [1, 1, 0]
        handover[2] = height
        spacing = self.offsets[0] - self.offsets[1]
        hold0 = handover + axis_after * spacing / 2  # the grips straddle the handover point
        short = hold0 - planar(towards) * self.rng.uniform(0.12, 0.18)  # turned, not yet tilted
        above = self.rng.uniform(0.06, 0.09)
        depth = self.rng.uniform(-0.004, 0.004)

        def at(p0, p1):
            """Targets ``[2, 3]`` from one callable or fixed point per arm."""
            return lambda: np.stack([p() if callable(p) else p for p in (p0, p1)])

        grip = lambda arm: lambda: self.grip_point(arm) + [0, 0, depth]  # noqa: E731
        over = lambda arm: lambda: self.grip_point(arm) + [0, 0, above]  # noqa: E731
        lifted = self.grip_point(0) + [0, 0, self.rng.uniform(0.08, 0.12)]  # off the table first
        if lift_to is not None:
            lifted[2] = lift_to
        held = (CLOSE, OPEN)  # robot 0 holds the hammer, robot 1 open
        return [
            Waypoint(at(over(0), rest1), OPEN, tolerance=0.015),
            Waypoint(at(grip(0), rest1), OPEN, tolerance=0.006),
            Waypoint(at(grip(0), rest1), held, 0.01, hold=int(self.rng.integers(12, 16))),
            Waypoint(at(lifted, rest1), held, tolerance=0.03),
            Waypoint(at(short, rest1), held, tolerance=0.03, orientations=turned),
            Waypoint(at(hold0, rest1), held, tolerance=0.015, orientations=carried),
            Waypoint(at(hold0, over(1)), held, tolerance=0.015, orientations=both),
            Waypoint(at(hold0, grip(1)), held, tolerance=0.006, orientations=both),
            Waypoint(
                at(hold0, grip(1)),
                CLOSE,
                0.01,
                hold=int(self.rng.integers(12, 16)),
                orientations=both,
            ),
            Waypoint(
                at(hold0, grip(1)),
                (OPEN, CLOSE),
                0.01,
                hold=int(self.rng.integers(8, 12)),
                orientations=both,
            ),
            Waypoint(
                at(hold0 + [0, 0, 0.08], grip(1)), (OPEN, CLOSE), tolerance=0.02, orientations=both
            ),
        ]

    def poses(self, yaws, tilts, towards: float) -> np.ndarray:
        """``[2, 3, 3]``: each arm turned by its yaw, then its fingertips tilted towards the
        other robot (robot 0 -> robot 1 is the plane angle ``towards``)."""
        poses = []
        for arm, (yaw, tilt) in enumerate(zip(yaws, tilts, strict=True)):
            ahead = planar(towards) * (1 if arm == 0 else -1)
            axis = np.cross(ahead, [0.0, 0.0, 1.0])
            poses.append(quat2mat(axisangle2quat(axis * tilt)) @ yaw_matrix(yaw) @ self.downs[arm])
        return np.stack(poses)

    def grasp_then_turn(self, across: np.ndarray, turn: float) -> float:
        """Robot 0's grasp yaw, fingers closing along ``across``, that leaves room to turn the
        hammer by ``turn`` afterwards: of the grasp's equivalent yaws (every half turn), one
        whose start and end stay within :meth:`yaw_range`, turning least far from the reset."""
        low, high = self.yaw_range(0)
        first = grasp_yaw(self.downs[0], across)
        return min(
            (first + n * np.pi for n in (-2, -1, 0, 1, 2)),
            key=lambda y: (
                not (low <= min(y, y + turn) and max(y, y + turn) <= high),
                max(abs(y), abs(y + turn)),
            ),
        )

    def yaw_range(self, arm: int) -> tuple[float, float]:
        """The yaws (from the reset orientation) the arm's last joint can turn to, with
        :data:`YAW_MARGIN`; pointing down, a yaw of ``y`` turns that joint by ``-y``."""
        joint = self.env.robosuite_env.robots[arm].robot_model.joints[-1]
        low, high = self.sim.model.jnt_range[self.sim.model.joint_name2id(joint)]
        now = float(self.sim.data.get_joint_qpos(joint))
        return now - high + YAW_MARGIN, now - low - YAW_MARGIN

    def grip_site(self, arm: int) -> np.ndarray:
        self.controllers[arm].update(force=True)
        return self.controllers[arm].ref_pos.copy()

    def grip_point(self, arm: int) -> np.ndarray:
        """Robot ``arm``'s grip point on the handle, from the hammer's current pose."""
        centre = np.array(self.sim.data.geom_xpos[self.handle])
        return centre + self.offsets[arm] * self.body_mat(self.hammer)[:, 2]
