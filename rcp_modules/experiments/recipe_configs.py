"""The recipes' configs as hydra composes them for a command line: what a cell trains with and how
it acts, to compare with what its record says."""

from __future__ import annotations

from collections.abc import Sequence
from functools import lru_cache
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf

from rcp_modules.baselines.registry import family
from rcp_modules.train.acting import ensemble_decay, evaluation_settings
from rcp_modules.train.run_config import executed_steps, resolved_architecture, training_settings

__all__ = ["RecipeConfigs", "changed_settings"]


class RecipeConfigs:
    """The hydra configs under ``config_dir`` (a checkout's ``recipes/config``): one
    ``<recipe>.yaml`` per policy family (:attr:`~rcp_modules.policy.family.PolicyFamily.recipe`)."""

    def __init__(self, config_dir: str | Path) -> None:
        self.config_dir = Path(config_dir).resolve()
        if not self.config_dir.is_dir():
            raise FileNotFoundError(f"{self.config_dir}: no recipe config directory")

    def compose(self, policy: str, overrides: Sequence[str] = ()) -> DictConfig:
        """The config ``recipes/<recipe>.py`` runs with for a command line's overrides (read-only:
        it is shared), ``hydra.*`` ones left out."""
        plain = tuple(o for o in overrides if not o.startswith("hydra."))
        return _composed(str(self.config_dir), family(policy).recipe, plain)

    def evaluation_for(self, overrides: Sequence[str] = (), policy: str = "rcp") -> dict[str, Any]:
        """How the recipe of ``policy`` run with ``overrides`` acts, as it records it: the composed
        ``eval`` config with the decay resolved for the run's chunk length (``eval.decay=null``)."""
        cfg = self.compose(policy, overrides)
        settings = evaluation_settings(cfg.eval)
        return {**settings, "decay": ensemble_decay(settings["decay"], executed_steps(cfg))}

    def training_for(self, policy: str, overrides: Sequence[str] = ()) -> dict[str, Any]:
        """What the recipe of ``policy`` run with ``overrides`` trains with, as it records it
        (:func:`~rcp_modules.train.run_config.training_settings`)."""
        return training_settings(self.compose(policy, overrides))

    def architecture_for(self, policy: str, overrides: Sequence[str] = ()) -> dict[str, Any]:
        """:meth:`training_for` with ``model`` as the architecture the recipe builds from it (the
        preset, ``model.horizon`` and the task's defaults resolved), so ``model.horizon=16``
        equals the small preset's 16."""
        settings = self.training_for(policy, overrides)
        return {**settings, "model": resolved_architecture(settings)}


@lru_cache(maxsize=256)
def _composed(config_dir: str, recipe: str, overrides: tuple[str, ...]) -> DictConfig:
    from hydra import compose, initialize_config_dir

    with initialize_config_dir(config_dir, version_base=None):
        cfg = compose(recipe, list(overrides))
    OmegaConf.set_readonly(cfg, True)
    return cfg


def changed_settings(
    recorded: dict[str, Any], current: dict[str, Any], prefix: str = ""
) -> list[str]:
    """The dotted keys whose values differ; a key one side lacks (added since, with a default
    that keeps the old behaviour) is not compared."""
    changed = []
    for key in sorted(recorded.keys() & current.keys()):
        old, new = recorded[key], current[key]
        if isinstance(old, dict) and isinstance(new, dict):
            changed += changed_settings(old, new, f"{prefix}{key}.")
        elif old != new:
            changed.append(f"{prefix}{key}")
    return changed
