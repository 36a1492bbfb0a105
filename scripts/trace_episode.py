"""Print one evaluation episode of a trained run step by step: where the policy goes and stays.

    python scripts/trace_episode.py outputs/success/Stack_rcp_seed0/checkpoint.pt --seed 1000004
        [--every 20] [--keys robot0_eef_pos cubeA_pos cubeB_pos] [--decay null] [--shaped-reward]

Runs the checkpoint's policy with the run's execution (temporal ensembling by default) in the
run's env on one seed, as the recipe's evaluation does, and prints every ``--every``-th step:
the chosen observations (default: the end-effector, each object's position), robot 0's gripper
opening and each arm's executed gripper command. A policy that reads several steps (Diffusion
Policy) gets them as in the evaluation, and its observations print with every step it reads,
oldest first. With ``--shaped-reward`` the env computes
robosuite's shaped reward (``reward_shaping=True``; the policy does not see it), printed per step
and as the episode's maximum: for a task whose shaping has stages (TwoArmHandover: grasp, lift,
both arms holding, handed over) the furthest stage the episode reached.
"""

from __future__ import annotations

import argparse
from dataclasses import replace

from omegaconf import OmegaConf

from rcp_modules.envs import RobosuiteEnv
from rcp_modules.envs.robosuite_env import gripper_indices
from rcp_modules.keys import ACTION, OBSERVATION
from rcp_modules.train.acting import RUN_DECAY, add_decay_option, make_chunk_actor
from rcp_modules.train.checkpoint import load_checkpoint
from rcp_modules.train.evaluation import EpisodeRunner, history_transforms
from rcp_modules.train.run_config import env_kwargs, eval_config


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoint")
    parser.add_argument("--seed", type=int, required=True)
    parser.add_argument("--every", type=int, default=20)
    parser.add_argument("--keys", nargs="+", default=None, help="observations to print")
    parser.add_argument(
        "--shaped-reward", action="store_true", help="print robosuite's shaped reward per step"
    )
    add_decay_option(parser)
    args = parser.parse_args()
    payload = load_checkpoint(args.checkpoint)
    cfg = OmegaConf.create(payload["config"])
    evaluation = replace(eval_config(cfg), backend="torch", quantize=None, compile=False)
    if args.decay != RUN_DECAY:
        evaluation = replace(evaluation, decay=args.decay)
    cfg.eval.reward_shaping = args.shaped_reward
    runner = EpisodeRunner(
        lambda: RobosuiteEnv(**env_kwargs(cfg, evaluation=True)),
        lambda: make_chunk_actor(payload["spec"], payload["model"], evaluation, None, threads=None),
        history_transforms(payload["spec"]),
    )
    rollout = runner.rollout(args.seed)
    env = runner.env.base_env
    obs = rollout[OBSERVATION]
    objects = [o.name for o in env.robosuite_env.model.mujoco_objects]
    keys = args.keys or ["robot0_eef_pos", *(f"{o}_pos" for o in objects if f"{o}_pos" in obs)]
    success = bool(rollout["next", "success"].any())
    reward = rollout["next", "reward"][:, 0]  # [T]
    summary = f"seed {args.seed}: {'success' if success else 'failure'} after {len(rollout)} steps"
    if args.shaped_reward:
        summary += f", shaped reward max {reward.max().item():.3f} (step {reward.argmax().item()})"
    print(summary)
    grippers = gripper_indices(env.robosuite_env)
    for t in range(0, len(rollout), args.every):
        values = " ".join(
            f"{k} [{', '.join(f'{v:+.3f}' for v in obs[k][t].tolist())}]" for k in keys
        )
        gripper = obs["robot0_gripper_qpos"][t, 0].item()
        commands = " ".join(f"{rollout[ACTION][t, i].item():+.2f}" for i in grippers)
        line = f"{t:4d} {values} gripper {gripper:.3f} command {commands}"
        if args.shaped_reward:
            line += f" reward {reward[t].item():.3f}"
        print(line)
    runner.close()


if __name__ == "__main__":
    main()
