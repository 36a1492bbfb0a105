"""Scripted experts (Panda; two of them for the two-arm tasks), one module per task family, acting in the env's own action space.

An expert plans end-effector waypoints from the simulator's object poses (privileged state)
and turns each step's Cartesian motion into absolute joint targets by damped least squares on
the arm Jacobian, so its demos are recorded directly in the ``joint_position`` action space.
Each episode draws its own approach height, speed, grasp depth and noise from ``rng``.
"""

from __future__ import annotations

import numpy as np

from rcp_modules.data.experts.base import ScriptedExpert
from rcp_modules.data.experts.lift import LiftExpert
from rcp_modules.data.experts.nut_assembly import SquareNutExpert
from rcp_modules.data.experts.pick_place import PickPlaceCanExpert
from rcp_modules.data.experts.stack import StackExpert
from rcp_modules.data.experts.two_arm_handover import TwoArmHandoverExpert
from rcp_modules.data.experts.two_arm_lift import TwoArmLiftExpert
from rcp_modules.data.experts.two_arm_transport import TwoArmTransportExpert
from rcp_modules.data.operators import OperatorProfile

__all__ = ["EXPERTS", "ScriptedExpert", "make_expert"]

EXPERTS: dict[str, type[ScriptedExpert]] = {
    "Lift": LiftExpert,
    "Stack": StackExpert,
    "PickPlaceCan": PickPlaceCanExpert,
    "NutAssemblySquare": SquareNutExpert,
    "TwoArmLift": TwoArmLiftExpert,
    "TwoArmHandover": TwoArmHandoverExpert,
    "TwoArmTransport": TwoArmTransportExpert,
}


def make_expert(
    env, rng: np.random.Generator, operator: OperatorProfile | None = None
) -> ScriptedExpert:
    """The scripted expert of ``env``'s task, drawing its episode's variations from ``rng`` (within
    ``operator``'s ranges, and with its strategy and mistakes, when given)."""
    if env.task not in EXPERTS:
        raise ValueError(
            f"no scripted expert for task {env.task!r}; experts exist for {sorted(EXPERTS)}"
        )
    return EXPERTS[env.task](env, rng, operator)
