"""A markdown table of evaluation results side by side, from run directories' results.json.

    python scripts/success_table.py outputs/results/{lift,stack,can}_state_{small,act}

One row per run, grouped by task: policy, parameters (from the checkpoint), successes with the
95% Wilson interval, mean episode length, training and evaluation seconds; then, per task,
the difference in successes between the policies and whether their intervals overlap.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from rcp_modules.benchmarking import markdown_table
from rcp_modules.train.spec import load_policy


def load_run(run: Path) -> dict:
    results = json.loads((run / "results.json").read_text())
    policy, _ = load_policy(run / "checkpoint.pt")
    results["params"] = sum(p.numel() for p in policy.parameters())
    results["run"] = str(run)
    return results


def table(runs: list[dict]) -> str:
    rows = []
    for r in sorted(runs, key=lambda r: (r["env"], r.get("policy", "rcp"))):
        wins = sum(r["episodes"]["success"])
        rows.append(
            [
                r["env"],
                r.get("policy", "rcp").upper(),
                r["model"],
                f"{r['params'] / 1e6:.1f} M",
                f"{r['success_rate']:.0%} ({wins}/{r['n_episodes']})",
                f"[{r['ci95_low']:.2f}, {r['ci95_high']:.2f}]",
                f"{r['mean_episode_length']:.1f}",
                f"{r['train_steps']}",
                f"{r['train_wall_s']:.0f}",
                f"{r['eval_wall_s']:.0f}",
            ]
        )
    columns = [
        "task", "policy", "preset", "params", "success", "95% Wilson CI",
        "mean episode length", "steps", "train s", "eval s",
    ]  # fmt: skip
    return markdown_table(columns, rows)


def comparisons(runs: list[dict]) -> list[str]:
    by_env: dict[str, dict[str, dict]] = {}
    for r in runs:
        by_env.setdefault(r["env"], {})[r.get("policy", "rcp")] = r
    lines = []
    for env, policies in sorted(by_env.items()):
        if {"rcp", "act"} <= set(policies):
            rcp, act = policies["rcp"], policies["act"]
            if rcp["episodes"]["seeds"] != act["episodes"]["seeds"]:
                lines.append(f"{env}: the runs were evaluated on different seeds")
                continue
            diff = sum(rcp["episodes"]["success"]) - sum(act["episodes"]["success"])
            overlap = rcp["ci95_low"] <= act["ci95_high"] and act["ci95_low"] <= rcp["ci95_high"]
            lines.append(
                f"{env}: RCP - ACT = {diff:+d} of {rcp['n_episodes']} episodes (same seeds); "
                f"intervals {'overlap' if overlap else 'do not overlap'}"
            )
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path, help="run directories with results.json")
    args = parser.parse_args()
    runs = [load_run(run) for run in args.runs]
    print(table(runs))
    print()
    for line in comparisons(runs):
        print(f"- {line}")


if __name__ == "__main__":
    main()
