"""scripts/trace_episode.py: one episode of a checkpoint, step by step, with the shaped reward."""

import re
import runpy
import sys
from pathlib import Path

import pytest
from omegaconf import OmegaConf

from rcp_modules.baselines.diffusion import diffusion_preset
from rcp_modules.policy.presets import preset
from rcp_modules.train.checkpoint import save_checkpoint
from rcp_modules.train.spec import PolicySpec
from tests.helpers import load_to_onnx_cli

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "trace_episode.py"
STATE = {"robot0_eef_pos": 3, "robot0_gripper_qpos": 2, "object-state": 10}


def lift_checkpoint(directory: Path, spec: PolicySpec) -> Path:
    """A random-weight Lift state policy in the recipe's checkpoint layout, evaluated for 12 steps."""
    config = OmegaConf.to_container(load_to_onnx_cli().recipe_config("Lift", "small", "state"))
    config["env"]["proprio_keys"] = ["robot0_eef_pos", "robot0_gripper_qpos"]
    config["eval"]["horizon"] = 12
    path = directory / "checkpoint.pt"
    policy = spec.build()
    save_checkpoint(path, {"spec": spec.to_dict(), "model": policy.state_dict(), "config": config})
    return path


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory) -> Path:
    model = preset("small", depth=2, embed_dim=32, num_heads=4, num_blocks=2, encoder_layers=1)
    spec = PolicySpec(model=model.to_dict(), action_dim=8, state=STATE)
    return lift_checkpoint(tmp_path_factory.mktemp("rcp"), spec)


def trace(checkpoint: Path, *options: str, monkeypatch, capsys) -> list[str]:
    argv = [str(SCRIPT), str(checkpoint), "--seed", "2000000", "--every", "4", *options]
    monkeypatch.setattr(sys, "argv", argv)
    runpy.run_path(str(SCRIPT), run_name="__main__")
    return capsys.readouterr().out.strip().splitlines()


def test_trace_prints_the_shaped_reward_and_its_maximum(checkpoint, monkeypatch, capsys):
    lines = trace(checkpoint, "--shaped-reward", monkeypatch=monkeypatch, capsys=capsys)
    summary = re.fullmatch(
        r"seed 2000000: failure after 12 steps, shaped reward max ([\d.]+) \(step (\d+)\)", lines[0]
    )
    assert summary, lines[0]
    rewards = [float(re.search(r"reward ([\d.]+)$", line).group(1)) for line in lines[1:]]
    assert [int(line.split()[0]) for line in lines[1:]] == [0, 4, 8]
    # Lift's shaping rewards reaching everywhere, so it is positive; the sparse reward would be 0
    assert 0 < max(rewards) <= float(summary.group(1))
    assert all(
        len(re.search(r"command (.*) reward", line).group(1).split()) == 1 for line in lines[1:]
    )


def test_trace_without_the_flag_prints_no_reward(checkpoint, monkeypatch, capsys):
    lines = trace(checkpoint, monkeypatch=monkeypatch, capsys=capsys)
    assert lines[0] == "seed 2000000: failure after 12 steps"
    assert len(lines) == 4 and not any("reward" in line for line in lines)


def test_trace_runs_a_policy_of_observation_history(tmp_path, monkeypatch, capsys):
    """Diffusion Policy reads two steps of each observation: the trace acts as the evaluation does,
    each key's steps concatenated, oldest first."""
    config = diffusion_preset(
        "small",
        down_dims=(16, 32),
        step_embed_dim=16,
        horizon=8,
        n_action_steps=4,
        sampler="ddim",
        inference_steps=2,
    )
    spec = PolicySpec(config.to_dict(), 8, {k: 2 * n for k, n in STATE.items()}, policy="dp")
    lines = trace(lift_checkpoint(tmp_path, spec), monkeypatch=monkeypatch, capsys=capsys)
    assert lines[0] == "seed 2000000: failure after 12 steps"
    first = re.search(r"robot0_eef_pos \[([^]]*)\]", lines[1]).group(1).split(", ")
    assert len(first) == 6 and first[:3] == first[3:]  # the reset step repeated
