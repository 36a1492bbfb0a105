"""Model configuration and the presets of paper Table A.1 (small / base / large, all k=4)."""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields, replace
from typing import Any, ClassVar


@dataclass(frozen=True)
class RCPConfig:
    """Architecture of a Recursive Cascade Policy; the observation and action shapes come separately."""

    policy: ClassVar[str] = "rcp"

    k: int = 4
    depth: int = 2
    embed_dim: int = 256
    num_heads: int = 8
    num_blocks: int = 6
    encoder_layers: int = 2
    ffn_ratio: int = 4
    dropout: float = 0.1
    proprio_token: bool = True
    frozen_batchnorm: bool = False

    def __post_init__(self) -> None:
        checks = {
            "k": self.k >= 2,
            "depth": self.depth >= 1,
            "embed_dim": self.embed_dim >= 4 and self.embed_dim % 4 == 0,
            "num_heads": self.num_heads >= 1 and self.embed_dim % self.num_heads == 0,
            "num_blocks": self.num_blocks >= 1,
            "encoder_layers": self.encoder_layers >= 0,
            "ffn_ratio": self.ffn_ratio >= 1,
            "dropout": 0.0 <= self.dropout < 1.0,
        }
        expected = {
            "k": "an integer >= 2",
            "depth": "an integer >= 1",
            "embed_dim": "a positive multiple of 4",
            "num_heads": "a divisor of embed_dim",
            "num_blocks": ">= 1",
            "encoder_layers": ">= 0",
            "ffn_ratio": ">= 1",
            "dropout": "in [0, 1)",
        }
        for name, ok in checks.items():
            if not ok:
                raise ValueError(
                    f"RCPConfig.{name} must be {expected[name]}, got {getattr(self, name)!r}"
                )

    @property
    def horizon(self) -> int:
        return self.k**self.depth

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


def preset(name: str, **overrides: Any) -> RCPConfig:
    """The named preset of Table A.1 with any field overridden, e.g. ``preset("small", depth=3)``."""
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r}; expected one of {sorted(PRESETS)}")
    valid = {f.name for f in fields(RCPConfig)}
    unknown = sorted(set(overrides) - valid)
    if unknown:
        raise ValueError(f"unknown RCPConfig fields {unknown}; valid fields are {sorted(valid)}")
    return replace(RCPConfig(**PRESETS[name]), **overrides)
