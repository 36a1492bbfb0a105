"""The latency benchmark's report (rcp_modules.deploy.latency_report): the ratio table (baseline
over RCP in each runtime, and in FLOPs), each row's FLOP bound and the goals read from rows."""

import pytest

from rcp_modules.deploy import latency_report as latency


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


def test_every_row_gets_its_flop_bound_and_the_goals_read_it():
    timed = {
        "RCP base | onnxruntime | state | 16": row(4.0),
        "RCP base | torch compile | state | 16": row(10.0),
        "RCP base | onnxruntime int8 | state | 16": row(2.0),
        "ACT | onnxruntime | state | 16": row(10.0),
        "RCP base | onnxruntime | state | 64": row(20.0),
        "ACT | onnxruntime | state | 64": row(45.0),
    }
    facts = {key: {"params": 1} for key in timed}
    for key in list(timed)[:4]:
        facts[key]["flops"] = 1_100_000_000 if key.startswith("ACT") else 400_000_000
    rows = latency.timed_rows(timed, facts, peak=200.0)  # GFLOP/s: 400 MFLOP take 2 ms at it
    fp32 = rows["RCP base | onnxruntime | state | 16"]
    assert fp32["bound_ms"] == pytest.approx(2.0) and fp32["share_of_bound"] == pytest.approx(0.5)
    assert fp32["gflops"] == pytest.approx(100.0) and fp32["ms_per_action"] == pytest.approx(0.25)
    assert "bound_ms" not in rows["RCP base | onnxruntime | state | 64"]  # no FLOP count
    measured = {goal: (value, holds) for goal, value, holds in latency.goals(rows)}
    assert measured == {
        "RCP base onnxruntime state H=16 >= 50% of its FLOP bound": (pytest.approx(0.5), True),
        "RCP base torch compile state H=16 >= 25% of its FLOP bound": (pytest.approx(0.2), False),
        "RCP base onnxruntime >= 2x faster than ACT (paper size) at H=16 (state)": (
            pytest.approx(2.5),
            True,
        ),
        "RCP base onnxruntime >= 2.5x faster than ACT (paper size) at H=64 (state)": (
            pytest.approx(2.25),
            False,
        ),
        "RCP base onnxruntime int8 >= 1.5x faster than fp32 at H=16 (state; one run of 3)": (
            pytest.approx(2.0),
            True,
        ),
    }
    (line,) = [
        x
        for x in latency.rows_table(rows, 200.0)
        if x.startswith("| RCP base | onnxruntime | state | 16 ")
    ]
    assert line.endswith("| 2.00 |")  # the bound, last
    goals = [{"goal": g, "measured": m, "holds": ok} for g, m, ok in latency.goals(rows)]
    table = latency.goals_table(goals)
    assert "| RCP base onnxruntime state H=16 >= 50% of its FLOP bound | 50.0% | yes |" in table
    assert any(x.endswith("| 2.25x | no |") for x in table)


def test_the_batched_table_has_a_column_per_batch():
    batched = {
        f"RCP base | onnxruntime | {b}": {"chunks_per_s": rate}
        for b, rate in zip(latency.BATCHES, (100.0, 500.0, 2000.0), strict=True)
    }
    assert latency.batched_table(batched)[-1] == "| RCP base | onnxruntime | 100 | 500 | 2000 |"
