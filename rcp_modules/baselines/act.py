"""The ACT baseline: TorchRL's ``ACTModel`` and ``ACTLoss`` behind the same keys as RCP.

``ACTModel`` reads one flat observation vector, so :class:`ACTPolicy` z-scores every
low-dimensional observation (the anchor included) and concatenates them in ``in_keys`` order;
actions are z-scored with the training split's statistics, as for RCP. At inference the CVAE
latent is the prior mean (``z = 0``). Camera observations are not supported here: the recipe's
comparison is on state observations.

Padding: the original ACT and LeRobot leave padded steps (windows that run past an episode's
end) out of the L1 term; TorchRL's ``ACTLoss`` does not. With ``ACTConfig.mask_padding`` (the
default) :class:`ACTTrainingLoss` computes ACT's objective with that mask itself; without it,
it runs ``ACTLoss`` unchanged.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass
from typing import Any, ClassVar

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule
from tensordict.utils import NestedKey
from torch import Tensor, nn
from torchrl.modules.models import ACTModel
from torchrl.objectives import ACTLoss

from rcp_modules.baselines.flat_state import FlatStatePolicy
from rcp_modules.keys import ACTION_CHUNK, ACTION_IS_PAD
from rcp_modules.policy.cascade import ChunkActor
from rcp_modules.policy.family import PolicyFamily
from rcp_modules.policy.loss import masked_l1
from rcp_modules.policy.normalize import ZScore
from rcp_modules.policy.presets import check_fields, from_preset

__all__ = [
    "ACT",
    "ACT_PRESETS",
    "FLAT_OBSERVATION",
    "NORMALIZED_CHUNK",
    "ACTActor",
    "ACTConfig",
    "ACTPolicy",
    "ACTTrainingLoss",
    "act_model",
    "act_preset",
    "padding_masked_act_objective",
]

FLAT_OBSERVATION = ("act", "observation")
NORMALIZED_CHUNK = ("act", "action_chunk")


@dataclass(frozen=True)
class ACTConfig:
    """Architecture and KL weight of the ACT baseline (Zhao et al. 2023)."""

    policy: ClassVar[str] = "act"

    chunk_size: int = 16
    hidden_dim: int = 128
    num_heads: int = 4
    encoder_layers: int = 4
    decoder_layers: int = 7
    ffn_dim: int = 512
    latent_dim: int = 32
    dropout: float = 0.1
    kl_weight: float = 10.0
    mask_padding: bool = True  # leave padded steps out of the L1 term, as the original ACT

    def __post_init__(self) -> None:
        check_fields(
            self,
            {
                "chunk_size": (self.chunk_size >= 1, ">= 1"),
                "hidden_dim": (
                    self.hidden_dim >= 2 and self.hidden_dim % 2 == 0,
                    "a positive even number",
                ),
                "num_heads": (
                    self.num_heads >= 1 and self.hidden_dim % self.num_heads == 0,
                    "a divisor of hidden_dim",
                ),
                "encoder_layers": (self.encoder_layers >= 1, ">= 1"),
                "decoder_layers": (self.decoder_layers >= 1, ">= 1"),
                "ffn_dim": (self.ffn_dim >= 1, ">= 1"),
                "latent_dim": (self.latent_dim >= 1, ">= 1"),
                "dropout": (0.0 <= self.dropout < 1.0, "in [0, 1)"),
                "kl_weight": (self.kl_weight >= 0, ">= 0"),
            },
        )

    @property
    def horizon(self) -> int:
        return self.chunk_size

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


ACT_PRESETS: dict[str, dict[str, Any]] = {
    "small": {},  # RCP small's width and heads (128, 4); ACT's 4 encoder / 7 decoder layers
    "paper": {"hidden_dim": 512, "num_heads": 8, "ffn_dim": 3200},  # ACT paper, 55 M parameters
}


def act_preset(name: str, **overrides: Any) -> ACTConfig:
    """The named ACT preset with any field overridden, e.g. ``act_preset("small", chunk_size=64)``."""
    return from_preset(ACTConfig, ACT_PRESETS, name, overrides, "ACT preset")


def act_model(config: ACTConfig, obs_dim: int, action_dim: int) -> ACTModel:
    """TorchRL's ``ACTModel`` with ``config``'s architecture, on a flat ``obs_dim`` vector."""
    return ACTModel(
        obs_dim=obs_dim,
        action_dim=action_dim,
        chunk_size=config.chunk_size,
        hidden_dim=config.hidden_dim,
        nheads=config.num_heads,
        num_encoder_layers=config.encoder_layers,
        num_decoder_layers=config.decoder_layers,
        latent_dim=config.latent_dim,
        dropout=config.dropout,
        dim_feedforward=config.ffn_dim,
    )


class ACTPolicy(FlatStatePolicy):
    """Raw low-dimensional observations in (z-scored, concatenated), raw ``action_chunk``
    ``[..., chunk_size, A]`` out."""

    def __init__(
        self, config: ACTConfig, action_dim: int, state_shapes: Mapping[NestedKey, int]
    ) -> None:
        super().__init__(action_dim, state_shapes, ZScore)
        self.config = config
        self.model = act_model(config, sum(self.state_shapes.values()), action_dim)

    @property
    def horizon(self) -> int:
        return self.config.chunk_size

    def forward(self, *inputs: Tensor) -> Tensor:
        """Raw action chunk ``[..., chunk_size, A]`` with the latent at the prior mean."""
        observation, batch = self.flat_observation(*inputs)
        chunk, _, _ = self.model(observation)  # [B, H, A] z-scored
        chunk = self.action_normalizer.inverse(chunk)
        return chunk.reshape(*batch, *chunk.shape[1:])


class ACTActor(ChunkActor):
    """TorchRL actor around :class:`ACTPolicy`: observation keys in, ``"action_chunk"`` out."""

    def __init__(self, policy: ACTPolicy, out_key: NestedKey = ACTION_CHUNK) -> None:
        super().__init__(policy, out_key)

    @property
    def policy(self) -> ACTPolicy:
        return self.module


def padding_masked_act_objective(
    prediction: Tensor, mu: Tensor, log_var: Tensor, target: Tensor, valid: Tensor, kl_weight: float
) -> tuple[Tensor, Tensor, Tensor]:
    """ACT's objective with padded steps out of the L1 term: ``(loss, l1, kl)``.

    As the original ACT and LeRobot: the L1 error is zeroed at padded steps and averaged over
    every element ``[B, H, A]``; the KL to the standard normal is summed over latent dimensions
    and averaged over the batch, as in TorchRL's ``ACTLoss``.
    """
    error = (prediction - target).abs() * valid.unsqueeze(-1).to(prediction.dtype)  # [B, H, A]
    l1 = error.mean()
    kl = (-0.5 * (1.0 + log_var - mu.pow(2) - log_var.exp())).sum(-1).mean()
    return l1 + kl_weight * kl, l1, kl


class ACTTrainingLoss(nn.Module):
    """ACT's training objective on z-scored data: TorchRL's :class:`~torchrl.objectives.ACTLoss`,
    or with ``config.mask_padding`` the same objective with padded steps left out of the L1 term.

    Reads the policy's observation keys, ``"action_chunk"`` (env units) and ``"action_is_pad"``
    from a replay-buffer batch, z-scores them and returns ``"loss_act"`` (L1 reconstruction +
    ``kl_weight`` x KL, the objective) and the detached ``"l1_reconstruction"`` and ``"kl"``,
    following RCPLoss's naming: ``loss_*`` entries are summed into the training objective.
    """

    def __init__(self, policy: ACTPolicy) -> None:
        super().__init__()
        self.policy = policy
        network = TensorDictModule(
            policy.model,
            in_keys=["observation", "action_chunk"],
            out_keys=["action_pred", "mu", "log_var"],
        )
        self.act_loss = ACTLoss(network, kl_weight=policy.config.kl_weight)
        self.act_loss.set_keys(observation=FLAT_OBSERVATION, action_chunk=NORMALIZED_CHUNK)

    def _normalized(self, tensordict: TensorDictBase) -> tuple[Tensor, Tensor, Tensor]:
        td = tensordict.reshape(-1) if tensordict.batch_dims != 1 else tensordict
        policy = self.policy
        chunk = td.get(ACTION_CHUNK)
        if chunk.shape[1:] != (policy.horizon, policy.action_dim):
            raise ValueError(
                f"{ACTION_CHUNK!r}: expected shape [B, {policy.horizon}, {policy.action_dim}] "
                f"(chunk_size {policy.horizon}), got {list(chunk.shape)}"
            )
        pad = td.get(ACTION_IS_PAD, None)
        valid = (
            torch.ones(chunk.shape[:2], dtype=torch.bool, device=chunk.device)
            if pad is None
            else ~pad
        )
        observation, _ = policy.flat_observation(*(td.get(key) for key in policy.in_keys))
        return observation, policy.action_normalizer(chunk), valid  # [B, O], [B, H, A], [B, H]

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        observation, chunk, valid = self._normalized(tensordict)
        if self.policy.config.mask_padding:
            prediction, mu, log_var = self.policy.model(observation, chunk)
            loss, l1, kl = padding_masked_act_objective(
                prediction, mu, log_var, chunk, valid, self.policy.config.kl_weight
            )
            return TensorDict(
                {"loss_act": loss, "l1_reconstruction": l1.detach(), "kl": kl.detach()}
            )
        td = TensorDict(
            {FLAT_OBSERVATION: observation, NORMALIZED_CHUNK: chunk}, batch_size=chunk.shape[:1]
        )
        out = self.act_loss(td)
        return TensorDict(
            {
                "loss_act": out["loss_act"],
                "l1_reconstruction": out["loss_reconstruction"],
                "kl": out["loss_kl"],
            }
        )

    @torch.no_grad()
    def validate(self, tensordict: TensorDictBase) -> dict[str, Tensor]:
        """L1 of the inference chunk (``z = 0``) against the expert's, z-scored, padding left out."""
        observation, chunk, valid = self._normalized(tensordict)
        predicted, _, _ = self.policy.model(observation)
        return {"l1_chunk": masked_l1(predicted, chunk, valid)}


ACT = PolicyFamily(
    name="act",
    config_class=ACTConfig,
    preset=act_preset,
    build=ACTPolicy.without_cameras,
    actor=ACTActor,
    loss=lambda policy, config: ACTTrainingLoss(policy),
    recipe="bc_act",
    horizon_field="chunk_size",
    cameras=False,
    anchor_as_state=True,
    onnx_export="rcp_modules.deploy.act_export.export_act_for_acting",
)
"""TorchRL's ACT behind our keys: one flat low-dimensional vector in, the anchor among it."""
