"""PickPlace: carry the object into its quadrant of the target bin (PickPlaceCan)."""

from __future__ import annotations

import numpy as np

from rcp_modules.data.experts.base import CLOSE, OPEN, ScriptedExpert, Waypoint

__all__ = ["PickPlaceCanExpert"]


class PickPlaceCanExpert(ScriptedExpert):
    """Grasp the can from above, carry it over the bins, release it over its quadrant.

    Strategies: ``low`` grasps the can at its middle and carries it low; ``high`` comes down
    from higher, grasps it near its top and carries it in a higher arc.
    """

    STRATEGIES = ("low", "high")

    def make_plan(self) -> list[Waypoint]:
        env = self.env.robosuite_env
        can = env.obj_body_id["Can"]
        # Release between the target bin's centre and the can's quadrant centre: well inside the
        # quadrant and within the arm's comfortable reach.
        quadrant = np.array(env.target_bin_placements[env.object_to_id["can"]])
        goal = env.bin2_pos + self.rng.uniform(0.5, 0.7) * (quadrant - env.bin2_pos)
        self.yaw = 0.0
        if self.strategy == "low":
            above, grasp = self.rng.uniform(0.08, 0.12), 0.005
            carry = env.bin2_pos[2] + self.rng.uniform(0.2, 0.25)
        else:
            above, grasp = self.rng.uniform(0.15, 0.2), self.rng.uniform(0.02, 0.03)
            carry = env.bin2_pos[2] + self.rng.uniform(0.27, 0.32)
        release = env.bin2_pos[2] + self.rng.uniform(0.1, 0.13)
        return [
            Waypoint(lambda: self.body_pos(can) + [0, 0, above], OPEN, tolerance=0.015),
            Waypoint(
                lambda: self.body_pos(can) + [0, 0, grasp], OPEN, tolerance=0.006, role="grasp"
            ),
            Waypoint(
                lambda: self.body_pos(can) + [0, 0, grasp],
                CLOSE,
                tolerance=0.01,
                hold=int(self.rng.integers(6, 10)),
            ),
            Waypoint(lambda: self.body_pos(can) * [1, 1, 0] + [0, 0, carry], CLOSE, tolerance=0.02),
            Waypoint(lambda: goal * [1, 1, 0] + [0, 0, carry], CLOSE, tolerance=0.02),
            Waypoint(lambda: goal * [1, 1, 0] + [0, 0, release], CLOSE, tolerance=0.015),
            Waypoint(
                lambda: goal * [1, 1, 0] + [0, 0, release],
                OPEN,
                tolerance=0.02,
                hold=int(self.rng.integers(5, 8)),
            ),
        ]
