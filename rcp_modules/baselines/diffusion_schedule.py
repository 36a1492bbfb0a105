"""Diffusion Policy's noise schedule and its two samplers, as diffusers' ``DDPMScheduler`` and
``DDIMScheduler`` compute them for Chi et al.'s settings: DDPM over every training timestep
(Ho et al. 2020, "fixed small" variance) and deterministic DDIM (eta = 0, Song et al. 2021)
over evenly spaced ones, both with epsilon prediction and the predicted sample clipped.

TorchRL 0.14's ``DiffusionActor`` has a linear schedule and DDPM over every step only, with no
clipping: this module is what it lacks.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import Tensor, nn

__all__ = [
    "BETA_SCHEDULES",
    "SAMPLERS",
    "STEP_COEFFICIENTS",
    "NoiseSchedule",
    "ddim_timesteps",
    "draw_noise",
    "schedule_betas",
]

BETA_SCHEDULES = ("squaredcos_cap_v2", "linear")
SAMPLERS = ("ddpm", "ddim")
MAX_BETA = 0.999
STEP_COEFFICIENTS = ("clean_noise", "clean_scale", "clean", "noisy", "epsilon", "noise")
"""What :meth:`NoiseSchedule.step_coefficients` holds, in order."""


def schedule_betas(
    steps: int,
    schedule: str = "squaredcos_cap_v2",
    beta_start: float = 1e-4,
    beta_end: float = 0.02,
) -> Tensor:
    """The ``steps`` betas of a schedule: ``squaredcos_cap_v2`` (Nichol and Dhariwal's cosine
    ``alpha_bar``, each beta capped at 0.999) or ``linear`` from ``beta_start`` to ``beta_end``."""
    if steps < 1:
        raise ValueError(f"the schedule needs at least 1 step, got {steps}")
    if schedule == "linear":
        return torch.linspace(beta_start, beta_end, steps, dtype=torch.float64).float()
    if schedule != "squaredcos_cap_v2":
        raise ValueError(f"beta schedule must be one of {BETA_SCHEDULES}, got {schedule!r}")

    def alpha_bar(t: float) -> float:
        return math.cos((t + 0.008) / 1.008 * math.pi / 2) ** 2

    betas = [
        min(1 - alpha_bar((i + 1) / steps) / alpha_bar(i / steps), MAX_BETA) for i in range(steps)
    ]
    return torch.tensor(betas, dtype=torch.float32)


def ddim_timesteps(num_steps: int, steps: int) -> list[int]:
    """``steps`` timesteps of a ``num_steps`` schedule, evenly spaced from 0, last first
    (diffusers' "leading" spacing: 90, 80, ..., 0 for 10 of 100)."""
    if not 1 <= steps <= num_steps:
        raise ValueError(f"steps must be in [1, num_steps={num_steps}], got {steps}")
    stride = num_steps // steps
    return [i * stride for i in reversed(range(steps))]


def draw_noise(draws: int, shape: tuple[int, ...]) -> Tensor:
    """``draws`` standard-normal tensors of ``shape`` ``[B, ...]`` from torch's generator, drawn
    one after another as a sampler draws them, stacked on axis 1: ``[B, draws, ...]``."""
    return torch.stack([torch.randn(shape) for _ in range(draws)], dim=1)


class NoiseSchedule(nn.Module):
    """The cumulative products of a beta schedule as buffers, the forward process and one reverse
    step of either sampler. Samples are ``[..., T, A]``; ``clip`` bounds the predicted clean
    sample to ``[-clip, clip]`` (``None``: no bound)."""

    def __init__(self, betas: Tensor, clip: float | None = 1.0) -> None:
        super().__init__()
        self.register_buffer("betas", betas.float())
        self.register_buffer("alphas_cumprod", torch.cumprod(1.0 - betas.double(), 0).float())
        self.clip = clip
        self._chains: dict[tuple[str, tuple[int, ...]], Tensor] = {}

    @property
    def num_steps(self) -> int:
        return self.betas.numel()

    def add_noise(self, sample: Tensor, noise: Tensor, timesteps: Tensor) -> Tensor:
        """``x_t = sqrt(alpha_bar_t) x_0 + sqrt(1 - alpha_bar_t) noise`` for integer ``timesteps``
        ``[B]`` (one per sample of the leading batch axis)."""
        alpha_bar = self.alphas_cumprod[timesteps].view(-1, *[1] * (sample.dim() - 1))
        return alpha_bar.sqrt() * sample + (1 - alpha_bar).sqrt() * noise

    def clean_sample(self, noisy: Tensor, epsilon: Tensor, t: int) -> Tensor:
        """The clean sample that ``epsilon`` predicts from ``noisy`` at timestep ``t``, clipped."""
        alpha_bar = self.alphas_cumprod[t]
        sample = (noisy - (1 - alpha_bar).sqrt() * epsilon) / alpha_bar.sqrt()
        return sample if self.clip is None else sample.clamp(-self.clip, self.clip)

    def step_coefficients(self, sampler: str, t: int, t_previous: int) -> Tensor:
        """One reverse step of ``sampler`` from ``t`` to ``t_previous`` (``-1``: the clean sample,
        diffusers' ``set_alpha_to_one``) as :data:`STEP_COEFFICIENTS` ``[6]``, what
        :meth:`reverse_step` applies: DDPM's posterior mean around the clipped clean sample with
        its "fixed small" variance, or deterministic DDIM."""
        alpha_bar = self.alphas_cumprod[t].double()
        previous = self.alphas_cumprod[t_previous].double() if t_previous >= 0 else 1.0
        previous = torch.as_tensor(previous, dtype=torch.float64)
        zero = torch.zeros((), dtype=torch.float64)
        if sampler == "ddim":
            x0, noisy, epsilon, noise = previous.sqrt(), zero, (1 - previous).sqrt(), zero
        elif sampler == "ddpm":
            alpha = alpha_bar / previous
            beta = 1 - alpha
            x0 = previous.sqrt() * beta / (1 - alpha_bar)
            noisy, epsilon = alpha.sqrt() * (1 - previous) / (1 - alpha_bar), zero
            variance = ((1 - previous) / (1 - alpha_bar) * beta).clamp_min(1e-20)
            noise = variance.sqrt() if t > 0 else zero
        else:
            raise ValueError(f"sampler must be one of {SAMPLERS}, got {sampler!r}")
        clean = torch.stack([(1 - alpha_bar).sqrt(), 1 / alpha_bar.sqrt()])
        return torch.cat([clean, torch.stack([x0, noisy, epsilon, noise])]).float()

    def chain_coefficients(self, sampler: str, timesteps: Sequence[int]) -> Tensor:
        """``[S, 6]``: the :meth:`step_coefficients` of each step of a chain over ``timesteps``
        (last first, each to the next, the last to the clean sample), computed once per chain."""
        key = (sampler, tuple(timesteps))
        if key not in self._chains:
            previous = [*timesteps[1:], -1]
            self._chains[key] = torch.stack(
                [
                    self.step_coefficients(sampler, t, p)
                    for t, p in zip(timesteps, previous, strict=True)
                ]
            )
        return self._chains[key]

    def reverse_step(
        self, noisy: Tensor, epsilon: Tensor, coefficients: Tensor, noise: Tensor | None = None
    ) -> Tensor:
        """``x_{t'}`` from ``x_t`` and the predicted noise with a step's :meth:`step_coefficients`
        (``[6]``, a tensor, so that one traced step serves every timestep): the clean sample
        ``(x - e0 * eps) * e1``, clipped, then ``c0 * x0 + c1 * x + c2 * eps + c3 * noise``
        (``noise`` ``None``: left out)."""
        sample = (noisy - coefficients[0] * epsilon) * coefficients[1]
        if self.clip is not None:
            sample = sample.clamp(-self.clip, self.clip)
        x = coefficients[2] * sample + coefficients[3] * noisy + coefficients[4] * epsilon
        return x if noise is None else x + coefficients[5] * noise

    def ddpm_step(self, noisy: Tensor, epsilon: Tensor, t: int, noise: Tensor | None) -> Tensor:
        """``x_{t-1}`` from ``x_t``: the posterior mean, plus its variance times ``noise`` for
        ``t > 0`` (``None``: the mean alone)."""
        return self.reverse_step(noisy, epsilon, self.step_coefficients("ddpm", t, t - 1), noise)

    def ddim_step(self, noisy: Tensor, epsilon: Tensor, t: int, t_previous: int) -> Tensor:
        """Deterministic DDIM from ``t`` to ``t_previous`` (``-1``: the clean sample)."""
        coefficients = self.step_coefficients("ddim", t, t_previous)
        return self.reverse_step(noisy, epsilon, coefficients)

    def timesteps(self, sampler: str, steps: int | None = None) -> list[int]:
        """The reverse chain's timesteps, last first: every one for ``ddpm`` (``steps`` must be
        ``None`` or the schedule's), :func:`ddim_timesteps` for ``ddim``."""
        if sampler == "ddpm":
            if steps not in (None, self.num_steps):
                raise ValueError(
                    f"DDPM takes every one of the {self.num_steps} timesteps, not {steps}"
                )
            return list(reversed(range(self.num_steps)))
        if sampler == "ddim":
            return ddim_timesteps(self.num_steps, steps or self.num_steps)
        raise ValueError(f"sampler must be one of {SAMPLERS}, got {sampler!r}")
