"""Success of the scripted experts, and of replaying their recorded actions (issue: data).

Run: python benchmarks/expert_success.py [--episodes 100]
     [--tasks Lift Stack PickPlaceCan NutAssemblySquare]
For each task (default: every task with a scripted expert): seeded episodes ``0..N-1`` with the
expert, then each successful demo's actions replayed open loop from its recorded initial MuJoCo
state. Prints a markdown table.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from tqdm import tqdm

from rcp_modules.data.collect import CollectConfig, make_env, record_episode, replay_episode
from rcp_modules.data.experts import EXPERTS


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--tasks", nargs="+", default=list(EXPERTS))
    args = parser.parse_args()
    rows = []
    for task in args.tasks:
        env = make_env(CollectConfig(env=task, n=1))
        start = time.perf_counter()
        demos = [
            record_episode(env, seed) for seed in tqdm(range(args.episodes), desc=f"{task} expert")
        ]
        kept = [d for d in demos if d is not None]
        replayed = sum(
            replay_episode(env, d.states, d.actions) for d in tqdm(kept, desc=f"{task} replay")
        )
        lengths = [len(d) for d in kept]
        rows.append(
            f"| {task} | {len(kept)}/{args.episodes} | {replayed}/{len(kept)} | {np.mean(lengths):.1f} | "
            f"{time.perf_counter() - start:.0f} |"
        )
        env.close()
    print("| task | expert success | replay success | mean demo length | wall s |")
    print("|---|---|---|---|---|")
    print("\n".join(rows))


if __name__ == "__main__":
    main()
