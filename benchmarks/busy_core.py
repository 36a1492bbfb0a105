"""The default recipe's training step rate alone and beside one busy core, with the thread rule
(``train.threads=null``, docs/scaling.md "Threads") and with torch's own default (every
physical core), on an idle machine.

    python benchmarks/busy_core.py                  # writes docs/results/busy_core.json
    python benchmarks/busy_core.py --steps 100 --out /tmp/busy_core.json

Each run is ``python recipes/bc_rcp.py env=Lift train.steps=STEPS`` (one evaluation episode of
10 steps, so that the run is its training), its rate ``train_steps / train_wall_s`` from
``results.json``. The load is one Python process spinning on a core, started before the run and
stopped after it. The runs alternate (alone, beside the load) per setting, so that a drifting
machine slows both alike. Goal (issue 48): beside the load, the default's rate >= 40% of alone.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

from rcp_modules.benchmarking import machine
from rcp_modules.files import write_atomic
from rcp_modules.train.threads import physical_cores, usable_cores

ROOT = Path(__file__).resolve().parents[1]
GOAL = 0.4


def step_rate(steps: int, threads: int | None, out_dir: Path) -> dict:
    """One recipe run's training rate, with ``train.threads`` (``None``: the rule)."""
    command = [
        sys.executable, str(ROOT / "recipes" / "bc_rcp.py"), "env=Lift", f"train.steps={steps}",
        f"train.val_every={steps}", "eval.episodes=1", "eval.horizon=10", "progress=false",
        f"hydra.run.dir={out_dir}", *([f"train.threads={threads}"] if threads else []),
    ]  # fmt: skip
    env = {k: v for k, v in os.environ.items() if k != "OMP_NUM_THREADS"}
    done = subprocess.run(command, capture_output=True, text=True, env=env, check=False)
    if done.returncode != 0:
        raise RuntimeError(f"{' '.join(command)} failed:\n{done.stderr[-3000:]}")
    results = json.loads((out_dir / "results.json").read_text())
    chosen = next(
        (line for line in done.stdout.splitlines() if line.startswith("torch threads:")), ""
    )
    return {
        "steps_per_s": results["train_steps"] / results["train_wall_s"],
        "train_wall_s": results["train_wall_s"],
        "threads": chosen,
    }


def measured(steps: int, threads: int | None, work: Path, name: str) -> dict:
    """The rate alone, then beside a spinning process, and their ratio."""
    alone = step_rate(steps, threads, work / f"{name}_alone")
    spinner = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    try:
        loaded = step_rate(steps, threads, work / f"{name}_loaded")
    finally:
        spinner.kill()
        spinner.wait()
    return {"alone": alone, "beside_one_busy_core": loaded,
            "ratio": loaded["steps_per_s"] / alone["steps_per_s"]}  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--out", type=Path, default=ROOT / "docs" / "results" / "busy_core.json")
    args = parser.parse_args()
    torch_default = physical_cores(usable_cores())
    settings = {
        "rule (train.threads=null)": None,
        f"torch default ({torch_default})": torch_default,
    }
    record = {
        "machine": machine(),
        "steps": args.steps,
        "method": __doc__.split("\n\n")[2].replace("\n", " "),
        "goal": f"beside one busy core, the rule's rate >= {GOAL:.0%} of alone",
        "settings": {},
    }
    with tempfile.TemporaryDirectory() as work:
        for name, threads in settings.items():
            print(f"{name}: alone, then beside one busy core", flush=True)
            record["settings"][name] = row = measured(
                args.steps, threads, Path(work), f"t{threads}"
            )
            print(
                f"  {row['alone']['steps_per_s']:.2f} -> "
                f"{row['beside_one_busy_core']['steps_per_s']:.2f} steps/s ({row['ratio']:.0%})"
            )
    rule = record["settings"]["rule (train.threads=null)"]["ratio"]
    record["goal_holds"] = rule >= GOAL
    args.out.parent.mkdir(parents=True, exist_ok=True)
    write_atomic(args.out, json.dumps(record, indent=2) + "\n")
    print(f"goal (>= {GOAL:.0%}): {'holds' if rule >= GOAL else 'missed'} ({rule:.0%}); {args.out}")


if __name__ == "__main__":
    main()
