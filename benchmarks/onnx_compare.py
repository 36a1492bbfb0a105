"""Batch-1 onnxruntime latency of several ONNX models timed against each other, interleaved.

    python benchmarks/onnx_compare.py before.onnx after.onnx [--rounds 8] [--calls 400]

For comparing two exports of the same policy (say, from two commits: run the older commit's
``export/to_onnx.py`` in a ``git worktree`` with ``PYTHONPATH`` set to it). The models alternate
in ``--rounds`` blocks, each after a pause and its warm-up calls, so that this VM's drift hits
all of them alike; the repeat over ``--repeats`` whole runs shows how far the medians move.
Prints per model its nodes after onnxruntime's graph optimisations and its median ms per call.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from rcp_modules.benchmarking import interleaved_median_ms, machine, markdown_table
from rcp_modules.deploy.onnx_policy import OnnxPolicy
from rcp_modules.deploy.profiling import optimized_node_counts, random_feed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("models", type=Path, nargs="+")
    parser.add_argument("--rounds", type=int, default=8, help="alternating blocks per run")
    parser.add_argument("--calls", type=int, default=400, help="timed calls per model and run")
    parser.add_argument("--repeats", type=int, default=3, help="whole runs")
    parser.add_argument("--threads", type=int, default=None, help="intra-op threads")
    args = parser.parse_args()
    if len(set(args.models)) != len(args.models):
        parser.error("name each model once (they are timed by path)")
    policies = {path: OnnxPolicy(path, args.threads) for path in args.models}
    runners = {}
    for path, policy in policies.items():
        feed = random_feed(policy.session)
        runners[str(path)] = lambda s=policy.session, f=feed: s.run(None, f)
    medians = {name: [] for name in runners}
    for _ in range(args.repeats):
        timed = interleaved_median_ms(runners, calls=args.calls, rounds=args.rounds)
        for name, t in timed.items():
            medians[name].append(t["median_ms"])
    first = np.median(medians[str(args.models[0])])
    rows = []
    for path in args.models:
        ms = medians[str(path)]
        nodes = sum(optimized_node_counts(path, args.threads).values())
        rows.append(
            [
                path.name,
                nodes,
                " / ".join(f"{m:.2f}" for m in ms),
                f"{np.median(ms):.2f}",
                f"{np.median(ms) / first:.2f}",
            ]
        )
    threads = next(iter(policies.values())).threads
    print(
        f"{machine()}; {threads} intra-op threads; batch 1, random inputs; per run "
        f"{args.calls} timed calls per model in {args.rounds} alternating blocks\n"
    )
    columns = ["model", "nodes (optimised)", "median ms per run", "median", "vs first"]
    print(markdown_table(columns, rows))


if __name__ == "__main__":
    main()
