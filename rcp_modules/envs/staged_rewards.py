"""Staged rewards for the tasks robosuite gives none: the stage an episode has reached, as a value,
so that a failed episode's largest reward says how far it got (:mod:`rcp_modules.experiments.failure_stages`).

robosuite's TwoArmTransport has no shaped reward (asked for one, it prints a warning and stays
sparse). :func:`transport_stage` stages it in the order the task is done:

- 0: nothing yet;
- 0.2: the lid is off the start bin (its handle 5 cm or more from where it rests on the bin);
- 0.4: and the trash is in the trash bin;
- 0.6: and the hammer is out of the start bin (above its walls, or beside it);
- 0.8: and robot 1 alone holds the hammer;
- 1: success (the hammer in the target bin, the trash in the trash bin).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

__all__ = ["STAGED_REWARDS", "transport_stage"]

LID_OFF = 0.05
"""Metres the lid's handle must be from its resting place on the start bin for the lid to be off."""
LID_HANDLE_REST = np.array([0.0, 0.0, 0.1])
"""Where the lid's handle rests from the start bin's body, with the lid on (measured)."""


def transport_stage(env) -> float:
    """The stage a robosuite ``TwoArmTransport`` env is at (the module's docstring)."""
    if env._check_success():
        return 1.0
    transport = env.transport
    start_bin = env.sim.data.body_xpos[env.sim.model.body_name2id(transport.start_bin.root_body)]
    lid_off = np.linalg.norm(transport.lid_handle_pos - start_bin - LID_HANDLE_REST) > LID_OFF
    payload = transport.payload_pos
    inside = np.all(np.abs(payload[:2] - start_bin[:2]) < np.array(transport.bin_size[:2]) / 2)
    out_of_bin = not inside or payload[2] > start_bin[2] + transport.bin_size[2] / 2
    held_by = [
        env._check_grasp(gripper=r.gripper, object_geoms=transport.payload) for r in env.robots
    ]
    stages = [lid_off, transport.trash_in_trash_bin, out_of_bin, held_by[1] and not held_by[0]]
    reached = 0
    for done in stages:
        if not done:
            break
        reached += 1
    return 0.2 * reached


STAGED_REWARDS: dict[str, Callable[[object], float]] = {"TwoArmTransport": transport_stage}
"""Task -> its staged reward, used in place of robosuite's with ``reward_shaping=True``."""
