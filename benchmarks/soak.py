"""Soak check: many evaluation episodes in a row, watching memory, file handles and processes.

    python benchmarks/soak.py [--episodes 500] [--horizon 50] [--backend torch|onnx]

Runs ``--episodes`` Lift episodes through the recipe's evaluation loop (``run_episodes`` in
blocks of 50, each with a fresh env; a small untrained RCP policy behind ACT temporal
ensembling) and reports the resident memory every 50 episodes, the open file descriptors and
the child processes. The first 100 episodes are the warm-up (allocator arenas, the
multiprocessing resource tracker that the first rollout starts); exits 1 when memory grows by
more than ``--max-growth-mb`` from episode 100 to the end, or descriptors or child processes
are added after it.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import sys
import tempfile
import time
from pathlib import Path

from rcp_modules.envs import RobosuiteEnv
from rcp_modules.policy.cascade import CascadeActor
from rcp_modules.policy.presets import preset
from rcp_modules.seeds import EVAL_SEED_OFFSET
from rcp_modules.train.acting import executor
from rcp_modules.train.evaluation import run_episodes
from rcp_modules.train.spec import PolicySpec

PAGE = os.sysconf("SC_PAGE_SIZE")


def rss_mb() -> float:
    return int(Path("/proc/self/statm").read_text().split()[1]) * PAGE / 2**20


def open_fds() -> int:
    return len(os.listdir("/proc/self/fd"))


def children() -> list[int]:
    me = str(os.getpid())
    found = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                if (entry / "stat").read_text().split(") ", 1)[1].split()[1] == me:
                    found.append(int(entry.name))
            except (OSError, IndexError):
                continue
    return found


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=500)
    parser.add_argument("--horizon", type=int, default=50)
    parser.add_argument("--backend", choices=["torch", "onnx"], default="torch")
    parser.add_argument("--max-growth-mb", type=float, default=50.0)
    args = parser.parse_args()

    env = RobosuiteEnv("Lift", horizon=args.horizon)
    model = preset("small", embed_dim=64, num_blocks=2, encoder_layers=1)
    spec = PolicySpec.from_data(model, env.fake_tensordict(), ["object-state"], [])
    env.close()
    policy = spec.build().eval()
    chunker = CascadeActor(policy)
    if args.backend == "onnx":
        from rcp_modules.deploy.onnx_export import export_onnx
        from rcp_modules.deploy.onnx_policy import OnnxPolicy

        chunker = OnnxPolicy(export_onnx(policy, Path(tempfile.mkdtemp()) / "soak.onnx", 2))

    samples: list[tuple[int, float]] = []
    start_rss, start = rss_mb(), time.perf_counter()
    seeds = list(range(EVAL_SEED_OFFSET, EVAL_SEED_OFFSET + args.episodes))
    done, warm = 0, None
    for block in range(0, len(seeds), 50):
        part = seeds[block : block + 50]
        run_episodes(
            lambda: RobosuiteEnv("Lift", horizon=args.horizon),
            lambda: executor(chunker, "ensemble", 16, 0.01, 8),
            part,
            progress=False,
        )
        done += len(part)
        samples.append((done, rss_mb()))
        print(f"episodes {done:4d}: RSS {samples[-1][1]:.1f} MiB", flush=True)
        if done == 100:
            warm = (samples[-1][1], open_fds(), children())
    if warm is None:
        raise SystemExit("--episodes must be more than 100 (the first 100 are the warm-up)")
    end_rss, fds_after, children_after = rss_mb(), open_fds(), children()
    growth = end_rss - warm[0]
    names = [Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")[:3] for pid in children_after]
    print(
        f"\n{args.episodes} episodes ({args.backend}, horizon {args.horizon}) in "
        f"{time.perf_counter() - start:.0f} s; RSS {start_rss:.1f} MiB at the start, "
        f"{warm[0]:.1f} after 100 episodes, {end_rss:.1f} at the end (growth after the warm-up: "
        f"{growth:+.1f} MiB, largest sample after it "
        f"{max(r for n, r in samples if n >= 100):.1f}); open file descriptors {warm[1]} after "
        f"the warm-up, {fds_after} at the end; child processes {len(warm[2])} -> "
        f"{len(children_after)} {names} (multiprocessing children: {len(mp.active_children())})"
    )
    leaked = fds_after > warm[1] or len(children_after) > len(warm[2])
    return 1 if growth > args.max_growth_mb or leaked else 0


if __name__ == "__main__":
    sys.exit(main())
