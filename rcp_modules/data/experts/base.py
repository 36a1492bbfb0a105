"""What every scripted expert shares: waypoints, followed by differential inverse kinematics."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np
from robosuite.utils.control_utils import orientation_error

from rcp_modules.data.operators import OperatorProfile

__all__ = [
    "ScriptedExpert",
    "Waypoint",
    "fold",
    "joint_targets",
    "osc_delta",
    "square_yaw",
    "yaw_matrix",
]

OPEN, CLOSE = -1.0, 1.0


def yaw_matrix(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def fold(angle: float, period: float = 2 * np.pi) -> float:
    """``angle`` folded into ``[-period/2, period/2)``."""
    return (angle + period / 2) % period - period / 2


def square_yaw(body_mat: np.ndarray) -> float:
    """The object's yaw folded into [-pi/4, pi/4] (a square face is graspable every 90 degrees)."""
    yaw = np.arctan2(body_mat[1, 0], body_mat[0, 0])
    return (yaw + np.pi / 4) % (np.pi / 2) - np.pi / 4


@dataclass
class Waypoint:
    """Move the grip site to ``position()`` (re-read each step) with the gripper at ``gripper``.

    Two-arm experts' ``position()`` gives one target per arm, ``[2, 3]``: the waypoint is reached
    once every arm is within ``tolerance``.
    """

    position: Callable[[], np.ndarray]
    gripper: float | tuple[float, ...]  # two-arm experts: one command for both, or one per arm
    tolerance: float = 0.01
    hold: int = 0  # steps to stay once reached (e.g. while the gripper closes)
    max_steps: int = 120
    orientations: np.ndarray | None = None  # two-arm experts: [arms, 3, 3] targets (None: yaws)
    role: str = ""  # "grasp": the descent onto the object, where an operator's first grasp may miss


class ScriptedExpert:
    """Base expert: follows a list of waypoints with differential inverse kinematics.

    With an ``operator`` (:mod:`~rcp_modules.data.operators`), its speed and noise come from the
    operator's ranges, its plan follows the operator's strategy (one of the task's
    ``STRATEGIES``), and the plan gains the operator's pauses and, at times, a first grasp that
    closes beside the object (``miss_direction``) before the planned one.
    """

    STRATEGIES: tuple[str, ...] = ("default",)
    """The task's distinct ways of doing it (approach, grasp point); the first is the default."""

    def __init__(
        self, env, rng: np.random.Generator, operator: OperatorProfile | None = None
    ) -> None:
        if env.action_space_name not in ("joint_position", "osc_delta"):
            raise ValueError(
                f"scripted experts act in 'joint_position' or 'osc_delta', "
                f"the env uses {env.action_space_name!r}"
            )
        self.env = env
        self.sim = env.robosuite_env.sim
        self.rng = rng
        self.operator = operator
        self.controller = env.robosuite_env.robots[0].part_controllers["right"]
        speed, noise = (0.008, 0.016), (0.0, 0.002)
        if operator is not None:
            speed, noise = operator.speed, operator.noise
        self.speed = rng.uniform(*speed)  # metres per step
        self.noise = rng.uniform(*noise)  # metres, on each step's Cartesian target
        self.strategy = self.STRATEGIES[
            (operator.strategy if operator else 0) % len(self.STRATEGIES)
        ]
        self.missed_grasps = 0
        self.pauses = 0
        self.controller.update(force=True)
        self.down = self.controller.ref_ori_mat.copy()
        self.yaw = 0.0
        self.plan: list[Waypoint] = []
        self._index = 0
        self._held = 0
        self._steps = 0

    def reset(self) -> None:
        self.controller.update(force=True)
        self.down = self.controller.ref_ori_mat.copy()
        self.plan = self.make_plan()
        if self.operator is not None:
            self.plan = self.as_operator(self.plan)
        self._index, self._held, self._steps = 0, 0, 0

    def make_plan(self) -> list[Waypoint]:
        raise NotImplementedError

    def as_operator(self, plan: list[Waypoint]) -> list[Waypoint]:
        """``plan`` as the operator carries it out: perhaps a missed first grasp, and pauses."""
        operator = self.operator
        if self.rng.random() < operator.failed_grasp_chance:
            plan = self.with_missed_grasp(plan)
        paused = []
        for wp in plan:
            if self.rng.random() < operator.pause_chance:
                low, high = operator.pause_steps
                wp = replace(wp, hold=wp.hold + int(self.rng.integers(low, high + 1)))
                self.pauses += 1
            paused.append(wp)
        return paused

    def with_missed_grasp(self, plan: list[Waypoint]) -> list[Waypoint]:
        """``plan`` with a first grasp beside the object before its ``"grasp"`` waypoint: down
        beside it, close on nothing, open, rise, then the planned approach again."""
        index = next((i for i, wp in enumerate(plan) if wp.role == "grasp"), 0)
        if index == 0:
            return plan  # no approach before a grasp: nothing to retry from
        approach, grasp = plan[index - 1], plan[index]
        miss = self.rng.uniform(0.055, 0.07)
        rise = self.rng.uniform(0.04, 0.07)
        direction = []  # fixed where the missed descent starts

        def beside() -> np.ndarray:
            if not direction:
                direction.append(self.miss_direction())
            return grasp.position() + miss * direction[0]

        missed = [
            replace(grasp, position=beside, role="missed"),
            replace(
                grasp, position=beside, gripper=CLOSE, hold=int(self.rng.integers(12, 17)), role=""
            ),
            replace(grasp, position=beside, gripper=OPEN, tolerance=0.02, hold=4, role=""),
            replace(grasp, position=lambda: beside() + [0, 0, rise], tolerance=0.015, role=""),
            approach,
        ]
        self.missed_grasps += 1
        return [*plan[:index], *missed, *plan[index:]]

    def miss_direction(self) -> np.ndarray:
        """Where a missed grasp lands: across the fingers' closing axis, horizontally, towards
        the robot (whose base is at -x), so that the open fingers come down clear of the object."""
        across = np.array(self.controller.ref_ori_mat)[:, 1] * [1, 1, 0]
        across /= max(np.linalg.norm(across), 1e-9)
        return -across if across[0] > 0 else across

    def body_pos(self, body_id: int) -> np.ndarray:
        return np.array(self.sim.data.body_xpos[body_id])

    def body_mat(self, body_id: int) -> np.ndarray:
        return np.array(self.sim.data.body_xmat[body_id]).reshape(3, 3)

    @property
    def done(self) -> bool:
        return self._index >= len(self.plan)

    @property
    def waypoint(self) -> Waypoint:
        return self.plan[min(self._index, len(self.plan) - 1)]

    def advance(self, reached: bool) -> None:
        """Count a step at the waypoint; move on once it is reached and held, or timed out."""
        wp = self.waypoint
        if reached or self._steps >= wp.max_steps:
            if self._held >= wp.hold:
                self._index += 1
                self._held, self._steps = 0, 0
            else:
                self._held += 1
        self._steps += 1

    def cartesian_step(self, error: np.ndarray) -> np.ndarray:
        """The grip site's motion this step towards a target ``error`` away: at most ``speed``,
        plus noise."""
        step = error * min(1.0, self.speed / max(np.linalg.norm(error), 1e-9))
        return step + self.rng.normal(0.0, self.noise, 3)

    def arm_command(self, controller, dpos: np.ndarray, target_mat: np.ndarray) -> np.ndarray:
        """The arm's command, in the env's action space, that moves its grip site by ``dpos``
        towards the orientation ``target_mat``."""
        if self.env.action_space_name == "osc_delta":
            return osc_delta(controller, dpos, target_mat)
        return joint_targets(controller, dpos, target_mat)

    def act(self) -> np.ndarray:
        """The next action: the arm command of the env's action space + gripper command."""
        wp = self.waypoint
        self.controller.update(force=True)
        error = wp.position() - self.controller.ref_pos
        self.advance(np.linalg.norm(error) < wp.tolerance)
        step = self.cartesian_step(error)
        target_mat = yaw_matrix(self.yaw) @ self.down
        return np.concatenate([self.arm_command(self.controller, step, target_mat), [wp.gripper]])


def osc_delta(ctrl, dpos: np.ndarray, target_mat: np.ndarray) -> np.ndarray:
    """OSC_POSE's normalised delta that moves the grip site by ``dpos`` towards ``target_mat``."""
    dori = np.clip(orientation_error(target_mat, ctrl.ref_ori_mat), -0.1, 0.1)
    if ctrl.input_ref_frame == "base":
        dpos, dori = ctrl.origin_ori.T @ dpos, ctrl.origin_ori.T @ dori
    scale = np.abs(ctrl.output_max - ctrl.output_min) / np.abs(ctrl.input_max - ctrl.input_min)
    return np.clip(np.concatenate([dpos, dori]) / scale, ctrl.input_min, ctrl.input_max)


def joint_targets(
    ctrl, dpos: np.ndarray, target_mat: np.ndarray, damping: float = 0.05
) -> np.ndarray:
    """Absolute joint targets that move the grip site by ``dpos`` towards ``target_mat``, by damped
    least squares on the arm Jacobian."""
    dori = np.clip(orientation_error(target_mat, ctrl.ref_ori_mat), -0.1, 0.1)
    jac = ctrl.J_full  # [6, n_joints]
    twist = np.concatenate([dpos, dori])
    dq = jac.T @ np.linalg.solve(jac @ jac.T + damping**2 * np.eye(6), twist)
    return ctrl.joint_pos + dq
