"""How many threads a run's torch takes, chosen before torch loads (docs/scaling.md "Threads").

torch's default is every physical core. Beside another busy process that is the worst choice:
each parallel region waits for the thread that shares a core, and a 2-core machine with one core
busy trained about ten times slower than alone. So a run takes, in this order: ``train.threads``
when set; ``OMP_NUM_THREADS`` when the environment sets it (the grid does, one per cell); else
the cores idle when it starts, at least one and at most torch's default.

Nothing here imports torch: the recipes call :func:`configure_threads` first, and torch reads
``OMP_NUM_THREADS`` when it loads.
"""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Mapping
from pathlib import Path

__all__ = ["busy_cores", "choose_threads", "configure_threads", "physical_cores", "usable_cores"]

SAMPLE_S = 0.3
"""How long :func:`busy_cores` watches the cores."""


def usable_cores() -> list[int]:
    """The logical CPUs this process may run on."""
    if hasattr(os, "sched_getaffinity"):
        return sorted(os.sched_getaffinity(0))
    return list(range(os.cpu_count() or 1))


def physical_cores(cores: list[int]) -> int:
    """How many physical cores ``cores`` span (hyperthreads of one core count once), as torch
    counts them for its default; ``len(cores)`` where the topology is not readable."""
    found = set()
    for cpu in cores:
        topology = Path(f"/sys/devices/system/cpu/cpu{cpu}/topology")
        try:
            package = (topology / "physical_package_id").read_text().strip()
            core = (topology / "core_id").read_text().strip()
        except OSError:
            return len(cores)
        found.add((package, core))
    return len(found) or len(cores)


def _cpu_times(stat: str) -> dict[int, tuple[int, int]]:
    """``/proc/stat``'s per-CPU (busy, total) jiffies."""
    times = {}
    for line in stat.splitlines():
        name, *fields = line.split()
        if not name.startswith("cpu") or name == "cpu":
            continue
        values = [int(v) for v in fields[:8]]  # user nice system idle iowait irq softirq steal
        idle = values[3] + values[4]
        times[int(name[3:])] = (sum(values) - idle, sum(values))
    return times


def busy_cores(cores: list[int], interval_s: float = SAMPLE_S) -> float:
    """How many of ``cores`` other processes kept busy over ``interval_s`` (from ``/proc/stat``;
    0.0 where it is not readable)."""
    stat = Path("/proc/stat")
    try:
        before = _cpu_times(stat.read_text())
        time.sleep(interval_s)
        after = _cpu_times(stat.read_text())
    except OSError:
        return 0.0
    busy = 0.0
    for cpu in cores:
        if cpu in before and cpu in after:
            work, total = (a - b for a, b in zip(after[cpu], before[cpu], strict=True))
            busy += work / total if total > 0 else 0.0
    return busy


def choose_threads(
    configured: int | None,
    environ: Mapping[str, str] = os.environ,
    setting: str = "train.threads",
) -> tuple[int, str]:
    """The run's torch threads and why (the module's rule); ``setting`` names the option that
    sets ``configured``."""
    if configured is not None:
        if int(configured) < 1:
            raise ValueError(f"{setting}={configured}: expected a positive count or null")
        return int(configured), setting
    if environ.get("OMP_NUM_THREADS", "").isdigit() and int(environ["OMP_NUM_THREADS"]) > 0:
        return int(environ["OMP_NUM_THREADS"]), "OMP_NUM_THREADS"
    cores = usable_cores()
    default, busy = physical_cores(cores), busy_cores(cores)
    threads = max(1, min(default, round(len(cores) - busy)))
    why = f"{busy:.1f} of {len(cores)} cores busy when the run started; set {setting} to choose"
    return threads, why


def configure_threads(configured: int | None, setting: str = "train.threads") -> str:
    """Choose the run's threads (:func:`choose_threads`) and set ``OMP_NUM_THREADS`` for torch to
    read when it loads (or set them, where it has); the line the recipe prints."""
    threads, why = choose_threads(configured, setting=setting)
    os.environ["OMP_NUM_THREADS"] = str(threads)
    if "torch" in sys.modules:  # loaded already: too late for the environment
        sys.modules["torch"].set_num_threads(threads)
    return f"torch threads: {threads} ({why})"
