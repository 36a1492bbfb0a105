"""Parameter counts of the presets with one 224x224 camera and proprioception (paper Table A.1),
and of the Diffusion Policy baseline's sizes on Lift's state.

Run: python benchmarks/param_counts.py [--action-dim 14]
Prints a markdown table (total and per module) next to the paper's figures, then one for DP.
"""

from __future__ import annotations

import argparse

from rcp_modules import RecursiveCascadePolicy, preset
from rcp_modules.baselines.diffusion import DIFFUSION_PRESETS, DiffusionPolicy, diffusion_preset
from rcp_modules.benchmarking import LIFT_STATE
from rcp_modules.keys import ANCHOR, camera_key, observation_key

PAPER_M = {"small": 12.84, "base": 19.76, "large": 70.34}


def count(module) -> int:
    return sum(p.numel() for p in module.parameters())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--action-dim", type=int, default=14, help="14: RoboTwin's dual arm (the paper's)"
    )
    args = parser.parse_args()
    print(
        "| preset | total | paper | diff | ResNet-18 trunk | rest of encoder | generator | aggregator | waypoint enc+dec |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for name in PAPER_M:
        policy = RecursiveCascadePolicy(
            preset(name), args.action_dim, camera_shapes={camera_key("head"): (224, 224)}
        )
        encoder = policy.observation_encoder
        trunk = count(encoder.cameras[0].backbone)
        total = count(policy)
        paper = PAPER_M[name] * 1e6
        print(
            f"| {name} | {total:,} | {paper:,.0f} | {100 * (total - paper) / paper:+.2f}% | {trunk:,} | "
            f"{count(encoder) - trunk:,} | {count(policy.generator):,} | {count(policy.aggregator):,} | "
            f"{count(policy.waypoint_encoder) + count(policy.decoder):,} |"
        )
    diffusion_counts()


def diffusion_counts(action_dim: int = 8) -> None:
    """DP's sizes on Lift's state and anchor (8-D joint actions), each observed over its steps."""
    print("\n| Diffusion Policy preset | U-Net widths | total | U-Net |")
    print("|---|---|---|---|")
    for name in DIFFUSION_PRESETS:
        config = diffusion_preset(name)
        steps = config.n_obs_steps
        state = {observation_key(k): steps * d for k, d in LIFT_STATE.items()}
        policy = DiffusionPolicy(config, action_dim, {**state, ANCHOR: steps * action_dim})
        print(
            f"| {name} | {', '.join(map(str, config.down_dims))} | {count(policy):,} | "
            f"{count(policy.unet):,} |"
        )


if __name__ == "__main__":
    main()
