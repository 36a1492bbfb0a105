"""Demonstrators of mixed skill, as robomimic's multi-human (MH) datasets have them.

robomimic's MH sets hold 300 demos from 6 operators, two each "better", "okay" and "worse",
with pauses, varied speed, several strategies and recoveries; their files carry one filter key
(``mask/<key>``) per operator and per skill. ``operators=mixed`` gives the scripted experts six
such profiles, one per demo seed in turn: each profile fixes a range of speeds and of noise on
the Cartesian targets, one of the task's strategies (its approach and grasp point), how often
the operator pauses at a waypoint, and how often its first grasp closes beside the object, after
which it opens, rises and grasps again. Only successful demos are kept, so every recovery in the
file succeeded.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass

__all__ = ["OPERATORS", "OperatorProfile", "operator_for", "operator_sets"]


@dataclass(frozen=True)
class OperatorProfile:
    """One demonstrator: the ranges its episodes draw from, and what it does wrong how often."""

    name: str
    skill: str  # robomimic MH's groups: better | okay | worse
    speed: tuple[float, float]  # metres per step
    noise: tuple[float, float]  # metres, std of each step's Cartesian target
    strategy: int  # index into the task expert's STRATEGIES (modulo their number)
    pause_chance: float  # per waypoint: chance of a pause once it is reached
    pause_steps: tuple[int, int]  # a pause's length, steps (high end included)
    failed_grasp_chance: float  # chance the first grasp closes beside the object

    def to_attrs(self) -> dict[str, str]:
        """The profile as a demo's HDF5 attributes: ``operator``, ``skill`` and the whole profile
        as JSON (``operator_profile``)."""
        return {
            "operator": self.name,
            "skill": self.skill,
            "operator_profile": json.dumps(asdict(self)),
        }

    @property
    def filter_keys(self) -> tuple[str, str]:
        """The file's filter keys (``mask/<key>``) its demos are listed under: skill, operator."""
        return self.skill, f"operator_{self.name}"


OPERATORS: dict[str, tuple[OperatorProfile, ...]] = {
    "scripted": (),
    "mixed": (
        OperatorProfile("better_1", "better", (0.012, 0.016), (0.0, 0.001), 0, 0.0, (0, 0), 0.0),
        OperatorProfile("better_2", "better", (0.012, 0.016), (0.0, 0.001), 1, 0.05, (3, 8), 0.1),
        OperatorProfile("okay_1", "okay", (0.008, 0.013), (0.001, 0.002), 0, 0.15, (5, 15), 0.25),
        OperatorProfile("okay_2", "okay", (0.008, 0.013), (0.001, 0.002), 1, 0.15, (5, 15), 0.25),
        OperatorProfile("worse_1", "worse", (0.006, 0.01), (0.002, 0.003), 0, 0.3, (10, 25), 0.5),
        OperatorProfile("worse_2", "worse", (0.006, 0.01), (0.002, 0.003), 1, 0.3, (10, 25), 0.5),
    ),
}
"""Operator sets by name: ``scripted`` (the experts' own draws, one operator) and ``mixed``."""


def operator_sets() -> list[str]:
    """The names ``operators=`` takes."""
    return sorted(OPERATORS)


def operator_for(operators: str, seed: int) -> OperatorProfile | None:
    """The profile that demonstrates demo seed ``seed`` (``None``: the expert's own draws)."""
    if operators not in OPERATORS:
        raise ValueError(f"operators={operators!r}; expected one of {operator_sets()}")
    profiles = OPERATORS[operators]
    return profiles[seed % len(profiles)] if profiles else None
