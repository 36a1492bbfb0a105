"""Observation encoder (paper 3.2) and waypoint encoder.

The observation encoder turns low-dimensional entries and camera images into one token sequence
``[B, T, D]``: one token per low-dimensional key (z-scored, projected, plus a key embedding),
``h*w`` spatial tokens per camera (the feature map of its trunk, ResNet-18 or a small CNN, with
2D sinusoidal positions, plus a camera embedding) or, with ``camera_keypoints``, one token per
camera of its spatial-softmax keypoints (robomimic's image encoder), then self-attention over
all of them.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import torch
import torchvision
from tensordict.utils import NestedKey
from torch import Tensor, nn

from rcp_modules.policy.layers import SelfAttentionBlock, mlp
from rcp_modules.policy.normalize import ZScore
from rcp_modules.policy.presets import CAMERA_TRUNKS
from rcp_modules.policy.validation import check_batch, check_input

__all__ = [
    "CONV_WIDTHS",
    "IMAGENET_MEAN",
    "IMAGENET_STD",
    "CameraTokenizer",
    "ImageCrop",
    "ObservationEncoder",
    "SpatialSoftmax",
    "StateTokenizer",
    "WaypointEncoder",
    "camera_trunk",
    "centre_crop",
    "conv_trunk",
    "random_crop",
    "resnet18_trunk",
    "sinusoidal_positions_2d",
    "trunk_channels",
]

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


def sinusoidal_positions_2d(height: int, width: int, dim: int) -> Tensor:
    """``[height*width, dim]`` encodings: half the channels for rows, half for columns."""
    if dim % 4:
        raise ValueError(f"2D sinusoidal encodings need a dim divisible by 4, got {dim}")
    quarter = dim // 4
    freq = torch.exp(-math.log(10000.0) * torch.arange(quarter) / quarter)  # [D/4]
    rows = torch.arange(height).float()[:, None] * freq  # [h, D/4]
    cols = torch.arange(width).float()[:, None] * freq  # [w, D/4]
    row_enc = torch.cat([rows.sin(), rows.cos()], dim=-1)[:, None].expand(height, width, dim // 2)
    col_enc = torch.cat([cols.sin(), cols.cos()], dim=-1)[None].expand(height, width, dim // 2)
    return torch.cat([row_enc, col_enc], dim=-1).reshape(height * width, dim)


class StateTokenizer(nn.Module):
    """One low-dimensional entry ``[B, F]`` to one token ``[B, D]`` (z-scored, then projected)."""

    def __init__(self, in_dim: int, dim: int) -> None:
        super().__init__()
        self.normalizer = ZScore(in_dim)
        self.proj = nn.Linear(in_dim, dim)

    def forward(self, x: Tensor) -> Tensor:
        return self.proj(self.normalizer(x))


def resnet18_trunk(frozen_batchnorm: bool = False, group_norm: bool = False) -> nn.Sequential:
    """torchvision's ResNet-18 (random weights: nothing is downloaded) without pooling and classifier.

    ``group_norm`` replaces every BatchNorm by a GroupNorm of 16 channels per group (Diffusion
    Policy's choice for trunks trained from scratch); ``frozen_batchnorm`` freezes the
    statistics, for pretrained weights (with random ones it is the identity).
    """
    if frozen_batchnorm and group_norm:
        raise ValueError("choose frozen_batchnorm or group_norm, not both")
    norm = None
    if frozen_batchnorm:
        norm = torchvision.ops.FrozenBatchNorm2d
    elif group_norm:
        norm = lambda channels: nn.GroupNorm(channels // 16, channels)  # noqa: E731
    resnet = torchvision.models.resnet18(weights=None, norm_layer=norm)
    return nn.Sequential(*list(resnet.children())[:-2])


CONV_WIDTHS = (32, 64, 128, 256)
"""The conv trunk's channels, layer by layer."""


def conv_trunk(widths: tuple[int, ...] = CONV_WIDTHS) -> nn.Sequential:
    """A CPU-sized trunk: stride-2 3x3 convolutions, each with GroupNorm (8 groups) and ReLU.

    At 76x76 it maps to a 5x5 map of 256 channels with 0.4 M parameters and about a tenth of
    ResNet-18's multiply-adds, for camera policies trained from scratch on a few CPU cores.
    """
    layers: list[nn.Module] = []
    channels = 3
    for width in widths:
        layers += [
            nn.Conv2d(channels, width, 3, stride=2, padding=1),
            nn.GroupNorm(8, width),
            nn.ReLU(inplace=True),
        ]
        channels = width
    return nn.Sequential(*layers)


def camera_trunk(
    name: str, frozen_batchnorm: bool = False, group_norm: bool = False
) -> tuple[nn.Sequential, int]:
    """The trunk called ``name`` (one of :data:`CAMERA_TRUNKS`) and its output channels."""
    channels = trunk_channels(name)
    if name == "resnet18":
        return resnet18_trunk(frozen_batchnorm, group_norm), channels
    if frozen_batchnorm or group_norm:
        raise ValueError(
            "frozen_batchnorm and group_norm are ResNet-18 options; the conv trunk always "
            "uses GroupNorm"
        )
    return conv_trunk(), channels


def trunk_channels(name: str) -> int:
    """The channels of the feature map of the trunk called ``name``, without building it."""
    channels = {"resnet18": 512, "conv": CONV_WIDTHS[-1]}
    if name not in channels:
        raise ValueError(f"camera_trunk must be one of {list(CAMERA_TRUNKS)}, got {name!r}")
    return channels[name]


def random_crop(images: Tensor, size: int) -> Tensor:
    """An independent random ``size`` x ``size`` crop of each image ``[B, C, H, W]``."""
    b, _, h, w = images.shape
    top = torch.randint(0, h - size + 1, (b, 1), device=images.device)
    left = torch.randint(0, w - size + 1, (b, 1), device=images.device)
    steps = torch.arange(size, device=images.device)
    rows, cols = top + steps, left + steps  # [B, size]
    batch = torch.arange(b, device=images.device)[:, None, None]
    crops = images.permute(0, 2, 3, 1)[batch, rows[:, :, None], cols[:, None, :]]  # [B, s, s, C]
    return crops.permute(0, 3, 1, 2)  # [B, C, s, s]


def centre_crop(images: Tensor, size: int) -> Tensor:
    """The central ``size`` x ``size`` crop of images ``[..., H, W]`` (a static slice in ONNX)."""
    h, w = images.shape[-2:]
    top, left = (h - size) // 2, (w - size) // 2
    return images[..., top : top + size, left : left + size]


class ImageCrop(nn.Module):
    """Random crops in training, the centre crop in evaluation (robomimic's crop randomizer).

    One module for every path an image takes: the env's and the dataset's images both enter the
    policy uncropped, and the exported ONNX graph (eval mode) does the centre crop itself.
    ``size=None`` passes images through.
    """

    def __init__(self, image_size: tuple[int, int], size: int | None) -> None:
        super().__init__()
        if size is not None and not 1 <= size <= min(image_size):
            raise ValueError(
                f"image_crop must be in [1, {min(image_size)}] for images {list(image_size)}, got {size}"
            )
        self.size = size
        self.output_size = tuple(image_size) if size is None else (size, size)

    def forward(self, images: Tensor) -> Tensor:
        if self.size is None:
            return images
        return random_crop(images, self.size) if self.training else centre_crop(images, self.size)


class SpatialSoftmax(nn.Module):
    """A feature map ``[B, C, h, w]`` to ``K`` expected image positions ``[B, K, 2]`` in [-1, 1]:
    a 1x1 convolution to ``K`` maps, a softmax over each map's ``h*w`` positions (with a learned
    temperature), and the mean ``(x, y)`` under it (robomimic's keypoints)."""

    def __init__(self, channels: int, keypoints: int, size: tuple[int, int]) -> None:
        super().__init__()
        self.maps = nn.Conv2d(channels, keypoints, kernel_size=1)
        self.log_temperature = nn.Parameter(torch.zeros(()))
        ys, xs = torch.meshgrid(
            torch.linspace(-1.0, 1.0, size[0]), torch.linspace(-1.0, 1.0, size[1]), indexing="ij"
        )
        grid = torch.stack([xs.flatten(), ys.flatten()], dim=-1)  # [h*w, 2]
        self.register_buffer("grid", grid, persistent=False)

    def forward(self, features: Tensor) -> Tensor:
        logits = self.maps(features).flatten(2) / self.log_temperature.exp()  # [B, K, h*w]
        return logits.softmax(dim=-1) @ self.grid  # [B, K, 2]


class CameraTokenizer(nn.Module):
    """A uint8 image ``[B, 3, H, W]`` to camera tokens ``[B, T, D]``: the ``T = h*w`` positions
    of the trunk's feature map, or with ``keypoints=K`` one token of ``K`` spatial-softmax
    keypoints (:class:`SpatialSoftmax`).

    The image is cropped (:class:`ImageCrop`), scaled to ImageNet statistics and run through the
    trunk (:func:`camera_trunk`) in channels-last memory layout.
    """

    def __init__(
        self,
        image_size: tuple[int, int],
        dim: int,
        frozen_batchnorm: bool = False,
        group_norm: bool = False,
        crop: int | None = None,
        trunk: str = "resnet18",
        keypoints: int | None = None,
    ) -> None:
        super().__init__()
        self.image_size = tuple(image_size)
        self.crop = ImageCrop(self.image_size, crop)
        self.backbone, channels = camera_trunk(trunk, frozen_batchnorm, group_norm)
        self.backbone.to(memory_format=torch.channels_last)
        with torch.no_grad():
            h, w = self.backbone.eval()(torch.zeros(1, 3, *self.crop.output_size)).shape[-2:]
        self.backbone.train()
        self.feature_size = (h, w)
        if keypoints is None:
            self.keypoints = None
            self.proj = nn.Conv2d(channels, dim, kernel_size=1)
            positions = sinusoidal_positions_2d(h, w, dim)
            self.register_buffer("positions", positions, persistent=False)
        else:
            self.keypoints = SpatialSoftmax(channels, keypoints, (h, w))
            self.proj = nn.Linear(2 * keypoints, dim)
        self.register_buffer(
            "pixel_mean", torch.tensor(IMAGENET_MEAN).view(3, 1, 1), persistent=False
        )
        self.register_buffer(
            "pixel_std", torch.tensor(IMAGENET_STD).view(3, 1, 1), persistent=False
        )

    @property
    def num_tokens(self) -> int:
        return 1 if self.keypoints is not None else self.feature_size[0] * self.feature_size[1]

    def forward(self, image: Tensor) -> Tensor:
        x = (self.crop(image).float() / 255.0 - self.pixel_mean) / self.pixel_std  # [B, 3, h0, w0]
        x = x.contiguous(memory_format=torch.channels_last)
        features = self.backbone(x)  # [B, C, h, w]
        if self.keypoints is not None:
            return self.proj(self.keypoints(features).flatten(1)).unsqueeze(1)  # [B, 1, D]
        tokens = self.proj(features).flatten(2).transpose(1, 2)  # [B, h*w, D]
        return tokens + self.positions


class ObservationEncoder(nn.Module):
    """Raw observations to the token sequence ``t_obs`` ``[B, T, D]`` the generator attends to.

    ``in_keys``: the keys of ``state_shapes`` (low-dimensional, float ``[..., F]``), then those
    of ``camera_shapes`` (uint8 ``[..., 3, H, W]``); ``forward`` takes them positionally in that
    order, with any leading batch dimensions. At least one key is needed.
    """

    def __init__(
        self,
        state_shapes: Mapping[NestedKey, int],
        camera_shapes: Mapping[NestedKey, tuple[int, int]],
        dim: int,
        num_heads: int,
        num_layers: int,
        ffn_dim: int,
        dropout: float = 0.0,
        frozen_batchnorm: bool = False,
        group_norm: bool = False,
        image_crop: int | None = None,
        camera_trunk: str = "resnet18",
        camera_keypoints: int | None = None,
    ) -> None:
        super().__init__()
        if not state_shapes and not camera_shapes:
            raise ValueError("the observation encoder needs at least one state key or camera")
        self.state_keys = list(state_shapes)
        self.camera_keys = list(camera_shapes)
        self.state_shapes = {k: int(v) for k, v in state_shapes.items()}
        self.camera_shapes = {k: (int(v[0]), int(v[1])) for k, v in camera_shapes.items()}
        self.states = nn.ModuleList(StateTokenizer(f, dim) for f in self.state_shapes.values())
        self.cameras = nn.ModuleList(
            CameraTokenizer(
                size, dim, frozen_batchnorm, group_norm, image_crop, camera_trunk, camera_keypoints
            )
            for size in self.camera_shapes.values()
        )
        self.source_embedding = nn.Parameter(torch.randn(len(self.in_keys), dim) * 0.02)
        self.layers = nn.ModuleList(
            SelfAttentionBlock(dim, num_heads, ffn_dim, dropout) for _ in range(num_layers)
        )
        self.norm = nn.LayerNorm(dim)

    @property
    def in_keys(self) -> list[NestedKey]:
        return [*self.state_keys, *self.camera_keys]

    @property
    def normalizers(self) -> dict[NestedKey, ZScore]:
        return {k: t.normalizer for k, t in zip(self.state_keys, self.states, strict=True)}

    @property
    def num_tokens(self) -> int:
        return len(self.state_keys) + sum(c.num_tokens for c in self.cameras)

    def check(self, *inputs: Tensor) -> torch.Size:
        """Validate inputs (ordered as ``in_keys``); return their common batch shape."""
        if len(inputs) != len(self.in_keys):
            raise ValueError(
                f"expected {len(self.in_keys)} observations {self.in_keys}, got {len(inputs)}"
            )
        batch_shapes = []
        for key, x in zip(self.state_keys, inputs, strict=False):
            check_input(key, x, [self.state_shapes[key]])
            batch_shapes.append(x.shape[:-1])
        for key, x in zip(self.camera_keys, inputs[len(self.state_keys) :], strict=True):
            check_input(key, x, [3, *self.camera_shapes[key]], dtype=torch.uint8)
            batch_shapes.append(x.shape[:-3])
        check_batch(self.in_keys, batch_shapes)
        return batch_shapes[0]

    def forward(self, *inputs: Tensor) -> Tensor:
        batch = self.check(*inputs)
        states, images = inputs[: len(self.state_keys)], inputs[len(self.state_keys) :]
        tokens = [
            tok(x.reshape(-1, x.shape[-1])).unsqueeze(1) + emb  # [B, 1, D]
            for tok, x, emb in zip(self.states, states, self.source_embedding, strict=False)
        ]
        camera_embeddings = self.source_embedding[len(self.state_keys) :]
        tokens += [
            cam(x.reshape(-1, *x.shape[-3:])) + emb  # [B, h*w, D]
            for cam, x, emb in zip(self.cameras, images, camera_embeddings, strict=True)
        ]
        x = torch.cat(tokens, dim=1)  # [B, T, D]
        _, t, d = x.shape
        x = x.reshape(-1, d)  # [B*T, D] token rows
        for layer in self.layers:
            x = layer(x, t)
        return self.norm(x).reshape(*batch, t, d)  # [..., T, D]


class WaypointEncoder(nn.Module):
    """``P_psi``: a z-scored waypoint (an action) ``[..., A]`` to a token ``[..., D]``."""

    def __init__(self, action_dim: int, dim: int) -> None:
        super().__init__()
        self.net = mlp(action_dim, dim, dim)

    def forward(self, waypoint: Tensor) -> Tensor:
        return self.net(waypoint)
