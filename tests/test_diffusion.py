"""Diffusion Policy's parts: the noise schedule, both samplers, the conditional U-Net, the policy's
chunk and its epsilon objective."""

import math

import pytest
import torch
from tensordict import TensorDict
from torch import nn

from rcp_modules.baselines.diffusion import (
    DiffusionChunkActor,
    DiffusionConfig,
    DiffusionLoss,
    DiffusionPolicy,
    diffusion_preset,
)
from rcp_modules.baselines.diffusion_schedule import NoiseSchedule, ddim_timesteps, schedule_betas
from rcp_modules.baselines.diffusion_unet import ConditionalUnet1D
from rcp_modules.keys import ACTION, ACTION_CHUNK, ACTION_IS_PAD, OBSERVATION, observation_key
from rcp_modules.policy.normalize import compute_stats

STATE = observation_key("state")
TINY = {"down_dims": (16, 32), "step_embed_dim": 16, "horizon": 8, "n_action_steps": 4}


def test_the_cosine_schedule_is_nichol_and_dhariwals_alpha_bar():
    betas = schedule_betas(100)
    alpha_bar = [
        math.cos((t + 0.008) / 1.008 * math.pi / 2) ** 2 for t in torch.linspace(0, 1, 101)
    ]
    schedule = NoiseSchedule(betas)
    expected = torch.tensor([a / alpha_bar[0] for a in alpha_bar[1:]])
    torch.testing.assert_close(schedule.alphas_cumprod[:-1], expected[:-1], atol=1e-5, rtol=1e-4)
    assert betas.max() <= 0.999 and (schedule.alphas_cumprod.diff() < 0).all()
    torch.testing.assert_close(schedule_betas(5, "linear"), torch.linspace(1e-4, 0.02, 5))
    with pytest.raises(ValueError, match="beta schedule must be one of"):
        schedule_betas(10, "sigmoid")


def test_ddim_takes_leading_timesteps_and_ddpm_every_one():
    assert ddim_timesteps(100, 10) == [90, 80, 70, 60, 50, 40, 30, 20, 10, 0]
    schedule = NoiseSchedule(schedule_betas(20))
    assert schedule.timesteps("ddpm") == list(range(19, -1, -1))
    with pytest.raises(ValueError, match="DDPM takes every one of the 20 timesteps, not 5"):
        schedule.timesteps("ddpm", 5)


class OracleNoise(nn.Module):
    """The noise that turns the known clean chunk into ``x_t``: a perfect score network."""

    def __init__(self, schedule: NoiseSchedule, clean: torch.Tensor) -> None:
        super().__init__()
        self.schedule, self.clean = schedule, clean

    def forward(self, x, steps, cond):
        alpha_bar = self.schedule.alphas_cumprod[steps].view(-1, 1, 1)
        return (x - alpha_bar.sqrt() * self.clean) / (1 - alpha_bar).sqrt()


@pytest.mark.parametrize(("sampler", "steps"), [("ddpm", None), ("ddim", 10), ("ddim", 100)])
def test_both_samplers_recover_the_clean_chunk_from_a_perfect_noise_prediction(sampler, steps):
    policy = DiffusionPolicy(diffusion_preset("small", **TINY), 3, {STATE: 4})
    clean = torch.rand(5, 8, 3) * 2 - 1  # [B, H, A] inside the clipping range
    policy.unet = OracleNoise(policy.schedule, clean)
    sampled = policy.sample(torch.zeros(5, 4), torch.randn(5, 8, 3), sampler, steps)
    torch.testing.assert_close(sampled, clean, atol=1e-4, rtol=0)


def test_the_reverse_steps_are_the_textbook_updates():
    """DDPM's posterior mean and "fixed small" variance around the clipped clean sample
    (Ho et al. eq. 7), and DDIM with eta = 0 (Song et al. eq. 12), as diffusers computes them."""
    schedule = NoiseSchedule(schedule_betas(20))
    a = schedule.alphas_cumprod.double()
    x, eps, z = (torch.randn(2, 8, 3, generator=torch.Generator().manual_seed(i)) for i in range(3))
    for t in (19, 7, 0):
        x0 = schedule.clean_sample(x, eps, t).double()
        prev = a[t - 1] if t else torch.tensor(1.0, dtype=torch.float64)
        beta = 1 - a[t] / prev
        mean = (prev.sqrt() * beta * x0 + (1 - beta).sqrt() * (1 - prev) * x) / (1 - a[t])
        sigma = ((1 - prev) / (1 - a[t]) * beta).sqrt() if t else 0.0
        expected = (mean + sigma * z).float()
        torch.testing.assert_close(schedule.ddpm_step(x, eps, t, z), expected)
        ddim = (prev.sqrt() * x0 + (1 - prev).sqrt() * eps).float()
        torch.testing.assert_close(schedule.ddim_step(x, eps, t, t - 1), ddim)


def test_the_forward_process_and_the_clipped_clean_sample_invert_each_other():
    schedule = NoiseSchedule(schedule_betas(100))
    clean, noise = torch.rand(4, 8, 2) * 2 - 1, torch.randn(4, 8, 2)
    steps = torch.tensor([0, 10, 50, 99])
    noisy = schedule.add_noise(clean, noise, steps)
    for i, t in enumerate(steps.tolist()):
        # at t = 99 alpha_bar is 2.4e-7: float32 rounding of x_t grows by 1 / sqrt(alpha_bar)
        torch.testing.assert_close(
            schedule.clean_sample(noisy[i], noise[i], t), clean[i], atol=1e-3, rtol=0
        )
    wild = schedule.clean_sample(noisy[3], -10 * noise[3], 99)
    assert wild.abs().max() <= 1.0  # clipped to [-1, 1]


def test_the_unet_keeps_the_chunk_and_listens_to_the_condition_and_the_step():
    torch.manual_seed(0)
    unet = ConditionalUnet1D(3, 6, down_dims=(16, 32, 64), step_embed_dim=16)
    x, cond = torch.randn(2, 16, 3), torch.randn(2, 6)
    out = unet(x, torch.tensor([3, 3]), cond)
    assert out.shape == (2, 16, 3)
    assert not torch.allclose(out, unet(x, torch.tensor([3, 3]), cond + 1))
    assert not torch.allclose(out, unet(x, torch.tensor([70, 70]), cond))
    with pytest.raises(ValueError, match="must divide by 4"):
        unet(torch.randn(2, 10, 3), torch.tensor([1, 1]), cond)


def test_the_config_refuses_what_the_unet_or_the_sampler_cannot_do():
    with pytest.raises(ValueError, match=r"DiffusionConfig\.horizon must be"):
        DiffusionConfig(horizon=10)
    with pytest.raises(ValueError, match="n_action_steps must be in"):
        DiffusionConfig(n_action_steps=16)
    with pytest.raises(ValueError, match="inference_steps=10 needs sampler='ddim'"):
        DiffusionConfig(inference_steps=10)
    assert DiffusionConfig(sampler="ddim", inference_steps=10).inference_steps == 10
    assert diffusion_preset("small").down_dims == (64, 128, 256)


def windows(n: int = 64, horizon: int = 8, action_dim: int = 3) -> TensorDict:
    """Chunks that the state determines: a line from the state's first entries, as many steps long."""
    state = torch.rand(n, 4) * 2 - 1
    t = torch.linspace(0, 1, horizon)[None, :, None]
    chunk = state[:, None, :action_dim] * (1 - t) + 0.5 * t  # [n, H, A]
    return TensorDict(
        {
            OBSERVATION: {"state": state},
            ACTION: chunk[:, 0],
            ACTION_CHUNK: chunk,
            ACTION_IS_PAD: torch.zeros(n, horizon, dtype=torch.bool),
        },
        batch_size=[n],
    )


def fitted_policy(data: TensorDict, **overrides) -> DiffusionPolicy:
    policy = DiffusionPolicy(diffusion_preset("small", **{**TINY, **overrides}), 3, {STATE: 4})
    stats = compute_stats(data, [STATE])
    stats[ACTION] = compute_stats(data, [ACTION_CHUNK])[ACTION_CHUNK]
    policy.set_stats(stats)
    return policy


def test_the_policy_executes_the_chunk_from_the_current_step_in_raw_units():
    data = windows()
    policy = fitted_policy(data).eval()
    policy.unet = OracleNoise(policy.schedule, policy.action_normalizer(data[ACTION_CHUNK][:5]))
    chunk = DiffusionChunkActor(policy)(data[:5].exclude(ACTION_CHUNK))[ACTION_CHUNK]
    assert chunk.shape == (5, 4, 3)  # n_action_steps from the current step (n_obs_steps - 1 = 1)
    torch.testing.assert_close(chunk, data[ACTION_CHUNK][:5, 1:5], atol=1e-4, rtol=1e-4)


def test_the_epsilon_objective_trains_the_unet():
    torch.manual_seed(0)
    data = windows()
    policy = fitted_policy(data)
    loss = DiffusionLoss(policy)
    optimizer = torch.optim.AdamW(loss.parameters(), lr=3e-3)
    before = loss.validate(data)["l1_chunk"]
    first = []
    for _ in range(120):
        value = loss(data)["loss_diffusion"]
        first.append(value.item())
        optimizer.zero_grad()
        value.backward()
        optimizer.step()
    early, late = sum(first[:10]) / 10, sum(first[-10:]) / 10
    assert late < 0.5 * early
    assert loss.validate(data)["l1_chunk"] < 0.7 * before
    with pytest.raises(ValueError, match=r"expected shape \[B, 8, 3\]"):
        loss(windows(horizon=4))


def test_its_family_trains_checkpoints_and_acts_through_the_shared_trainer(tmp_path):
    from rcp_modules.data.buffer import make_replay_buffer
    from rcp_modules.train.spec import PolicySpec, fit_normalization, load_policy, make_actor
    from rcp_modules.train.trainer import TrainConfig, Trainer

    data = windows()
    spec = PolicySpec.from_data(diffusion_preset("small", **TINY), data, ["state"], [])
    assert spec.policy == "dp" and PolicySpec(**spec.to_dict()) == spec
    config = TrainConfig(steps=4, batch_size=16, warmup_steps=1, val_every=2, val_batches=1)
    valid = make_replay_buffer(data, 16)
    trainer = Trainer(spec, config, make_replay_buffer(data, 16), valid, tmp_path / "dp.pt")
    fit_normalization(trainer.policy, data)
    logged = {}
    trainer.log = lambda name, value, step: logged.setdefault(name, value)
    trainer.fit(progress=False)
    assert {"train/loss_diffusion", "valid/l1_chunk"} <= set(logged)
    policy, payload = load_policy(tmp_path / "dp.pt")
    assert isinstance(policy, DiffusionPolicy) and payload["step"] == 4
    chunk = make_actor(policy)(data[:2].exclude(ACTION_CHUNK))[ACTION_CHUNK]
    assert chunk.shape == (2, 4, 3) and torch.isfinite(chunk).all()


def test_it_acts_in_the_env_on_the_observation_history_its_windows_were_built_with():
    from rcp_modules.data.buffer import past_steps
    from rcp_modules.envs import RobosuiteEnv
    from rcp_modules.train.acting import EvalConfig
    from rcp_modules.train.evaluation import evaluate_policy, history_transforms
    from rcp_modules.train.spec import PolicySpec

    config = diffusion_preset("small", **TINY, sampler="ddim", inference_steps=2)
    spec = PolicySpec(config.to_dict(), 8, {"robot0_eef_pos": 6, "anchor": 16}, policy="dp")
    assert history_transforms({**spec.to_dict(), "policy": "rcp", "model": {}}) == []
    (history,) = history_transforms(spec.to_dict())
    env = RobosuiteEnv("Lift", horizon=6).append_transform(history)
    try:
        env.set_seed(0)
        eef = env.rollout(4, break_when_any_done=False)[OBSERVATION, "robot0_eef_pos"]  # [4, 6]
    finally:
        env.close()
    # oldest first, the reset step repeated: past_steps of the steps as they came
    torch.testing.assert_close(eef, past_steps(eef[:, 3:], 2))
    assert not torch.allclose(eef[1:, :3], eef[1:, 3:])  # the arm moved: two distinct steps

    policy = spec.build()
    kwargs = {"task": "Lift", "horizon": 6}
    evaluation = EvalConfig(episodes=1, execution="open_loop", reward_shaping=True)
    torch.manual_seed(0)
    result = evaluate_policy(
        spec.to_dict(), policy.state_dict(), kwargs, evaluation, progress=False
    )
    assert result.n_episodes == 1 and result.lengths == [6]
    ensembled = EvalConfig(episodes=1, execution="ensemble")  # temporal ensembling: an option
    result = evaluate_policy(spec.to_dict(), policy.state_dict(), kwargs, ensembled, progress=False)
    assert result.n_episodes == 1 and result.lengths == [6]

    # The policy's noise follows the episode's seed: seed 7 alone, or after seed 3, is the same.
    shaped = {"task": "Lift", "horizon": 12, "reward_shaping": True}  # reaching: > 0 anywhere

    def max_rewards(seeds):
        torch.manual_seed(len(seeds))  # whatever state the generator was left in
        return evaluate_policy(
            spec.to_dict(), policy.state_dict(), shaped, evaluation, progress=False, seeds=seeds
        ).max_rewards

    alone, (third, after) = max_rewards([7]), max_rewards([3, 7])
    assert alone == [after] and third != after


def test_it_acts_through_onnxruntime_as_in_torch(tmp_path):
    """``eval.backend=onnx``: the unrolled chain acts, drawing its noise as eager does, so from
    the same torch seed the episode is the same."""
    import json
    from dataclasses import replace

    from rcp_modules.deploy.diffusion_export import export_diffusion_for_acting
    from rcp_modules.train.acting import EvalConfig
    from rcp_modules.train.evaluation import evaluate_policy
    from rcp_modules.train.spec import PolicySpec

    config = diffusion_preset("small", **TINY, train_timesteps=4, validation_steps=2)
    spec = PolicySpec(config.to_dict(), 8, {"robot0_eef_pos": 6, "anchor": 16}, policy="dp")
    policy = spec.build().eval()
    record = export_diffusion_for_acting(policy, tmp_path / "policy.onnx", timing_calls=0)
    assert record["sampler"] == "ddpm" and record["max_abs_err"] <= 1e-4
    beside = json.loads((tmp_path / "policy.json").read_text())
    assert beside == json.loads(json.dumps(record))  # the record beside it (JSON's string keys)
    kwargs = {"task": "Lift", "horizon": 12}
    torch_eval = EvalConfig(episodes=1, execution="open_loop", reward_shaping=True)
    results = []
    for evaluation, path in (
        (torch_eval, None),
        (replace(torch_eval, backend="onnx"), tmp_path / "policy.onnx"),
    ):
        torch.manual_seed(3)
        results.append(
            evaluate_policy(
                spec.to_dict(), policy.state_dict(), kwargs, evaluation, False, onnx_path=path
            )
        )
    eager, onnx = results
    assert eager.lengths == onnx.lengths == [12]
    assert onnx.max_rewards == pytest.approx(eager.max_rewards, abs=1e-4)


@pytest.mark.slow  # a recipe run: demos, 4 steps, 2 episodes of DDIM-10 chunks (the default)
def test_bc_diffusion_recipe_end_to_end(tmp_path):
    import json
    import subprocess

    from rcp_modules.train.spec import load_policy
    from tests.test_recipe import SHORT_RUN, recipe_command

    run_dir = tmp_path / "run"
    tiny = ["+model.overrides.down_dims=[16,32]", "+model.overrides.step_embed_dim=16"]
    command = recipe_command(
        tmp_path, run_dir, *SHORT_RUN, *tiny, "eval.episodes=2", "eval.horizon=10",
        recipe="bc_diffusion",
    )  # fmt: skip
    done = subprocess.run(command, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    results = json.loads((run_dir / "results.json").read_text())
    assert results["policy"] == "dp" and results["execution"] == "open_loop"
    assert (
        results["evaluation"]["sampler"] == "ddim"
        and results["evaluation"]["inference_steps"] == 10
    )
    assert results["episodes"]["length"] == [10, 10]
    header = (run_dir / "metrics.csv").read_text().splitlines()[0].split(",")
    assert {"train/loss_diffusion", "valid/l1_chunk"} <= set(header)
    policy, payload = load_policy(run_dir / "checkpoint.pt")
    assert isinstance(policy, DiffusionPolicy) and "train_model" in payload  # the moving average
    anchor = payload["spec"]["state"]["anchor"]
    assert anchor == 2 * 8  # two steps of the 8-D anchor
