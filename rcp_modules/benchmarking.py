"""Measurement helpers shared by the export tool and ``benchmarks/``: one timing protocol."""

from __future__ import annotations

import contextlib
import os
import platform
import time
from collections.abc import Callable, Mapping
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

__all__ = [
    "ISA_FLAGS",
    "LIFT_PROPRIO",
    "LIFT_STATE",
    "TIMING_PROTOCOL",
    "count_flops",
    "interleaved_median_ms",
    "machine",
    "markdown_table",
    "sgemm_peak_gflops",
]

LIFT_STATE = {
    "robot0_eef_pos": 3,
    "robot0_eef_quat": 4,
    "robot0_gripper_qpos": 2,
    "object-state": 10,
}
"""Lift's low-dimensional observation sizes (``RobosuiteEnv`` specs), for benchmarks without an env."""
LIFT_PROPRIO = ("robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos")


def markdown_table(columns: list[str], rows: list[list[object]]) -> str:
    """A markdown table of ``rows`` (cells formatted with ``str``) under ``columns``."""
    lines = [columns, ["---"] * len(columns), *rows]
    return "\n".join("| " + " | ".join(str(cell) for cell in line) + " |" for line in lines)


ISA_FLAGS = ("avx2", "avx512f", "avx512_vnni", "avx_vnni", "avx512_bf16", "amx_bf16", "amx_int8")
"""The CPU flags that decide fp32, bf16 and int8 kernel speed, as ``/proc/cpuinfo`` names them."""


def machine() -> str:
    """A short description of this CPU, for benchmark records (with its :data:`ISA_FLAGS`)."""
    name = platform.processor() or platform.machine()
    flags: list[str] = []
    with contextlib.suppress(OSError):
        lines = Path("/proc/cpuinfo").read_text().splitlines()
        name = _cpuinfo_field(lines, "model name") or name
        present = set((_cpuinfo_field(lines, "flags") or "").split())
        flags = [flag for flag in ISA_FLAGS if flag in present]
        family, model = (_cpuinfo_field(lines, key) for key in ("cpu family", "model"))
        if family and model:  # a VM may name only the vendor: "AMD EPYC" spans generations
            name = f"{name} (family {family} model {model})"
    described = f"{name}, {os.cpu_count()} logical cores, {platform.system()} {platform.machine()}"
    return f"{described} ({' '.join(flags)})" if flags else described


def _cpuinfo_field(lines: list[str], key: str) -> str | None:
    """The first ``/proc/cpuinfo`` value of ``key`` (the exact field name), or None."""
    for line in lines:
        field, _, value = line.partition(":")
        if field.strip() == key:
            return value.strip()
    return None


ROUNDS, PAUSE_S = 4, 0.5
TIMING_PROTOCOL = (
    f"median of the timed calls; models alternate in {ROUNDS} blocks, each after a "
    f"{PAUSE_S} s pause and its warm-up calls"
)
"""How :func:`interleaved_median_ms` times (with its default rounds and pause), for records."""


def interleaved_median_ms(
    runners: Mapping[str, Callable[[], object]],
    calls: int = 200,
    warmup: int = 20,
    rounds: int = ROUNDS,
    pause_s: float = PAUSE_S,
    progress: bool = False,
) -> dict[str, dict[str, float]]:
    """Median milliseconds per call of each runner, timed in alternating blocks.

    Each of ``rounds`` rounds runs every runner once: a pause (so that the previous runner's
    idle worker threads stop spinning), ``warmup`` untimed calls, then ``calls / rounds`` timed
    ones. A machine that drifts slows every runner alike. Runs under ``torch.inference_mode``.
    ``progress`` shows a bar over the blocks (rounds x runners).
    """
    if calls < 1 or warmup < 0 or rounds < 1:
        raise ValueError(
            f"calls must be >= 1, warmup >= 0, rounds >= 1; got {calls}, {warmup}, {rounds}"
        )
    per_round = -(-calls // rounds)
    times: dict[str, list[float]] = {name: [] for name in runners}
    bar = tqdm(total=rounds * len(runners), desc="timing", unit="block", disable=not progress)
    with torch.inference_mode(), bar:
        for _ in range(rounds):
            for name, run in runners.items():
                bar.set_postfix_str(name, refresh=False)
                time.sleep(pause_s)
                for _ in range(warmup):
                    run()
                for _ in range(per_round):
                    start = time.perf_counter()
                    run()
                    times[name].append(time.perf_counter() - start)
                bar.update()
    return {
        name: {
            "median_ms": float(np.median(t) * 1e3),
            "timed_calls": len(t),
            "warmup_calls": warmup * rounds,
        }
        for name, t in times.items()
    }


def count_flops(run: Callable[[], object]) -> int:
    """FLOPs of matrix products and attention in one call (``torch.utils.flop_counter``)."""
    from torch.utils.flop_counter import FlopCounterMode

    with FlopCounterMode(display=False) as counter:  # not under no_grad: it needs autograd hooks
        run()
    return counter.get_total_flops()


def sgemm_peak_gflops(n: int = 2048, calls: int = 20) -> float:
    """This machine's fp32 matrix-product rate: a median ``n x n`` ``torch.mm``, in GFLOP/s."""
    a, b = torch.randn(n, n), torch.randn(n, n)
    for _ in range(3):
        a @ b
    times = []
    for _ in range(calls):
        start = time.perf_counter()
        a @ b
        times.append(time.perf_counter() - start)
    return 2 * n**3 / float(np.median(times)) / 1e9
