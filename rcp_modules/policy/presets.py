"""Model configuration and the presets of paper Table A.1 (small / base / large, all k=4)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass, fields
from typing import Any, ClassVar, TypeVar

from rcp_modules.policy.tree import tree_depth

__all__ = [
    "CAMERA_TRUNKS",
    "DEFAULT_DEPTH",
    "PRESETS",
    "C",
    "RCPConfig",
    "camera_settings",
    "check_fields",
    "from_preset",
    "preset",
]

C = TypeVar("C")
DEFAULT_DEPTH = 2
CAMERA_TRUNKS = ("resnet18", "conv")  # rcp_modules.policy.encoders.camera_trunk


def check_fields(config: Any, checks: dict[str, tuple[bool, str]]) -> None:
    """Raise for the first field whose check fails: ``{name: (ok, what it must be)}``."""
    for name, (ok, expected) in checks.items():
        if not ok:
            raise ValueError(
                f"{type(config).__name__}.{name} must be {expected}, got {getattr(config, name)!r}"
            )


@dataclass(frozen=True)
class RCPConfig:
    """Architecture of a Recursive Cascade Policy; the observation and action shapes come separately.

    ``depth`` and ``horizon`` state one fact, give either: ``horizon`` (actions per chunk, any
    integer >= 2) sets the tree depth ``ceil(log_k horizon)``; without it the horizon is
    ``k**depth`` (depth 2 when neither is given). After construction both are set.
    """

    policy: ClassVar[str] = "rcp"

    k: int = 4
    depth: int | None = None
    horizon: int | None = None
    embed_dim: int = 256
    num_heads: int = 8
    num_blocks: int = 6
    encoder_layers: int = 2
    ffn_ratio: int = 4
    dropout: float = 0.1
    proprio_token: bool = True
    frozen_batchnorm: bool = False  # for pretrained backbone weights (train.backbone_weights)
    group_norm: bool = False  # GroupNorm in the camera trunk (for random weights)
    image_crop: int | None = (
        None  # random crops of this size in training, the centre one at inference
    )
    camera_trunk: str = "resnet18"  # resnet18 (the paper's) | conv (a CPU-sized CNN, GroupNorm)
    camera_keypoints: int | None = None  # K: one token per camera of K spatial-softmax keypoints
    start_residual: bool = False  # decode each segment's waypoints as offsets from its start anchor
    residual_dims: tuple[int, ...] | None = None  # dims start_residual offsets; None: all

    def __post_init__(self) -> None:
        check_fields(
            self,
            {
                "k": (isinstance(self.k, int) and self.k >= 2, "an integer >= 2"),
                "depth": (
                    self.depth is None or (isinstance(self.depth, int) and self.depth >= 1),
                    "None or an integer >= 1",
                ),
                "horizon": (
                    self.horizon is None or (isinstance(self.horizon, int) and self.horizon >= 2),
                    "None or an integer >= 2 (actions per chunk)",
                ),
                "embed_dim": (
                    self.embed_dim >= 4 and self.embed_dim % 4 == 0,
                    "a positive multiple of 4",
                ),
                "num_heads": (
                    self.num_heads >= 1 and self.embed_dim % self.num_heads == 0,
                    "a divisor of embed_dim",
                ),
                "num_blocks": (self.num_blocks >= 1, ">= 1"),
                "encoder_layers": (self.encoder_layers >= 0, ">= 0"),
                "ffn_ratio": (self.ffn_ratio >= 1, ">= 1"),
                "dropout": (0.0 <= self.dropout < 1.0, "in [0, 1)"),
                "group_norm": (
                    not (self.group_norm and self.frozen_batchnorm),
                    "False with frozen_batchnorm (choose one normalisation)",
                ),
                "image_crop": (self.image_crop is None or self.image_crop >= 1, "None or >= 1"),
                "residual_dims": (
                    self.residual_dims is None
                    or (
                        len(self.residual_dims) > 0
                        and all(
                            isinstance(i, int) and not isinstance(i, bool) and i >= 0
                            for i in self.residual_dims
                        )
                    ),
                    "None or a non-empty list of action dims >= 0",
                ),
                "camera_keypoints": (
                    self.camera_keypoints is None or self.camera_keypoints >= 1,
                    "None (one token per feature-map position) or >= 1",
                ),
                "camera_trunk": (
                    self.camera_trunk in CAMERA_TRUNKS
                    and not (
                        self.camera_trunk != "resnet18"
                        and (self.group_norm or self.frozen_batchnorm)
                    ),
                    f"one of {list(CAMERA_TRUNKS)}; group_norm and frozen_batchnorm are "
                    "resnet18 options",
                ),
            },
        )
        if self.residual_dims is not None:
            object.__setattr__(self, "residual_dims", tuple(sorted(set(self.residual_dims))))
        if self.horizon is None:
            depth = DEFAULT_DEPTH if self.depth is None else self.depth
            object.__setattr__(self, "depth", depth)
            object.__setattr__(self, "horizon", self.k**depth)
            return
        depth = tree_depth(self.horizon, self.k)
        check_fields(
            self,
            {
                "depth": (
                    self.depth in (None, depth),
                    f"{depth} for horizon={self.horizon} with k={self.k} "
                    "(k**(depth-1) < horizon <= k**depth), or None to derive it",
                )
            },
        )
        object.__setattr__(self, "depth", depth)

    @property
    def ffn_dim(self) -> int:
        return self.ffn_ratio * self.embed_dim

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


PRESETS: dict[str, dict[str, Any]] = {
    "small": {"k": 4, "depth": 2, "embed_dim": 128, "num_heads": 4, "num_blocks": 4},
    "base": {"k": 4, "depth": 2, "embed_dim": 256, "num_heads": 8, "num_blocks": 6},
    "large": {"k": 4, "depth": 3, "embed_dim": 512, "num_heads": 8, "num_blocks": 12},
}


def from_preset(
    config_class: type[C],
    presets: dict[str, dict[str, Any]],
    name: str,
    overrides: dict,
    label: str,
) -> C:
    """``config_class`` at the named preset with ``overrides``; unknown names and fields raise."""
    if name not in presets:
        raise ValueError(f"unknown {label} {name!r}; expected one of {sorted(presets)}")
    valid = {f.name for f in fields(config_class)}
    unknown = sorted(set(overrides) - valid)
    if unknown:
        raise ValueError(
            f"unknown {config_class.__name__} fields {unknown}; valid fields are {sorted(valid)}"
        )
    return config_class(**{**presets[name], **overrides})


def preset(name: str, **overrides: Any) -> RCPConfig:
    """The named preset of Table A.1 with any field overridden, e.g. ``preset("small", depth=3)``;
    a ``horizon`` replaces the preset's depth: ``preset("small", horizon=100)`` has depth 4."""
    if "horizon" in overrides:
        overrides.setdefault("depth", None)
    return from_preset(RCPConfig, PRESETS, name, overrides, "preset")


def camera_settings(obs: Mapping[str, Any]) -> dict[str, Any]:
    """The RCPConfig fields an observation set (the recipe's ``obs`` group, as a plain mapping)
    sets: its centre crop, camera trunk and keypoints (``image_crop``, ``camera_trunk``,
    ``camera_keypoints``); nothing without cameras."""
    if not obs.get("cameras"):
        return {}
    settings: dict[str, Any] = {}
    if obs.get("crop") is not None:
        if not 1 <= obs["crop"] <= obs["image_size"]:
            raise ValueError(
                f"obs.crop={obs['crop']} must be in [1, obs.image_size={obs['image_size']}]"
            )
        settings["image_crop"] = int(obs["crop"])
    if obs.get("trunk") is not None:
        settings["camera_trunk"] = str(obs["trunk"])
    if obs.get("keypoints") is not None:
        settings["camera_keypoints"] = int(obs["keypoints"])
    return settings
