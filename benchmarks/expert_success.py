"""Success of the scripted experts, and of replaying their recorded actions (issue: data).

Run: python benchmarks/expert_success.py [--episodes 100]
     [--tasks Lift Stack PickPlaceCan NutAssemblySquare] [--action-space joint_position|osc_delta]
     [--operators scripted|mixed]
For each task (default: every task with a scripted expert): seeded episodes ``0..N-1`` with the
expert, then each successful demo's actions replayed open loop twice: from its recorded initial
MuJoCo state in our env (``replay``), and by robomimic's playback procedure (``robomimic
playback``: the env rebuilt from the file's ``env_args`` alone, reset to the demo's
``model_file`` and first state, as robomimic's ``playback_dataset.py`` does). Prints a markdown
table, then the seeds each expert failed. ``--operators mixed`` demonstrates seed ``s`` as the
collect CLI does (:func:`~rcp_modules.data.operators.operator_for`) and counts the kept demos
with a missed first grasp.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from tqdm import tqdm

from rcp_modules.data.collect import (
    CollectConfig,
    env_args,
    make_env,
    record_episode,
    replay_episode,
)
from rcp_modules.data.experts import EXPERTS
from rcp_modules.data.operators import operator_for, operator_sets
from rcp_modules.data.playback import make_env_from_metadata, play_back


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--tasks", nargs="+", default=list(EXPERTS))
    parser.add_argument(
        "--action-space", default="joint_position", choices=["joint_position", "osc_delta"]
    )
    parser.add_argument("--operators", default="scripted", choices=operator_sets())
    args = parser.parse_args()
    rows, failed = [], {}
    for task in args.tasks:
        config = CollectConfig(env=task, n=1, action_space=args.action_space)
        env = make_env(config)
        start = time.perf_counter()
        demos = [
            record_episode(env, seed, operator_for(args.operators, seed))
            for seed in tqdm(range(args.episodes), desc=f"{task} expert")
        ]
        kept = [d for d in demos if d is not None]
        failed[task] = [seed for seed, d in enumerate(demos) if d is None]
        replayed = sum(
            replay_episode(env, d.states, d.actions) for d in tqdm(kept, desc=f"{task} replay")
        )
        playback_env = make_env_from_metadata(env_args(config))
        played = sum(
            play_back(playback_env, d.model_file, d.states, d.actions)
            for d in tqdm(kept, desc=f"{task} robomimic playback")
        )
        playback_env.close()
        lengths = [len(d) for d in kept]
        missed = sum(d.attrs.get("missed_grasps", 0) > 0 for d in kept)
        rows.append(
            f"| {task} | {args.action_space} | {args.operators} | {len(kept)}/{args.episodes} | "
            f"{missed} | {replayed}/{len(kept)} | {played}/{len(kept)} | {np.mean(lengths):.1f} | "
            f"{time.perf_counter() - start:.0f} |"
        )
        env.close()
    print(
        "| task | action space | operators | expert success | with a missed first grasp "
        "| replay success | robomimic playback | mean demo length | wall s |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    print("\n".join(rows))
    for task, seeds in failed.items():
        print(f"{task}: the expert failed seeds {seeds}" if seeds else f"{task}: no failed seed")


if __name__ == "__main__":
    main()
