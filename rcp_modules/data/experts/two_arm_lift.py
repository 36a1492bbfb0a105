"""TwoArmLift: each arm grasps its own handle of the pot across the bar, and both lift together.

Robot ``i`` takes handle ``i`` (robosuite pairs them so: with the robots opposed, each handle
faces its robot, give or take the pot's drawn yaw of +-60 degrees). A handle's grip bar runs
along the pot's x axis; the fingers close across it, along the pot's y axis.
"""

from __future__ import annotations

import numpy as np

from rcp_modules.data.experts.base import CLOSE, OPEN, Waypoint, fold
from rcp_modules.data.experts.two_arm import TwoArmExpert

__all__ = ["TwoArmLiftExpert", "grasp_yaw"]


def grasp_yaw(down: np.ndarray, across: np.ndarray) -> float:
    """The yaw from the reset orientation ``down`` that closes the fingers (the grip site's x
    axis) along ``across``, the nearer of the two ways."""
    fingers = down[:, 0]
    return fold(np.arctan2(across[1], across[0]) - np.arctan2(fingers[1], fingers[0]), np.pi)


class TwoArmLiftExpert(TwoArmExpert):
    def make_plan(self) -> list[Waypoint]:
        env = self.env.robosuite_env
        self.pot = env.pot_body_id
        self.bars = [
            self.sim.model.geom_name2id(geoms[0])  # the handle's grip bar, "<handle>_c"
            for geoms in (env.pot.handle0_geoms, env.pot.handle1_geoms)
        ]
        across = self.body_mat(self.pot)[:, 1]
        self.yaws = np.array([grasp_yaw(down, across) for down in self.downs])
        along = self.rng.uniform(-0.015, 0.015, size=(2, 1))  # metres along each bar
        above = self.rng.uniform(0.06, 0.1)
        depth = self.rng.uniform(-0.005, 0.005)
        lift = self.rng.uniform(0.15, 0.2)
        start = self.grasp_points(along)
        return [
            Waypoint(lambda: self.grasp_points(along) + [0, 0, above], OPEN, tolerance=0.015),
            Waypoint(lambda: self.grasp_points(along) + [0, 0, depth], OPEN, tolerance=0.006),
            Waypoint(
                lambda: self.grasp_points(along) + [0, 0, depth],
                CLOSE,
                tolerance=0.01,
                hold=int(self.rng.integers(12, 16)),  # the fingers need 10 steps to the 2 cm bar
            ),
            Waypoint(lambda: start + [0, 0, depth + lift], CLOSE, tolerance=0.02),
        ]

    def grasp_points(self, along: np.ndarray) -> np.ndarray:
        """``[2, 3]``: on each handle's grip bar, ``along`` ``[2, 1]`` from its middle."""
        bars = np.stack([self.sim.data.geom_xpos[bar] for bar in self.bars])  # [2, 3]
        return bars + along * self.body_mat(self.pot)[:, 0]
