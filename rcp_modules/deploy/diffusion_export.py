"""TorchRL's ``DiffusionActor`` as one ONNX graph: its denoising loop unrolled over fixed timesteps.

The actor's ``_DDPMModule`` runs DDPM over every one of its ``num_steps`` timesteps (linear betas);
it has no sampler that skips timesteps, and ``DiffusionActor(num_steps=10)`` is another model
(a 10-step schedule, trained as such), not 10 steps of a 100-step one. :class:`DenoisingChain`
unrolls either the actor's own chain (``"ddpm"``, every timestep, the actor's arithmetic) or a
deterministic DDIM chain (``"ddim"``, eta = 0, Song et al. 2021) over ``steps`` evenly spaced
timesteps of the same schedule with the same score network: DDIM-style 10 of 100 steps, the
usual deployment setting, needs no retraining.

Noise is a graph input (onnxruntime's CPU provider has no ``RandomNormalLike`` at opset 23):
``noise`` ``[B, n, D]`` holds the initial latent and, for DDPM, the noise added after each step
``t > 0`` in the order the actor draws them. ``stochastic=False`` starts from zeros and adds
nothing, as the actor under ``InteractionType.DETERMINISTIC``; the graph then has no ``noise``.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import torch
from torch import Tensor, nn
from torchrl.modules import DiffusionActor

from rcp_modules.baselines.diffusion_schedule import SAMPLERS, ddim_timesteps
from rcp_modules.deploy.onnx_export import export_graph

__all__ = [
    "DenoisingChain",
    "chain_inputs",
    "chain_metadata",
    "export_diffusion",
]

OBSERVATION_INPUT, NOISE_INPUT, ACTION_OUTPUT = "observation", "noise", "action"


class DenoisingChain(nn.Module):
    """A ``DiffusionActor``'s reverse chain over fixed timesteps: ``observation`` ``[B, O]`` (and
    ``noise`` ``[B, noise_steps, D]``) to the denoised action ``[B, D]``.

    Shares the actor's score network; ``sampler="ddpm"`` takes every timestep (``steps`` must be
    None or ``num_steps``), ``"ddim"`` the :func:`ddim_timesteps` of ``steps``.
    """

    def __init__(
        self,
        actor: DiffusionActor,
        sampler: str = "ddpm",
        steps: int | None = None,
        stochastic: bool = True,
    ) -> None:
        super().__init__()
        ddpm = actor.module
        num_steps = ddpm.num_steps
        if sampler not in SAMPLERS:
            raise ValueError(f"sampler must be one of {SAMPLERS}, got {sampler!r}")
        if sampler == "ddpm" and steps not in (None, num_steps):
            raise ValueError(
                f"sampler='ddpm' runs every one of the actor's {num_steps} steps (TorchRL's "
                f"DiffusionActor skips none), got steps={steps}: use sampler='ddim'"
            )
        self.score_network = ddpm.score_network
        self.action_dim = ddpm.action_dim
        self.num_steps = num_steps
        self.sampler = sampler
        self.stochastic = stochastic
        betas, alphas, alpha_bars = ddpm.betas, ddpm.alphas, ddpm.alphas_cumprod  # [N]
        # Each step: x <- scale * (x - noise_scale * eps) (+ sigma * noise for DDPM at t > 0).
        if sampler == "ddpm":
            self.timesteps = list(reversed(range(num_steps)))
            t = torch.tensor(self.timesteps)
            scale = 1.0 / alphas[t].sqrt()
            noise_scale = betas[t] / (1.0 - alpha_bars[t]).sqrt()
            sigma = betas[t].sqrt()
        else:
            self.timesteps = ddim_timesteps(num_steps, steps or num_steps)
            t = torch.tensor(self.timesteps)
            alpha_bar = alpha_bars[t]
            previous = torch.cat([alpha_bars[t[1:]], alpha_bars.new_ones(1)])  # alpha_bar(t')
            # x <- sqrt(a') x0 + sqrt(1 - a') eps, with x0 = (x - sqrt(1 - a) eps) / sqrt(a)
            scale = (previous / alpha_bar).sqrt()
            noise_scale = (1.0 - alpha_bar).sqrt() - (1.0 - previous).sqrt() / scale
            sigma = torch.zeros_like(scale)
        self.register_buffer("scale", scale.clone(), persistent=False)  # [steps]
        self.register_buffer("noise_scale", noise_scale.clone(), persistent=False)
        self.register_buffer("sigma", sigma.clone(), persistent=False)

    @property
    def steps(self) -> int:
        return len(self.timesteps)

    @property
    def noise_steps(self) -> int:
        """Noise vectors the chain reads: the initial latent, plus DDPM's one per step ``t > 0``."""
        if not self.stochastic:
            return 0
        return self.steps if self.sampler == "ddpm" else 1

    def forward(self, observation: Tensor, noise: Tensor | None = None) -> Tensor:
        if self.stochastic:
            x = noise[:, 0]  # [B, D]
        else:
            x = observation.new_zeros(observation.shape[0], self.action_dim)  # [B, D]
        for i, t in enumerate(self.timesteps):
            step = torch.full_like(observation[:, :1], float(t))  # [B, 1]
            eps = self.score_network(torch.cat([x, observation, step], dim=-1))  # [B, D]
            x = self.scale[i] * (x - self.noise_scale[i] * eps)
            if self.stochastic and self.sampler == "ddpm" and t > 0:
                x = x + self.sigma[i] * noise[:, i + 1]
        return x


def chain_metadata(chain: DenoisingChain) -> dict[str, Any]:
    """The facts a chain's graph carries (``metadata_props``)."""
    return {
        "policy": "diffusion",
        "sampler": chain.sampler,
        "steps": chain.steps,
        "timesteps": chain.timesteps,
        "num_train_steps": chain.num_steps,
        "stochastic": chain.stochastic,
        "noise_steps": chain.noise_steps,
        "action_dim": chain.action_dim,
    }


def chain_inputs(chain: DenoisingChain, observation: Tensor) -> tuple[Tensor, ...]:
    """``(observation, noise)`` for ``observation`` ``[B, O]`` with fresh standard-normal noise
    (``(observation,)`` for a deterministic chain)."""
    if not chain.noise_steps:
        return (observation,)
    noise = torch.randn(observation.shape[0], chain.noise_steps, chain.action_dim)
    return observation, noise


def export_diffusion(chain: DenoisingChain, obs_dim: int, path: str | os.PathLike) -> Path:
    """Write ``chain`` to ``path``: inputs ``observation`` ``[B, obs_dim]`` and (when stochastic)
    ``noise`` ``[B, noise_steps, D]``, output ``action`` ``[B, D]``. Unrolling takes about 0.4 s
    of export per step."""
    example = chain_inputs(chain, torch.randn(2, obs_dim))
    names = [OBSERVATION_INPUT, NOISE_INPUT][: len(example)]
    return export_graph(chain, example, path, names, ACTION_OUTPUT, chain_metadata(chain))
