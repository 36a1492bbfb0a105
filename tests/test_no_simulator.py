"""A dataset with no simulator behind it (no env_args): trained, validated per cascade level and
exported, with nothing evaluated and that said plainly."""

import json
import subprocess

import numpy as np
import pytest

from rcp_modules.data.anchors import RECORDED, previous_actions
from rcp_modules.data.robomimic import Episode, RobomimicWriter, read_robomimic
from tests.test_recipe import recipe_command


def robot_episode(n: int, seed: int) -> Episode:
    """A demo of a 5-joint arm we have no simulator for: its own observation names."""
    rng = np.random.default_rng(seed)
    actions = rng.uniform(-1, 1, (n, 6)).astype(np.float32)
    obs = {
        "state": rng.normal(size=(n, 5)).astype(np.float32),
        "tool_force": rng.normal(size=(n, 3)).astype(np.float32),
    }
    return Episode(obs=obs, actions=actions, rewards=np.zeros(n), dones=np.zeros(n, np.int64))


def write_unsimulated(path, episodes=4):
    with RobomimicWriter(path, {}, valid_fraction=0.25) as writer:
        for seed in range(episodes):
            writer.add(robot_episode(30, seed))
    return path


def test_the_anchor_of_recorded_actions_is_the_previous_action(tmp_path):
    path = write_unsimulated(tmp_path / "demos.hdf5", episodes=1)
    (read,) = read_robomimic(path, ["state", "anchor"], action_space_name=RECORDED)
    np.testing.assert_array_equal(read.obs["anchor"][1:], read.actions[:-1])
    np.testing.assert_array_equal(read.obs["anchor"][0], np.zeros(6))
    np.testing.assert_array_equal(previous_actions(np.eye(2)), [[0, 0], [1, 0]])


TINY_DP = ["+model.overrides.down_dims=[16,32]", "+model.overrides.step_embed_dim=16"]


@pytest.mark.parametrize(
    "recipe", ["bc_rcp", "bc_act", pytest.param("bc_diffusion", marks=pytest.mark.slow)]
)  # slow: 45 s of DP's export, on the same path as RCP's
def test_a_dataset_without_env_args_trains_exports_and_says_nothing_was_evaluated(tmp_path, recipe):
    path = write_unsimulated(tmp_path / "demos.hdf5")
    run_dir = tmp_path / "run"
    command = recipe_command(
        tmp_path, run_dir, f"data.path={path}", "train.steps=4", "train.val_every=2",
        "train.warmup_steps=1", *(TINY_DP if recipe == "bc_diffusion" else []), recipe=recipe,
    )  # fmt: skip
    command.remove("env=Lift")
    done = subprocess.run(command, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    assert "NOTHING WAS EVALUATED" in done.stdout and str(path) in done.stdout
    assert "torch threads: " in done.stdout  # chosen before torch loads
    assert "env.name=null" in done.stderr and "env.proprio_keys=['state', 'tool_force']" in (
        done.stderr
    )
    results = json.loads((run_dir / "results.json").read_text())
    assert results["evaluated"] is False and "success_rate" not in results
    assert results["train_steps"] == 4 and results["n_valid_windows"] == 30
    if recipe == "bc_rcp":
        levels = [name for name in results["validation"] if name.startswith("l1_level")]
        assert len(levels) >= 2 and set(levels) == {f"l1_level{i}" for i in range(len(levels))}
        assert "l1_cascade" in results["validation"]
        assert results["onnx"]["max_abs_err"] <= 1e-4 and (run_dir / "policy.onnx").is_file()
    else:
        assert results["onnx"]["max_abs_err"] <= 1e-4 and results["validation"]
    assert all(np.isfinite(v) for v in results["validation"].values())
