"""The GPU check's CPU dry run: windows prepared from a demo file, then the check without the
packages the GPU machine lacks (robosuite, hydra, ...), its record complete."""

import json
import subprocess
import sys

import numpy as np

from rcp_modules.data.collect import CollectConfig, env_args
from rcp_modules.data.robomimic import Episode, RobomimicWriter
from tests.test_recipe import ROOT

ABSENT = ("robosuite", "mujoco", "gymnasium", "hydra", "omegaconf", "lerobot")
"""Packages the GPU machine's image lacks (onnxruntime, h5py and matplotlib it has)."""
WITHOUT = f"""
import runpy, sys
for name in {ABSENT!r}:
    sys.modules[name] = None  # import raises ImportError; importlib.util.find_spec gives None
sys.argv = sys.argv[1:]
runpy.run_path(sys.argv[0], run_name="__main__")
"""


LIFT_OBS = {
    "robot0_eef_pos": 3, "robot0_eef_quat": 4, "robot0_gripper_qpos": 2, "robot0_joint_pos": 7,
    "robot0_joint_vel": 7, "object": 10,
}  # fmt: skip


def lift_episode(n: int, seed: int) -> Episode:
    """Random observations under the recipe's Lift keys; actions that follow a smooth path."""
    rng = np.random.default_rng(seed)
    obs = {k: rng.normal(size=(n, d)).astype(np.float32) for k, d in LIFT_OBS.items()}
    t = np.linspace(0, 1, n)[:, None]
    actions = np.sin(2 * np.pi * t + np.arange(8)).astype(np.float32)
    return Episode(obs=obs, actions=actions, rewards=np.zeros(n), dones=np.zeros(n, np.int64))


def test_the_dry_run_trains_checks_parity_and_times_every_model_without_the_simulator(tmp_path):
    demos = tmp_path / "lift.hdf5"
    with RobomimicWriter(demos, env_args(CollectConfig(env="Lift")), valid_fraction=0.25) as writer:
        for seed in range(4):
            writer.add(lift_episode(30, seed))
    prepared = subprocess.run(
        [sys.executable, str(ROOT / "scripts" / "prepare_gpu_check.py"), "--demos", str(demos),
         "--out", str(tmp_path / "prep"), "--no-wheels", "--cache-dir", str(tmp_path / "cache")],
        capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert prepared.returncode == 0, prepared.stderr[-3000:]
    windows = tmp_path / "prep" / "lift_windows.pt"
    assert windows.is_file() and "lift_windows.pt" in prepared.stdout

    out = tmp_path / "check"
    done = subprocess.run(
        [sys.executable, "-c", WITHOUT, str(ROOT / "benchmarks" / "gpu_check.py"),
         "--device", "cpu", "--quick", "--windows", str(windows), "--out", str(out),
         "--steps", "30"],
        capture_output=True, text=True, timeout=600, cwd=tmp_path,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr[-3000:]
    record = json.loads((out / "gpu_check.json").read_text())
    assert record["finished"] == "latency" and record["device"] == "cpu"
    train = record["train"]
    assert train["steps"] == 30 and train["windows"]["train"] == 90
    assert train["loss_fell"] and train["loss_last"] < train["loss_first"]
    assert record["parity"]["passed"] and record["parity"]["max_abs_err"] <= 1e-4
    rows = {(r["model"], r["mode"], r["H"]) for r in record["latency"]["rows"]}
    models = ["RCP small", "ACT small", "DP-100 small", "DP-10 small"]
    assert rows == {(m, "eager", 4) for m in models}  # no CUDA graphs on a CPU
    speedups = {(s["over"], s["H"]): s["speedup"] for s in record["latency"]["speedups"]}
    assert set(speedups) == {(m, 4) for m in models[1:]} and all(v > 0 for v in speedups.values())
    assert "speed-up goals held" in done.stdout
