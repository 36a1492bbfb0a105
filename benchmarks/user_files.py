"""A user's own files through ``data.path`` alone: the goals of the LeRobot-and-defaults issue.

Run from the repository root (about an hour on the 2-core machine; each finished run is kept):

    python benchmarks/user_files.py osc       # robomimic-layout Lift file, OSC deltas, no joint velocities
    /tmp/lrvenv/bin/python benchmarks/user_files.py lerobot   # needs lerobot (scripts/install_lerobot.sh)

``osc``: 100 Lift demos collected in ``osc_delta``, rewritten with h5py alone as robomimic lays
its files out (robomimic's observation names, no ``robot0_joint_vel``, no anchor, no ``rcp``
metadata), then ``python recipes/bc_rcp.py data.path=FILE``, evaluated on the 50 report seeds.
Goal: success >= 95%.

``lerobot``: 100 Lift demos (joint positions), the HDF5 file and its LeRobot conversion
(``python -m rcp_modules.data.convert FILE DIR format=lerobot``) each trained with
``data.path`` alone, seed 0, evaluated on the same 50 report seeds. Goal: the LeRobot run's
successes within 2 episodes of the HDF5 run's.

Writes docs/results/user_files.json (each run's command, machine, success, per-episode seeds
and outcomes) and keeps the runs under outputs/user_files/.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np

from rcp_modules.benchmarking import machine
from rcp_modules.files import write_atomic

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "outputs" / "user_files"
RECORD = ROOT / "docs" / "results" / "user_files.json"
DROPPED = ("robot0_joint_vel", "anchor")
"""What the robomimic-layout file leaves out: joint velocities (as robomimic's Lift files of
other origins may) and our anchor."""
ROBOMIMIC_NAMES = {"object-state": "object"}


def python(*argv: str, log: Path) -> None:
    """Run ``python argv`` from the repository root, its output appended to ``log``."""
    log.parent.mkdir(parents=True, exist_ok=True)
    with open(log, "a") as f:
        f.write(f"\n$ python {' '.join(argv)}\n")
        f.flush()
        done = subprocess.run([sys.executable, *argv], cwd=ROOT, stdout=f, stderr=subprocess.STDOUT)
    if done.returncode:
        raise SystemExit(f"python {' '.join(argv)} failed ({done.returncode}): see {log}")


def collect(name: str, *options: str) -> Path:
    path = OUT / f"{name}.hdf5"
    if not path.is_file():
        argv = ["-m", "rcp_modules.data.collect", "env=Lift", "n=100", f"out={path}", *options]
        python(*argv, log=OUT / f"{name}.log")
    return path


def rewrite_as_robomimic(source: Path, out: Path) -> Path:
    """``source``'s demos laid out as robomimic's files, with h5py alone (:data:`DROPPED` left out)."""
    if out.is_file():
        return out
    partial = out.with_suffix(".partial")
    with h5py.File(source, "r") as f, h5py.File(partial, "w") as g:
        data = g.create_group("data")
        data.attrs["env_args"] = f["data"].attrs["env_args"]
        data.attrs["total"] = f["data"].attrs["total"]
        for name, demo in f["data"].items():
            group = data.create_group(name)
            group.attrs["num_samples"] = demo.attrs["num_samples"]
            group.attrs["model_file"] = demo.attrs["model_file"]
            for section in ("obs", "next_obs"):
                for key, value in demo[section].items():
                    if key not in DROPPED:
                        group[f"{section}/{ROBOMIMIC_NAMES.get(key, key)}"] = value[()]
            for key in ("actions", "states", "rewards", "dones"):
                group[key] = demo[key][()]
        for split in ("train", "valid"):
            g[f"mask/{split}"] = f[f"mask/{split}"][()]
    partial.rename(out)
    return out


def train(name: str, data: Path) -> dict:
    """``bc_rcp.py data.path=DATA`` (its run kept under outputs/user_files/NAME), its record."""
    run_dir = OUT / name
    command = [
        "recipes/bc_rcp.py",
        f"data.path={data}",
        "progress=false",
        f"hydra.run.dir={run_dir}",
    ]
    if not (run_dir / "results.json").is_file():
        python(*command, log=OUT / f"{name}.log")
    results = json.loads((run_dir / "results.json").read_text())
    return {
        "command": "python " + " ".join(command),
        "machine": machine(),
        "success": sum(results["episodes"]["success"]),
        "episodes": results["n_episodes"],
        "success_rate": results["success_rate"],
        "ci95": [results["ci95_low"], results["ci95_high"]],
        "train_wall_s": results["train_wall_s"],
        "seeds": results["episodes"]["seeds"],
        "outcomes": results["episodes"]["success"],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("goal", choices=["osc", "lerobot"])
    args = parser.parse_args()
    record = json.loads(RECORD.read_text()) if RECORD.is_file() else {}
    if args.goal == "osc":
        ours = collect("lift_osc_ours", "action_space=osc_delta")
        run = train("osc_rcp", rewrite_as_robomimic(ours, OUT / "lift_osc_robomimic.hdf5"))
        record["osc"] = {**run, "goal": ">= 95%", "holds": run["success_rate"] >= 0.95}
    else:
        hdf5 = collect("lift")
        lerobot = OUT / "lift_lerobot"
        if not lerobot.is_dir():
            python("-m", "rcp_modules.data.convert", str(hdf5), str(lerobot), "format=lerobot", log=OUT / "convert.log")  # fmt: skip
        runs = {
            "hdf5": train("lerobot_hdf5_rcp", hdf5),
            "lerobot": train("lerobot_dir_rcp", lerobot),
        }
        assert runs["hdf5"]["seeds"] == runs["lerobot"]["seeds"]
        gap = runs["lerobot"]["success"] - runs["hdf5"]["success"]
        pairs = np.array([runs[k]["outcomes"] for k in ("lerobot", "hdf5")], dtype=int)
        record["lerobot"] = {
            **runs,
            "difference_episodes": int(gap),
            "only_hdf5_solved": int(((pairs[1] == 1) & (pairs[0] == 0)).sum()),
            "only_lerobot_solved": int(((pairs[0] == 1) & (pairs[1] == 0)).sum()),
            "goal": "within 2 episodes of the HDF5 path",
            "holds": abs(gap) <= 2,
        }
    RECORD.parent.mkdir(parents=True, exist_ok=True)
    write_atomic(RECORD, json.dumps(record, indent=2))
    print(json.dumps({k: {m: v.get(m) for m in ("success", "episodes", "holds")} if isinstance(v, dict) else v for k, v in record.items()}, indent=1))  # fmt: skip


if __name__ == "__main__":
    main()
