"""Diffusion Policy (Chi et al. 2023) behind the same keys as RCP and ACT: a conditional 1-D U-Net
denoises a chunk of ``horizon`` actions, conditioned (FiLM) on the observations of the last
``n_obs_steps`` steps; the chunk starts at the oldest of them, and the policy executes the
``n_action_steps`` actions from the current step on (16 predicted, 8 executed, 2 observed).

Actions and observations are min-max normalised to ``[-1, 1]`` with the training split's range,
as Diffusion Policy does, so that clipping the predicted sample keeps it in the data's range.
Training is DDPM's epsilon objective over ``train_timesteps`` (100) steps of the squared-cosine
schedule; acting runs DDPM over every step or deterministic DDIM over ``inference_steps`` of
them, from the same weights (:mod:`~rcp_modules.baselines.diffusion_schedule`). The moving
average of the weights that the original uses is the trainer's ``train.ema_decay``.

Each observation key holds its ``n_obs_steps`` steps concatenated, oldest first: ``[..., n * F]``.
TorchRL's ``DiffusionActor`` and ``DiffusionBCLoss`` take a flat action and a linear schedule
with DDPM only; this module replaces them behind the same keys.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass
from typing import Any, ClassVar

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torch import Tensor, nn

from rcp_modules.baselines.diffusion_schedule import (
    BETA_SCHEDULES,
    SAMPLERS,
    NoiseSchedule,
    schedule_betas,
)
from rcp_modules.baselines.diffusion_unet import ConditionalUnet1D
from rcp_modules.baselines.flat_state import FlatStatePolicy
from rcp_modules.keys import ACTION_CHUNK, ACTION_IS_PAD
from rcp_modules.policy.cascade import ChunkActor
from rcp_modules.policy.family import PolicyFamily
from rcp_modules.policy.loss import masked_l1
from rcp_modules.policy.normalize import MinMax
from rcp_modules.policy.presets import check_fields, from_preset

__all__ = [
    "DIFFUSION_PRESETS",
    "DP",
    "DiffusionChunkActor",
    "DiffusionConfig",
    "DiffusionLoss",
    "DiffusionPolicy",
    "diffusion_preset",
]


@dataclass(frozen=True)
class DiffusionConfig:
    """Architecture, noise schedule and sampler of Diffusion Policy (Chi et al.'s defaults)."""

    policy: ClassVar[str] = "dp"

    horizon: int = 16  # actions per denoised chunk, from the oldest observed step
    n_obs_steps: int = 2
    n_action_steps: int = 8  # executed per chunk, from the current step
    down_dims: tuple[int, ...] = (256, 512, 1024)
    step_embed_dim: int = 256
    kernel: int = 5
    groups: int = 8
    train_timesteps: int = 100
    beta_schedule: str = "squaredcos_cap_v2"
    clip_sample: float | None = 1.0
    sampler: str = "ddpm"  # ddpm: every train timestep; ddim: inference_steps of them
    inference_steps: int | None = None  # None: train_timesteps
    validation_steps: int = 10  # DDIM steps of the validation chunk (the held-out L1)

    def __post_init__(self) -> None:
        object.__setattr__(self, "down_dims", tuple(self.down_dims))
        downsampling = 2 ** (len(self.down_dims) - 1)
        check_fields(
            self,
            {
                "n_obs_steps": (self.n_obs_steps >= 1, ">= 1"),
                "horizon": (
                    self.horizon >= self.n_obs_steps and self.horizon % downsampling == 0,
                    f">= n_obs_steps and a multiple of {downsampling} (2 ** (levels - 1))",
                ),
                "n_action_steps": (
                    1 <= self.n_action_steps <= self.horizon - self.n_obs_steps + 1,
                    "in [1, horizon - n_obs_steps + 1]",
                ),
                "down_dims": (
                    len(self.down_dims) >= 1 and all(d % self.groups == 0 for d in self.down_dims),
                    f"one or more widths, each a multiple of groups={self.groups}",
                ),
                "step_embed_dim": (
                    self.step_embed_dim >= 2 and self.step_embed_dim % 2 == 0,
                    "even",
                ),
                "kernel": (self.kernel >= 1 and self.kernel % 2 == 1, "odd"),
                "train_timesteps": (self.train_timesteps >= 1, ">= 1"),
                "beta_schedule": (self.beta_schedule in BETA_SCHEDULES, f"one of {BETA_SCHEDULES}"),
                "sampler": (self.sampler in SAMPLERS, f"one of {SAMPLERS}"),
                "inference_steps": (
                    self.inference_steps is None
                    or 1 <= self.inference_steps <= self.train_timesteps,
                    "null or in [1, train_timesteps]",
                ),
                "validation_steps": (
                    1 <= self.validation_steps <= self.train_timesteps,
                    "in [1, train_timesteps]",
                ),
            },
        )
        if self.sampler == "ddpm" and self.inference_steps not in (None, self.train_timesteps):
            raise ValueError(
                f"DiffusionConfig: DDPM runs every one of the {self.train_timesteps} timesteps; "
                f"inference_steps={self.inference_steps} needs sampler='ddim'"
            )

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


DIFFUSION_PRESETS: dict[str, dict[str, Any]] = {
    "small": {"down_dims": (64, 128, 256), "step_embed_dim": 64},  # for the grid on a CPU
    "paper": {},  # Chi et al.'s state-based U-Net
}


def diffusion_preset(name: str, **overrides: Any) -> DiffusionConfig:
    """The named preset with any field overridden, e.g. ``diffusion_preset("small", sampler="ddim")``."""
    return from_preset(DiffusionConfig, DIFFUSION_PRESETS, name, overrides, "Diffusion preset")


class DiffusionPolicy(FlatStatePolicy):
    """Raw low-dimensional observations (``n_obs_steps`` steps each) in, the raw
    ``n_action_steps`` actions from the current step out, ``[..., n_action_steps, A]``."""

    def __init__(
        self, config: DiffusionConfig, action_dim: int, state_shapes: Mapping[NestedKey, int]
    ) -> None:
        super().__init__(action_dim, state_shapes, MinMax)
        self.config = config
        self.unet = ConditionalUnet1D(
            action_dim,
            sum(self.state_shapes.values()),
            config.down_dims,
            config.step_embed_dim,
            config.kernel,
            config.groups,
        )
        self.schedule = NoiseSchedule(
            schedule_betas(config.train_timesteps, config.beta_schedule), config.clip_sample
        )

    @property
    def horizon(self) -> int:
        """The actions each call executes (``n_action_steps``), what the executors step through."""
        return self.config.n_action_steps

    sampler: str | None = None
    """Acting's sampler (``eval.sampler``), from the same weights; ``None``: the config's."""
    inference_steps: int | None = None
    """Acting's DDIM steps (``eval.inference_steps``); ``None``: the config's."""

    def acting_chain(self) -> tuple[str, list[int]]:
        """The sampler acting runs and its timesteps, last first: :attr:`sampler` and
        :attr:`inference_steps` where set, else the config's."""
        sampler = self.sampler or self.config.sampler
        steps = self.inference_steps
        if steps is None and sampler == self.config.sampler:
            steps = self.config.inference_steps
        return sampler, self.schedule.timesteps(sampler, steps)

    def denoise_step(
        self,
        x: Tensor,
        cond: Tensor,
        t: int | Tensor,
        coefficients: Tensor,
        fresh: Tensor | None = None,
    ) -> Tensor:
        """One reverse step from ``x`` (``[B, horizon, A]``) at timestep ``t`` (an int, or a
        scalar tensor where the step is traced once for every timestep) with its row of
        :meth:`~rcp_modules.baselines.diffusion_schedule.NoiseSchedule.chain_coefficients`;
        DDPM adds ``fresh`` noise scaled by its variance (``None``: the posterior mean)."""
        if isinstance(t, Tensor):
            steps = t.expand(x.shape[0])
        else:
            steps = torch.full(x.shape[:1], t, dtype=torch.long, device=x.device)
        epsilon = self.unet(x, steps, cond)  # [B, horizon, A]
        return self.schedule.reverse_step(x, epsilon, coefficients, fresh)

    def sample(
        self,
        cond: Tensor,
        noise: Tensor,
        sampler: str | None = None,
        steps: int | None = None,
        generator: torch.Generator | None = None,
    ) -> Tensor:
        """The denoised normalised chunk ``[B, horizon, A]`` from the initial latent ``noise``,
        with ``sampler`` over ``steps`` (default: :meth:`acting_chain`); DDPM draws each step's
        noise from ``generator`` (default: torch's)."""
        if sampler is None:
            sampler, timesteps = self.acting_chain()
        else:
            timesteps = self.schedule.timesteps(sampler, steps)
        coefficients = self.schedule.chain_coefficients(sampler, timesteps).to(noise.device)
        x = noise
        for i, t in enumerate(timesteps):
            fresh = None
            if sampler == "ddpm" and t:
                fresh = torch.randn(x.shape, generator=generator, device=x.device)
            x = self.denoise_step(x, cond, t, coefficients[i], fresh)
        return x

    def executed(self, chunk: Tensor) -> Tensor:
        """A denoised normalised chunk ``[B, horizon, A]`` to the raw actions it executes,
        ``[B, n_action_steps, A]`` from the current step (the chunk starts at the oldest
        observed one)."""
        start = self.config.n_obs_steps - 1
        raw = self.action_normalizer.inverse(chunk)  # [B, horizon, A]
        return raw[:, start : start + self.config.n_action_steps]

    def forward(self, *inputs: Tensor, noise: Tensor | None = None) -> Tensor:
        """The raw executed actions ``[..., n_action_steps, A]``."""
        cond, batch = self.flat_observation(*inputs)
        if noise is None:
            noise = torch.randn(
                cond.shape[0], self.config.horizon, self.action_dim, device=cond.device
            )
        executed = self.executed(self.sample(cond, noise))  # [B, n_action_steps, A]
        return executed.reshape(*batch, *executed.shape[1:])


class DiffusionChunkActor(ChunkActor):
    """TorchRL actor around :class:`DiffusionPolicy`: observation keys in, ``"action_chunk"``
    (the executed actions) out."""

    @property
    def policy(self) -> DiffusionPolicy:
        return self.module


class DiffusionLoss(nn.Module):
    """DDPM's epsilon objective on a replay-buffer batch: ``"loss_diffusion"``, the mean squared
    error of the U-Net's noise prediction at a uniform timestep, over every chunk entry.

    The batch's ``"action_chunk"`` ``[B, horizon, A]`` starts at the oldest observed step;
    ``validate`` samples a chunk with deterministic DDIM (``validation_steps``, from a fixed
    latent) and returns its L1 to the expert's, normalised, padding left out (``"l1_chunk"``).
    """

    def __init__(self, policy: DiffusionPolicy) -> None:
        super().__init__()
        self.policy = policy

    def _normalized(self, tensordict: TensorDictBase) -> tuple[Tensor, Tensor, Tensor]:
        td = tensordict.reshape(-1) if tensordict.batch_dims != 1 else tensordict
        policy, config = self.policy, self.policy.config
        chunk = td.get(ACTION_CHUNK)
        if chunk.shape[1:] != (config.horizon, policy.action_dim):
            raise ValueError(
                f"{ACTION_CHUNK!r}: expected shape [B, {config.horizon}, {policy.action_dim}] "
                f"(horizon {config.horizon}), got {list(chunk.shape)}"
            )
        pad = td.get(ACTION_IS_PAD, None)
        valid = torch.ones(chunk.shape[:2], dtype=torch.bool, device=chunk.device)
        valid = valid if pad is None else ~pad
        cond, _ = policy.flat_observation(*(td.get(key) for key in policy.in_keys))
        return cond, policy.action_normalizer(chunk), valid  # [B, G], [B, H, A], [B, H]

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        cond, chunk, _ = self._normalized(tensordict)
        schedule = self.policy.schedule
        noise = torch.randn_like(chunk)
        steps = torch.randint(0, schedule.num_steps, chunk.shape[:1], device=chunk.device)
        predicted = self.policy.unet(schedule.add_noise(chunk, noise, steps), steps, cond)
        return TensorDict({"loss_diffusion": (predicted - noise).pow(2).mean()})

    @torch.no_grad()
    def validate(self, tensordict: TensorDictBase) -> dict[str, Tensor]:
        cond, chunk, valid = self._normalized(tensordict)
        generator = torch.Generator(device=chunk.device).manual_seed(0)
        noise = torch.randn(chunk.shape, generator=generator, device=chunk.device)
        steps = self.policy.config.validation_steps
        predicted = self.policy.sample(cond, noise, sampler="ddim", steps=steps)
        return {"l1_chunk": masked_l1(predicted, chunk, valid)}


def _check_run(train: Any, evaluation: Any) -> None:
    if evaluation.quantize is not None:
        raise ValueError(
            f"eval.quantize={evaluation.quantize}: Diffusion Policy's graph is exported in fp32 only"
        )


DP = PolicyFamily(
    name="dp",
    config_class=DiffusionConfig,
    preset=diffusion_preset,
    build=DiffusionPolicy.without_cameras,
    actor=DiffusionChunkActor,
    loss=lambda policy, config: DiffusionLoss(policy),
    recipe="bc_diffusion",
    cameras=False,
    anchor_as_state=True,
    executed_field="n_action_steps",
    acting_options=("sampler", "inference_steps"),
    onnx_export="rcp_modules.deploy.diffusion_export.export_diffusion_for_acting",
    check_run=_check_run,
    history_field="n_obs_steps",
)
"""Diffusion Policy: state observations of the last ``n_obs_steps`` steps, ``n_action_steps`` of
each chunk executed; ``eval.sampler`` and ``eval.inference_steps`` choose the chain it acts with."""
