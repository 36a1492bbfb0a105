import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from omegaconf import OmegaConf

from rcp_modules.data.buffer import make_replay_buffer, window_dataset
from rcp_modules.policy.presets import preset
from rcp_modules.train.acting import EvalConfig
from rcp_modules.train.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from rcp_modules.train.outcomes import wilson_interval
from rcp_modules.train.spec import PolicySpec, fit_normalization, load_policy
from rcp_modules.train.trainer import TrainConfig, Trainer
from tests.helpers import episode

ROOT = Path(__file__).resolve().parents[1]
TINY = [
    "+model.overrides.embed_dim=32",
    "+model.overrides.num_blocks=1",
    "+model.overrides.encoder_layers=1",
]
TINY_ACT = [
    "+model.overrides.hidden_dim=32",
    "+model.overrides.encoder_layers=1",
    "+model.overrides.decoder_layers=1",
]
SHORT_RUN = [  # 2 demos, 4 steps with validation and a checkpoint every 2
    "data.n_demos=2",
    "data.valid_fraction=0.5",
    "train.steps=4",
    "train.warmup_steps=1",
    "train.val_every=2",
    "train.ckpt_every=2",
]


def recipe_command(
    tmp_path: Path, run_dir: Path | None, *overrides: str, recipe: str = "bc_rcp"
) -> list[str]:
    """``python recipes/<recipe>.py`` on Lift with a tiny model, demos cached under ``tmp_path``;
    ``run_dir=None`` leaves hydra its time-stamped run directory."""
    script = str(ROOT / "recipes" / f"{recipe}.py")
    common = ["env=Lift", f"data.cache_dir={tmp_path / 'demos'}", "progress=false"]
    if run_dir is not None:
        common.append(f"hydra.run.dir={run_dir}")
    model = {"bc_act": TINY_ACT, "bc_diffusion": []}.get(recipe, TINY)  # dp: the caller's sizes
    return [sys.executable, script, *common, *model, *overrides]


def tiny_run(tmp_path: Path) -> tuple[list[str], Path, dict]:
    """A 6-step Lift run on 3 demos, evaluated on 2 episodes in 2 worker processes, its outputs
    checked: its command, run directory and results."""
    run_dir = tmp_path / "run"
    command = recipe_command(
        tmp_path,
        run_dir,
        "data.n_demos=3",
        "data.valid_fraction=0.34",
        "train.steps=6",
        "train.val_every=3",
        "train.ckpt_every=3",
        "train.log_every=2",
        "eval.episodes=2",
        "eval.workers=2",
    )
    done = subprocess.run(command, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    for name in ("checkpoint.pt", "metrics.csv", "training_curve.png", "results.json"):
        assert (run_dir / name).is_file(), name
    results = json.loads((run_dir / "results.json").read_text())
    for key in (
        "success_rate", "ci95_low", "ci95_high", "n_episodes", "mean_episode_length",
        "train_steps", "train_wall_s", "eval_wall_s", "env", "obs", "model",
    ):  # fmt: skip
        assert key in results, key
    assert results["n_episodes"] == 2 and results["train_steps"] == 6
    assert results["evaluation"]["decay"] == 0.1  # eval.decay=null: 1.6 / H at H = 16
    assert all(seed >= 1_000_000 for seed in results["episodes"]["seeds"])
    assert "success" in done.stdout and str(run_dir) in done.stdout
    header = (run_dir / "metrics.csv").read_text().splitlines()[0].split(",")
    assert {"step", "train/grad_norm", "valid/l1_cascade"} <= set(header)
    payload = load_checkpoint(run_dir / "checkpoint.pt")
    assert payload["step"] == 6 and payload["config"]["env"]["name"] == "Lift"
    assert "rcp_version" in payload and "action_normalizer.mean" in payload["model"]
    return command, run_dir, results


def test_tiny_end_to_end_run_writes_all_outputs(tmp_path):
    tiny_run(tmp_path)


@pytest.mark.slow  # 100 s: a run, then its resumed run evaluated on onnxruntime in 2 workers
def test_a_resumed_run_continues_in_a_new_directory_and_acts_on_onnxruntime(tmp_path):
    command, run_dir, results = tiny_run(tmp_path)
    # resume=PATH continues the run (here to a later final step) into a new run directory.
    resumed_dir = tmp_path / "resumed"
    resume = [a for a in command if not a.startswith(("train.steps=", "hydra.run.dir="))]
    resume += [
        "train.steps=8",
        f"resume={run_dir / 'checkpoint.pt'}",
        f"hydra.run.dir={resumed_dir}",
        "eval.backend=onnx",  # and evaluates through onnxruntime, in the 2 worker processes
        "eval.reward_shaping=true",  # with robosuite's shaped reward
    ]
    done = subprocess.run(resume, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    resumed = json.loads((resumed_dir / "results.json").read_text())
    assert resumed["train_steps"] == 8 and resumed["backend"] == "onnx"
    assert resumed["evaluation"]["reward_shaping"] is True
    assert "reward_shaping" not in results["evaluation"]
    # Lift's shaped reward pays for reaching: a failed episode's maximum is above 0
    maxima = resumed["episodes"]["max_reward"]
    assert len(maxima) == 2 and all(0 < r <= 1 for r in maxima)
    assert resumed["mean_max_reward"] == pytest.approx(sum(maxima) / 2)
    assert "mean max shaped reward" in done.stdout
    assert resumed["episodes"]["seeds"] == results["episodes"]["seeds"]
    assert resumed["onnx"]["max_abs_err"] <= 1e-4
    assert (resumed_dir / "policy.onnx").is_file() and (resumed_dir / "policy.json").is_file()
    steps = [
        int(line.split(",")[0])
        for line in (resumed_dir / "metrics.csv").read_text().splitlines()[1:]
    ]
    assert steps[0] == 2 and steps[-1] == 8  # the stopped run's rows are kept


@pytest.mark.slow  # 57 s: a run and an export
def test_segment_mode_only_acts_and_exports_with_null_parent_latents(tmp_path):
    """``train.segment_ratio=1.0 eval.parent_latents=false``: the exported graph's cascade gives
    every level the null latent, its parity holds, and the record says how the run acted; ACT
    refuses the option before it trains."""
    run_dir = tmp_path / "null"
    command = recipe_command(
        tmp_path,
        run_dir,
        *SHORT_RUN,
        "train.segment_ratio=1.0",
        "eval.parent_latents=false",
        "eval.backend=onnx",
        "eval.episodes=1",
    )
    done = subprocess.run(command, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    assert "aggregator gets no gradient" not in done.stderr
    results = json.loads((run_dir / "results.json").read_text())
    assert results["evaluation"]["parent_latents"] is False
    assert results["onnx"]["max_abs_err"] <= 1e-4
    assert json.loads((run_dir / "policy.json").read_text())["parent_latents"] is False
    act = recipe_command(tmp_path, tmp_path / "act", "eval.parent_latents=false", recipe="bc_act")
    done = subprocess.run(act, capture_output=True, text=True, timeout=600)
    assert done.returncode != 0
    assert "eval.parent_latents=false is an option of RCP policies, not 'act'" in done.stderr
    assert not (tmp_path / "act" / "checkpoint.pt").exists()


@pytest.mark.slow  # 49 s: a run with an int8 export
def test_onnx_int8_evaluation(tmp_path):
    """eval.quantize=int8: the run writes both graphs and acts with the int8 one."""
    run_dir = tmp_path / "run"
    overrides = [*SHORT_RUN, "eval.episodes=1", "eval.backend=onnx", "eval.quantize=int8"]
    done = subprocess.run(
        recipe_command(tmp_path, run_dir, *overrides), capture_output=True, text=True, timeout=600
    )
    assert done.returncode == 0, done.stderr[-3000:]
    results = json.loads((run_dir / "results.json").read_text())
    assert results["quantize"] == "int8" and results["onnx"]["quantization"] == "int8"
    assert results["onnx"]["model"] == str(run_dir / "policy_int8.onnx")
    assert results["onnx"]["fp32_max_abs_err"] <= 1e-4 < results["onnx"]["max_abs_err"]
    assert results["onnx"]["onnxruntime_fp32_ms"] > 0
    for name in ("policy.onnx", "policy.json", "policy_int8.onnx", "policy_int8.json"):
        assert (run_dir / name).is_file(), name
    assert "backend=onnx+int8" in done.stdout


@pytest.mark.slow  # 2 minutes; camera training steps: test_images.py; camera evaluation with videos in workers: test_execution.py
def test_rgb_run_saves_evaluation_videos(tmp_path):
    run_dir = tmp_path / "run"
    command = recipe_command(
        tmp_path,
        run_dir,
        "obs=rgb",
        "obs.image_size=32",
        "obs.crop=28",
        "data.n_demos=2",
        "data.valid_fraction=0.0",
        "train.steps=2",
        "train.warmup_steps=1",
        "eval.episodes=2",
        "eval.horizon=6",
        "eval.video=true",
        "eval.video_episodes=1",
    )
    done = subprocess.run(command, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    assert [p.name for p in (run_dir / "videos").iterdir()] == ["episode_1000000.mp4"]
    results = json.loads((run_dir / "results.json").read_text())
    assert results["obs"] == "rgb" and results["episodes"]["length"] == [6, 6]


def tiny_trainer(tmp_path, steps, name="ckpt.pt", **train):
    episodes = [episode(12, image=False, seed=i) for i in range(3)]
    for ep in episodes:
        ep.obs["anchor"] = ep.actions.copy()
    data = window_dataset(episodes, horizon=16)
    config = preset("small", embed_dim=32, num_heads=4, num_blocks=1, encoder_layers=1)
    spec = PolicySpec.from_data(config, data, ["robot0_joint_pos", "object-state"], [])
    train_cfg = TrainConfig(
        steps=steps, batch_size=8, warmup_steps=2, val_every=100, ckpt_every=3, log_every=1, **train
    )
    trainer = Trainer(spec, train_cfg, make_replay_buffer(data, 8), None, tmp_path / name)
    fit_normalization(trainer.policy, data)
    return trainer


def test_a_non_finite_loss_stops_training_naming_the_step(tmp_path):
    from tensordict import TensorDict

    trainer = tiny_trainer(tmp_path, steps=5, name="nan.pt")
    loss = trainer.loss

    def poisoned(td, mode=None):
        return TensorDict({"loss_segment": loss(td)["loss_segment"] * float("nan")})

    trainer.loss = poisoned
    with pytest.raises(FloatingPointError, match="training loss is nan at step 1"):
        trainer.fit(progress=False)


def test_resume_restores_model_optimizer_scheduler_and_step(tmp_path):
    torch.manual_seed(0)
    straight = tiny_trainer(tmp_path, steps=10, name="straight.pt")
    straight.fit(progress=False)

    torch.manual_seed(0)
    stopped = tiny_trainer(tmp_path, steps=10, name="stopped.pt")
    stopped.config.steps = 6  # the run is stopped after step 6 (its last checkpoint)
    stopped.fit(progress=False)
    torch.manual_seed(123)  # a new process: other RNG state, other initial weights
    resumed = tiny_trainer(tmp_path, steps=10, name="stopped.pt")
    resumed.restore(tmp_path / "stopped.pt")
    assert resumed.step == 6
    assert resumed.scheduler.last_epoch == 6
    assert resumed.optimizer.state_dict()["state"][0]["step"] == 6
    resumed.fit(progress=False)
    assert resumed.step == 10
    for (name, a), b in zip(
        straight.policy.state_dict().items(), resumed.policy.state_dict().values(), strict=True
    ):
        torch.testing.assert_close(a, b, msg=f"{name} differs after resume")


def test_the_moving_average_follows_the_optimiser_weights_and_is_what_acts(tmp_path):
    torch.manual_seed(0)
    trainer = tiny_trainer(tmp_path, steps=4, name="ema.pt", ema_decay=0.9)
    expected = None
    for _ in range(4):
        trainer.train_step()
        weights = {k: v.clone() for k, v in trainer.policy.state_dict().items()}
        expected = (
            weights
            if expected is None
            else {k: 0.9 * expected[k] + 0.1 * weights[k] for k in weights}
        )
    acting = trainer.acting_policy.state_dict()
    assert trainer.acting_policy is not trainer.policy
    for name, value in expected.items():
        torch.testing.assert_close(acting[name], value, msg=f"{name} is not the average")
    changed = [k for k, v in weights.items() if not torch.equal(v, acting[k])]
    assert changed, "the average equals the last weights"
    trainer.save()
    policy, payload = load_policy(tmp_path / "ema.pt")
    for name, value in policy.state_dict().items():
        torch.testing.assert_close(
            value, acting[name], msg=f"{name}: load_policy is not the average"
        )
    assert payload["ema_updates"] == 4 and "train_model" in payload


def test_the_warmed_up_average_starts_short_as_chi_et_al(tmp_path):
    """``train.ema_power``: update n moves the average 1 - d of the way, d = min(decay, 1 - n**-p)."""
    torch.manual_seed(0)
    trainer = tiny_trainer(tmp_path, steps=3, name="warm.pt", ema_decay=0.99, ema_power=0.75)
    expected = None
    for n in range(3):
        trainer.train_step()
        weights = {k: v.clone() for k, v in trainer.policy.state_dict().items()}
        d = min(0.99, 1 - n**-0.75) if n else 0.0  # the first update copies; then 0, 0.41
        expected = weights if expected is None else {
            k: d * expected[k] + (1 - d) * weights[k] for k in weights
        }  # fmt: skip
    for name, value in trainer.acting_policy.state_dict().items():
        torch.testing.assert_close(value, expected[name], msg=f"{name} is not the warmed average")
    with pytest.raises(
        ValueError, match=r"train.ema_power=0.75: must be > 0, with train.ema_decay"
    ):
        TrainConfig(ema_power=0.75)


def test_resume_continues_the_moving_average(tmp_path):
    torch.manual_seed(0)
    straight = tiny_trainer(tmp_path, steps=10, name="straight.pt", ema_decay=0.8)
    straight.fit(progress=False)
    torch.manual_seed(0)
    stopped = tiny_trainer(tmp_path, steps=10, name="stopped.pt", ema_decay=0.8)
    stopped.config.steps = 6
    stopped.fit(progress=False)
    torch.manual_seed(123)
    resumed = tiny_trainer(tmp_path, steps=10, name="stopped.pt", ema_decay=0.8)
    resumed.restore(tmp_path / "stopped.pt")
    resumed.fit(progress=False)
    for which in ("policy", "acting_policy"):
        a, b = getattr(straight, which).state_dict(), getattr(resumed, which).state_dict()
        for name in a:
            torch.testing.assert_close(a[name], b[name], msg=f"{which}.{name} differs")
    without = tiny_trainer(tmp_path, steps=10, name="stopped.pt")
    with pytest.raises(ValueError, match=r"train.ema_decay set, this run has None"):
        without.restore(tmp_path / "stopped.pt")
    with pytest.raises(ValueError, match=r"train.ema_decay must be in \(0, 1\)"):
        TrainConfig(ema_decay=1.0)


def test_truncated_foreign_and_pickled_checkpoints(tmp_path):
    path = save_checkpoint(tmp_path / "ok.pt", {"model": {"w": torch.ones(1000)}, "step": 3})
    assert load_checkpoint(path)["step"] == 3
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    with pytest.raises(CheckpointError, match=r"truncated.pt: not a readable checkpoint"):
        load_checkpoint(truncated)
    torch.save({"w": torch.ones(2)}, tmp_path / "foreign.pt")
    with pytest.raises(CheckpointError, match="not an rcp checkpoint"):
        load_checkpoint(tmp_path / "foreign.pt")
    torch.save(
        {"format": "rcp-checkpoint", "payload": np.random.default_rng(0)}, tmp_path / "pickled.pt"
    )
    with pytest.raises(CheckpointError, match="not a readable checkpoint"):
        load_checkpoint(tmp_path / "pickled.pt")  # weights_only refuses arbitrary objects
    with pytest.raises(CheckpointError, match="no such checkpoint"):
        load_checkpoint(tmp_path / "missing.pt")


def test_checkpoint_write_is_atomic(tmp_path, monkeypatch):
    path = save_checkpoint(tmp_path / "c.pt", {"step": 1})

    def crash(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(torch, "save", crash)
    with pytest.raises(OSError, match="disk full"):
        save_checkpoint(path, {"step": 2})
    monkeypatch.undo()
    assert load_checkpoint(path)["step"] == 1
    assert [p.name for p in tmp_path.iterdir()] == ["c.pt"]


def test_a_process_killed_while_writing_never_publishes_a_partial_checkpoint(tmp_path):
    import time

    path = tmp_path / "c.pt"
    writer = (
        "import sys, torch\n"
        "from rcp_modules.train.checkpoint import save_checkpoint\n"
        "big = torch.randn(8_000_000)\n"
        "for i in range(10_000):\n"
        "    save_checkpoint(sys.argv[1], {'step': i, 'weights': big})\n"
        "    print(i, flush=True)\n"
    )
    process = subprocess.Popen(
        [sys.executable, "-c", writer, str(path)], stdout=subprocess.PIPE, text=True
    )
    try:
        assert process.stdout.readline().strip() == "0"  # one complete checkpoint published
        time.sleep(0.7)  # then die somewhere in a later write
    finally:
        process.kill()
        process.wait()
    payload = load_checkpoint(path)  # complete and loadable, whatever the kill interrupted
    assert payload["step"] >= 0 and payload["weights"].shape == (8_000_000,)


def test_wilson_interval_hand_values():
    low, high = wilson_interval(45, 50)
    assert low == pytest.approx(0.7864, abs=1e-3) and high == pytest.approx(0.9565, abs=1e-3)
    assert wilson_interval(0, 10)[0] == 0.0 and wilson_interval(10, 10)[1] == 1.0


@pytest.mark.parametrize("n", [10, 50, 100, 150, 1000])
def test_wilson_interval_holds_the_rate_at_both_ends(n):
    assert wilson_interval(n, n)[1] == 1.0  # 100/100 rounds to 0.9999999999999999 unclamped
    assert wilson_interval(0, n)[0] == 0.0
    for successes in range(0, n + 1, max(1, n // 10)):
        low, high = wilson_interval(successes, n)
        assert low <= successes / n <= high


@pytest.mark.parametrize(
    ("make", "match"),
    [
        (lambda: TrainConfig(lr=-1e-4), "train.lr must be positive"),
        (lambda: TrainConfig(steps=0), "train.steps"),
        (lambda: TrainConfig(device="gpu0"), "train.device: .*gpu0"),
        (
            lambda: EvalConfig(episodes=2, workers=3),
            r"eval.workers must be in \[1, eval.episodes=2\]",
        ),
        (lambda: EvalConfig(execution="chunky"), "eval.execution"),
        (
            lambda: EvalConfig(backend="tensorrt"),
            r"eval.backend must be one of \(.torch., .onnx.\)",
        ),
        (
            lambda: EvalConfig(backend="onnx", quantize="int4"),
            r"eval.quantize must be null or one of \(.int8., .int8_channel.\)",
        ),
        (lambda: EvalConfig(quantize="int8"), "eval.quantize=int8 needs eval.backend=onnx"),
    ],
)
def test_out_of_range_config(make, match):
    with pytest.raises(ValueError, match=match):
        make()


@pytest.mark.parametrize("backend", ["csv", "wandb"])
def test_metrics_log_backends_work_offline(tmp_path, monkeypatch, backend):
    from rcp_modules.train.metrics import MetricsLog

    monkeypatch.setenv("WANDB_SILENT", "true")
    metrics = MetricsLog(tmp_path, backend, project="rcp-test", mode="offline")
    metrics("train/loss", 0.5, 10)
    metrics("valid/l1", 0.25, 10)
    metrics("train/loss", 0.4, 20)
    metrics.write()
    metrics.close()
    lines = (tmp_path / "metrics.csv").read_text().splitlines()
    assert lines == ["step,train/loss,valid/l1", "10,0.5,0.25", "20,0.4,"]
    if backend == "wandb":
        assert list((tmp_path / "wandb").glob("offline-run-*")), "no offline wandb run was written"
    else:
        assert (tmp_path / "logs" / "rcp" / "scalars" / "train" / "loss.csv").is_file()
    again = MetricsLog(tmp_path / "resumed", "csv")
    again.load(tmp_path / "metrics.csv")
    assert again.rows[20] == {"train/loss": 0.4}


def test_a_dying_evaluation_worker_fails_the_run_with_a_clear_message():
    import multiprocessing as mp
    import os
    import signal
    import threading
    import time

    from rcp_modules.train.evaluation import evaluate_policy

    model = preset("small", embed_dim=32, num_heads=4, num_blocks=1, encoder_layers=1)
    spec = PolicySpec(model=model.to_dict(), action_dim=8, state={"object-state": 10})
    env_kwargs = {"task": "Lift", "horizon": 300}
    outcome = {}

    def evaluate():
        try:
            evaluate_policy(
                spec.to_dict(),
                spec.build().state_dict(),
                env_kwargs,
                EvalConfig(episodes=4, workers=2),
                progress=False,
            )
        except Exception as error:  # the test inspects it below
            outcome["error"] = error

    thread = threading.Thread(target=evaluate)
    thread.start()
    deadline = time.monotonic() + 120
    while len(mp.active_children()) < 2 and time.monotonic() < deadline:
        time.sleep(0.2)
    time.sleep(5)  # let the workers start their episodes
    os.kill(mp.active_children()[0].pid, signal.SIGKILL)
    thread.join(timeout=120)
    assert not thread.is_alive(), "evaluation hung after a worker died"
    assert isinstance(outcome.get("error"), RuntimeError), outcome
    assert "an evaluation worker process died" in str(outcome["error"])
    assert "eval.workers=1" in str(outcome["error"])


@pytest.mark.slow  # 53 s: three runs
def test_a_run_killed_mid_training_resumes_to_the_same_final_step(tmp_path):
    import time

    run_dir = tmp_path / "run"
    settings = [
        "data.n_demos=3",
        "data.valid_fraction=0.34",
        "train.steps=600",
        "train.ckpt_every=20",
        "train.val_every=1000",
        "train.log_every=20",
        "eval.episodes=1",
        "eval.horizon=10",
    ]
    process = subprocess.Popen(
        recipe_command(tmp_path, run_dir, *settings),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    checkpoint = run_dir / "checkpoint.pt"
    deadline = time.monotonic() + 300
    step = 0
    try:
        while step < 40 and time.monotonic() < deadline and process.poll() is None:
            time.sleep(0.2)
            if checkpoint.is_file():
                step = load_checkpoint(checkpoint)["step"]  # never a partial file: atomic writes
    finally:
        process.kill()  # SIGKILL: no handler, no clean-up
        process.wait()
    assert 40 <= step < 600, f"the run was not caught mid-training (step {step})"
    killed_at = load_checkpoint(checkpoint)["step"]
    assert killed_at % 20 == 0 and not (run_dir / "results.json").exists()

    resumed_dir = tmp_path / "resumed"
    command = recipe_command(tmp_path, resumed_dir, *settings, f"resume={checkpoint}")
    done = subprocess.run(command, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    assert json.loads((resumed_dir / "results.json").read_text())["train_steps"] == 600
    steps = [
        int(line.split(",")[0])
        for line in (resumed_dir / "metrics.csv").read_text().splitlines()[1:]
    ]
    assert steps[0] == 20 and steps[-1] == 600  # the metrics cover the whole run


def test_camera_runs_collect_and_evaluate_with_workers_by_default():
    from hydra import compose, initialize_config_dir

    from rcp_modules.train.run_config import workers

    with initialize_config_dir(str(ROOT / "recipes" / "config"), version_base=None):
        state, rgb = compose("bc_rcp"), compose("bc_rcp", ["obs=rgb"])
    assert workers(state, state.data.workers) == 1
    assert workers(rgb, rgb.data.workers) == 2 and workers(rgb, None, at_most=1) == 1
    assert workers(rgb, 3) == 3  # what the user sets wins


def test_an_observation_set_brings_its_schedule_and_the_command_line_wins():
    from hydra import compose, initialize_config_dir

    rgb_schedule = OmegaConf.load(ROOT / "recipes" / "config" / "train" / "rgb.yaml")
    with initialize_config_dir(str(ROOT / "recipes" / "config"), version_base=None):
        state, act = compose("bc_rcp"), compose("bc_act")
        rgb, one_camera = compose("bc_rcp", ["obs=rgb"]), compose("bc_rcp", ["obs=rgb_agentview"])
        chosen = compose("bc_rcp", ["obs=rgb", "train.steps=7"])
        paper = compose("bc_rcp", ["obs=rgb224"])  # no train/rgb224.yaml: state's schedule
    assert state.train.steps == act.train.steps == paper.train.steps != rgb_schedule.steps
    assert rgb.train.steps == one_camera.train.steps == rgb_schedule.steps
    assert rgb.train.warmup_steps == rgb_schedule.warmup_steps
    assert rgb.train.lr == state.train.lr  # the rest of train.* is bc_rcp.yaml's
    assert chosen.train.steps == 7


def test_a_task_brings_its_own_camera_schedule_and_the_command_line_wins():
    from hydra import compose, initialize_config_dir

    config = ROOT / "recipes" / "config"
    rgb_schedule = OmegaConf.load(config / "train" / "rgb.yaml")
    can_schedule = OmegaConf.load(config / "train" / "rgb" / "PickPlaceCan.yaml")
    with initialize_config_dir(str(config), version_base=None):
        can = compose("bc_rcp", ["env=PickPlaceCan", "obs=rgb"])
        can_one_camera = compose("bc_rcp", ["env=PickPlaceCan", "obs=rgb_agentview"])
        can_state = compose("bc_rcp", ["env=PickPlaceCan"])
        lift = compose("bc_rcp", ["env=Lift", "obs=rgb"])
        chosen = compose("bc_rcp", ["env=PickPlaceCan", "obs=rgb", "train.steps=7"])
    assert can.train.steps == can_one_camera.train.steps == can_schedule.steps != rgb_schedule.steps
    assert can.train.warmup_steps == can_schedule.warmup_steps
    assert lift.train.steps == rgb_schedule.steps
    assert can_state.train.steps != can_schedule.steps
    assert chosen.train.steps == 7 and chosen.train.warmup_steps == can_schedule.warmup_steps


def test_a_task_brings_its_own_state_schedule_for_both_policies():
    from hydra import compose, initialize_config_dir

    config = ROOT / "recipes" / "config"
    square_schedule = OmegaConf.load(config / "train" / "state" / "Square.yaml")
    rgb_schedule = OmegaConf.load(config / "train" / "rgb.yaml")
    with initialize_config_dir(str(config), version_base=None):
        square, square_act = compose("bc_rcp", ["env=Square"]), compose("bc_act", ["env=Square"])
        lift, lift_act = compose("bc_rcp", ["env=Lift"]), compose("bc_act", ["env=Lift"])
        square_rgb = compose("bc_rcp", ["env=Square", "obs=rgb"])
        chosen = compose("bc_act", ["env=Square", "train.steps=7"])
    assert square.train.steps == square_act.train.steps == square_schedule.steps
    assert (
        square.train.warmup_steps == square_act.train.warmup_steps == square_schedule.warmup_steps
    )
    assert lift.train.steps == lift_act.train.steps != square_schedule.steps
    assert square.train.lr == lift.train.lr  # the rest of train.* is bc_rcp.yaml's
    assert square_rgb.train.steps == rgb_schedule.steps  # cameras keep their own schedule
    assert chosen.train.steps == 7


def test_runs_that_need_the_same_demos_collect_them_once(tmp_path, monkeypatch):
    import threading
    import time

    from hydra import compose, initialize_config_dir

    from rcp_modules.train import recipe

    calls = []

    def slow_collect(config):
        calls.append(config.out)
        time.sleep(0.5)
        Path(config.out).write_bytes(b"demos")

    monkeypatch.setattr(recipe, "collect", slow_collect)
    with initialize_config_dir(str(ROOT / "recipes" / "config"), version_base=None):
        cfg = compose("bc_rcp", [f"data.cache_dir={tmp_path}"])
    paths = []
    runs = [
        threading.Thread(target=lambda: paths.append(recipe.ensure_demos(cfg, False)))
        for _ in range(3)
    ]
    for run in runs:
        run.start()
    for run in runs:
        run.join()
    assert len(calls) == 1 and len(set(paths)) == 1 and paths[0].read_bytes() == b"demos"


def test_a_task_sets_rcp_defaults_that_model_overrides_replace():
    from hydra import compose, initialize_config_dir

    from rcp_modules.train.run_config import model_config

    with initialize_config_dir(str(ROOT / "recipes" / "config"), version_base=None):
        two_arm = compose("bc_rcp", ["env=TwoArmLift"])
        turned_off = compose("bc_rcp", ["env=TwoArmLift", "+model.overrides.start_residual=false"])
        lift = compose("bc_rcp", ["env=Lift"])
        act = compose("bc_act", ["env=TwoArmLift"])
    arms = (0, 1, 2, 3, 4, 5, 6, 8, 9, 10, 11, 12, 13, 14)  # each gripper (7, 15) left absolute
    assert model_config(two_arm).start_residual and model_config(two_arm).residual_dims == arms
    assert not model_config(turned_off).start_residual
    assert not model_config(lift).start_residual and model_config(lift).residual_dims is None
    assert not hasattr(model_config(act), "start_residual")


def test_the_camera_trunk_and_tokens_come_from_the_obs_group():
    from hydra import compose, initialize_config_dir

    from rcp_modules.policy.presets import camera_settings
    from rcp_modules.train.run_config import model_config

    with initialize_config_dir(str(ROOT / "recipes" / "config"), version_base=None):
        state = compose("bc_rcp", ["++obs.trunk=conv"])
        rgb = compose("bc_rcp", ["obs=rgb"])
        paper = compose("bc_rcp", ["obs=rgb224"])
        chosen = compose("bc_rcp", ["obs=rgb", "+model.overrides.camera_trunk=resnet18"])
        map_tokens = compose("bc_rcp", ["obs=rgb", "obs.keypoints=null"])
    assert (
        model_config(state).camera_trunk == "resnet18"
    )  # no camera: the field stays at its default
    assert model_config(rgb).camera_trunk == "conv" and model_config(rgb).image_crop == 76
    assert model_config(rgb).camera_keypoints == 32 and model_config(state).camera_keypoints is None
    assert model_config(map_tokens).camera_keypoints is None
    assert model_config(paper).camera_trunk == "resnet18"  # the paper's resolution and trunk
    assert model_config(paper).camera_keypoints is None
    assert model_config(chosen).camera_trunk == "resnet18"
    # what benchmarks/latency.py builds for an obs group: the recipe's own camera settings
    assert camera_settings(rgb.obs) == {
        "image_crop": 76,
        "camera_trunk": "conv",
        "camera_keypoints": 32,
    }
    assert camera_settings(state.obs) == {}


@pytest.mark.slow  # 2 x 21 s
@pytest.mark.parametrize("recipe", ["bc_rcp", "bc_act"])
def test_two_arm_lift_trains_and_evaluates_with_both_recipes(tmp_path, recipe):
    run_dir = tmp_path / "run"
    command = recipe_command(
        tmp_path, run_dir, *SHORT_RUN, "eval.episodes=1", "eval.horizon=5", recipe=recipe
    )
    command[command.index("env=Lift")] = "env=TwoArmLift"
    done = subprocess.run(command, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    results = json.loads((run_dir / "results.json").read_text())
    assert results["env"] == "TwoArmLift" and results["episodes"]["length"] == [5]
    spec = load_checkpoint(run_dir / "checkpoint.pt")["spec"]
    assert spec["action_dim"] == 16 and "robot1_eef_pos" in spec["state"]
