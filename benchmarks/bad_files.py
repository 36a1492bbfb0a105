"""How fast the recipe refuses a bad demo file: truncated, corrupt, without demos, NaN or inf.

    python benchmarks/bad_files.py outputs/demos/Lift_Panda_100_state_h300_valid0.1_seed0.hdf5 \
        [--recipe bc_rcp] [--out docs/results/bad_files.json]

Each bad file is a copy of the given (good) robomimic file, damaged one way; the last demo is
the one poisoned, so the reader has to get through every other demo first. Each is run through
``python recipes/<recipe>.py data.path=BAD`` as a user would, and timed from the process start
to its exit: the run must fail, name the file in its error, and train nothing.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import h5py
import numpy as np

from rcp_modules.benchmarking import machine, markdown_table
from rcp_modules.data.robomimic import demo_names

ROOT = Path(__file__).resolve().parents[1]


def truncate(path: Path) -> None:
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])


def zero_signature(path: Path) -> None:
    with path.open("r+b") as f:
        f.write(b"\0" * 64)


def remove_demos(path: Path) -> None:
    with h5py.File(path, "a") as f:
        for name in list(f["data"]):
            del f["data"][name]


def poison(key: str, value: float) -> Callable[[Path], None]:
    def damage(path: Path) -> None:
        last = demo_names(path)[-1]
        with h5py.File(path, "a") as f:
            f[f"data/{last}/{key}"][-1, 0] = value

    return damage


DAMAGES = {
    "truncated": truncate,
    "corrupt header": zero_signature,
    "no demos": remove_demos,
    "NaN in actions": poison("actions", np.nan),
    "inf in observations": poison("obs/robot0_eef_pos", np.inf),
}
"""Each bad file this benchmark makes, by what is wrong with it."""


def refusal(recipe: str, path: Path, run_dir: Path) -> dict:
    """Run the recipe on ``path``; its exit code, wall time and its error (the file by its name)."""
    command = [
        sys.executable,
        str(ROOT / "recipes" / f"{recipe}.py"),
        f"data.path={path}",
        f"hydra.run.dir={run_dir}",
        "progress=false",
    ]
    start = time.perf_counter()
    done = subprocess.run(command, capture_output=True, text=True, cwd=ROOT)
    wall = time.perf_counter() - start
    errors = [line for line in done.stderr.splitlines() if "Error: " in line]
    error = errors[-1] if errors else ""
    return {
        "returncode": done.returncode,
        "wall_s": round(wall, 2),
        "error": error.replace(str(path), path.name),
        "names_the_file": str(path) in error,
        "trained": (run_dir / "checkpoint.pt").exists(),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("demos", type=Path, help="a good robomimic HDF5 file to damage")
    parser.add_argument("--recipe", default="bc_rcp")
    parser.add_argument("--out", type=Path, default=None, help="write the record as JSON here")
    args = parser.parse_args()
    rows = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name, damage in DAMAGES.items():
            bad = Path(tmp) / f"{name.replace(' ', '_')}.hdf5"
            shutil.copy(args.demos, bad)
            damage(bad)
            rows[name] = refusal(args.recipe, bad, Path(tmp) / f"run_{bad.stem}")
            print(f"{name}: {rows[name]['wall_s']:.1f} s, {rows[name]['error']}", flush=True)
    refused = all(
        r["returncode"] != 0 and r["names_the_file"] and not r["trained"] for r in rows.values()
    )
    record = {
        "machine": machine(),
        "recipe": args.recipe,
        "source": str(args.demos),
        "demos": len(demo_names(args.demos)),
        "method": "one recipe process per bad file, timed from its start to its exit",
        "rows": rows,
        "all_refused_naming_the_file": refused,
        "slowest_s": max(r["wall_s"] for r in rows.values()),
    }
    table = markdown_table(
        ["bad file", "refused in (s)", "exit code", "names the file", "error"],
        [
            [n, f"{r['wall_s']:.1f}", r["returncode"], r["names_the_file"], r["error"]]
            for n, r in rows.items()
        ],
    )
    print(table)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(record, indent=2))


if __name__ == "__main__":
    main()
