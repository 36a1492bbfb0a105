"""What it takes to rebuild a trained policy (:class:`PolicySpec`), its actor and its loss, for any
registered policy family; checkpoints, normalisation statistics and camera-trunk weights."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModuleBase
from torch import nn

from rcp_modules.baselines.registry import family, family_of
from rcp_modules.keys import ACTION, OBSERVATION, observation_key
from rcp_modules.policy.family import PolicyFamily
from rcp_modules.policy.normalize import compute_stats
from rcp_modules.train.checkpoint import CheckpointError, load_checkpoint

__all__ = [
    "PolicySpec",
    "fit_normalization",
    "load_backbone_weights",
    "load_policy",
    "make_actor",
    "make_loss",
]


@dataclass
class PolicySpec:
    """A policy's family (``policy``: ``"rcp"``, ``"act"``, ... in
    :data:`~rcp_modules.baselines.registry.FAMILIES`), architecture (``model``: its config
    class's fields), observation shapes and action size."""

    model: dict[str, Any]
    action_dim: int
    state: dict[str, int] = field(default_factory=dict)  # observation name -> size
    cameras: dict[str, list[int]] = field(default_factory=dict)  # observation name -> [H, W]
    policy: str = "rcp"

    def __post_init__(self) -> None:
        config_class = self.family.config_class
        unknown = sorted(set(self.model) - set(config_class.__dataclass_fields__))
        if unknown:
            raise ValueError(
                f"{config_class.__name__} has no fields {unknown} (a checkpoint of a newer version?)"
            )
        # fields added since a checkpoint was written take their defaults, as when it is built
        self.model = config_class(**self.model).to_dict()
        if self.cameras and not self.family.cameras:
            raise ValueError(
                f"the {self.policy!r} policy takes low-dimensional observations only; got "
                f"cameras {sorted(self.cameras)}"
            )

    @property
    def family(self) -> PolicyFamily:
        return family(self.policy)

    @classmethod
    def from_data(cls, model: Any, data: TensorDict, state_names, camera_names) -> PolicySpec:
        """The spec of a policy with architecture ``model`` (a family's config) for ``data``'s
        observation and action shapes."""
        obs = data[OBSERVATION]
        missing = [n for n in [*state_names, *camera_names] if n not in obs.keys()]
        if missing:
            raise ValueError(
                f"observations {missing} are not in the dataset; it has {sorted(obs.keys())}"
            )
        return cls(
            model=model.to_dict(),
            action_dim=int(data[ACTION].shape[-1]),
            state={n: int(obs[n].shape[-1]) for n in state_names},
            cameras={n: [int(s) for s in obs[n].shape[-2:]] for n in camera_names},
            policy=type(model).policy,
        )

    def build(self) -> nn.Module:
        return self.family.build(
            self.family.config_class(**self.model),
            self.action_dim,
            {observation_key(n): d for n, d in self.state.items()},
            {observation_key(n): tuple(hw) for n, hw in self.cameras.items()},
        )

    def to_dict(self) -> dict[str, Any]:
        return {
            "model": self.model,
            "action_dim": self.action_dim,
            "state": self.state,
            "cameras": self.cameras,
            "policy": self.policy,
        }


def make_actor(policy: nn.Module) -> TensorDictModuleBase:
    """The TorchRL actor writing ``"action_chunk"`` for a built policy."""
    return family_of(policy).actor(policy)


def make_loss(policy: nn.Module, config: Any) -> nn.Module:
    """The behaviour-cloning loss of a policy for a :class:`~rcp_modules.train.trainer.TrainConfig`:
    ``loss(batch)`` and ``loss.validate(batch)``."""
    return family_of(policy).loss(policy, config)


def load_policy(path: str | Path) -> tuple[nn.Module, dict[str, Any]]:
    """The trained policy of a checkpoint (in eval mode) and the checkpoint's payload."""
    payload = load_checkpoint(path)
    if not isinstance(payload.get("spec"), dict) or not isinstance(payload.get("model"), dict):
        raise CheckpointError(f"{path}: an rcp checkpoint without a policy ('spec' and 'model')")
    policy = PolicySpec(**payload["spec"]).build()
    policy.load_state_dict(payload["model"])
    return policy.eval(), payload


def fit_normalization(policy: nn.Module, train: TensorDict) -> None:
    """Z-score statistics of the training split: per-step actions and each low-dimensional input."""
    stats = compute_stats(train, [k for k in policy.normalizers if k != ACTION])
    stats[ACTION] = compute_stats(train, [ACTION])[ACTION]
    policy.set_stats(stats)


RESNET18_TRUNK = ["conv1", "bn1", "relu", "maxpool", "layer1", "layer2", "layer3", "layer4"]
"""resnet18's children that a camera trunk keeps (no avgpool, no fc), in order."""


def load_backbone_weights(policy: nn.Module, path: str | Path) -> None:
    """Load a torchvision ResNet-18 ``state_dict`` into every camera trunk (its classifier left out)."""
    state = torch.load(path, map_location="cpu", weights_only=True)
    cameras = getattr(getattr(policy, "observation_encoder", None), "cameras", [])
    if not cameras:
        raise ValueError(f"train.backbone_weights={path}, but the policy has no camera")
    trunk = {
        f"{RESNET18_TRUNK.index(key.split('.')[0])}.{key.split('.', 1)[1]}": value
        for key, value in state.items()
        if key.split(".")[0] in RESNET18_TRUNK
    }
    for camera in cameras:
        try:
            missing, unexpected = camera.backbone.load_state_dict(trunk, strict=False)
        except RuntimeError as error:  # shapes that differ
            raise ValueError(f"{path}: not a torchvision resnet18 state_dict ({error})") from None
        if missing or unexpected:
            raise ValueError(
                f"{path}: not a torchvision resnet18 state_dict for this trunk "
                f"(missing {missing[:4]}, unexpected {unexpected[:4]})"
            )
