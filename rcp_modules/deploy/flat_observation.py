"""The flat-vector baselines (TorchRL's ``ACTModel``, ``DiffusionActor``) from raw observations.

Both baselines read one observation vector. With cameras, the same-runtime benchmarks
(``benchmarks/latency.py``) give each camera the trunk RCP uses (``camera_trunk``, the same
centre crop), pool its map to one feature vector and concatenate it with the proprioception:
:class:`FromObservation` is that path and the baseline's head as one module, exported as one
graph whose inputs are the proprioception and each camera's uint8 image.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from rcp_modules.policy.encoders import camera_trunk, centre_crop

__all__ = ["FlatObservation", "FromObservation", "ImageFeatures"]


class ImageFeatures(nn.Module):
    """uint8 ``[B, 3, H, W]`` to trunk features ``[B, C]`` (centre crop, trunk, average pool)."""

    def __init__(self, crop: int | None, trunk: str = "resnet18") -> None:
        super().__init__()
        self.crop = crop
        self.trunk, self.channels = camera_trunk(trunk)

    def forward(self, image: Tensor) -> Tensor:
        x = centre_crop(image, self.crop) if self.crop else image  # [B, 3, h, w]
        return self.trunk(x.float() / 255.0).mean(dim=(-2, -1))  # [B, C]


class FlatObservation(nn.Module):
    """Proprioception ``[B, P]`` and each camera's features, concatenated: ``[B, P + C * cameras]``."""

    def __init__(self, cameras: int, crop: int | None, trunk: str = "resnet18") -> None:
        super().__init__()
        self.features = nn.ModuleList(ImageFeatures(crop, trunk) for _ in range(cameras))

    def forward(self, proprio: Tensor, *images: Tensor) -> Tensor:
        parts = [f(image) for f, image in zip(self.features, images, strict=True)]
        return torch.cat([proprio, *parts], dim=-1)  # [B, P + C * cameras]


class FromObservation(nn.Module):
    """``head(flat(proprio, *images), *rest)``: one graph from raw inputs for ACT or a chain."""

    def __init__(self, flat: FlatObservation, head: nn.Module) -> None:
        super().__init__()
        self.flat, self.head = flat, head
        self.n_inputs = 1 + len(flat.features)

    def forward(self, *inputs: Tensor) -> Tensor:
        return self.head(self.flat(*inputs[: self.n_inputs]), *inputs[self.n_inputs :])
