"""int8 exports: the Gemm rewrite keeps the function, the records, the runtime, the bound on the error."""

import json

import numpy as np
import onnx
import pytest
import torch

from rcp_modules.deploy.onnx_export import export_onnx, random_observations
from rcp_modules.deploy.onnx_parity import export_and_check
from rcp_modules.deploy.onnx_policy import OnnxPolicy
from rcp_modules.deploy.quantize import (
    QUANTIZATIONS,
    chunk_differences,
    fold_constants,
    gemms_to_matmuls,
    quantize_int8,
)
from rcp_modules.keys import ACTION_CHUNK
from rcp_modules.policy.normalize import Stats
from tests.helpers import load_to_onnx_cli, observation_batch, tiny_policy

pytest.importorskip("onnxruntime")

INT8_BOUND = 0.1  # of the action's training spread: a loose bound, int8 rounds every product


@pytest.fixture(scope="module")
def policy():
    torch.manual_seed(0)
    policy = tiny_policy().eval()
    generator = torch.Generator().manual_seed(0)
    policy.set_stats(
        {
            key: Stats(torch.randn(n.dim, generator=generator), torch.rand(n.dim) + 0.5)
            for key, n in policy.normalizers.items()
        }
    )
    return policy


@pytest.mark.slow  # 14-21 s; test_int8_export_records_and_runs quantizes by default
def test_gemms_rewritten_as_matmuls_compute_the_same(policy, tmp_path):
    source = export_onnx(policy, tmp_path / "fp32.onnx", 2)
    fold_constants(source, tmp_path / "folded.onnx")
    model = onnx.load(tmp_path / "folded.onnx")
    assert gemms_to_matmuls(model) == sum(n.op_type == "Gemm" for n in onnx.load(source).graph.node)
    assert not any(n.op_type == "Gemm" for n in model.graph.node)
    onnx.save_model(model, tmp_path / "matmul.onnx")
    inputs = [x.numpy() for x in random_observations(policy, 8)]
    expected = OnnxPolicy(source).run(*inputs)
    np.testing.assert_allclose(
        OnnxPolicy(tmp_path / "matmul.onnx").run(*inputs), expected, atol=1e-5
    )


def test_int8_export_records_and_runs(policy, tmp_path):
    observations = {"random": random_observations(policy, 32, torch.Generator().manual_seed(1))}
    record = export_and_check(
        policy, tmp_path / "policy.onnx", 2, observations, timing_calls=8, quantize="int8"
    )
    assert record["model"] == "policy_int8.onnx"
    written = json.loads((tmp_path / "policy_int8.json").read_text())  # the sidecar
    assert written["quantization"] == record["quantization"] and written["model"] == record["model"]
    fp32 = json.loads((tmp_path / "policy.json").read_text())
    assert "quantization" not in fp32 and fp32["max_abs_err"] <= 1e-4
    quantization = record["quantization"]
    assert quantization["type"] == "int8" and quantization["method"] == "dynamic"
    assert quantization["source_model"] == "policy.onnx" and quantization["quantized_matmuls"] > 0
    assert quantization["fp32_matmuls"] >= 3  # the anchor's and object state's embeddings, decoder
    assert record["fp32_max_abs_err"] == fp32["max_abs_err"]
    random = record["parity"]["sources"]["random"]
    assert len(random["max_abs_err_by_action_dim"]) == policy.action_dim
    assert 0 < random["max_err_over_action_std"] <= INT8_BOUND
    latency = record["latency_batch1"]
    assert latency["onnxruntime_fp32_ms"] == fp32["latency_batch1"]["onnxruntime_ms"]
    assert latency["speedup_over_fp32"] == pytest.approx(
        latency["onnxruntime_fp32_ms"] / latency["onnxruntime_ms"]
    )

    runtime = OnnxPolicy(tmp_path / "policy_int8.onnx")  # what eval.backend=onnx runs
    assert runtime.metadata["quantization"] == "int8" and runtime.action_horizon == 16
    assert any(n.op_type == "MatMulInteger" for n in onnx.load(runtime.path).graph.node)
    td = observation_batch(4)
    chunk = runtime(td.clone())[ACTION_CHUNK]
    expected = OnnxPolicy(tmp_path / "policy.onnx")(td.clone())[ACTION_CHUNK]
    std = policy.action_normalizer.std
    assert chunk.shape == (4, 16, 8)
    assert ((chunk - expected).abs() / std).max() <= INT8_BOUND


@pytest.mark.slow  # 16 s
def test_quantized_tolerance_and_unknown_quantization(policy, tmp_path):
    observations = {"random": random_observations(policy, 8)}
    with pytest.raises(ValueError, match=r"policy_int8.onnx: onnxruntime differs from PyTorch"):
        export_and_check(
            policy,
            tmp_path / "policy.onnx",
            2,
            observations,
            timing_calls=0,
            quantize="int8",
            quantized_tolerance=1e-9,
        )
    assert (tmp_path / "policy_int8.json").is_file()  # written before the error
    with pytest.raises(ValueError, match=r"quantize must be one of \('int8', 'int8_channel'\)"):
        export_and_check(policy, tmp_path / "x.onnx", 2, quantize="int4")


def test_chunk_differences_separate_joints_from_the_gripper_and_count_sign_flips():
    reference = np.zeros((2, 4, 3), dtype=np.float32)
    reference[..., -1] = 1.0
    other = reference.copy()
    other[0, 1, 0] = 0.5
    other[1, 2, -1] = -0.25
    other[1, 3, -1] = 0.5
    differences = chunk_differences(reference, other)
    assert differences["joint_max_abs_err"] == pytest.approx(0.5)
    assert differences["joint_mean_abs_err"] == pytest.approx(0.5 / 16)
    assert differences["gripper_max_abs_err"] == pytest.approx(1.25)
    assert differences["gripper_mean_abs_err"] == pytest.approx(1.75 / 8)
    assert differences["gripper_sign_flips"] == pytest.approx(1 / 8)
    with pytest.raises(ValueError, match="differ"):
        chunk_differences(reference, other[:1])


@pytest.mark.slow  # 19 s
def test_per_channel_quantization_is_named_in_its_file_record_and_graph(policy, tmp_path):
    observations = {"random": random_observations(policy, 8, torch.Generator().manual_seed(2))}
    record = export_and_check(
        policy, tmp_path / "policy.onnx", 2, observations, timing_calls=0, quantize="int8_channel"
    )
    assert record["model"] == "policy_int8_channel.onnx"
    quantization = record["quantization"]
    assert quantization["name"] == "int8_channel" and quantization["per_channel"] is True
    assert quantization["weights"].startswith("int8, per channel")
    runtime = OnnxPolicy(tmp_path / "policy_int8_channel.onnx")
    assert runtime.metadata["quantization"] == "int8_channel"
    per_tensor = quantize_int8(tmp_path / "policy.onnx", tmp_path / "per_tensor.onnx")
    assert per_tensor["name"] == "int8" and per_tensor["per_channel"] is False


def test_the_recipe_and_the_cli_take_exactly_the_exporters_quantizations():
    from rcp_modules.train.acting import EvalConfig

    cli = load_to_onnx_cli()
    for name in QUANTIZATIONS:
        assert EvalConfig(backend="onnx", quantize=name).quantize == name
        assert cli.parse_args(["--quantize", name]).quantize == name
    with pytest.raises(ValueError, match="must be null or one of"):
        EvalConfig(backend="onnx", quantize="int4")
    with pytest.raises(SystemExit):
        cli.parse_args(["--quantize", "int4"])
