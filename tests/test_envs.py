import os
from functools import partial

import gymnasium
import numpy as np
import pytest
import torch
from robosuite.utils import camera_utils
from torchrl.envs import ParallelEnv
from torchrl.envs.utils import check_env_specs

from rcp_modules.envs import RobosuiteEnv
from rcp_modules.keys import ANCHOR, OBSERVATION


@pytest.fixture(scope="module")
def lift():
    env = RobosuiteEnv("Lift", seed=0)
    yield env
    env.close()


def test_mujoco_gl_defaults_to_egl():
    assert os.environ["MUJOCO_GL"] == "egl"


def test_specs_check(lift):
    check_env_specs(lift)
    obs = lift.observation_spec[OBSERVATION]
    for key in ("robot0_joint_pos", "object-state", "cube_pos", "anchor"):
        assert key in obs.keys()
    assert lift.action_spec.shape == (8,)
    assert obs["anchor"].shape == (8,)


def test_joint_position_anchor_is_the_robot_state(lift):
    td = lift.reset()
    anchor = td[ANCHOR]
    torch.testing.assert_close(anchor[:7], td[OBSERVATION, "robot0_joint_pos"])
    assert anchor[7] == -1.0  # gripper open at reset
    td["action"] = torch.cat([anchor[:7], torch.tensor([1.0])])
    out = lift.step(td)["next"]
    assert out[ANCHOR][7] == 1.0  # the last gripper command


def test_the_anchor_gripper_entry_is_the_command_sign_as_in_the_demos(lift):
    """Temporal ensembling executes averaged gripper commands; the demos' anchors are -1 or 1.

    The env must give the same two values for any executed command, as the gripper acts on
    the sign, or the root's start token sees values no training window had."""
    td = lift.reset()
    joints = td[ANCHOR][:7]
    entries = []
    for command in (0.3, 0.0, -0.05, 1.0, 0.0):
        td["action"] = torch.cat([joints, torch.tensor([command])])
        td = lift.step(td)["next"]
        entries.append(td[ANCHOR][7].item())
    assert entries == [1.0, 1.0, -1.0, 1.0, 1.0]


def test_osc_delta_action_space():
    env = RobosuiteEnv("Lift", action_space="osc_delta", seed=0)
    check_env_specs(env)
    td = env.reset()
    assert env.action_spec.shape == (7,)
    torch.testing.assert_close(td[ANCHOR], torch.tensor([0.0] * 6 + [-1.0]))
    env.close()


def test_seeded_resets_are_reproducible(lift):
    def reset(seed):
        lift.set_seed(seed)
        return lift.reset()[OBSERVATION]

    a, b, c = reset(7), reset(7), reset(8)
    for key in ("cube_pos", "robot0_joint_pos", "cube_quat"):
        torch.testing.assert_close(a[key], b[key])
    assert not torch.allclose(a["cube_pos"], c["cube_pos"])


def test_a_seed_gives_the_same_episode_start_in_every_env(lift):
    """The scene (Lift's cube size is drawn when it is built) is the same in every env and
    process, so an evaluation seed starts the same episode whichever worker runs it."""
    other = RobosuiteEnv("Lift")
    try:
        np.testing.assert_array_equal(other.robosuite_env.cube.size, lift.robosuite_env.cube.size)
        for env in (lift, other):
            env.set_seed(3)
            env.reset()
        lift.set_seed(7)
        other.set_seed(7)
        first, second = lift.reset()[OBSERVATION], other.reset()[OBSERVATION]
        for key in ("cube_pos", "robot0_joint_pos", "object-state"):
            torch.testing.assert_close(first[key], second[key], rtol=0, atol=0)
    finally:
        other.close()


def test_success_and_truncation_flags():
    env = RobosuiteEnv("Lift", horizon=4, seed=0)
    rollout = env.rollout(10, break_when_any_done=True)
    assert rollout.shape == (4,)
    assert rollout["next", "success"].shape == (4, 1)
    assert not rollout["next", "success"].any()
    assert rollout["next", "truncated"][-1].item() and not rollout["next", "terminated"].any()
    assert not rollout["next", "done"][:-1].any()
    env.close()


def test_simulation_instability_ends_the_episode_as_a_failure(caplog, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # MuJoCo appends its warnings to ./MUJOCO_LOG.TXT
    env = RobosuiteEnv("Lift", horizon=20, seed=0)
    td = env.reset()
    env.robosuite_env.sim.data.qvel[:] = 1e12  # MuJoCo flags the state and resets it
    with caplog.at_level("WARNING", logger="rcp_modules.envs.robosuite_env"):
        step = env.rand_step(td)["next"]
    assert step["done"].item() and step["terminated"].item()
    assert not step["truncated"].item() and not step["success"].item()
    assert "became unstable at step 1" in caplog.text
    rollout = env.rollout(5, break_when_any_done=False)  # the next episode runs normally
    assert not rollout["next", "done"].any()
    env.close()


@pytest.mark.slow  # 19 s: two worker processes
def test_parallel_env_two_workers():
    env = ParallelEnv(2, partial(RobosuiteEnv, "Lift", horizon=50))
    try:
        env.set_seed(3)
        rollout = env.rollout(3)
        assert rollout.shape == (2, 3)
        assert rollout["next", OBSERVATION, "anchor"].shape == (2, 3, 8)
    finally:
        env.close()


def test_unknown_task_lists_valid_ones():
    with pytest.raises(ValueError, match=r"unknown robosuite task 'Lfit'.*'Lift'.*'Stack'"):
        RobosuiteEnv("Lfit")
    with pytest.raises(ValueError, match=r"unknown action space 'torque'.*joint_position"):
        RobosuiteEnv("Lift", action_space="torque")


def test_gymnasium_loop():
    env = gymnasium.make("rcp/Lift-v0", horizon=20)
    obs, info = env.reset(seed=5)
    assert obs["anchor"].shape == (8,) and info["success"] is False
    steps = 0
    while True:
        obs, _, terminated, truncated, info = env.step(env.action_space.sample())
        steps += 1
        if terminated or truncated:
            break
    assert steps == 20 and truncated
    assert env.observation_space.contains(obs)
    env.close()


def test_images_are_upright():
    """The red cube lands where MuJoCo's camera projection puts it in an upright image."""
    env = RobosuiteEnv("Lift", cameras=["agentview"], image_size=128, seed=0)
    td = env.reset()
    sim = env.robosuite_env.sim
    cube_joint = env.robosuite_env.cube.joints[0]
    placed = np.array([0.15, 0.1, td[OBSERVATION, "cube_pos"][2].item(), 1.0, 0.0, 0.0, 0.0])
    sim.data.set_joint_qpos(cube_joint, placed)
    sim.forward()
    td["action"] = td[ANCHOR]
    out = env.step(td)["next"]
    image = out[OBSERVATION, "agentview_image"]
    assert image.shape == (3, 128, 128) and image.dtype == torch.uint8
    rgb = image.int()
    red = (rgb[0] > rgb[1] + 60) & (rgb[0] > rgb[2] + 60)
    rows, cols = torch.nonzero(red, as_tuple=True)
    assert len(rows) > 5
    transform = camera_utils.get_camera_transform_matrix(sim, "agentview", 128, 128)
    cube = out[OBSERVATION, "cube_pos"].numpy()[None].astype(np.float64)
    row, col = camera_utils.project_points_from_world_to_camera(cube, transform, 128, 128)[0]
    assert abs(rows.float().mean().item() - row) < 5, "image is flipped vertically"
    assert abs(cols.float().mean().item() - col) < 5
    assert abs(row - 64) > 20, "the test cube must sit far from the image centre"
    env.close()


def test_fast_rendering_drops_reflections_for_every_reset():
    import mujoco

    images = {}
    for fast in (False, True):
        env = RobosuiteEnv("Lift", cameras=["agentview"], image_size=64, seed=0, fast_render=fast)
        scene = env.robosuite_env.sim._render_context_offscreen.scn
        assert scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] == (0 if fast else 1)
        del scene  # no reference may outlive the env (tests/test_envs.py, "freed" above)
        env.set_seed(0)
        first = env.reset()[OBSERVATION, "agentview_image"]
        env.set_seed(0)
        images[fast] = env.reset()[OBSERVATION, "agentview_image"]
        torch.testing.assert_close(images[fast], first)  # the same scene renders the same
        env.close()
    difference = (images[True].float() - images[False].float()).abs()
    assert difference.max() > 0, "fast rendering gave robosuite's images"
    assert difference.mean() < 10, "fast rendering shows another scene"


def test_an_env_renders_the_same_after_another_env_is_freed():
    """robosuite renders into the current GL context: freeing another env's unbinds it."""
    import gc

    env = RobosuiteEnv("Lift", cameras=["agentview"], image_size=64, seed=0)
    try:
        env.set_seed(0)
        before = env.reset()[OBSERVATION, "agentview_image"]
        other = RobosuiteEnv("Lift", cameras=["agentview"], image_size=64)
        other.close()
        del other
        gc.collect()  # frees its GL context
        for _ in range(2):
            env.set_seed(0)
            torch.testing.assert_close(env.reset()[OBSERVATION, "agentview_image"], before)
    finally:
        env.close()


@pytest.fixture(scope="module")
def two_arm_lift():
    env = RobosuiteEnv("TwoArmLift", seed=0)
    yield env
    env.close()


@pytest.mark.parametrize(
    ("task", "action_space", "width"),
    [
        ("TwoArmLift", "joint_position", 16),
        ("TwoArmLift", "osc_delta", 14),
        ("TwoArmHandover", "joint_position", 16),
    ],
)
def test_two_arm_specs_check(task, action_space, width):
    env = RobosuiteEnv(task, action_space=action_space, seed=0)
    check_env_specs(env)
    obs = env.observation_spec[OBSERVATION]
    for key in ("robot0_joint_pos", "robot1_joint_pos", "robot1_eef_pos", "object-state"):
        assert key in obs.keys()
    assert env.action_spec.shape == (width,) and obs["anchor"].shape == (width,)
    assert env.robosuite_env.env_configuration == "opposed"
    env.close()


def test_two_arm_anchor_is_both_robots_state(two_arm_lift):
    td = two_arm_lift.reset()
    anchor = td[ANCHOR]
    torch.testing.assert_close(anchor[:7], td[OBSERVATION, "robot0_joint_pos"])
    torch.testing.assert_close(anchor[8:15], td[OBSERVATION, "robot1_joint_pos"])
    assert anchor[7] == anchor[15] == -1.0
    osc = RobosuiteEnv("TwoArmLift", action_space="osc_delta", seed=0)
    torch.testing.assert_close(osc.reset()[ANCHOR], torch.tensor(([0.0] * 6 + [-1.0]) * 2))
    osc.close()


def test_two_arm_actions_are_arm0_gripper0_arm1_gripper1(two_arm_lift):
    td = two_arm_lift.reset()
    start = td[OBSERVATION].clone()
    action = td[ANCHOR].clone()
    action[8] += 0.2  # robot 1's first joint
    action[7] = 1.0  # robot 0's gripper closes
    for _ in range(5):
        td["action"] = action
        td = two_arm_lift.step(td)["next"]
    moved = td[OBSERVATION, "robot1_joint_pos"] - start["robot1_joint_pos"]
    assert moved[0] > 0.1 and moved[1:].abs().max() < 0.02
    assert (td[OBSERVATION, "robot0_joint_pos"] - start["robot0_joint_pos"]).abs().max() < 0.02
    assert td[ANCHOR][7] == 1.0 and td[ANCHOR][15] == -1.0
    fingers = [
        (td[OBSERVATION, f"robot{i}_gripper_qpos"] - start[f"robot{i}_gripper_qpos"])[0]
        for i in (0, 1)
    ]
    assert fingers[0] < -5e-3 and fingers[1] > 5e-3  # robot 0 closes, robot 1 opens on from reset


@pytest.mark.parametrize("task", ["TwoArmLift", "TwoArmHandover", "TwoArmTransport"])
def test_two_arm_gymnasium_id(task):
    env = gymnasium.make(f"rcp/{task}-v0", horizon=3)
    obs, _ = env.reset(seed=5)
    assert obs["anchor"].shape == (16,) and env.action_space.shape == (16,)
    obs, *_ = env.step(env.action_space.sample())
    assert env.observation_space.contains(obs)
    env.close()
