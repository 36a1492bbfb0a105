"""Behaviour-cloning training from a replay buffer of demo windows (paper 3.5, A.1).

AdamW (separate learning rate for camera backbones), cosine decay with linear warm-up,
grad-norm clipping, validation on the held-out split, atomic checkpoints that a stopped run
resumes from. The loss is the policy family's (``RCPLoss`` for RCP, segment or cascade mode per
step; TorchRL's ``ACTLoss`` for the ACT baseline), built by :func:`~rcp_modules.train.spec.make_loss`.
"""

from __future__ import annotations

import math
import time
from collections import defaultdict
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from torch import nn
from torch.optim.swa_utils import AveragedModel, get_ema_multi_avg_fn
from torchrl.data import TensorDictReplayBuffer
from tqdm import tqdm

from rcp_modules.train.checkpoint import load_checkpoint, save_checkpoint
from rcp_modules.train.distributed import Distributed
from rcp_modules.train.spec import PolicySpec, make_loss

__all__ = [
    "PRECISIONS",
    "LossOutputs",
    "TrainConfig",
    "Trainer",
    "check_backbone",
    "cosine_with_warmup",
    "ema_update",
    "make_optimizer",
    "total_loss",
]

PRECISIONS = ("fp32", "bf16")


@dataclass
class TrainConfig:
    steps: int = 3000
    batch_size: int = 64
    lr: float = 3e-4
    backbone_lr: float = (
        3e-5  # for pretrained camera trunks (backbone_weights); random ones train at lr
    )
    backbone_weights: str | None = None  # a torchvision resnet18 state_dict for every camera trunk
    precision: str = "fp32"  # fp32 | bf16 (autocast of the forward pass)
    weight_decay: float = 0.05
    betas: tuple[float, float] = (0.9, 0.95)
    warmup_steps: int = 150
    grad_clip: float = 3.0
    segment_ratio: float = 0.8
    open_end_prob: float = 0.1
    level_weights: list[float] | None = None
    segments_per_sample: int = 1
    ema_decay: float | None = None  # an exponential moving average of the weights acts and is saved
    # warm-up (Chi et al.): update n decays by min(ema_decay, 1 - n**-power)
    ema_power: float | None = None
    val_every: int = 500
    val_batches: int = 8
    ckpt_every: int = 100
    log_every: int = 50
    device: str = "cpu"  # "cuda" trains on the GPU (cuda:LOCAL_RANK under torchrun)

    def __post_init__(self) -> None:
        for name in ("steps", "batch_size", "val_every", "ckpt_every", "log_every", "val_batches"):
            if getattr(self, name) < 1:
                raise ValueError(f"train.{name} must be >= 1, got {getattr(self, name)}")
        for name in ("lr", "backbone_lr"):
            if getattr(self, name) <= 0:
                raise ValueError(f"train.{name} must be positive, got {getattr(self, name)}")
        try:
            device = torch.device(self.device)
        except RuntimeError as error:
            raise ValueError(f"train.device: {error}") from None
        if device.type == "cuda" and not torch.cuda.is_available():
            raise ValueError(f"train.device={self.device!r}, but torch sees no CUDA device")
        if self.precision not in PRECISIONS:
            raise ValueError(f"train.precision must be one of {PRECISIONS}, got {self.precision!r}")
        if self.backbone_weights is not None and not Path(self.backbone_weights).is_file():
            raise ValueError(f"train.backbone_weights={self.backbone_weights}: no such file")
        if self.ema_decay is not None and not 0.0 < self.ema_decay < 1.0:
            raise ValueError(f"train.ema_decay must be in (0, 1) or null, got {self.ema_decay}")
        if self.ema_power is not None and (self.ema_decay is None or self.ema_power <= 0):
            raise ValueError(
                f"train.ema_power={self.ema_power}: must be > 0, with train.ema_decay set"
            )
        if self.warmup_steps < 0 or self.grad_clip <= 0 or self.weight_decay < 0:
            raise ValueError(
                "train.warmup_steps and train.weight_decay must be >= 0, train.grad_clip > 0"
            )


def check_backbone(spec: PolicySpec, config: TrainConfig) -> None:
    """Refuse frozen BatchNorm on random camera trunks (its statistics (0, 1) make it the
    identity) and ResNet-18 weights for another trunk."""
    trunk = spec.model.get("camera_trunk", "resnet18")
    if spec.cameras and config.backbone_weights and trunk != "resnet18":
        raise ValueError(
            f"train.backbone_weights={config.backbone_weights} is a resnet18 state_dict, but the "
            f"camera trunk is {trunk!r}: use camera_trunk=resnet18 (obs.trunk=resnet18) or drop "
            "train.backbone_weights"
        )
    if spec.cameras and spec.model.get("frozen_batchnorm") and config.backbone_weights is None:
        raise ValueError(
            "model frozen_batchnorm=True with random camera weights: FrozenBatchNorm2d keeps "
            "mean 0 and variance 1, so every BatchNorm would be the identity. Give pretrained "
            "weights (train.backbone_weights=PATH, a torchvision resnet18 state_dict) or drop "
            "frozen_batchnorm (group_norm=true is the from-scratch alternative)"
        )


def make_optimizer(policy: nn.Module, config: TrainConfig) -> torch.optim.AdamW:
    """AdamW over the policy; pretrained camera trunks (``backbone_weights``) at ``backbone_lr``."""
    backbone = policy.backbone_parameters() if config.backbone_weights else []
    ids = {id(p) for p in backbone}
    rest = [p for p in policy.parameters() if id(p) not in ids]
    groups = [{"params": rest, "lr": config.lr}]
    if backbone:
        groups.append({"params": backbone, "lr": config.backbone_lr})
    return torch.optim.AdamW(groups, betas=tuple(config.betas), weight_decay=config.weight_decay)


def cosine_with_warmup(
    optimizer: torch.optim.Optimizer, warmup: int, total: int
) -> torch.optim.lr_scheduler.LambdaLR:
    """Linear warm-up over ``warmup`` steps, then cosine decay to 0 at ``total``."""

    def factor(step: int) -> float:
        if step < warmup:
            return (step + 1) / warmup
        progress = min(1.0, (step - warmup) / max(1, total - warmup))
        return 0.5 * (1.0 + math.cos(math.pi * progress))

    return torch.optim.lr_scheduler.LambdaLR(optimizer, factor)


def total_loss(losses: TensorDict) -> torch.Tensor:
    return sum(value for key, value in losses.items() if key.startswith("loss_"))


class LossOutputs(nn.Module):
    """A loss whose TensorDict output is returned as a dict, so ``DistributedDataParallel``
    finds the tensors it must reduce (it looks into dicts, lists and tuples only)."""

    def __init__(self, loss: nn.Module) -> None:
        super().__init__()
        self.loss = loss

    def forward(self, tensordict: TensorDictBase) -> dict[str, torch.Tensor]:
        return dict(self.loss(tensordict).items())


def ema_update(decay: float, power: float | None = None) -> Callable:
    """``AveragedModel``'s ``multi_avg_fn``: torch's ``get_ema_multi_avg_fn(decay)``, or with
    ``power`` Chi et al.'s warm-up, its decay ``min(decay, 1 - n**-power)`` at the ``n``-th update
    after the first copy (0 at the first: the average starts short)."""
    if power is None:
        return get_ema_multi_avg_fn(decay)

    def update(averaged: list[torch.Tensor], current: list[torch.Tensor], n_averaged) -> None:
        warmed = min(decay, 1.0 - float(n_averaged) ** -power)
        get_ema_multi_avg_fn(warmed)(averaged, current, n_averaged)

    return update


class Trainer:
    """Owns the model, loss, optimiser and schedule; ``fit`` runs to ``config.steps``.

    With ``config.ema_decay`` an exponential moving average of the weights (and buffers) follows
    the optimiser's; it is what validates, what :attr:`acting_policy` returns and what the
    checkpoint's ``"model"`` holds (``load_policy`` acts with it), while ``"train_model"`` keeps
    the optimiser's weights for resuming.

    Under ``torchrun`` (``distributed.enabled``) the loss runs in ``DistributedDataParallel``:
    every rank samples its own batch of ``config.batch_size`` windows, gradients are averaged,
    so parameters stay identical across ranks; only rank 0 validates, logs and writes the
    checkpoint (with every rank's RNG state, so a resumed run samples as the stopped one would).
    """

    def __init__(
        self,
        spec: PolicySpec,
        config: TrainConfig,
        train_buffer: TensorDictReplayBuffer,
        valid_buffer: TensorDictReplayBuffer | None,
        checkpoint_path: Path,
        extra: Mapping[str, Any] | None = None,
        log: Callable[[str, float, int], None] | None = None,
        on_checkpoint: Callable[[], None] | None = None,
        distributed: Distributed | None = None,
    ) -> None:
        check_backbone(spec, config)
        self.spec, self.config = spec, config
        self.distributed = distributed or Distributed()
        self.device = torch.device(config.device)
        if self.device.type == "cuda" and self.distributed.enabled:
            self.device = torch.device("cuda", self.distributed.local_rank)
        self.policy = spec.build().to(self.device)
        self.loss = make_loss(self.policy, config).to(self.device)
        self.ddp: nn.Module | None = None
        if self.distributed.enabled:
            from torch.nn.parallel import DistributedDataParallel

            ids = [self.device.index] if self.device.type == "cuda" else None
            # segment mode leaves the aggregator out of the graph, so some steps use a subset
            self.ddp = DistributedDataParallel(
                LossOutputs(self.loss), device_ids=ids, find_unused_parameters=True
            )
        self.ema: AveragedModel | None = None
        self.validation_loss = self.loss
        if config.ema_decay is not None:
            self.ema = AveragedModel(
                self.policy,
                multi_avg_fn=ema_update(config.ema_decay, config.ema_power),
                use_buffers=True,
            )
            self.validation_loss = make_loss(self.ema.module, config).to(self.device)
        self.optimizer = make_optimizer(self.policy, config)
        self.scheduler = cosine_with_warmup(self.optimizer, config.warmup_steps, config.steps)
        self.train_buffer, self.valid_buffer = train_buffer, valid_buffer
        self.checkpoint_path = Path(checkpoint_path)
        self.extra = dict(extra or {})
        self.log = log or (lambda name, value, step: None)
        self.on_checkpoint = on_checkpoint or (lambda: None)
        self.step = 0
        self.wall_s = 0.0

    @property
    def acting_policy(self) -> nn.Module:
        """The weights that act after training: the moving average when there is one."""
        return self.ema.module if self.ema is not None and self.step > 0 else self.policy

    def state(self) -> dict[str, Any]:
        """The checkpoint payload; a collective under torchrun (gathers every rank's RNG state)."""
        rng = self.distributed.all_gather(torch.get_rng_state())
        average = {}
        if self.ema is not None:
            average = {"train_model": self.policy.state_dict(), "ema_updates": self.step}
        return {
            "spec": self.spec.to_dict(),
            "model": self.acting_policy.state_dict(),
            **average,
            "optimizer": self.optimizer.state_dict(),
            "scheduler": self.scheduler.state_dict(),
            "step": self.step,
            "train_wall_s": self.wall_s,
            "torch_rng_ranks": rng,
            **self.extra,
        }

    def save(self) -> Path:
        """Write the checkpoint (rank 0); every rank must call it."""
        state = self.state()
        if self.distributed.is_main:
            save_checkpoint(self.checkpoint_path, state)
        return self.checkpoint_path

    def restore(self, path: str | Path) -> None:
        """Continue a stopped run: model, optimiser, schedule, step and RNG state."""
        payload = load_checkpoint(path, map_location=self.device)
        saved = payload.get("spec")
        if not isinstance(saved, dict) or PolicySpec(**saved).to_dict() != self.spec.to_dict():
            raise ValueError(
                f"{path}: checkpoint was trained with {payload.get('spec')}, this run is {self.spec.to_dict()}"
            )
        if (self.ema is not None) != ("train_model" in payload):
            raise ValueError(
                f"{path}: checkpoint was trained with train.ema_decay "
                f"{'set' if 'train_model' in payload else 'null'}, this run has "
                f"{self.config.ema_decay}"
            )
        self.policy.load_state_dict(payload.get("train_model", payload["model"]))
        if self.ema is not None:
            self.ema.module.load_state_dict(payload["model"])
            self.ema.n_averaged.fill_(int(payload["ema_updates"]))
        self.optimizer.load_state_dict(payload["optimizer"])
        self.scheduler.load_state_dict(payload["scheduler"])
        self.step = int(payload["step"])
        self.wall_s = float(payload.get("train_wall_s", 0.0))
        ranks = payload.get("torch_rng_ranks") or [payload["torch_rng"]]  # older: one process
        if len(ranks) == self.distributed.world_size:
            torch.set_rng_state(ranks[self.distributed.rank].cpu())
        else:  # resumed on another number of processes: fresh, distinct streams per rank
            torch.manual_seed(1_000_003 * self.step + self.distributed.rank)

    @torch.no_grad()
    def validate(self) -> dict[str, float]:
        """The loss's inference-path metrics (e.g. ``l1_cascade``), averaged over held-out batches."""
        if self.valid_buffer is None:
            return {}
        self.policy.eval()
        totals: dict[str, float] = defaultdict(float)
        for _ in range(self.config.val_batches):
            batch = self.valid_buffer.sample().to(self.device)
            for name, value in self.validation_loss.validate(batch).items():
                totals[name] += value.item() / self.config.val_batches
        self.policy.train()
        return dict(totals)

    def train_step(self) -> tuple[TensorDict, torch.Tensor, torch.Tensor]:
        """One optimiser step on a sampled batch: the losses, their total and the gradient norm."""
        batch = self.train_buffer.sample().to(self.device)
        bf16 = self.config.precision == "bf16"
        with torch.autocast(self.device.type, dtype=torch.bfloat16, enabled=bf16):
            losses = TensorDict(self.ddp(batch)) if self.ddp is not None else self.loss(batch)
        if bf16:
            losses = losses.float()
        loss = total_loss(losses)
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        grad_norm = torch.nn.utils.clip_grad_norm_(self.policy.parameters(), self.config.grad_clip)
        self.optimizer.step()
        if self.ema is not None:
            self.ema.update_parameters(self.policy)
        self.scheduler.step()
        self.step += 1
        if not torch.isfinite(loss):
            raise FloatingPointError(f"training loss is {loss.item()} at step {self.step}")
        if not torch.isfinite(grad_norm):  # under torchrun: another rank's loss was not finite
            raise FloatingPointError(f"gradient norm is {grad_norm.item()} at step {self.step}")
        return losses, loss, grad_norm

    def fit(self, progress: bool = True) -> None:
        cfg = self.config
        main = self.distributed.is_main
        self.policy.train()
        bar = tqdm(
            total=cfg.steps,
            initial=self.step,
            desc="train",
            unit="step",
            disable=not (progress and main),
        )
        start, start_step = time.perf_counter(), self.step
        while self.step < cfg.steps:
            losses, loss, grad_norm = self.train_step()
            elapsed = time.perf_counter() - start
            last = self.step == cfg.steps
            if main and (self.step % cfg.log_every == 0 or last):
                for key, value in losses.items():
                    self.log(f"train/{key}", value.item(), self.step)
                self.log("train/grad_norm", grad_norm.item(), self.step)
                self.log("train/lr", self.scheduler.get_last_lr()[0], self.step)
                bar.set_postfix(
                    loss=f"{loss.item():.4f}", steps_s=f"{(self.step - start_step) / elapsed:.1f}"
                )
            if main and (self.step % cfg.val_every == 0 or last):
                for name, value in self.validate().items():
                    self.log(f"valid/{name}", value, self.step)
            if self.step % cfg.ckpt_every == 0 or last:
                self.wall_s += time.perf_counter() - start
                start, start_step = time.perf_counter(), self.step
                self.save()
                if main:
                    self.on_checkpoint()
            bar.update(1)
        bar.close()
