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


def test_runs_of_one_cell_name_from_two_grids_keep_apart_in_table_and_figure(tmp_path):
    """Two grids' ``TwoArmLift_rcp_seed0`` (e.g. a default and a tuning row) are told apart by
    their grid's name, in the rows and in the figure's legend; unique names stay short."""
    import importlib.util
    from pathlib import Path

    script = Path(__file__).resolve().parents[1] / "benchmarks" / "deviation.py"
    spec = importlib.util.spec_from_file_location("deviation_script", script)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    paths = [
        Path("outputs/default/TwoArmLift_rcp_seed0/checkpoint.pt"),
        Path("outputs/residual/TwoArmLift_rcp_seed0/checkpoint.pt"),
        Path("outputs/success/Square_act_seed0/checkpoint.pt"),
    ]
    names = module.run_names(paths)
    assert names == [
        "default/TwoArmLift_rcp_seed0",
        "residual/TwoArmLift_rcp_seed0",
        "Square_act_seed0",
    ]
    rows = [
        {"run": name, "task": task, "policy": policy, "seed": 0,
         "by_progress": [0.1, 0.2], "by_chunk_step": [0.1] * 16}
        for name, task, policy in zip(
            names, ["TwoArmLift", "TwoArmLift", "Square"], ["rcp", "rcp", "act"], strict=True
        )
    ]  # fmt: skip
    labels = [style["label"] for style in module.series_styles(rows)]
    module.save_figure(rows, tmp_path / "deviation.png")
    assert (tmp_path / "deviation.png").stat().st_size > 0
    legend = {label for label in labels if label}
    assert legend == {
        "RCP, H=16, TwoArmLift (0), default",
        "RCP, H=16, TwoArmLift (0), residual",
        "ACT, H=16, Square (0)",
    }
