"""rcp: the Recursive Cascade Policy as TorchRL components."""

from rcp_modules.policy.aggregator import LatentAggregator
from rcp_modules.policy.cascade import CascadeActor, RecursiveCascadePolicy
from rcp_modules.policy.decoder import WaypointDecoder
from rcp_modules.policy.encoders import (
    CameraTokenizer,
    ObservationEncoder,
    StateTokenizer,
    WaypointEncoder,
)
from rcp_modules.policy.generator import RecursiveGenerator
from rcp_modules.policy.loss import RCPLoss
from rcp_modules.policy.normalize import Stats, ZScore, compute_stats
from rcp_modules.policy.presets import PRESETS, RCPConfig, preset
from rcp_modules.policy.tree import CascadeTree, split_segments

__version__ = "0.1.0"

__all__ = [
    "PRESETS",
    "CameraTokenizer",
    "CascadeActor",
    "CascadeTree",
    "LatentAggregator",
    "ObservationEncoder",
    "RCPConfig",
    "RCPLoss",
    "RecursiveCascadePolicy",
    "RecursiveGenerator",
    "StateTokenizer",
    "Stats",
    "WaypointDecoder",
    "WaypointEncoder",
    "ZScore",
    "compute_stats",
    "preset",
    "split_segments",
]
