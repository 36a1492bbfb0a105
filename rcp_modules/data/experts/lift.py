"""Lift: grasp the cube from above and lift it."""

from __future__ import annotations

from rcp_modules.data.experts.base import CLOSE, OPEN, ScriptedExpert, Waypoint, square_yaw

__all__ = ["LiftExpert"]


class LiftExpert(ScriptedExpert):
    def make_plan(self) -> list[Waypoint]:
        env = self.env.robosuite_env
        cube = env.cube_body_id
        self.yaw = square_yaw(self.body_mat(cube))
        above = self.rng.uniform(0.06, 0.12)
        depth = self.rng.uniform(-0.005, 0.005)
        lift = self.rng.uniform(0.15, 0.22)
        start = self.body_pos(cube)
        return [
            Waypoint(lambda: self.body_pos(cube) + [0, 0, above], OPEN, tolerance=0.015),
            Waypoint(
                lambda: self.body_pos(cube) + [0, 0, depth], OPEN, tolerance=0.006, role="grasp"
            ),
            Waypoint(
                lambda: self.body_pos(cube) + [0, 0, depth],
                CLOSE,
                tolerance=0.01,
                hold=int(self.rng.integers(6, 10)),
            ),
            Waypoint(lambda: start + [0, 0, lift], CLOSE, tolerance=0.02),
        ]
