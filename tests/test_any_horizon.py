"""Horizons that are not powers of k: the k-ary tree of depth ceil(log_k H) cut to the segments
that start inside H (docs/architecture.md, "Any horizon"). Training, inference, execution and
the ONNX export follow ``RCPConfig.horizon``."""

import importlib.util
import json
from pathlib import Path

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from rcp_modules.data.buffer import make_replay_buffer, window_dataset
from rcp_modules.deploy.onnx_export import export_onnx, random_observations
from rcp_modules.deploy.onnx_parity import max_abs_error
from rcp_modules.deploy.onnx_policy import OnnxPolicy
from rcp_modules.keys import ACTION, ACTION_CHUNK
from rcp_modules.policy.cascade import CascadeActor
from rcp_modules.policy.execution import TemporalEnsembleActor, chunk_executor
from rcp_modules.policy.loss import RCPLoss
from rcp_modules.policy.presets import RCPConfig, preset
from rcp_modules.policy.tree import CascadeTree
from rcp_modules.train.spec import PolicySpec
from rcp_modules.train.trainer import TrainConfig, Trainer
from tests.helpers import ACTION_DIM, episode, observation_batch, tiny_policy

ROOT = Path(__file__).resolve().parents[1]
HORIZONS = [(h, k) for h in (7, 16, 17, 32, 64, 100) for k in (2, 3, 4)]


def check_tree(tree: CascadeTree) -> None:
    """Every fact of the cut tree, from its definition in docs/architecture.md."""
    k, depth, horizon = tree.k, tree.depth, tree.horizon
    assert k ** (depth - 1) < horizon <= k**depth
    last = tree.output_indices(depth - 1).flatten()
    assert torch.equal(last[:horizon], torch.arange(horizon))  # every step once, in order
    assert (last[horizon:] >= horizon).all() and last.numel() - horizon < k
    for level in range(depth):
        s, n = tree.stride(level), tree.num_segments(level)
        outputs = tree.output_indices(level)  # [N, k]
        starts, ends = tree.start_indices(level), tree.end_indices(level)
        assert outputs.shape == (n, k)
        assert (n - 1) * k * s < horizon <= n * k * s  # the segments that start inside
        assert torch.equal(outputs.diff(dim=-1), torch.full((n, k - 1), s))
        assert torch.equal(tree.output_inside(level), outputs < horizon)
        assert torch.equal(tree.timesteps(level), outputs.flatten()[outputs.flatten() < horizon])
        assert torch.equal(ends[:-1], starts[1:])  # segments tile the level
        assert torch.equal(tree.end_is_open(level), starts + k * s >= horizon)
        assert bool(tree.end_is_open(level)[-1])
        if level + 1 < depth:
            # each inside output starts one child, the parent of child j is segment j // k
            assert torch.equal(tree.timesteps(level), tree.start_indices(level + 1))
            j = torch.arange(tree.num_segments(level + 1))
            assert torch.equal(tree.start_indices(level + 1), outputs[j // k, j % k])
            # splitting with waypoint *indices* as values gives the children's anchors
            values = outputs.float().unsqueeze(-1)  # [N, k, 1]
            child_starts, child_ends, child_open = tree.children(
                level, values, ends.float().unsqueeze(-1)
            )
            assert torch.equal(child_starts.squeeze(-1).long(), tree.start_indices(level + 1))
            assert torch.equal(child_open, tree.end_is_open(level + 1))
            bounded = ~child_open
            assert torch.equal(
                child_ends.squeeze(-1).long()[bounded], tree.end_indices(level + 1)[bounded]
            )
    table = tree.segments
    assert table.level.numel() == sum(tree.num_segments(lv) for lv in range(depth))
    assert torch.isclose(table.weight.sum(), torch.tensor(1.0))
    for level in range(depth):
        mask = table.level == level
        assert torch.isclose(table.weight[mask].sum(), torch.tensor(1.0 / depth))
        assert torch.equal(table.outputs[mask], tree.output_indices(level))
        assert torch.equal(table.inside[mask], tree.output_inside(level))
    assert table.inside[:, 0].all()  # every segment has a supervised output


@pytest.mark.parametrize(("horizon", "k"), HORIZONS)
def test_tree_for_any_horizon(horizon, k):
    check_tree(CascadeTree.from_horizon(horizon, k))


@settings(max_examples=80, deadline=None)
@given(st.integers(2, 6), st.integers(2, 700))
def test_tree_for_any_horizon_property(k, horizon):
    check_tree(CascadeTree.from_horizon(horizon, k))


def test_horizon_100_numbers():
    """The figures docs/architecture.md gives for H = 100, k = 4."""
    tree = CascadeTree.from_horizon(100, 4)
    assert tree.depth == 4
    assert [tree.num_segments(lv) for lv in range(4)] == [1, 2, 7, 25]
    assert [tree.timesteps(lv).numel() for lv in range(4)] == [2, 7, 25, 100]
    assert tree.timesteps(0).tolist() == [0, 64]
    assert tree.end_is_open(2).tolist() == [False] * 6 + [True]  # the end at 112 is past H


@pytest.mark.parametrize(("k", "depth"), [(4, 1), (4, 2), (4, 3), (2, 4), (3, 3)])
def test_powers_of_k_are_the_full_tree(k, depth):
    cut = CascadeTree.from_horizon(k**depth, k)
    full = CascadeTree(k, depth)
    assert cut == full and full.horizon == k**depth
    for level in range(depth):
        assert full.num_segments(level) == k**level
        assert full.output_inside(level).all()
        assert torch.equal(full.timesteps(level), full.output_indices(level).flatten())


def per_segment_unroll(policy, memory, anchor):
    """Paper Alg. 3 one segment at a time with step indices, independent of ``CascadeTree``:
    children that start past the horizon are dropped, ends at or past it are open."""
    k, horizon, depth = policy.config.k, policy.horizon, policy.config.depth
    memory_kv = policy.generator.project_memory(memory)
    # start step, stride, start value, end value, end is open, latent
    segments = [(0, k ** (depth - 1), anchor[:, None], anchor[:, None], True, None)]
    for level in range(depth):
        children, outputs = [], []
        for step, stride, start, end, is_open, latent in segments:
            waypoints, aggregated = policy.refine(
                memory_kv, level, start, end, torch.tensor([is_open]), latent
            )
            outputs.append(waypoints)  # [B, 1, k, A]
            for i in range(k):
                child_step = step + i * stride
                if child_step >= horizon:
                    break
                last = i == k - 1
                child_end = end if last else waypoints[:, :, i + 1]
                child_open = child_step + stride >= horizon
                children.append(
                    (child_step, stride // k, waypoints[:, :, i], child_end, child_open, aggregated)
                )
        segments = children
    return torch.cat(outputs, dim=1)  # [B, N, k, A] of the last level


@pytest.mark.parametrize(("k", "horizon"), [(4, 100), (4, 7), (3, 17), (2, 10)])
def test_level_batched_equals_per_segment(k, horizon):
    policy = tiny_policy(k=k, depth=None, horizon=horizon).eval()
    td = observation_batch(3)
    with torch.no_grad():
        memory, anchor, _ = policy.prepare(*(td.get(key) for key in policy.in_keys))
        batched = policy.unroll(memory, anchor)[-1]
        reference = per_segment_unroll(policy, memory, anchor)
    assert batched.shape == (3, policy.tree.num_segments(policy.config.depth - 1), k, ACTION_DIM)
    assert (batched - reference).abs().max() <= 1e-5


def test_horizon_100_is_one_call_per_level_with_k_plus_3_tokens():
    policy = tiny_policy(depth=None, horizon=100).eval()
    calls = []
    policy.generator.blocks[0].register_forward_hook(
        lambda mod, args, out: calls.append(tuple(args[2:4]))  # N, P
    )
    td = observation_batch(2)
    with torch.no_grad():
        chunk = policy(*(td.get(key) for key in policy.in_keys))
        coarse = policy(*(td.get(key) for key in policy.in_keys), depth=2)
    assert chunk.shape == (2, 100, ACTION_DIM)
    assert calls[:4] == [(1, 7), (2, 7), (7, 7), (25, 7)]  # 4 levels, k+3 = 7 tokens each
    assert coarse.shape == (2, 7, ACTION_DIM)  # level 1: steps 0, 16, ..., 96
    torch.testing.assert_close(coarse, policy.levels(*(td.get(k) for k in policy.in_keys))[1])


def horizon_100_episodes():
    episodes = [episode(120, image=False, seed=i) for i in range(2)]
    for ep in episodes:
        ep.obs["anchor"] = ep.actions.copy()
    return episodes


@pytest.mark.parametrize("ratio", [1.0, 0.0], ids=["segment", "cascade"])
def test_horizon_100_trains_in_both_modes(ratio, tmp_path):
    data = window_dataset(horizon_100_episodes(), horizon=100)
    assert data[ACTION_CHUNK].shape[1:] == (100, 8)
    model = preset("small", horizon=100, embed_dim=32, num_heads=4, num_blocks=1, encoder_layers=1)
    spec = PolicySpec.from_data(model, data, ["object-state"], [])
    assert spec.model["depth"] == 4 and spec.model["horizon"] == 100
    config = TrainConfig(steps=2, batch_size=4, warmup_steps=1, segment_ratio=ratio)
    trainer = Trainer(spec, config, make_replay_buffer(data, 4), None, tmp_path / "ckpt.pt")
    losses, loss, grad_norm = trainer.train_step()
    mode = "segment" if ratio == 1.0 else "cascade"
    assert set(losses.keys()) >= {f"loss_{mode}"}
    assert torch.isfinite(loss) and torch.isfinite(grad_norm) and grad_norm > 0
    actor = CascadeActor(trainer.policy.eval())
    with torch.no_grad():
        chunk = actor(data[:3].select("observation"))[ACTION_CHUNK]
    assert chunk.shape == (3, 100, 8) and torch.isfinite(chunk).all()


@pytest.mark.parametrize("mode", ["segment", "cascade"])
def test_horizon_100_every_parameter_gets_a_gradient(mode):
    policy = tiny_policy(depth=None, horizon=100).train()
    out = RCPLoss(policy, segments_per_sample=16)(observation_batch(8, horizon=100), mode=mode)
    out[f"loss_{mode}"].backward()
    unused = ("aggregator.",) if mode == "segment" else ()
    for name, param in policy.named_parameters():
        if not name.startswith(unused):
            assert param.grad is not None and param.grad.abs().sum() > 0, name


def test_cascade_loss_reads_no_target_past_the_horizon():
    """Outputs past H have no ground truth: the cascade L1 equals the one over inside outputs."""
    policy = tiny_policy(depth=None, horizon=100).eval()
    td = observation_batch(2, horizon=100)
    with torch.no_grad():
        out = RCPLoss(policy)(td, mode="cascade")
        memory, anchor, _ = policy.prepare(*(td.get(key) for key in policy.in_keys))
        levels = policy.unroll(memory, anchor)
    actions = policy.action_normalizer(td[ACTION_CHUNK])
    for level, predicted in enumerate(levels):
        steps = policy.tree.timesteps(level)
        inside = predicted.flatten(1, 2)[:, : steps.numel()]
        expected = (inside - actions[:, steps]).abs().mean()
        torch.testing.assert_close(out[f"l1_level{level}"], expected)


@pytest.mark.parametrize("horizon", [32, 100])
def test_any_horizon_executes(horizon):
    actor = CascadeActor(tiny_policy(depth=None, horizon=horizon).eval())
    assert actor.action_horizon == horizon
    ensemble = TemporalEnsembleActor(actor)
    td = observation_batch(2)
    with torch.no_grad():
        for _ in range(3):
            step = ensemble(td.clone())
    assert step[ACTION].shape == (2, ACTION_DIM) and step[ACTION_CHUNK].shape[1] == horizon
    executor = chunk_executor(actor, actor.action_horizon)
    td["is_init"] = torch.ones(2, 1, dtype=torch.bool)
    with torch.no_grad():
        assert executor(td.clone())[ACTION].shape == (2, ACTION_DIM)


@pytest.mark.parametrize("depth", [pytest.param(4, marks=pytest.mark.slow), 2])  # 4: 25 s
def test_onnx_export_of_horizon_100_matches_pytorch(depth, tmp_path):
    policy = tiny_policy(depth=None, horizon=100).eval()
    runtime = OnnxPolicy(export_onnx(policy, tmp_path / "h100.onnx", depth))
    steps = policy.tree.timesteps(depth - 1).tolist()
    assert runtime.metadata["output_timesteps"] == steps
    assert runtime.metadata["horizon"] == 100 and runtime.horizon == len(steps)
    observations = random_observations(policy, 16, torch.Generator().manual_seed(0))
    errors = max_abs_error(policy, runtime.run, observations, depth, batch_sizes=(1, 8))
    assert max(errors.values()) <= 1e-4, errors
    if depth == 4:
        assert runtime.action_horizon == 100


def load_cli():
    spec = importlib.util.spec_from_file_location("to_onnx", ROOT / "export" / "to_onnx.py")
    cli = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(cli)
    return cli


@pytest.mark.slow  # builds the Lift env and exports the small preset (about a minute)
def test_export_cli_with_a_horizon(tmp_path, capsys):
    """``python export/to_onnx.py --horizon 32 --verify``: the untrained small preset, 32 actions."""
    out = tmp_path / "h32.onnx"
    args = ["--horizon", "32", "--verify", "--timing-calls", "2", "--out", str(out)]
    assert load_cli().run(args) == 0
    record = json.loads(out.with_suffix(".json").read_text())
    assert record["horizon"] == 32 and record["depth"] == record["model_depth"] == 3
    assert record["output"]["shape"][:2] == ["batch", 32]
    assert record["output_timesteps"] == list(range(32))
    assert 0 <= record["max_abs_err"] <= 1e-4
    assert "depth 3 of 3" in capsys.readouterr().out


def test_recipe_model_horizon():
    from rcp_modules.train.run_config import model_config

    cli = load_cli()
    config = model_config(cli.recipe_config("Lift", "small", "state", 100))
    assert (config.horizon, config.depth, config.k) == (100, 4, 4)
    assert model_config(cli.recipe_config("Lift", "large", "state")).horizon == 64
    act = model_config(cli.recipe_config("Lift", "act", "state", 100))
    assert act.chunk_size == 100
    cfg = cli.recipe_config("Lift", "small", "state", 100)
    cfg.model.overrides = {"horizon": 32}
    with pytest.raises(ValueError, match=r"model.horizon=100 and model.overrides.horizon=32"):
        model_config(cfg)


def test_config_horizon_and_depth():
    assert preset("small", horizon=100).depth == 4
    assert preset("large", horizon=10).depth == 2
    assert preset("base").horizon == 16 and preset("base", depth=3).horizon == 64
    assert RCPConfig(horizon=100) == RCPConfig(depth=4, horizon=100)
    assert RCPConfig() == RCPConfig(k=4, depth=2, horizon=16)
    config = preset("small", horizon=100)
    assert RCPConfig(**config.to_dict()) == config
    # a checkpoint written before horizon was a field
    old = {f: v for f, v in preset("small").to_dict().items() if f != "horizon"}
    spec = PolicySpec(model=old, action_dim=8)
    assert spec.model["horizon"] == 16 and spec.model["depth"] == 2


@pytest.mark.parametrize(
    ("fields", "message"),
    [
        ({"horizon": 1}, r"RCPConfig.horizon must be None or an integer >= 2.*got 1"),
        ({"horizon": 0}, r"RCPConfig.horizon must be None or an integer >= 2.*got 0"),
        ({"horizon": 10.0}, r"RCPConfig.horizon must be .*integer >= 2.*got 10.0"),
        (
            {"horizon": 100, "depth": 3},
            r"RCPConfig.depth must be 4 for horizon=100 with k=4 .*got 3",
        ),
        ({"horizon": 8, "k": 2, "depth": 2}, r"RCPConfig.depth must be 3 for horizon=8 with k=2"),
    ],
)
def test_invalid_horizon_config(fields, message):
    with pytest.raises(ValueError, match=message):
        RCPConfig(**fields)


def test_invalid_tree_and_chunk():
    with pytest.raises(ValueError, match=r"horizon must be an integer >= 2.*got 1"):
        CascadeTree.from_horizon(1, 4)
    with pytest.raises(ValueError, match=r"horizon=100 with k=4 needs depth 4.*got depth=2"):
        CascadeTree(4, 2, horizon=100)
    loss = RCPLoss(tiny_policy(depth=None, horizon=100))
    with pytest.raises(ValueError, match=r"expected shape \[B, 100, 8\] \(the policy's horizon"):
        loss(observation_batch(2, horizon=64))
