"""Where failed episodes stopped: each failure's furthest stage of robosuite's shaped reward.

A cell evaluated with ``eval.reward_shaping=true`` records each episode's largest step reward
(:func:`~rcp_modules.experiments.cells.cell_record`). robosuite's shaped rewards are staged,
each stage a band of values (the env docstrings give them, before the normalisation by
``reward_scale`` that we read them after, with ``reward_scale=1``):

- PickPlace and NutAssembly with one object: reaching in [0, 0.1], grasping 0.35, lifting in
  [0.35, 0.5], hovering over the bin or peg in [0.5, 0.7], success 1.
- TwoArmHandover (halved): arm 0 reaching in [0, 0.125], grasping 0.25, lifting in
  [0.5, 0.625] (arm 1 approaching), both grasping 0.75, handed over 1.

- TwoArmTransport (robosuite has none; ours, :mod:`rcp_modules.envs.staged_rewards`): lid off
  0.2, and trash binned 0.4, and hammer out of the start bin 0.6, and with robot 1 alone 0.8.

A failed episode's furthest stage is the last band its maximum reaches.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from rcp_modules.benchmarking import markdown_table
from rcp_modules.experiments.statistics import in_order

__all__ = ["STAGES", "Stage", "failure_taxonomy", "furthest_stage", "taxonomy_markdown"]


@dataclass(frozen=True)
class Stage:
    """A stage of the task, reached once an episode's largest shaped reward exceeds ``above``."""

    name: str
    above: float


_PICK_AND_PLACE = (
    Stage("reaching", -1.0),
    Stage("grasped", 0.349),
    Stage("lifted", 0.351),
    Stage("over the target", 0.5),
)

STAGES: dict[str, tuple[Stage, ...]] = {
    "PickPlaceCan": _PICK_AND_PLACE,
    "PickPlaceCan-MH": _PICK_AND_PLACE,
    "Square": _PICK_AND_PLACE,
    "Square-MH": _PICK_AND_PLACE,
    "TwoArmHandover": (
        Stage("arm 0 reaching", -1.0),
        Stage("arm 0 grasped", 0.249),
        Stage("lifted, arm 1 reaching", 0.49),
        Stage("both grasping", 0.74),
    ),
    "TwoArmTransport": (
        Stage("lid on", -1.0),
        Stage("lid off", 0.19),
        Stage("trash binned", 0.39),
        Stage("hammer out of its bin", 0.59),
        Stage("hammer with robot 1", 0.79),
    ),
}
"""The stages of each grid task (its ``env=`` name or variant) with a staged shaped reward, in order."""


def furthest_stage(task: str, max_reward: float) -> str:
    """The last of ``task``'s stages a failed episode with largest reward ``max_reward`` reached."""
    reached = [stage.name for stage in STAGES[task] if max_reward > stage.above]
    return reached[-1]


def failure_taxonomy(
    records: Sequence[dict[str, Any]], tasks: Sequence[str] = ()
) -> list[dict[str, Any]]:
    """Per task (``tasks`` order first) and policy with staged rewards: the failed episodes over
    the training seeds, and how many of them stopped at each stage."""
    rows = []
    staged = [r for r in records if r["task"] in STAGES and "max_reward" in r]
    for task in in_order({r["task"] for r in staged}, tasks):
        for policy in sorted({r["policy"] for r in staged if r["task"] == task}):
            group = [r for r in staged if (r["task"], r["policy"]) == (task, policy)]
            stages = {stage.name: 0 for stage in STAGES[task]}
            episodes = 0
            for record in group:
                for ok, reward in zip(record["success"], record["max_reward"], strict=True):
                    episodes += 1
                    if not ok:
                        stages[furthest_stage(task, reward)] += 1
            rows.append(
                {
                    "task": task,
                    "policy": policy,
                    "training_seeds": sorted(r["seed"] for r in group),
                    "episodes": episodes,
                    "failed": sum(stages.values()),
                    "stages": stages,
                }
            )
    return rows


def taxonomy_markdown(rows: Sequence[dict[str, Any]]) -> str:
    """One table per task: per policy, its failed episodes by the furthest stage they reached."""
    tables = []
    for task in dict.fromkeys(r["task"] for r in rows):
        names = [stage.name for stage in STAGES[task]]
        table = markdown_table(
            ["policy", "training seeds", "failed / episodes", *names],
            [
                [
                    r["policy"].upper(),
                    ", ".join(map(str, r["training_seeds"])),
                    f"{r['failed']}/{r['episodes']}",
                    *(r["stages"][name] for name in names),
                ]
                for r in rows
                if r["task"] == task
            ],
        )
        tables.append(f"{task}: failed episodes by the furthest stage they reached\n\n{table}")
    if not tables:
        return ""
    return (
        "Where the failures stopped (the furthest stage of robosuite's shaped reward each failed "
        "episode reached; `rcp_modules/experiments/failure_stages.py`):\n\n"
        + "\n\n".join(tables)
        + "\n\n"
    )
