"""Time sampling training windows from the replay buffer (issue: data, goal < 10 ms).

Run: python benchmarks/sample_windows.py [--demos 100] [--horizon 16] [--batch 64] [--storage tensor]
Collects (or reuses) ``outputs/benchmarks/lift_<demos>.hdf5``, builds the windows of the train
split, then times ``buffer.sample()``: 20 warm-up and 500 timed calls, median and p90,
one process, torch's default threads (printed).
"""

from __future__ import annotations

import argparse
import platform
import statistics
import time
from pathlib import Path

import torch

from rcp_modules.data.buffer import load_windows, make_replay_buffer
from rcp_modules.data.collect import CollectConfig, collect


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--demos", type=int, default=100)
    parser.add_argument("--horizon", type=int, default=16)
    parser.add_argument("--batch", type=int, default=64)
    parser.add_argument("--storage", choices=["tensor", "memmap"], default="tensor")
    parser.add_argument("--calls", type=int, default=500)
    args = parser.parse_args()
    path = Path(f"outputs/benchmarks/lift_{args.demos}.hdf5")
    if not path.exists():
        collect(CollectConfig(env="Lift", n=args.demos, out=str(path)))
    data = load_windows(path, args.horizon, split="train")
    buffer = make_replay_buffer(
        data, args.batch, storage=args.storage, scratch_dir="outputs/benchmarks/memmap"
    )
    for _ in range(20):
        buffer.sample()
    times = []
    for _ in range(args.calls):
        start = time.perf_counter()
        batch = buffer.sample()
        times.append((time.perf_counter() - start) * 1e3)
    times.sort()
    print(
        f"machine: {platform.processor() or platform.machine()}, {torch.get_num_threads()} torch threads"
    )
    print(
        f"{len(data)} windows from {args.demos} Lift demos (train split), H={args.horizon}, storage={args.storage}"
    )
    print(
        f"sample {args.batch} windows: median {statistics.median(times):.3f} ms, p90 {times[int(0.9 * len(times))]:.3f} ms"
    )
    print(
        f"batch keys: {sorted(str(k) for k in batch.keys(include_nested=True, leaves_only=True))[:6]} ..."
    )


if __name__ == "__main__":
    main()
