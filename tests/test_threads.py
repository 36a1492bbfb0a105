"""The run's torch threads: train.threads, else OMP_NUM_THREADS, else the cores idle at its start."""

import subprocess
import sys

import pytest

from rcp_modules.train import threads

STAT = """cpu  300 0 100 600 0 0 0 0 0 0
cpu0 100 0 50 850 0 0 0 0 0 0
cpu1 200 0 50 250 0 0 0 0 0 0
intr 12345
"""


def test_proc_stat_gives_busy_and_total_jiffies_per_cpu():
    assert threads._cpu_times(STAT) == {0: (150, 1000), 1: (250, 500)}


def test_the_setting_wins_then_the_environment_then_the_idle_cores(monkeypatch):
    assert threads.choose_threads(3, {"OMP_NUM_THREADS": "1"}) == (3, "train.threads")
    assert threads.choose_threads(None, {"OMP_NUM_THREADS": "2"}) == (2, "OMP_NUM_THREADS")
    with pytest.raises(ValueError, match=r"train\.threads=0: expected a positive count"):
        threads.choose_threads(0)
    monkeypatch.setattr(threads, "usable_cores", lambda: [0, 1, 2, 3])
    monkeypatch.setattr(threads, "physical_cores", lambda cores: 4)
    for busy, expected in [(0.1, 4), (1.0, 3), (2.6, 1), (4.0, 1)]:
        monkeypatch.setattr(threads, "busy_cores", lambda cores, b=busy: b)
        chosen, why = threads.choose_threads(None, {})
        assert chosen == expected and f"{busy:.1f} of 4 cores busy" in why
    monkeypatch.setattr(threads, "physical_cores", lambda cores: 2)  # hyperthreads: torch's 2
    monkeypatch.setattr(threads, "busy_cores", lambda cores: 0.0)
    assert threads.choose_threads(None, {})[0] == 2


def test_a_spinning_process_shows_as_a_busy_core():
    spinner = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    try:
        cores = threads.usable_cores()
        assert threads.busy_cores(cores, interval_s=0.5) >= 0.5
    finally:
        spinner.kill()
        spinner.wait()


def test_the_choice_reaches_torch_through_the_environment():
    code = (
        "import os; os.environ.pop('OMP_NUM_THREADS', None)\n"
        "from rcp_modules.train.threads import configure_threads\n"
        "print(configure_threads(1))\n"
        "import torch; print(torch.get_num_threads())\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.split()[-1] == "1" and "torch threads: 1 (train.threads)" in done.stdout
