"""Where a trained run's evaluation time goes, per backend: the actor's calls against the env.

    python benchmarks/eval_time.py outputs/success/Square_rcp_seed0/checkpoint.pt
        [--episodes 5] [--seed-offset 2000000] [--backends torch onnx compile] [--threads 1]
        [--out-dir outputs/eval_time]

Runs the checkpoint's policy as the recipe's evaluation does (its execution, its env, each
episode seeded), once per backend: ``torch`` (eager), ``onnx`` (the family's export, written to
``--out-dir``, on onnxruntime) and ``compile`` (``torch.compile``). A first episode (the seed
after the timed ones) warms each backend up and is not timed: a compiled policy compiles in it.
Prints and writes (``eval_time.{json,md}``) milliseconds per env step in all, in the actor (the
chunk's computation and the executor) and in the rest (the simulator, its controllers, the
env's transforms), and each backend's episodes and successes: the same seeds for each, so that
the outcomes compare.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path

from hydra.utils import get_method
from omegaconf import OmegaConf

from rcp_modules.baselines.registry import family_of
from rcp_modules.benchmarking import machine, markdown_table
from rcp_modules.envs import RobosuiteEnv
from rcp_modules.train.acting import EvalConfig, make_chunk_actor
from rcp_modules.train.episode_timing import time_episodes
from rcp_modules.train.evaluation import EpisodeRunner, history_transforms
from rcp_modules.train.run_config import env_kwargs, eval_config
from rcp_modules.train.spec import load_policy
from rcp_modules.train.threads import configure_threads

BACKENDS = ("torch", "onnx", "compile")


def evaluation_config(cfg, backend: str) -> EvalConfig:
    """The run's own ``eval`` settings (:func:`eval_config`), acting on ``backend`` in this
    process."""
    compiled = backend == "compile"
    return replace(
        eval_config(cfg),
        backend="torch" if compiled else backend,
        compile=compiled,
        workers=1,
        quantize=None,
        video=False,
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoint", type=Path)
    parser.add_argument("--episodes", type=int, default=5)
    parser.add_argument("--seed-offset", type=int, default=2_000_000)
    parser.add_argument("--backends", nargs="+", choices=BACKENDS, default=["torch", "onnx"])
    parser.add_argument("--threads", type=int, default=None, help="torch and onnxruntime threads")
    parser.add_argument("--out-dir", type=Path, default=Path("outputs/eval_time"))
    args = parser.parse_args()
    print(configure_threads(args.threads, "--threads"), flush=True)
    policy, payload = load_policy(args.checkpoint)
    cfg = OmegaConf.create(payload["config"])
    family = family_of(policy)
    args.out_dir.mkdir(parents=True, exist_ok=True)
    onnx_path = args.out_dir / "policy.onnx"
    if "onnx" in args.backends:
        if family.onnx_export is None:
            parser.error(f"--backends onnx: {family.name.upper()} policies have no ONNX export")
        get_method(family.onnx_export)(policy, onnx_path, None)
    seeds = [args.seed_offset + i for i in range(args.episodes)]
    rows, records = [], {}
    for backend in args.backends:
        config = evaluation_config(cfg, backend)
        runner = EpisodeRunner(
            lambda: RobosuiteEnv(**env_kwargs(cfg, evaluation=True)),
            lambda c=config: make_chunk_actor(
                payload["spec"], payload["model"], c, onnx_path, threads=None
            ),
            history_transforms(payload["spec"]),
        )
        try:
            runner.rollout(seeds[-1] + 1)
            timing = time_episodes(runner, seeds)
        finally:
            runner.close()
        ms = timing.per_step_ms()
        records[backend] = {**vars(timing), "per_step_ms": ms}
        rows.append(
            [backend, timing.steps, f"{timing.successes}/{timing.episodes}"]
            + [f"{ms[k]:.2f}" for k in ("total", "actor", "env")]
            + [f"{timing.actor_s / timing.wall_s:.0%}"]
        )
        print(f"{backend}: {ms['total']:.2f} ms per step", flush=True)
    columns = ["backend", "steps", "successes", "ms / step", "actor ms", "env ms", "actor share"]
    lines = [
        f"# Evaluation time per step (`python benchmarks/eval_time.py {' '.join(sys.argv[1:])}`)",
        "",
        f"{machine()}; {payload['config']['env']['name']}, {family.name}, seeds "
        f"{seeds[0]}-{seeds[-1]}, one warm-up episode per backend (not timed).",
        "",
        markdown_table(columns, rows),
    ]
    record = {"machine": machine(), "checkpoint": str(args.checkpoint), "seeds": seeds}
    (args.out_dir / "eval_time.json").write_text(json.dumps({**record, **records}, indent=2))
    (args.out_dir / "eval_time.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
