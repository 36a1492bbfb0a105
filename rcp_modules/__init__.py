"""rcp: the Recursive Cascade Policy as TorchRL components.

The names below load their modules (and torch) on first use, so that light parts of the package
(``rcp_modules.data.validate``, ``rcp_modules.train.run_config``) import in a fraction of a second.
"""

from __future__ import annotations

import importlib
from typing import Any

__version__ = "0.1.0"

_MODULES = {
    "PRESETS": "rcp_modules.policy.presets",
    "CameraTokenizer": "rcp_modules.policy.encoders",
    "CascadeActor": "rcp_modules.policy.cascade",
    "CascadeTree": "rcp_modules.policy.tree",
    "LatentAggregator": "rcp_modules.policy.aggregator",
    "ObservationEncoder": "rcp_modules.policy.encoders",
    "RCPConfig": "rcp_modules.policy.presets",
    "RCPLoss": "rcp_modules.policy.loss",
    "RecursiveCascadePolicy": "rcp_modules.policy.cascade",
    "RecursiveGenerator": "rcp_modules.policy.generator",
    "StateTokenizer": "rcp_modules.policy.encoders",
    "Stats": "rcp_modules.policy.normalize",
    "WaypointDecoder": "rcp_modules.policy.decoder",
    "WaypointEncoder": "rcp_modules.policy.encoders",
    "ZScore": "rcp_modules.policy.normalize",
    "compute_stats": "rcp_modules.policy.normalize",
    "preset": "rcp_modules.policy.presets",
    "split_segments": "rcp_modules.policy.tree",
}

__all__ = sorted(_MODULES)


def __getattr__(name: str) -> Any:
    if name not in _MODULES:
        raise AttributeError(f"module 'rcp_modules' has no attribute {name!r}")
    value = getattr(importlib.import_module(_MODULES[name]), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted([*globals(), *_MODULES])
