"""NutAssemblySquare: grasp the square nut by its handle and lower it over the square peg.

The peg stands at the edge of the Panda's reach, so the nut goes onto it with its handle
pointing back at the robot (nut yaw pi; the peg's faces lie on the world axes). On the way the
gripper's yaw ramps from the grasp yaw (fingers across the handle) to 0 or pi, whichever keeps
the wrist's last joint inside its limits with the least turning.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from rcp_modules.data.experts.base import CLOSE, OPEN, ScriptedExpert, Waypoint, fold

__all__ = [
    "ALIGNED_XY",
    "ALIGNED_YAW",
    "GRASP_YAWS",
    "PLACE_YAWS",
    "SquareNutExpert",
    "YawWaypoint",
    "body_yaw",
    "grasp_and_place_yaws",
]

GRASP_YAWS = (np.radians(-95.0), np.radians(185.0))
"""The range of gripper yaws (from its reset orientation) the wrist reaches above the nut."""
PLACE_YAWS = (0.0, np.pi)
"""The gripper yaws that hold the nut's handle pointing back at the robot, per grasp side."""
ALIGNED_YAW = np.radians(3.0)
ALIGNED_XY = 0.005


def body_yaw(body_mat: np.ndarray) -> float:
    return float(np.arctan2(body_mat[1, 0], body_mat[0, 0]))


def grasp_and_place_yaws(nut_yaw: float) -> tuple[float, float]:
    """The (grasp, place) gripper yaws, unwrapped, that turn the nut from ``nut_yaw`` to pi with
    the least turning: the grasp yaw is the nut's yaw or its opposite."""
    low, high = GRASP_YAWS
    candidates = []
    for place, side in zip(PLACE_YAWS, (np.pi, 0.0), strict=True):
        grasp = (nut_yaw + side - low) % (2 * np.pi) + low
        if grasp <= high:
            candidates.append((abs(grasp) + abs(place - grasp), grasp, place))
    _, grasp, place = min(candidates)
    return grasp, place


@dataclass
class YawWaypoint(Waypoint):
    """A waypoint that also turns the gripper toward the yaw ``yaw()`` (re-read each step);
    with ``wait_for_yaw``, it is not left before the gripper has turned there."""

    yaw: Callable[[], float] | None = None
    wait_for_yaw: bool = False


class SquareNutExpert(ScriptedExpert):
    """Grasp the handle across its width, carry the nut's hole over the peg with its faces on
    the peg's, and lower it down the peg.

    Strategies: ``mid`` grasps the handle near its middle from a low approach and carries the
    nut low; ``tip`` comes down from higher, grasps the handle near its tip and carries it high.
    """

    STRATEGIES = ("mid", "tip")

    def make_plan(self) -> list[Waypoint]:
        env = self.env.robosuite_env
        self.nut = env.obj_body_id["SquareNut"]
        self.handle = self.sim.model.site_name2id("SquareNut_handle_site")
        self.peg = env.peg1_body_id
        self.turn_rate = self.rng.uniform(0.05, 0.08)  # radians per step
        self.grasp_yaw, self.place_yaw = grasp_and_place_yaws(self.nut_yaw())
        self.peg_top = self.body_pos(self.peg)[2] + self.sim.model.geom_size[self.peg_geom(), 2]
        if self.strategy == "mid":
            above = self.rng.uniform(0.06, 0.1)
            depth = self.rng.uniform(0.0, 0.004)
            outward = self.rng.uniform(0.006, 0.012)
            carry = self.peg_top + self.rng.uniform(0.04, 0.07)
        else:
            above = self.rng.uniform(0.12, 0.16)
            depth = self.rng.uniform(0.0, 0.004)
            outward = self.rng.uniform(0.014, 0.018)
            carry = self.peg_top + self.rng.uniform(0.08, 0.11)
        seated = env.table_offset[2] + self.rng.uniform(0.02, 0.03)
        return [
            YawWaypoint(
                lambda: self.grasp_pos(outward) + [0, 0, above],
                OPEN,
                tolerance=0.015,
                yaw=self.handle_yaw,
                wait_for_yaw=True,
            ),
            YawWaypoint(
                lambda: self.grasp_pos(outward) + [0, 0, depth],
                OPEN,
                tolerance=0.006,
                yaw=self.handle_yaw,
                role="grasp",
            ),
            YawWaypoint(
                lambda: self.grasp_pos(outward) + [0, 0, depth],
                CLOSE,
                tolerance=0.01,
                hold=int(self.rng.integers(6, 10)),
                yaw=self.handle_yaw,
            ),
            YawWaypoint(
                lambda: self.grip_pos() * [1, 1, 0] + [0, 0, carry],
                CLOSE,
                tolerance=0.02,
                yaw=self.placing_yaw,
            ),
            YawWaypoint(
                lambda: self.grip_over_peg(carry), CLOSE, tolerance=0.008, yaw=self.placing_yaw
            ),
            YawWaypoint(
                lambda: self.grip_over_peg(seated if self.may_lower() else carry),
                CLOSE,
                tolerance=0.006,
                max_steps=150,
                yaw=self.placing_yaw,
            ),
        ]

    def miss_direction(self) -> np.ndarray:
        """Outward along the handle: a missed grasp closes beyond its tip, clear of the nut."""
        axis = self.body_mat(self.nut)[:, 0] * [1, 1, 0]
        return axis / max(np.linalg.norm(axis), 1e-9)

    def peg_geom(self) -> int:
        return int(self.sim.model.body_geomadr[self.peg])

    def grasp_pos(self, outward: float) -> np.ndarray:
        """On the handle, ``outward`` beyond its site, where the fingers clear the nut's wall."""
        handle_axis = self.body_mat(self.nut)[:, 0]
        return np.array(self.sim.data.site_xpos[self.handle]) + outward * handle_axis

    def grip_pos(self) -> np.ndarray:
        return np.array(self.controller.ref_pos)

    def gripper_yaw(self) -> float:
        """The gripper's yaw about the world's z axis, relative to ``self.down``."""
        return body_yaw(self.controller.ref_ori_mat @ self.down.T)

    def nut_yaw(self) -> float:
        return body_yaw(self.body_mat(self.nut))

    def handle_yaw(self) -> float:
        """The gripper yaw, nearest the planned grasp yaw, with the fingers across the handle."""
        return self.grasp_yaw + fold(self.nut_yaw() - self.grasp_yaw, np.pi)

    def placing_yaw(self) -> float:
        """The gripper yaw, nearest the planned one, that puts the held nut's handle at the robot."""
        held = self.nut_yaw() - self.gripper_yaw()
        return self.place_yaw + fold(np.pi - held - self.place_yaw)

    def grip_over_peg(self, nut_height: float) -> np.ndarray:
        """The grip site's target that puts the nut's centre above the peg at ``nut_height``."""
        offset = self.grip_pos() - self.body_pos(self.nut)
        return self.body_pos(self.peg) * [1, 1, 0] + [0, 0, nut_height] + offset

    def may_lower(self) -> bool:
        """Is the nut around the peg already, or its hole over the peg with faces on faces?"""
        if self.body_pos(self.nut)[2] < self.peg_top:
            return True
        xy_error = (self.body_pos(self.nut) - self.body_pos(self.peg))[:2]
        yaw_error = fold(self.nut_yaw(), np.pi / 2)
        return np.linalg.norm(xy_error) < ALIGNED_XY and abs(yaw_error) < ALIGNED_YAW

    def still_turning(self, wp: YawWaypoint) -> bool:
        """Is the gripper still more than ``ALIGNED_YAW`` away from the waypoint's yaw?"""
        return abs(fold(wp.yaw() - self.gripper_yaw())) >= ALIGNED_YAW

    def act(self) -> np.ndarray:
        wp = self.plan[min(self._index, len(self.plan) - 1)]
        if isinstance(wp, YawWaypoint) and wp.yaw is not None:
            turn = np.clip(wp.yaw() - self.yaw, -self.turn_rate, self.turn_rate)
            self.yaw = float(self.yaw + turn)
            if wp.wait_for_yaw and self.still_turning(wp) and self._steps < wp.max_steps:
                self._held = -1  # the hold (and the next waypoint) starts once turned
        return super().act()
