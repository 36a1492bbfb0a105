"""The ACT baseline: TorchRL's ACTModel and ACTLoss behind RCP's keys, trainer and recipe."""

import json
import subprocess
import sys

import pytest
import torch
from tensordict import TensorDict

from rcp_modules.baselines.act import (
    ACTActor,
    ACTConfig,
    ACTPolicy,
    ACTTrainingLoss,
    act_preset,
    padding_masked_act_objective,
)
from rcp_modules.data.buffer import make_replay_buffer, window_dataset
from rcp_modules.keys import ACTION_CHUNK, ACTION_IS_PAD, ANCHOR, OBSERVATION
from rcp_modules.policy.execution import TemporalEnsembleActor
from rcp_modules.policy.normalize import Stats
from rcp_modules.train.checkpoint import save_checkpoint
from rcp_modules.train.spec import PolicySpec, fit_normalization, load_policy, make_actor
from rcp_modules.train.trainer import TrainConfig, Trainer
from tests.helpers import ACTION_DIM, OBJECT, episode, observation_batch
from tests.test_recipe import ROOT, SHORT_RUN, recipe_command

TINY_ACT = ACTConfig(
    chunk_size=8, hidden_dim=32, num_heads=4, encoder_layers=1, decoder_layers=2, ffn_dim=64
)
STATE = {OBJECT: 10, ANCHOR: ACTION_DIM}


def tiny_act(config: ACTConfig = TINY_ACT) -> ACTPolicy:
    return ACTPolicy(config, ACTION_DIM, STATE)


def test_presets_and_config_checks():
    assert act_preset("small").hidden_dim == 128
    paper = act_preset("paper")
    assert (paper.hidden_dim, paper.num_heads, paper.ffn_dim) == (512, 8, 3200)
    assert (paper.encoder_layers, paper.decoder_layers) == (4, 7)
    assert act_preset("small", chunk_size=64).horizon == 64
    with pytest.raises(ValueError, match="unknown ACT preset 'tiny'"):
        act_preset("tiny")
    with pytest.raises(ValueError, match=r"unknown ACTConfig fields \['k'\]"):
        act_preset("small", k=4)
    with pytest.raises(ValueError, match=r"ACTConfig\.num_heads must be a divisor of hidden_dim"):
        ACTConfig(hidden_dim=30, num_heads=4)
    with pytest.raises(ValueError, match=r"ACTConfig\.kl_weight must be >= 0"):
        ACTConfig(kl_weight=-1.0)


def test_policy_outputs_raw_chunks_for_any_batch_shape():
    policy = tiny_act().eval()
    mean, std = torch.full((ACTION_DIM,), 5.0), torch.full((ACTION_DIM,), 0.01)
    policy.set_stats(
        {
            "action": Stats(mean, std),
            OBJECT: Stats(torch.zeros(10), torch.ones(10)),
            ANCHOR: Stats(torch.zeros(ACTION_DIM), torch.ones(ACTION_DIM)),
        }
    )
    obs = observation_batch(6)
    chunk = policy(obs[OBSERVATION, "object-state"], obs[ANCHOR])
    assert chunk.shape == (6, 8, ACTION_DIM)
    assert (chunk - 5.0).abs().max() < 0.2  # de-normalised with the action statistics
    batched = policy(
        obs[OBSERVATION, "object-state"].reshape(2, 3, 10), obs[ANCHOR].reshape(2, 3, -1)
    )
    torch.testing.assert_close(batched.reshape(6, 8, -1), chunk)


def test_actor_keys_and_input_errors():
    actor = make_actor(tiny_act().eval())
    assert isinstance(actor, ACTActor) and actor.action_horizon == 8
    assert actor.in_keys == [OBJECT, ANCHOR] and actor.out_keys == [ACTION_CHUNK]
    td = actor(observation_batch(3))
    assert td[ACTION_CHUNK].shape == (3, 8, ACTION_DIM)
    with pytest.raises(
        ValueError, match=r"missing observation keys \[\('observation', 'anchor'\)\]"
    ):
        actor(TensorDict({OBSERVATION: {"object-state": torch.randn(2, 10)}}, [2]))
    bad = observation_batch(2)
    bad[OBJECT] = torch.randn(2, 9)
    with pytest.raises(ValueError, match=r"'object-state'\): expected shape \[\.\.\., 10\]"):
        actor(bad)
    bad[OBJECT] = torch.full((2, 10), float("nan"))
    with pytest.raises(ValueError, match="contains NaN"):
        actor(bad)
    # the same executors as RCP's run it in an env
    ensemble = TemporalEnsembleActor(actor)
    assert ensemble(observation_batch(1))["action"].shape == (1, ACTION_DIM)


def test_loss_trains_the_policy_parameters_and_reduces_the_error():
    torch.manual_seed(0)
    policy = tiny_act()
    loss = ACTTrainingLoss(policy)
    assert {id(p) for p in loss.parameters()} == {id(p) for p in policy.parameters()}
    batch = observation_batch(32, horizon=8)
    steps = torch.linspace(0.1, 1.0, 8).view(1, 8, 1)
    batch[ACTION_CHUNK] = batch[ANCHOR].unsqueeze(1) * steps  # a chunk the observation determines
    out = loss(batch)
    assert set(out.keys()) == {"loss_act", "l1_reconstruction", "kl"}
    assert out["loss_act"].requires_grad and not out["l1_reconstruction"].requires_grad
    torch.testing.assert_close(
        out["loss_act"].detach(), out["l1_reconstruction"] + TINY_ACT.kl_weight * out["kl"]
    )
    before = loss.validate(batch)["l1_chunk"].item()
    optimizer = torch.optim.AdamW(policy.parameters(), lr=3e-3)
    for _ in range(150):
        optimizer.zero_grad()
        loss(batch)["loss_act"].backward()
        optimizer.step()
    policy.eval()
    after = loss.validate(batch)["l1_chunk"].item()
    assert after < 0.5 * before, (before, after)


def test_validation_leaves_padded_steps_out_and_checks_the_chunk():
    policy = tiny_act().eval()
    loss = ACTTrainingLoss(policy)
    batch = observation_batch(4, horizon=8)
    base = loss.validate(batch)["l1_chunk"]
    batch[ACTION_CHUNK][:, 6:] += 1000.0
    batch[ACTION_IS_PAD][:, 6:] = True
    torch.testing.assert_close(loss.validate(batch)["l1_chunk"], base, rtol=0, atol=0.5)
    batch[ACTION_IS_PAD][:, 6:] = False
    assert loss.validate(batch)["l1_chunk"] > 100
    with pytest.raises(ValueError, match=r"'action_chunk': expected shape \[B, 8, 8\]"):
        loss(observation_batch(4, horizon=16))


def losses_with_and_without_the_mask(batch) -> tuple[TensorDict, TensorDict]:
    """ACTTrainingLoss with ``mask_padding`` on and off, same weights, same latent noise."""
    torch.manual_seed(0)
    masked = tiny_act(TINY_ACT)
    unmasked = tiny_act(ACTConfig(**{**TINY_ACT.to_dict(), "mask_padding": False}))
    unmasked.load_state_dict(masked.state_dict())
    masked.train(), unmasked.train()
    out = []
    for policy in (masked, unmasked):
        torch.manual_seed(1)
        out.append(ACTTrainingLoss(policy)(batch))
    return out[0], out[1]


def test_the_masked_objective_is_torchrls_act_loss_when_nothing_is_padded():
    masked, act_loss = losses_with_and_without_the_mask(observation_batch(16, horizon=8))
    for key in ("loss_act", "l1_reconstruction", "kl"):
        torch.testing.assert_close(masked[key], act_loss[key])


def test_with_the_mask_padded_steps_leave_the_l1_term():
    batch = observation_batch(16, horizon=8)
    batch[ACTION_IS_PAD][:, 5:] = True
    masked, act_loss = losses_with_and_without_the_mask(batch)
    assert masked["l1_reconstruction"] < act_loss["l1_reconstruction"]
    torch.testing.assert_close(masked["kl"], act_loss["kl"])

    prediction = torch.randn(4, 8, 3, requires_grad=True)
    target, valid = torch.randn(4, 8, 3), torch.arange(8).expand(4, 8) < 5
    mu, log_var = torch.zeros(4, 2), torch.zeros(4, 2)
    loss, l1, kl = padding_masked_act_objective(prediction, mu, log_var, target, valid, 10.0)
    loss.backward()
    assert (prediction.grad[:, 5:] == 0).all() and (prediction.grad[:, :5] != 0).all()
    # as the original ACT: the masked error is averaged over every element, padded ones included
    expected = (prediction - target).abs()[:, :5].sum() / prediction.numel()
    torch.testing.assert_close(l1, expected)
    torch.testing.assert_close(kl, torch.tensor(0.0))


def test_spec_round_trip_and_checkpoint_loading(tmp_path):
    data = window_dataset([episode(12, image=False, seed=i) for i in range(2)], horizon=8)
    spec = PolicySpec.from_data(TINY_ACT, data, ["robot0_joint_pos", "object-state"], [])
    assert spec.policy == "act" and PolicySpec(**spec.to_dict()) == spec
    policy = spec.build()
    assert isinstance(policy, ACTPolicy)
    fit_normalization(policy, data)
    path = save_checkpoint(
        tmp_path / "act.pt", {"spec": spec.to_dict(), "model": policy.state_dict()}
    )
    loaded, _ = load_policy(path)
    obs = data[:3][OBSERVATION]
    inputs = [obs[k[1]] for k in loaded.in_keys]
    torch.testing.assert_close(loaded(*inputs), policy.eval()(*inputs))
    with pytest.raises(ValueError, match="'act' policy takes low-dimensional observations only"):
        PolicySpec(
            model=TINY_ACT.to_dict(),
            action_dim=8,
            cameras={"agentview_image": [8, 8]},
            policy="act",
        )
    with pytest.raises(ValueError, match="unknown policy 'bc'"):
        PolicySpec(model={}, action_dim=8, policy="bc")
    # older RCP checkpoints carry no "policy" entry: they are RCP specs
    assert PolicySpec(model={}, action_dim=8).policy == "rcp"


def test_trainer_fits_act_and_logs_its_validation_metric(tmp_path):
    episodes = [episode(12, image=False, seed=i) for i in range(3)]
    data = window_dataset(episodes, horizon=8)
    spec = PolicySpec.from_data(TINY_ACT, data, ["robot0_joint_pos", "object-state"], [])
    logged = {}
    trainer = Trainer(
        spec,
        TrainConfig(steps=4, batch_size=8, warmup_steps=1, val_every=2, ckpt_every=2, log_every=1),
        make_replay_buffer(data, 8),
        make_replay_buffer(data, 8),
        tmp_path / "ckpt.pt",
        log=lambda name, value, step: logged.setdefault(name, []).append(step),
    )
    fit_normalization(trainer.policy, data)
    trainer.fit(progress=False)
    assert trainer.step == 4 and (tmp_path / "ckpt.pt").is_file()
    assert logged["valid/l1_chunk"] == [2, 4]
    assert logged["train/loss_act"] == [1, 2, 3, 4] and "train/kl" in logged


@pytest.mark.slow  # 35-55 s: a recipe run and its table; ACT trains in-process by default above
def test_bc_act_recipe_end_to_end(tmp_path):
    run_dir = tmp_path / "run"
    command = recipe_command(
        tmp_path, run_dir, *SHORT_RUN, "eval.episodes=2", "eval.horizon=10", recipe="bc_act"
    )
    done = subprocess.run(command, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    results = json.loads((run_dir / "results.json").read_text())
    assert results["policy"] == "act" and results["train_steps"] == 4
    assert results["episodes"]["seeds"] == [1_000_000, 1_000_001]
    assert results["episodes"]["length"] == [10, 10]
    assert "policy=act" in done.stdout
    header = (run_dir / "metrics.csv").read_text().splitlines()[0].split(",")
    assert {"train/loss_act", "train/l1_reconstruction", "valid/l1_chunk"} <= set(header)
    policy, payload = load_policy(run_dir / "checkpoint.pt")
    assert isinstance(policy, ACTPolicy) and ANCHOR in policy.in_keys
    assert payload["config"]["model"]["policy"] == "act"

    table = subprocess.run(
        [sys.executable, str(ROOT / "scripts" / "success_table.py"), str(run_dir)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert table.returncode == 0, table.stderr[-2000:]
    wins = sum(results["episodes"]["success"])
    params = sum(p.numel() for p in load_policy(run_dir / "checkpoint.pt")[0].parameters())
    row = (
        f"| Lift | ACT | small | {params / 1e6:.1f} M | {results['success_rate']:.0%} ({wins}/2) |"
    )
    assert row in table.stdout

    onnx = subprocess.run(
        [*command, "eval.backend=onnx"], capture_output=True, text=True, timeout=600
    )
    assert onnx.returncode == 0, onnx.stderr[-2000:]
    on_ort = json.loads((run_dir / "results.json").read_text())
    assert on_ort["onnx"]["max_abs_err"] <= 1e-4 and (run_dir / "policy.onnx").is_file()
    assert len(on_ort["episodes"]["success"]) == 2
