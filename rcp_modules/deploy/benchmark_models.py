"""The models the latency benchmarks time, with random weights, on Lift's state observations:
RCP at a preset, TorchRL's ``ACTModel`` and our Diffusion Policy at their named sizes.

``benchmarks/latency.py`` (CPU, torch and onnxruntime) and ``benchmarks/gpu_check.py`` (CUDA)
build them here, so that both time the same models.
"""

from __future__ import annotations

from rcp_modules.baselines.act import act_model, act_preset
from rcp_modules.baselines.diffusion import DiffusionPolicy, diffusion_preset
from rcp_modules.benchmarking import LIFT_STATE
from rcp_modules.deploy.act_export import ACTChunk
from rcp_modules.keys import ANCHOR_NAME, observation_key
from rcp_modules.policy.cascade import RecursiveCascadePolicy
from rcp_modules.policy.presets import preset

__all__ = [
    "ACTION_DIM",
    "DEPTHS",
    "STATE_DIM",
    "act_chunk",
    "state_dp",
    "state_rcp",
]

ACTION_DIM = 8
"""Lift's joint-position actions: 7 joints and the gripper."""
DEPTHS = {4: 1, 16: 2, 64: 3}
"""RCP's cascade depth L for each horizon H = 4**L (k = 4)."""
STATE_DIM = ACTION_DIM + sum(LIFT_STATE.values())
"""The flat vector ACT reads on the state set: the anchor and Lift's state observations."""


def state_rcp(depth: int, size: str = "base", **overrides) -> RecursiveCascadePolicy:
    """RCP at preset ``size`` and ``depth`` on Lift's state observations and the anchor."""
    state = {observation_key(n): d for n, d in LIFT_STATE.items()}
    return RecursiveCascadePolicy(preset(size, depth=depth, **overrides), ACTION_DIM, state).eval()


def act_chunk(horizon: int, size: str = "paper", obs_dim: int = STATE_DIM) -> ACTChunk:
    """TorchRL's ``ACTModel`` at ``ACT_PRESETS[size]`` (``paper``: 55 M parameters), chunk
    ``horizon``, at inference (the latent at the prior mean), on a flat ``obs_dim`` vector."""
    config = act_preset(size, chunk_size=horizon)
    return ACTChunk(act_model(config, obs_dim, ACTION_DIM)).eval()


def state_dp(horizon: int, size: str = "paper", **overrides) -> DiffusionPolicy:
    """Diffusion Policy at ``DIFFUSION_PRESETS[size]`` on Lift's state observations and the
    anchor, two observed steps of each, denoising a chunk of ``horizon``."""
    overrides.setdefault("n_action_steps", min(8, horizon - 1))
    config = diffusion_preset(size, horizon=horizon, **overrides)
    steps = config.n_obs_steps
    state = {observation_key(n): steps * d for n, d in LIFT_STATE.items()}
    state[observation_key(ANCHOR_NAME)] = steps * ACTION_DIM
    return DiffusionPolicy(config, ACTION_DIM, state).eval()
