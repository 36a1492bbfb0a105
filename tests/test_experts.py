import numpy as np
import pytest
import torch

from rcp_modules.data.collect import (
    CollectConfig,
    main,
    make_env,
    record_episode,
    replay_episode,
    restore_state,
)
from rcp_modules.data.experts.base import fold
from rcp_modules.data.experts.two_arm_handover import turn_into_cone
from rcp_modules.data.robomimic import read_robomimic
from rcp_modules.keys import ACTION


@pytest.mark.parametrize(
    "task",
    [
        "Lift",
        # the other tasks' experts and replays take 14-60 s each: `pytest -m slow` (CI runs it)
        *(
            pytest.param(task, marks=pytest.mark.slow)
            for task in (
                "Stack",
                "PickPlaceCan",
                "NutAssemblySquare",
                "TwoArmLift",
                "TwoArmHandover",
                "TwoArmTransport",
            )
        ),
    ],
)
def test_expert_succeeds_and_its_demos_replay(task):
    env = make_env(CollectConfig(env=task, n=1))
    seeds = [11, 12, 13]
    episodes = [record_episode(env, seed) for seed in seeds]
    assert all(ep is not None for ep in episodes), f"{task} expert failed a seeded episode"
    assert (
        len({len(ep) for ep in episodes} | {round(float(ep.actions.sum()), 3) for ep in episodes})
        > 1
    )
    for ep in episodes:
        assert ep.dones[-1] == 1
        assert replay_episode(env, ep.states, ep.actions), (
            f"{task}: replaying recorded actions failed"
        )
    env.close()


def test_replay_from_a_restored_state_repeats_the_recorded_states():
    env = make_env(CollectConfig(env="Lift", n=1))
    ep = record_episode(env, 11)
    env.set_seed(12)  # another initial robot pose for the controllers to have cached
    td = env.reset()
    restore_state(env, ep.states[0])
    for t, action in enumerate(ep.actions[:-1]):
        td[ACTION] = torch.as_tensor(action)
        td = env.step(td)["next"]
        np.testing.assert_array_equal(env.get_state(), ep.states[t + 1], err_msg=f"step {t}")
    env.close()


def test_collect_cli_writes_only_successes(tmp_path):
    out = tmp_path / "lift.hdf5"
    main(["env=Lift", "n=3", f"out={out}", "progress=false", "valid_fraction=0.34"])
    episodes = read_robomimic(out)
    assert len(episodes) == 3
    assert all(ep.dones[-1] == 1 for ep in episodes)
    assert len(read_robomimic(out, split="valid")) == 1
    assert "anchor" in episodes[0].obs


def test_collect_cli_with_camera(tmp_path):
    out = tmp_path / "lift_rgb.hdf5"
    main(
        ["env=Lift", "n=1", f"out={out}", "progress=false", "cameras=[agentview]", "image_size=32"]
    )
    (ep,) = read_robomimic(out)
    assert ep.obs["agentview_image"].shape[1:] == (3, 32, 32)
    assert ep.obs["agentview_image"].dtype == np.uint8


@pytest.mark.parametrize(
    "task", ["TwoArmLift", pytest.param("TwoArmHandover", marks=pytest.mark.slow)]
)
def test_two_arm_expert_in_osc_delta(task):
    env = make_env(CollectConfig(env=task, n=1, action_space="osc_delta"))
    episode = record_episode(env, 11)
    assert episode is not None and episode.actions.shape[1] == 14
    env.close()


@pytest.mark.parametrize(
    ("angle", "turn"),
    [
        (0.5, 0.0),
        (-0.5, 0.1),
        (np.pi / 2, -(np.pi / 2 - 0.8)),
        (-2.0, 1.6),
        (np.pi, -(np.pi - 0.8)),
    ],
)
def test_turn_into_cone_is_the_smallest_turn_into_the_cone(angle, turn):
    cone, towards = 0.6, 0.2  # the cone spans [-0.4, 0.8]
    got = turn_into_cone(angle, towards, cone)
    assert got == pytest.approx(turn, abs=1e-9)
    assert abs(fold(angle + got - towards)) <= cone + 1e-9


def test_collect_rejects_bad_config():
    with pytest.raises(ValueError, match=r"no scripted expert for env='Door'.*'Lift'"):
        CollectConfig(env="Door")
    with pytest.raises(ValueError, match="n must be"):
        CollectConfig(n=0)
