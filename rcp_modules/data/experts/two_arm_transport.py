"""TwoArmTransport (robomimic's "Transport"): the hammer goes from the lidded start bin on robot
0's table into the target bin on robot 1's, and the trash from the target bin into the trash bin.

The two arms first work at once: robot 0 lifts the lid off the start bin by its handle and drops
it into the gap between the tables (set down on the free half of the table, the wrist runs into
its joint limits), while robot 1 lifts the trash cube out of the target bin
and drops it into the trash bin. Then the handover of :mod:`two_arm_handover`: robot 0 picks the
hammer out of the start bin by the handle near its middle (the hand must clear the bin's walls),
holds it out over the gap between the tables, and robot 1, waiting there, takes the free end.
Robot 1 carries the hammer over the target bin, lowers it and lets go.
"""

from __future__ import annotations

import numpy as np

from rcp_modules.data.experts.base import CLOSE, OPEN, Waypoint, yaw_matrix
from rcp_modules.data.experts.two_arm_handover import GRIP_FROM_END, TwoArmHandoverExpert
from rcp_modules.data.experts.two_arm_lift import grasp_yaw

__all__ = ["CLEAR", "HAMMER_GRIP", "TwoArmTransportExpert"]

HAMMER_GRIP = 0.05
"""Metres from the handle's middle, towards the head, where robot 0 grips the hammer in the bin:
near the middle, so the hand stays clear of the walls at any yaw."""
CLEAR = 1.08
"""Grip-site height, metres, that carries an object over the bins' walls (tops at 0.956)."""


class TwoArmTransportExpert(TwoArmHandoverExpert):
    def make_plan(self) -> list[Waypoint]:
        env = self.env.robosuite_env
        transport = env.transport
        half = transport.payload.handle_length / 2 - GRIP_FROM_END
        handle = self.sim.model.geom_name2id("payload_handle")
        self.use_hammer(transport.payload_body_id, handle, (HAMMER_GRIP, -half))
        self.lid = self.sim.model.geom_name2id("transport_start_bin_lid_handle")
        self.trash = transport.trash_body_id
        waiting = np.array([0.0, 0.25, CLEAR]) + self.rng.uniform(-0.03, 0.03, 3)
        clear_bins = self.clear_bins(waiting)
        handover = self.handover_plan(rest1=waiting, lift_to=CLEAR)
        over_bin = Waypoint(lambda: np.stack([self.grip_point(0) * [1, 1, 0] + [0, 0, CLEAR], waiting]), OPEN, tolerance=0.02)  # fmt: skip
        return [*clear_bins, over_bin, *handover, *self.place_hammer(handover[-1])]

    def clear_bins(self, waiting: np.ndarray) -> list[Waypoint]:
        """Both arms at once: the lid off the start bin, the trash into the trash bin; then
        robot 1 goes to ``waiting``."""
        transport = self.env.robosuite_env.transport
        lid_yaw = grasp_yaw(self.downs[0], self.geom_mat(self.lid)[:, 0])  # across the bar
        trash_yaw = grasp_yaw(self.downs[1], self.body_mat(self.trash)[:, 0])
        yaws = (lid_yaw, trash_yaw + self.rng.uniform(-0.1, 0.1))
        turned = np.stack([yaw_matrix(y) @ down for y, down in zip(yaws, self.downs, strict=True)])
        gap = np.array([self.geom_pos(self.lid)[0], -0.1, CLEAR])  # between the tables
        lid_at = gap + self.rng.uniform(-0.03, 0.03, 3) * [1, 1, 0]
        trash_bin = transport.trash_bin_pos + self.rng.uniform(-0.04, 0.04, 3) * [1, 1, 0]
        trash_bin[2] = CLEAR
        above = self.rng.uniform(0.06, 0.09)
        depth = self.rng.uniform(-0.004, 0.002)

        def grips(lift: float = 0.0, trash_z: float | None = None):
            def targets() -> np.ndarray:
                trash = self.body_pos(self.trash) + [0, 0, lift]
                if trash_z is not None:
                    trash[2] = trash_z
                return np.stack([self.geom_pos(self.lid) + [0, 0, lift], trash])

            return targets

        carried = np.stack([lid_at, trash_bin])
        closing = int(self.rng.integers(12, 16))
        return [
            Waypoint(grips(above, CLEAR), OPEN, tolerance=0.015, orientations=turned),
            Waypoint(grips(depth), OPEN, tolerance=0.006, orientations=turned),
            Waypoint(grips(depth), CLOSE, 0.01, hold=closing, orientations=turned),
            Waypoint(grips(0.0, CLEAR), CLOSE, tolerance=0.03, orientations=turned),
            Waypoint(lambda: carried, CLOSE, tolerance=0.02, orientations=turned),
            Waypoint(
                lambda: carried,
                OPEN,
                0.02,
                hold=int(self.rng.integers(8, 12)),
                orientations=turned,
            ),
            Waypoint(lambda: np.stack([lid_at, waiting]), OPEN, tolerance=0.03),
        ]

    def place_hammer(self, released: Waypoint) -> list[Waypoint]:
        """Robot 1 carries the hammer over the target bin, lowers it in, and lets go; robot 0
        stays where it let go."""
        transport = self.env.robosuite_env.transport
        bin_xy = transport.target_bin_pos * [1, 1, 0] + self.rng.uniform(-0.02, 0.02, 3) * [1, 1, 0]
        arm0 = released.position()[0]
        held = released.orientations

        def hammer_at(height: float):
            """Robot 1's grip target that puts the hammer's middle over the bin at ``height``."""

            def targets() -> np.ndarray:
                offset = self.grip_site(1) - self.body_pos(self.hammer)
                return np.stack([arm0, bin_xy + offset * [1, 1, 0] + [0, 0, height]])

            return targets

        low = transport.target_bin_pos[2] + self.rng.uniform(0.09, 0.11)
        return [
            Waypoint(hammer_at(CLEAR), (OPEN, CLOSE), tolerance=0.02, orientations=held),
            Waypoint(hammer_at(low), (OPEN, CLOSE), tolerance=0.015, orientations=held),
            Waypoint(
                hammer_at(low), OPEN, 0.02, hold=int(self.rng.integers(8, 12)), orientations=held
            ),
        ]

    def geom_pos(self, geom: int) -> np.ndarray:
        return np.array(self.sim.data.geom_xpos[geom])

    def geom_mat(self, geom: int) -> np.ndarray:
        return np.array(self.sim.data.geom_xmat[geom]).reshape(3, 3)
