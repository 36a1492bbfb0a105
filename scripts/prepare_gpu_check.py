"""Get ``benchmarks/gpu_check.py`` ready for a GPU machine with PyTorch and no network: the
wheels it needs beside PyTorch (Python 3.12 builds) and the Lift windows it trains on, in
``.gpu_check/`` (git-ignored), which the device run carries.

    python scripts/prepare_gpu_check.py                  # wheels + windows of the recipe's Lift demos
    python scripts/prepare_gpu_check.py --demos FILE     # windows of another robomimic file
    python scripts/prepare_gpu_check.py --no-wheels      # windows only

The windows are the recipe's (``bc_rcp.py env=Lift``): the same observation keys, horizon and
action space, with the model config it would train. The Lift demos are collected first where the
recipe's demo file is missing (a few minutes). Then, on the GPU machine (docs/export.md):

    python3 -m pip install -q --no-index --no-deps --target /tmp/site .gpu_check/wheels/*.whl
    PYTHONPATH=/tmp/site python3 benchmarks/gpu_check.py --out $OUT
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
from importlib.metadata import version
from pathlib import Path

import torch
from hydra import compose, initialize_config_dir

from rcp_modules.train.recipe import ensure_demos, load_demos, plan_run

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / ".gpu_check"
WHEELS = ("tensordict", "torchrl", "pyvers", "hoptorch")
"""What gpu_check.py imports beyond what the GPU machine's image holds (PyTorch, numpy, h5py,
tqdm, cloudpickle, packaging, zipp), at the versions installed here ..."""
UNPINNED = ("orjson", "importlib_metadata", "lazy-importer")
"""... and tensordict's other needs, at their newest Python 3.12 builds (orjson's version here
has none)."""
PLATFORMS = [f"manylinux_2_{n}_x86_64" for n in (28, 27, 17)] + ["manylinux2014_x86_64"]
LIMIT_MIB = 48  # of the 64 MiB a device run carries, the repo itself taking about 6


def download_wheels(folder: Path) -> list[Path]:
    """The Python 3.12 x86-64 wheels of :data:`WHEELS`, at this environment's versions."""
    folder.mkdir(parents=True, exist_ok=True)
    pins = [f"{name}=={version(name)}" for name in WHEELS] + list(UNPINNED)
    platforms = [arg for p in PLATFORMS for arg in ("--platform", p)]
    command = [
        sys.executable, "-m", "pip", "download", "-q", "--no-deps", "--only-binary=:all:",
        "--python-version", "3.12", "--implementation", "cp", *platforms, "-d", str(folder), *pins,
    ]  # fmt: skip
    subprocess.run(command, check=True)
    return sorted(folder.glob("*.whl"))


def save_windows(demos: Path | None, out: Path, cache_dir: Path) -> Path:
    """The recipe's Lift windows (train and valid) and model config, as plain tensors."""
    with initialize_config_dir(str(ROOT / "recipes" / "config"), version_base=None):
        overrides = ["env=Lift", f"data.cache_dir={cache_dir}"]
        cfg = compose("bc_rcp", [*overrides, *([f"data.path={demos}"] if demos else [])])
    plan = plan_run(cfg)
    path = ensure_demos(plan.cfg, progress=True)
    loaded = load_demos(plan, path)
    if loaded.valid is None:
        raise ValueError(f"{path} has no validation split (mask/valid)")
    saved = {
        "train": loaded.train.to_dict(),
        "valid": loaded.valid.to_dict(),
        "sizes": {"train": len(loaded.train), "valid": len(loaded.valid)},
        "meta": {
            "source": str(path),
            "model": plan.model.to_dict(),
            "state": list(loaded.spec.state),
        },
    }
    out.mkdir(parents=True, exist_ok=True)
    target = out / "lift_windows.pt"
    torch.save(saved, target)
    return target


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--demos", type=Path, default=None, help="default: the recipe's Lift demos")
    parser.add_argument("--out", type=Path, default=OUT)
    parser.add_argument(
        "--cache-dir", type=Path, default=Path(os.environ.get("RCP_DEMO_CACHE", ROOT / "outputs" / "demos")),
        help="where the recipe keeps its demos (data.cache_dir)",
    )  # fmt: skip
    parser.add_argument("--no-wheels", action="store_true")
    args = parser.parse_args()
    windows = save_windows(args.demos, args.out, args.cache_dir)
    files = [windows] + ([] if args.no_wheels else download_wheels(args.out / "wheels"))
    mib = sum(f.stat().st_size for f in files) / 2**20
    for f in files:
        print(f"{f.stat().st_size / 2**20:6.1f} MiB  {f.relative_to(args.out)}")
    if mib > LIMIT_MIB:
        raise SystemExit(f"{args.out}: {mib:.1f} MiB, more than a device run carries ({LIMIT_MIB})")
    print(f"{mib:.1f} MiB in {args.out}: carry it to the GPU machine (docs/export.md)")


if __name__ == "__main__":
    main()
