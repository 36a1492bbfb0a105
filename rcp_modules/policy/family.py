"""A policy family: everything training, acting, the recipe and the grid need to know of one kind
of policy, in one record; RCP's own record (:data:`RCP`).

Every family lives in :data:`rcp_modules.baselines.registry.FAMILIES` under its ``name``, which
is also ``model.policy`` in the recipe's config and the ``policy`` ClassVar of its config class.
Nothing outside a family's own file asks which policy it has: code that needs to know asks the
family (:func:`rcp_modules.baselines.registry.family_of`).
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey
from torch import nn

from rcp_modules.policy.cascade import CascadeActor, RecursiveCascadePolicy
from rcp_modules.policy.loss import RCPLoss
from rcp_modules.policy.presets import RCPConfig, camera_settings, preset

__all__ = ["RCP", "PolicyFamily"]

Builder = Callable[
    [Any, int, Mapping[NestedKey, int], Mapping[NestedKey, tuple[int, int]]], nn.Module
]
"""``(config, action_dim, state shapes, camera shapes) -> policy``."""


@dataclass(frozen=True)
class PolicyFamily:
    """One kind of policy, declared once.

    ``config_class`` is a frozen dataclass with ``to_dict()``, a ``horizon`` and the ClassVar
    ``policy == name``; the built policy has ``config``, ``in_keys``, ``horizon``,
    ``input_shapes()``, ``normalizers``, ``set_stats()`` and ``backbone_parameters()``; the loss
    returns ``loss_*`` entries (summed into the objective) and has ``validate(batch)``.
    """

    name: str
    config_class: type
    preset: Callable[..., Any]
    """``(preset name, **field overrides) -> config`` (``model.preset``, ``model.overrides``)."""
    build: Builder
    actor: Callable[[nn.Module], TensorDictModuleBase]
    """The TorchRL actor writing ``"action_chunk"`` for a built policy."""
    loss: Callable[[nn.Module, Any], nn.Module]
    """``(policy, train config) -> loss``; the train config is a :class:`~rcp_modules.train.trainer.TrainConfig`."""
    recipe: str
    """``recipes/<recipe>.py`` trains it, with the hydra config ``recipes/config/<recipe>.yaml``."""
    horizon_field: str = "horizon"
    """The config field ``model.horizon`` sets (actions per chunk)."""
    executed_field: str | None = None
    """The config field holding the actions each call executes, where that is not the whole
    chunk (Diffusion Policy's ``n_action_steps``); ``None``: ``horizon_field``."""
    cameras: bool = True
    """Whether it takes camera observations."""
    anchor_as_state: bool = False
    """Whether it reads the anchor as one more low-dimensional input (RCP reads it on its own)."""
    acting_options: tuple[str, ...] = ()
    """``eval.*`` options it honours, set as attributes of the policy before it acts or exports."""
    onnx_export: str | None = None
    """Dotted path of its export for ``eval.backend=onnx``, ``(policy, path, quantize) -> record``
    (the graph at ``path``, checked against eager); named, not imported, since deployment code
    builds on the models. ``None``: no ONNX backend."""
    run_defaults: Callable[[Mapping[str, Any], Mapping[str, Any]], dict[str, Any]] | None = None
    """``(env group, obs group) -> config fields`` (plain mappings) that a task or an observation
    set chooses for it; ``model.overrides`` win over them."""
    check_run: Callable[[Any, Any], None] | None = None
    """``(train config, eval config)``: raises or warns, before training, on settings that do not
    go together for it."""
    history_field: str | None = None
    """The config field holding how many steps it observes (Diffusion Policy's ``n_obs_steps``):
    its windows then carry that observation history (:func:`~rcp_modules.data.buffer.window_dataset`)."""

    def observation_steps(self, config: Any) -> int:
        """How many steps of observations a policy of this family with ``config`` reads."""
        return int(getattr(config, self.history_field)) if self.history_field else 1

    @property
    def onnx_backend(self) -> bool:
        """Whether ``eval.backend=onnx`` exports it."""
        return self.onnx_export is not None

    def executed_steps(self, config: Any) -> int:
        """How many consecutive actions a policy of this family with ``config`` gives per call,
        what the executors step through and ensemble over."""
        return int(getattr(config, self.executed_field or self.horizon_field))

    def __post_init__(self) -> None:
        if getattr(self.config_class, "policy", None) != self.name:
            raise ValueError(
                f"policy family {self.name!r}: {self.config_class.__name__}.policy must be "
                f"{self.name!r}, got {getattr(self.config_class, 'policy', None)!r}"
            )
        fields = self.config_class.__dataclass_fields__
        for role in ("horizon_field", "executed_field", "history_field"):
            field = getattr(self, role)
            if field is not None and field not in fields:
                raise ValueError(
                    f"policy family {self.name!r}: {self.config_class.__name__} has no field "
                    f"{field!r} ({role})"
                )


def _rcp_loss(policy: RecursiveCascadePolicy, config: Any) -> RCPLoss:
    return RCPLoss(
        policy,
        segment_ratio=config.segment_ratio,
        open_end_prob=config.open_end_prob,
        level_weights=config.level_weights,
        segments_per_sample=config.segments_per_sample,
    )


def _rcp_run_defaults(env: Mapping[str, Any], obs: Mapping[str, Any]) -> dict[str, Any]:
    """The task's ``env.rcp_defaults`` (chosen on its tuning seeds) and the obs set's camera fields."""
    return {**(env.get("rcp_defaults") or {}), **camera_settings(obs)}


def _rcp_check_run(train: Any, evaluation: Any) -> None:
    if train.segment_ratio == 1.0 and evaluation.parent_latents:
        warnings.warn(
            "train.segment_ratio=1.0 trains segment mode only, whose latent is the null token: "
            "the aggregator gets no gradient, and eval.parent_latents=true gives the children its "
            "untrained latents; eval.parent_latents=false gives them the null token",
            stacklevel=3,
        )


RCP = PolicyFamily(
    name="rcp",
    config_class=RCPConfig,
    preset=preset,
    build=RecursiveCascadePolicy,
    actor=CascadeActor,
    loss=_rcp_loss,
    recipe="bc_rcp",
    acting_options=("parent_latents",),
    onnx_export="rcp_modules.deploy.onnx_parity.export_for_acting",
    run_defaults=_rcp_run_defaults,
    check_run=_rcp_check_run,
)
"""The Recursive Cascade Policy."""
