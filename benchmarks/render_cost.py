"""The simulator's cost per env step with and without cameras, and with fast rendering.

    python benchmarks/render_cost.py [--task Lift] [--steps 50] [--size 84]

One process, one torch thread, zero actions from a seeded reset: milliseconds per ``env.step``
of ``RobosuiteEnv`` without cameras, with ``obs=rgb``'s two cameras as robosuite renders them,
and with ``fast_render=True`` (no reflections), each set timed in turn three times (the
median is printed) so that drift hits all alike.
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch

from rcp_modules.benchmarking import machine
from rcp_modules.envs import RobosuiteEnv
from rcp_modules.keys import ACTION

CAMERAS = ["agentview", "robot0_eye_in_hand"]


def step_ms(env: RobosuiteEnv, steps: int) -> float:
    """Milliseconds per step over ``steps`` zero-action steps from the seed-0 reset."""
    env.set_seed(0)
    td = env.reset()
    start = time.perf_counter()
    for _ in range(steps):
        td[ACTION] = env.action_spec.zero()
        td = env.step(td)["next"]
    return (time.perf_counter() - start) / steps * 1000


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="Lift")
    parser.add_argument("--steps", type=int, default=50)
    parser.add_argument("--size", type=int, default=84)
    args = parser.parse_args()
    torch.set_num_threads(1)
    settings = {
        "no cameras": {},
        "2 cameras": {"cameras": CAMERAS},
        "2 cameras, fast_render": {"cameras": CAMERAS, "fast_render": True},
    }
    envs = {
        name: RobosuiteEnv(args.task, image_size=args.size, seed=0, **kwargs)
        for name, kwargs in settings.items()
    }
    times: dict[str, list[float]] = {name: [] for name in envs}
    for _ in range(3):
        for name, env in envs.items():
            times[name].append(step_ms(env, args.steps))
    print(f"{machine()}; {args.task}, {args.size}x{args.size}, {args.steps} steps, 1 thread\n")
    print("| env | ms per step |\n|---|---|")
    for name, values in times.items():
        print(f"| {name} | {statistics.median(values):.1f} |")
    for env in envs.values():
        env.close()


if __name__ == "__main__":
    main()
