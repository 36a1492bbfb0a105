import pytest
import torch

from rcp_modules.benchmarking import _cpuinfo_field, count_flops, interleaved_median_ms, machine
from rcp_modules.deploy.onnx_export import export_onnx
from rcp_modules.deploy.onnx_policy import OnnxPolicy
from rcp_modules.deploy.profiling import onnx_op_profile, optimized_node_counts, random_feed
from tests.helpers import tiny_policy


def test_interleaved_timing_alternates_blocks_and_counts_calls():
    order = []
    runners = {"a": lambda: order.append("a"), "b": lambda: order.append("b")}
    timed = interleaved_median_ms(runners, calls=10, warmup=2, rounds=2, pause_s=0.0)
    assert set(timed) == {"a", "b"}
    assert all(t["timed_calls"] == 10 and t["warmup_calls"] == 4 for t in timed.values())
    assert all(t["median_ms"] >= 0 for t in timed.values())
    assert order == (["a"] * 7 + ["b"] * 7) * 2  # 2 warm-up + 5 timed per block
    with pytest.raises(ValueError, match="calls must be >= 1"):
        interleaved_median_ms(runners, calls=0)


def test_flop_count_of_a_matrix_product():
    layer = torch.nn.Linear(64, 32)
    x = torch.randn(5, 64)
    assert count_flops(lambda: layer(x)) == 2 * 5 * 64 * 32


def test_flops_grow_with_depth():
    policy = tiny_policy(depth=2).eval()
    inputs = [torch.randn(1, 8), torch.randn(1, 10)]
    assert 0 < count_flops(lambda: policy(*inputs, depth=1)) < count_flops(lambda: policy(*inputs))


def test_onnx_profile_shares_sum_to_one(tmp_path):
    path = export_onnx(tiny_policy().eval(), tmp_path / "m.onnx", 1)
    profile = onnx_op_profile(path, calls=5)
    ops = {op for op, _, _ in profile.rows}
    assert {"MatMul", "Attention"} <= ops
    assert sum(share for _, _, share in profile.rows) == pytest.approx(1.0)
    assert 0 < profile.kernel_ms < profile.run_ms  # kernels run inside the session's run
    assert list(tmp_path.iterdir()) == [path]  # the profiler's file is cleaned up
    assert "cores" in machine()


def test_cpuinfo_fields_match_whole_names():
    lines = ["model name\t: AMD EPYC", "cpu family\t: 25", "model\t\t: 1", "flags\t: avx2"]
    assert _cpuinfo_field(lines, "model") == "1"  # not "model name"
    assert _cpuinfo_field(lines, "cpu family") == "25"
    assert _cpuinfo_field(lines, "stepping") is None


@pytest.mark.slow  # 13-21 s: an export and onnxruntime's optimised graph
def test_exported_projections_are_gemms(tmp_path):
    """Token rows: every transformer projection runs as one Gemm in onnxruntime's graph."""
    policy = tiny_policy(depth=2).eval()
    blocks, layers, depth = policy.config.num_blocks, policy.config.encoder_layers, 2
    counts = optimized_node_counts(export_onnx(policy, tmp_path / "m.onnx", depth))
    # self + cross per generator block and level, one per encoder layer, the level-0 aggregator
    assert counts["Attention"] == 2 * blocks * depth + layers + 1
    # generator block: QKV, self out, cross query, cross out, 2 FFN; encoder layer: QKV, out, 2 FFN
    assert counts["Gemm"] >= 6 * blocks * depth + 4 * layers


def test_random_feed_matches_the_session_inputs(tmp_path):
    session = OnnxPolicy(export_onnx(tiny_policy().eval(), tmp_path / "m.onnx", 1)).session
    feed = random_feed(session)
    assert [spec.name for spec in session.get_inputs()] == list(feed)
    assert all(x.shape[0] == 1 and x.dtype.name == "float32" for x in feed.values())
    assert session.run(None, feed)[0].shape[0] == 1
