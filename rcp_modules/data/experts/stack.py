"""Stack: grasp cube A and place it on cube B."""

from __future__ import annotations

from rcp_modules.data.experts.base import CLOSE, OPEN, ScriptedExpert, Waypoint, square_yaw

__all__ = ["StackExpert"]


class StackExpert(ScriptedExpert):
    def make_plan(self) -> list[Waypoint]:
        env = self.env.robosuite_env
        a, b = env.cubeA_body_id, env.cubeB_body_id
        self.yaw = square_yaw(self.body_mat(a))
        above = self.rng.uniform(0.06, 0.1)
        carry = self.rng.uniform(0.08, 0.12)
        drop = env.cubeA.size[2] + env.cubeB.size[2] + self.rng.uniform(0.008, 0.015)
        return [
            Waypoint(lambda: self.body_pos(a) + [0, 0, above], OPEN, tolerance=0.015),
            Waypoint(lambda: self.body_pos(a), OPEN, tolerance=0.006),
            Waypoint(
                lambda: self.body_pos(a), CLOSE, tolerance=0.01, hold=int(self.rng.integers(6, 10))
            ),
            Waypoint(
                lambda: self.body_pos(a) * [1, 1, 0] + [0, 0, self.body_pos(b)[2] + carry],
                CLOSE,
                tolerance=0.02,
            ),
            Waypoint(lambda: self.body_pos(b) + [0, 0, carry], CLOSE, tolerance=0.01),
            Waypoint(lambda: self.body_pos(b) + [0, 0, drop], CLOSE, tolerance=0.006),
            Waypoint(
                lambda: self.body_pos(b) + [0, 0, drop],
                OPEN,
                tolerance=0.01,
                hold=int(self.rng.integers(5, 8)),
            ),
            Waypoint(lambda: self.body_pos(b) + [0, 0, carry], OPEN, tolerance=0.02),
        ]
