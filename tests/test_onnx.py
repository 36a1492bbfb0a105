"""ONNX export: parity with PyTorch at every depth, the onnxruntime actor, the export CLI."""

import json
import re
from pathlib import Path

import numpy as np
import onnx
import pytest
import torch

from rcp_modules.data.buffer import load_observations, load_windows
from rcp_modules.data.collect import main as collect
from rcp_modules.deploy.onnx_export import OPSET, export_onnx, output_timesteps, random_observations
from rcp_modules.deploy.onnx_parity import max_abs_error
from rcp_modules.deploy.onnx_policy import OnnxPolicy
from rcp_modules.keys import ACTION, ACTION_CHUNK, ANCHOR_NAME, flat_name
from rcp_modules.policy.presets import preset
from rcp_modules.train.checkpoint import save_checkpoint
from rcp_modules.train.spec import PolicySpec, fit_normalization
from tests.helpers import load_to_onnx_cli, observation_batch, tiny_policy

STATE = ["robot0_eef_pos", "robot0_gripper_qpos", "object-state"]
CAMERA = "agentview_image"
TOLERANCE = 1e-4


def tiny_config(depth: int):
    return preset("small", depth=depth, embed_dim=32, num_heads=4, num_blocks=2, encoder_layers=1)


@pytest.fixture(scope="module")
def demos(tmp_path_factory) -> Path:
    """Three scripted Lift demos with a 32x32 agentview camera (about 150 steps)."""
    path = tmp_path_factory.mktemp("demos") / "lift.hdf5"
    collect(
        ["env=Lift", "n=3", f"out={path}", "progress=false", "cameras=[agentview]", "image_size=32"]
    )
    return path


def trained_like(demos: Path, depth: int, cameras: list[str]):
    """A random-weight policy with the dataset's shapes and normalisation statistics."""
    windows = load_windows(demos, 4**depth, None, [*STATE, *cameras, ANCHOR_NAME])
    policy = PolicySpec.from_data(tiny_config(depth), windows, STATE, cameras).build()
    fit_normalization(policy, windows)
    return policy.eval()


@pytest.fixture(scope="module")
def state_policy(demos):
    return trained_like(demos, 3, [])


@pytest.fixture(scope="module")
def camera_policy(demos):
    return trained_like(demos, 3, [CAMERA])


@pytest.mark.parametrize(
    ("kind", "depth"),
    [
        ("state", 2),
        # the other depths export the same modules unrolled otherwise, 15-35 s each; cameras
        # export by default in test_images.py (centre crop, keypoint tokens)
        *(
            pytest.param(kind, depth, marks=pytest.mark.slow)
            for kind, depth in [
                ("state", 1),
                ("state", 3),
                ("camera", 1),
                ("camera", 2),
                ("camera", 3),
            ]
        ),
    ],
)
def test_onnxruntime_matches_eager(kind, depth, state_policy, camera_policy, demos, tmp_path):
    policy = state_policy if kind == "state" else camera_policy
    path = export_onnx(policy, tmp_path / "model.onnx", depth)
    onnx.checker.check_model(onnx.load(path), full_check=True)
    runtime = OnnxPolicy(path)
    steps = load_observations(demos, [*STATE, CAMERA, ANCHOR_NAME], 100)
    dataset = [steps.get(key) for key in policy.in_keys]
    random = random_observations(policy, 100, torch.Generator().manual_seed(depth))
    for source, observations in (("random", random), ("dataset", dataset)):
        errors = max_abs_error(policy, runtime.run, observations, depth, batch_sizes=(1, 8))
        assert set(errors) == {1, 8}
        assert max(errors.values()) <= TOLERANCE, (source, errors)
    assert runtime.horizon == 4**depth
    assert runtime.metadata["depth"] == depth
    assert runtime.metadata["output_timesteps"] == output_timesteps(policy, depth)


def test_graph_contract(state_policy, tmp_path):
    """Inputs named after the TensorDict keys with a dynamic batch axis; opset and metadata."""
    model = onnx.load(export_onnx(state_policy, tmp_path / "m.onnx", 2))
    names = [i.name for i in model.graph.input]
    assert names == [flat_name(k) for k in state_policy.in_keys]
    assert names[0] == "observation.anchor"
    for graph_input in model.graph.input:
        assert graph_input.type.tensor_type.shape.dim[0].dim_param == "batch"
    (output,) = model.graph.output
    assert output.name == ACTION_CHUNK
    assert [d.dim_value for d in output.type.tensor_type.shape.dim[1:]] == [16, 8]
    assert {o.version for o in model.opset_import if o.domain in ("", "ai.onnx")} == {OPSET}
    assert any(node.op_type == "Attention" for node in model.graph.node)
    meta = {p.key: json.loads(p.value) for p in model.metadata_props}
    assert meta["rcp.depth"] == 2 and meta["rcp.model_depth"] == 3 and meta["rcp.k"] == 4


def test_shallower_depth_gives_the_coarse_anchors(state_policy, tmp_path):
    """Depth 1 of a depth-3 model: the level-0 anchors, at steps 0, 16, 32, 48 of 64."""
    runtime = OnnxPolicy(export_onnx(state_policy, tmp_path / "d1.onnx", 1))
    inputs = random_observations(state_policy, 3)
    coarse = runtime.run(*(x.numpy() for x in inputs))  # [3, 4, A]
    assert runtime.metadata["output_timesteps"] == [0, 16, 32, 48]
    assert coarse.shape == (3, 4, state_policy.action_dim)
    with torch.no_grad():  # the level-0 output of the full cascade
        memory, anchor, _ = state_policy.prepare(*inputs)
        level0 = state_policy.unroll(memory, anchor)[0].flatten(1, 2)
    expected = state_policy.action_normalizer.inverse(level0).numpy()
    np.testing.assert_allclose(coarse, expected, atol=TOLERANCE)
    # Coarse anchors are not consecutive actions: the executors refuse them.
    from rcp_modules.train.acting import chunker_horizon

    with pytest.raises(ValueError, match=r"exported at depth 1 of 3.*export the full depth"):
        chunker_horizon(runtime)


def test_export_rejects_a_depth_the_model_cannot_produce(tmp_path):
    policy = tiny_policy(depth=2)
    for depth in (0, 3):
        with pytest.raises(ValueError, match=rf"depth must be in \[1, 2\].*got {depth}"):
            export_onnx(policy, tmp_path / "bad.onnx", depth)
    assert not (tmp_path / "bad.onnx").exists()


@pytest.mark.slow  # 15-20 s each: the residual decoder's export
@pytest.mark.parametrize("residual_dims", [None, [0, 1, 2, 4, 5, 6]])
def test_start_residual_cascade_matches_eager(tmp_path, residual_dims):
    policy = tiny_policy(start_residual=True, residual_dims=residual_dims).eval()
    runtime = OnnxPolicy(export_onnx(policy, tmp_path / "residual.onnx", 2))
    inputs = random_observations(policy, 3)
    with torch.no_grad():
        expected = policy(*inputs).numpy()
    np.testing.assert_allclose(runtime.run(*(x.numpy() for x in inputs)), expected, atol=TOLERANCE)


@pytest.fixture(scope="module")
def tiny_runtime(tmp_path_factory):
    policy = tiny_policy().eval()
    path = export_onnx(policy, tmp_path_factory.mktemp("onnx") / "tiny.onnx", 2)
    return policy, OnnxPolicy(path)


@pytest.mark.parametrize("batch", [(), (3,), (2, 3)])
def test_onnx_actor_in_tensordict_any_batch_shape(tiny_runtime, batch):
    policy, runtime = tiny_runtime
    td = observation_batch(6).reshape(2, 3)
    td = td[0, 0] if batch == () else td[0] if batch == (3,) else td
    chunk = runtime(td.clone())[ACTION_CHUNK]
    assert chunk.shape == (*batch, 16, 8) and chunk.dtype == torch.float32
    with torch.no_grad():
        expected = policy(*(td.get(k) for k in policy.in_keys))
    torch.testing.assert_close(chunk, expected, atol=TOLERANCE, rtol=0)


def test_onnx_actor_rejects_bad_observations(tiny_runtime):
    _, runtime = tiny_runtime
    td = observation_batch(2)
    wrong_shape = td.clone()
    wrong_shape["observation", "object-state"] = torch.randn(2, 9)
    with pytest.raises(
        ValueError, match=r"'object-state'\): expected shape \[\.\.\., 10\], got \[2, 9\]"
    ):
        runtime(wrong_shape)
    wrong_dtype = td.clone()
    wrong_dtype["observation", "object-state"] = torch.randn(2, 10, dtype=torch.float64)
    with pytest.raises(
        ValueError, match=r"'object-state'\): expected dtype torch.float32, got torch.float64"
    ):
        runtime(wrong_dtype)
    missing = td.clone().exclude(("observation", "anchor"))
    with pytest.raises(
        ValueError,
        match=r"missing observation keys \[\('observation', 'anchor'\)\].*\[\.\.\., 8\] float32",
    ):
        runtime(missing)
    with pytest.raises(ValueError, match=r"expected 2 inputs"):
        runtime.run(np.zeros((1, 8), np.float32))


def test_onnx_actor_rejects_missing_or_foreign_files(tmp_path):
    with pytest.raises(FileNotFoundError, match="no such ONNX model"):
        OnnxPolicy(tmp_path / "absent.onnx")
    (tmp_path / "junk.onnx").write_bytes(b"not a model")
    with pytest.raises(ValueError, match="not a loadable ONNX model"):
        OnnxPolicy(tmp_path / "junk.onnx")


@pytest.mark.parametrize(
    "execution", ["ensemble", pytest.param("open_loop", marks=pytest.mark.slow)]
)
def test_onnx_actor_drives_the_env_like_the_torch_actor(execution, tmp_path):
    """Same seed, same execution: the onnxruntime rollout takes the PyTorch rollout's actions."""
    from torchrl.envs import InitTracker, TransformedEnv

    from rcp_modules.envs import RobosuiteEnv
    from rcp_modules.policy.cascade import CascadeActor
    from rcp_modules.train.acting import executor

    env = TransformedEnv(RobosuiteEnv("Lift", horizon=12), InitTracker())
    policy = PolicySpec.from_data(tiny_config(2), env.fake_tensordict(), STATE, []).build().eval()
    runtime = OnnxPolicy(export_onnx(policy, tmp_path / "lift.onnx", 2))
    actions = {}
    for name, chunker in (("torch", CascadeActor(policy)), ("onnx", runtime)):
        env.set_seed(1_000_000)
        actor = executor(chunker, execution, 16, decay=0.01, replan_every=8)
        with torch.no_grad():
            actions[name] = env.rollout(12, actor, break_when_any_done=False)[ACTION]
    env.close()
    assert actions["onnx"].shape == (12, policy.action_dim)
    torch.testing.assert_close(actions["onnx"], actions["torch"], atol=1e-4, rtol=0)


@pytest.fixture(scope="module")
def checkpoint(demos, tmp_path_factory):
    """A checkpoint shaped like the recipe's (spec, weights, config) for a state policy."""
    from omegaconf import OmegaConf

    policy = trained_like(demos, 2, [])
    config = OmegaConf.to_container(load_to_onnx_cli().recipe_config("Lift", "small", "state"))
    config["env"]["proprio_keys"] = ["robot0_eef_pos", "robot0_gripper_qpos"]
    spec = PolicySpec(
        model=policy.config.to_dict(),
        action_dim=policy.action_dim,
        state={n: policy.observation_encoder.state_shapes[("observation", n)] for n in STATE},
    )
    path = tmp_path_factory.mktemp("run") / "checkpoint.pt"
    save_checkpoint(path, {"spec": spec.to_dict(), "model": policy.state_dict(), "config": config})
    return path


def test_cli_verifies_a_checkpoint_and_writes_the_record(checkpoint, demos, tmp_path, capsys):
    cli = load_to_onnx_cli()
    out = tmp_path / "policy.onnx"
    args = ["--checkpoint", str(checkpoint), "--depth", "2", "--verify", "--data", str(demos)]
    assert cli.run([*args, "--out", str(out), "--timing-calls", "20"]) == 0
    record = json.loads(out.with_suffix(".json").read_text())
    assert record["depth"] == 2 and record["horizon"] == 16 and record["opset"] == OPSET
    assert record["parent_latents"] is True
    names = [f"observation.{n}" for n in ["anchor", *STATE]]
    assert [i["name"] for i in record["inputs"]] == names
    assert record["inputs"][-1]["shape"] == ["batch", 10]
    assert record["output"]["shape"] == ["batch", 16, record["output"]["shape"][-1]]
    assert set(record["parity"]["sources"]) == {"random", "dataset"}
    assert all(p["n"] == 100 for p in record["parity"]["sources"].values())
    assert 0 <= record["max_abs_err"] <= TOLERANCE
    latency = record["latency_batch1"]
    assert latency["timed_calls"] >= 20 and latency["torch_eager_ms"] > 0
    assert latency["onnxruntime_ms"] > 0 and latency["onnxruntime_intra_op_threads"] >= 1
    printed = capsys.readouterr().out
    assert "parity: max abs err" in printed and "onnxruntime" in printed


@pytest.mark.slow  # 21 s
def test_cli_null_parent_latents_exports_and_verifies_that_cascade(checkpoint, demos, tmp_path):
    out = tmp_path / "null.onnx"
    args = ["--checkpoint", str(checkpoint), "--verify", "--data", str(demos), "--out", str(out)]
    assert load_to_onnx_cli().run([*args, "--null-parent-latents", "--timing-calls", "0"]) == 0
    record = json.loads(out.with_suffix(".json").read_text())
    assert record["parent_latents"] is False and record["max_abs_err"] <= TOLERANCE
    assert OnnxPolicy(out).metadata["parent_latents"] is False


@pytest.mark.slow  # 31 s: two exports through the CLI
def test_cli_quantize_int8_writes_both_models(checkpoint, demos, tmp_path, capsys):
    out = tmp_path / "policy.onnx"
    args = ["--checkpoint", str(checkpoint), "--verify", "--data", str(demos), "--out", str(out)]
    assert load_to_onnx_cli().run([*args, "--quantize", "int8", "--timing-calls", "8"]) == 0
    fp32 = json.loads(out.with_suffix(".json").read_text())
    int8 = json.loads((tmp_path / "policy_int8.json").read_text())
    assert "quantization" not in fp32 and fp32["max_abs_err"] <= TOLERANCE
    assert int8["quantization"]["type"] == "int8" and int8["model"] == "policy_int8.onnx"
    assert set(int8["parity"]["sources"]) == {"random", "dataset"}
    assert int8["parity"]["units"] == "raw action" and int8["max_abs_err"] > 0
    assert int8["latency_batch1"]["onnxruntime_fp32_ms"] == fp32["latency_batch1"]["onnxruntime_ms"]
    printed = capsys.readouterr().out
    assert f"wrote {tmp_path / 'policy_int8.onnx'}" in printed and "over fp32" in printed


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--depth", "3"], r"depth must be in \[1, 2\] for a model trained with depth 2, got 3"),
        (["--depth", "0"], r"depth must be in \[1, 2\]"),
        (["--checkpoint", "{tmp}/absent.pt"], r"absent.pt: no such checkpoint"),
        (["--checkpoint", "{tmp}/foreign.pt"], r"foreign.pt: not an rcp checkpoint"),
        (["--checkpoint", "{tmp}/junk.pt"], r"junk.pt: not a readable checkpoint"),
        (
            ["--checkpoint", "{tmp}/empty_run.pt"],
            r"empty_run.pt: an rcp checkpoint without a policy",
        ),
    ],
)
def test_cli_bad_input_is_one_line_and_exit_2(args, message, tmp_path, capsys, checkpoint):
    torch.save({"weights": torch.zeros(2)}, tmp_path / "foreign.pt")
    (tmp_path / "junk.pt").write_bytes(b"\x00" * 64)
    save_checkpoint(tmp_path / "empty_run.pt", {"step": 3})
    args = [a.format(tmp=tmp_path) for a in args]
    if "--checkpoint" not in args:
        args += ["--checkpoint", str(checkpoint)]
    assert load_to_onnx_cli().run([*args, "--out", str(tmp_path / "x.onnx")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("to_onnx.py: error: ")
    assert re.search(message, err), err
    assert not (tmp_path / "x.onnx").exists()
