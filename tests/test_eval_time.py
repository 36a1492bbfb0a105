"""benchmarks/eval_time.py: a run's evaluation time per step, the actor's share and the env's."""

import json
import runpy
import sys
import time
from pathlib import Path

import torch
from tensordict.nn import TensorDictModuleBase

from rcp_modules.policy.presets import preset
from rcp_modules.train.episode_timing import time_episodes
from rcp_modules.train.spec import PolicySpec
from tests.test_trace_episode import STATE, lift_checkpoint

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "eval_time.py"


class SlowActor(TensorDictModuleBase):
    """An actor that takes ``delay`` seconds a call and does nothing."""

    in_keys, out_keys = [], ["action"]

    def __init__(self, delay: float) -> None:
        super().__init__()
        self.delay = delay

    def forward(self, tensordict):
        time.sleep(self.delay)
        return tensordict.set("action", torch.zeros(*tensordict.batch_size, 8))


def test_the_actor_share_counts_the_actors_calls(monkeypatch):
    from rcp_modules.envs import RobosuiteEnv
    from rcp_modules.train.evaluation import EpisodeRunner

    runner = EpisodeRunner(lambda: RobosuiteEnv("Lift", horizon=5), lambda: SlowActor(0.02))
    try:
        timing = time_episodes(runner, [0, 1])
    finally:
        runner.close()
    assert (timing.episodes, timing.steps) == (2, 10)
    assert 10 * 0.02 <= timing.actor_s < timing.wall_s
    ms = timing.per_step_ms()
    assert ms["actor"] >= 20 and ms["total"] == ms["actor"] + ms["env"]
    assert "forward" not in vars(runner.actor)  # the timing wrapper is gone afterwards


def test_the_script_times_each_backend_on_the_same_seeds(tmp_path, monkeypatch, capsys):
    model = preset("small", depth=2, embed_dim=32, num_heads=4, num_blocks=2, encoder_layers=1)
    spec = PolicySpec(model=model.to_dict(), action_dim=8, state=STATE)
    checkpoint = lift_checkpoint(tmp_path, spec)
    out = tmp_path / "out"
    argv = [str(SCRIPT), str(checkpoint), "--episodes", "2", "--out-dir", str(out)]
    monkeypatch.setattr(sys, "argv", [*argv, "--backends", "torch", "onnx", "--threads", "1"])
    runpy.run_path(str(SCRIPT), run_name="__main__")
    record = json.loads((out / "eval_time.json").read_text())
    assert record["seeds"] == [2000000, 2000001]
    for backend in ("torch", "onnx"):
        assert record[backend]["steps"] == 24  # two episodes of the checkpoint's 12 steps
        assert 0 < record[backend]["actor_s"] < record[backend]["wall_s"]
    assert (out / "policy.onnx").is_file()
    table = (out / "eval_time.md").read_text()
    assert "| torch | 24 | 0/2 |" in table and "| onnx | 24 | 0/2 |" in table
