"""Where failed episodes stopped, from their largest shaped reward."""

import pytest

from rcp_modules.experiments.failure_stages import failure_taxonomy, furthest_stage
from rcp_modules.experiments.grid_report import summary_markdown


@pytest.mark.parametrize(
    ("task", "reward", "stage"),
    [
        ("Square", 0.02, "reaching"),
        ("Square", 0.35, "grasped"),  # robosuite's grasping stage is exactly 0.35
        ("Square", 0.42, "lifted"),
        ("PickPlaceCan", 0.69, "over the target"),
        ("TwoArmHandover", 0.1, "arm 0 reaching"),
        ("TwoArmHandover", 0.25, "arm 0 grasped"),
        ("TwoArmHandover", 0.6, "lifted, arm 1 reaching"),
        ("TwoArmHandover", 0.75, "both grasping"),
        ("TwoArmTransport", 0.0, "lid on"),
        ("TwoArmTransport", 0.4, "trash binned"),
        ("TwoArmTransport", 0.8, "hammer with robot 1"),
    ],
)
def test_a_failures_largest_reward_names_its_furthest_stage(task, reward, stage):
    assert furthest_stage(task, reward) == stage


def record(task, policy, seed, success, max_reward):
    return {
        "task": task,
        "policy": policy,
        "seed": seed,
        "success": success,
        "max_reward": max_reward,
    }


def test_failures_are_counted_by_stage_per_task_and_policy_and_reported():
    records = [
        record("Square", "rcp", 0, [True, False, False], [1.0, 0.35, 0.6]),
        record("Square", "rcp", 1, [False, True], [0.05, 1.0]),
        record("Square", "act", 0, [False, False, True], [0.35, 0.35, 1.0]),
        record("TwoArmLift", "rcp", 0, [False], [0.0]),  # no staged reward: left out
        {"task": "Lift", "policy": "rcp", "seed": 0, "success": [True]},  # evaluated unshaped
    ]
    rows = failure_taxonomy(records, tasks=["Square"])
    assert [(r["task"], r["policy"]) for r in rows] == [("Square", "act"), ("Square", "rcp")]
    act, rcp = rows
    assert (rcp["failed"], rcp["episodes"], rcp["training_seeds"]) == (3, 5, [0, 1])
    assert rcp["stages"] == {"reaching": 1, "grasped": 1, "lifted": 0, "over the target": 1}
    assert act["stages"]["grasped"] == 2
    text = summary_markdown(
        {"title": "t", "machines": [], "episodes_per_cell": 3, "eval_seed_offset": 1,
         "groups": [], "paired": [], "failures": rows, "cells": []}
    )  # fmt: skip
    assert "Square: failed episodes by the furthest stage they reached" in text
    assert (
        "| RCP | 0, 1 | 3/5 | 1 | 1 | 0 | 1 |" in text
        and "| ACT | 0 | 2/3 | 0 | 2 | 0 | 0 |" in text
    )
