"""Demonstrations from several operators: profiles, missed grasps that recover, filter keys."""

import json

import numpy as np
import pytest

from rcp_modules.data.collect import CollectConfig, collect, make_env, record_episode
from rcp_modules.data.operators import OPERATORS, operator_for
from rcp_modules.data.robomimic import demo_names, read_robomimic


def test_the_mixed_operators_take_turns_and_an_unknown_set_is_refused():
    names = [operator_for("mixed", seed).name for seed in range(12)]
    assert names[:6] == [p.name for p in OPERATORS["mixed"]] and names[6:] == names[:6]
    assert {p.skill for p in OPERATORS["mixed"]} == {"better", "okay", "worse"}
    assert len({p.strategy % 2 for p in OPERATORS["mixed"]}) == 2  # both strategies of a task
    assert operator_for("scripted", 3) is None
    with pytest.raises(
        ValueError, match=r"operators='humans'; expected one of \['mixed', 'scripted'\]"
    ):
        operator_for("humans", 0)
    with pytest.raises(ValueError, match=r"operators='humans'"):
        CollectConfig(operators="humans")


def test_a_missed_first_grasp_closes_on_nothing_and_the_second_holds_the_nut():
    """Square, seed 1 (operator better_2, the handle's tip): the recorded gripper closes fully
    beside the handle first, opens, and then closes on the handle and seats the nut."""
    env = make_env(CollectConfig(env="NutAssemblySquare", progress=False))
    try:
        demo = record_episode(env, 1, operator_for("mixed", 1))
    finally:
        env.close()
    assert demo is not None  # it succeeded
    assert demo.attrs["operator"] == "better_2" and demo.attrs["strategy"] == "tip"
    assert demo.attrs["missed_grasps"] == 1
    assert json.loads(demo.attrs["operator_profile"])["skill"] == "better"
    closing = demo.actions[:, -1] > 0  # [T]
    starts = np.flatnonzero(closing[1:] & ~closing[:-1])  # [2]: the missed grasp, the grasp
    (missed_end,) = np.flatnonzero(closing[:-1] & ~closing[1:])  # the grasp holds to the end
    fingers = np.abs(demo.obs["robot0_gripper_qpos"])  # [T, 2]
    assert len(starts) == 2 and starts[0] < missed_end < starts[1]
    assert fingers[missed_end].max() < 0.004  # closed on nothing
    assert fingers[-1].min() > 0.01  # the handle between the fingers


def test_a_mixed_collection_records_each_demos_operator_and_lists_it_under_its_filter_keys(
    tmp_path,
):
    path = collect(
        CollectConfig(
            env="Lift", n=6, out=str(tmp_path / "mh.hdf5"), operators="mixed", progress=False
        )
    )
    demos = read_robomimic(path)
    operators = [d.attrs["operator"] for d in demos]
    assert sorted(operators) == sorted(p.name for p in OPERATORS["mixed"])
    for demo in demos:
        profile = json.loads(demo.attrs["operator_profile"])
        assert profile["name"] == demo.attrs["operator"] and demo.attrs["skill"] == profile["skill"]
        assert demo.attrs["strategy"] == "default"  # Lift has one way of doing it
        assert demo.name in demo_names(path, demo.attrs["skill"])
        assert demo_names(path, f"operator_{demo.attrs['operator']}") == [demo.name]
    assert sorted(
        demo_names(path, "better") + demo_names(path, "okay") + demo_names(path, "worse")
    ) == sorted(demo_names(path))
    assert demo_names(path, "train") + demo_names(path, "valid") == demo_names(path)


def test_data_mh_selects_the_mixed_operators_and_caches_their_demos_apart():
    from rcp_modules.train.run_config import demo_file
    from tests.helpers import RECIPE_CONFIGS

    for policy in ("rcp", "act", "dp"):
        cfg = RECIPE_CONFIGS.compose(policy, ["env=Square", "data=mh", "data.cache_dir=/demos"])
        assert (cfg.data.operators, cfg.data.n_demos) == ("mixed", 300)
        assert demo_file(cfg).name.startswith("NutAssemblySquare_Panda_300_mixed_state_")
    scripted = RECIPE_CONFIGS.compose("rcp", ["env=Square", "data.cache_dir=/demos"])
    assert scripted.data.operators == "scripted"
    assert demo_file(scripted).name.startswith("NutAssemblySquare_Panda_100_state_")
