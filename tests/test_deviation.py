"""Open-loop deviation from held-out demos: the executed actions and the per-entry errors."""

import math

import torch
from tensordict.nn import TensorDictModule

from rcp_modules.data.buffer import window_dataset
from rcp_modules.keys import ACTION_CHUNK, OBSERVATION
from rcp_modules.train.deviation import deviation, ensembled_actions
from tests.helpers import ACTION_DIM, episode

HORIZON = 4


def oracle_windows(offset: torch.Tensor | None = None):
    """Windows of three demos whose observation carries the expert's own chunk (plus ``offset``)."""
    episodes = [episode(9 + i, image=False, seed=i) for i in range(3)]
    windows = window_dataset(episodes, HORIZON)
    chunk = windows[ACTION_CHUNK].clone()
    windows[OBSERVATION, "oracle"] = chunk if offset is None else chunk + offset
    actor = TensorDictModule(
        lambda c: c, in_keys=[(OBSERVATION, "oracle")], out_keys=[ACTION_CHUNK]
    )
    return actor, windows


def test_the_experts_own_chunks_deviate_by_nothing():
    actor, windows = oracle_windows()
    result = deviation(actor, windows, decay=0.01, bins=4)
    assert result.episodes == 3 and result.executed_mean < 1e-6  # rounding of the weighted mean
    torch.testing.assert_close(result.by_progress, torch.zeros(4), atol=1e-6, rtol=0)
    assert torch.equal(result.by_chunk_step, torch.zeros(HORIZON))


def test_an_offset_on_the_arm_is_measured_and_the_gripper_left_out():
    offset = torch.zeros(ACTION_DIM)
    offset[0], offset[1], offset[-1] = 0.3, 0.4, 2.0  # the gripper (last entry) is not counted
    actor, windows = oracle_windows(offset)
    result = deviation(actor, windows, decay=0.01, bins=4)
    assert math.isclose(result.executed_mean, 0.5, rel_tol=1e-5)
    torch.testing.assert_close(result.by_chunk_step, torch.full((HORIZON,), 0.5))
    torch.testing.assert_close(result.by_progress, torch.full((4,), 0.5))


def test_ensembled_actions_weight_the_oldest_prediction_most():
    chunks = torch.stack([torch.full((2, 1), 1.0), torch.full((2, 1), 3.0)])  # [T=2, H=2, A=1]
    actions = ensembled_actions(chunks, decay=1.0)
    w_old, w_new = 1.0, math.exp(-1.0)  # exp(-m * i), i = 0 the oldest prediction
    expected = (w_old * 1.0 + w_new * 3.0) / (w_old + w_new)
    torch.testing.assert_close(actions, torch.tensor([[1.0], [expected]]))
