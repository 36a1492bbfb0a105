"""Our staged reward for TwoArmTransport, which robosuite leaves sparse."""

import numpy as np
import torch

from rcp_modules.envs import RobosuiteEnv
from rcp_modules.envs.staged_rewards import transport_stage
from rcp_modules.keys import ACTION


def move_body(sim, joint: str, position) -> None:
    qpos = np.array(sim.data.get_joint_qpos(joint))
    qpos[:3] = position
    sim.data.set_joint_qpos(joint, qpos)
    sim.forward()


def test_transport_stages_follow_the_lid_and_the_trash_and_replace_the_sparse_reward():
    env = RobosuiteEnv("TwoArmTransport", horizon=5, reward_shaping=True)
    td = env.reset()
    rs = env.robosuite_env
    transport = rs.transport
    assert transport_stage(rs) == 0.0
    move_body(rs.sim, transport.trash.joints[0], transport.trash_bin_pos + [0, 0, 0.03])
    assert transport_stage(rs) == 0.0  # the trash binned, but the lid is still on
    move_body(rs.sim, transport.lid.joints[0], transport.lid_handle_pos + [0.0, 0.4, 0.1])
    for _ in range(30):  # the trash settles onto the bin's base, the lid falls
        rs.sim.step()
    assert transport_stage(rs) == 0.4
    td[ACTION] = torch.zeros(16)
    assert env.step(td)["next", "reward"].item() == np.float32(0.4)
    env.close()
