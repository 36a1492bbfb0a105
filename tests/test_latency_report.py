"""benchmarks/latency.py's ratio table (baseline over RCP in each runtime, and in FLOPs) and
Diffusion Policy's goals."""

import pytest

from tests.helpers import load_script

latency = load_script("benchmarks/latency.py")


def row(ms: float, flops: int | None = None) -> dict:
    return {"median_ms": ms} | ({"flops": flops} if flops is not None else {})


def test_ratio_rows_divide_each_baseline_by_rcp_in_its_runtime_and_in_flops():
    rows = {
        "RCP base | torch eager | state | 16": row(20.0, 400),
        "RCP base | onnxruntime | state | 16": row(5.0, 400),
        "RCP base | onnxruntime int8 | state | 16": row(3.0, 400),
        "ACT | torch eager | state | 16": row(30.0, 1100),
        "ACT | onnxruntime | state | 16": row(10.0, 1100),
        "DP (100 DDPM steps) | torch eager | state | 16": row(200.0, 1800),
        "DP (100 DDPM steps) | onnxruntime | state | 16": row(90.0, 1800),
    }
    (entry,) = latency.ratio_rows(rows)  # one row per RCP onnxruntime fp32 row

    assert (entry["RCP"], entry["ACT"], entry["obs"], entry["H"]) == (
        "RCP base",
        "ACT",
        "state",
        16,
    )
    assert entry["ACT / RCP, onnxruntime"] == pytest.approx(2.0)
    assert entry["ACT / RCP, torch eager"] == pytest.approx(1.5)
    assert entry["ACT / RCP, FLOPs"] == pytest.approx(1100 / 400)
    assert entry["DP-100 / RCP, onnxruntime"] == pytest.approx(18.0)
    assert entry["DP-100 / RCP, FLOPs"] == pytest.approx(4.5)
    assert not any(key.startswith("DP-10 /") for key in entry)


def test_ratio_rows_pair_rcp_small_with_act_small_and_skip_missing_flops():
    rows = {
        "RCP small | onnxruntime | state | 16": row(2.0, 65),
        "ACT small | onnxruntime | state | 16": row(1.6),
        "ACT small | torch eager | state | 16": row(8.0),
        "ACT | onnxruntime | state | 16": row(10.0, 1100),
    }
    (entry,) = latency.ratio_rows(rows)

    assert entry["ACT"] == "ACT small"
    assert entry["ACT / RCP, onnxruntime"] == pytest.approx(0.8)
    assert "ACT / RCP, FLOPs" not in entry  # ACT small has no FLOP count
    assert "ACT / RCP, torch eager" not in entry  # no eager RCP small row


def test_ratio_rows_pair_rcp_small_with_dp_small():
    rows = {
        "RCP small | onnxruntime | state | 16": row(2.0),
        "DP small (10 DDIM steps) | onnxruntime | state | 16": row(30.0),
        "DP (10 DDIM steps) | onnxruntime | state | 16": row(300.0),
    }
    (entry,) = latency.ratio_rows(rows)
    assert entry["DP-10 / RCP, onnxruntime"] == pytest.approx(15.0)


def test_dp_goals_divide_the_paper_size_chains_by_rcp_base_at_h16():
    rows = {
        "RCP base | onnxruntime | state | 16": row(10.0),
        "DP (100 DDPM steps) | onnxruntime | state | 16": row(90.0),
        "DP (10 DDIM steps) | onnxruntime | state | 16": row(11.0),
    }
    (ddpm, ddim) = latency.dp_goals(rows)
    assert ddpm[1:] == (pytest.approx(9.0), False) and "10x faster than DP-100" in ddpm[0]
    assert ddim[1:] == (pytest.approx(1.1), True) and "1x faster than DP-10" in ddim[0]
    assert latency.dp_goals({}) == []
