"""The policy-family registry: every policy the recipes train, by ``model.policy`` name.

Adding a policy is one file in ``baselines/`` that declares its
:class:`~rcp_modules.policy.family.PolicyFamily`, plus its entry in :data:`FAMILIES`.
"""

from __future__ import annotations

from torch import nn

from rcp_modules.baselines.act import ACT
from rcp_modules.baselines.diffusion import DP
from rcp_modules.policy.family import RCP, PolicyFamily

__all__ = ["FAMILIES", "family", "family_of", "policy_names"]

FAMILIES: dict[str, PolicyFamily] = {f.name: f for f in (RCP, ACT, DP)}
"""Every policy family by name, in the order tables and figures list them."""


def policy_names() -> tuple[str, ...]:
    """The registered ``model.policy`` names, in :data:`FAMILIES` order."""
    return tuple(FAMILIES)


def family(name: str) -> PolicyFamily:
    """The family called ``name``; an unknown name raises, listing the known ones."""
    try:
        return FAMILIES[name]
    except KeyError:
        raise ValueError(f"unknown policy {name!r}; expected one of {list(FAMILIES)}") from None


def family_of(policy: nn.Module) -> PolicyFamily:
    """The family of a built policy, from its config's ``policy`` name."""
    config = getattr(policy, "config", None)
    if config is None:
        raise TypeError(f"{type(policy).__name__} has no config: not a policy of a family")
    return family(type(config).policy)
