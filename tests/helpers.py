"""Small policies and batches shared by the tests."""

from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDict

from rcp_modules.data.robomimic import Episode, RobomimicWriter
from rcp_modules.experiments.recipe_configs import RecipeConfigs
from rcp_modules.keys import ACTION_CHUNK, ACTION_IS_PAD, OBSERVATION, observation_key
from rcp_modules.policy.cascade import RecursiveCascadePolicy
from rcp_modules.policy.presets import preset

ROOT = Path(__file__).resolve().parents[1]
RECIPE_CONFIGS = RecipeConfigs(ROOT / "recipes" / "config")
"""The checkout's recipe configs, as the benchmarks' grids read them."""
ACTION_DIM = 8
OBJECT = observation_key("object-state")


def tiny_policy(k: int = 4, depth: int = 2, **overrides) -> RecursiveCascadePolicy:
    """A state-only policy small enough for fast tests."""
    options = {
        "embed_dim": 32,
        "num_heads": 4,
        "num_blocks": 2,
        "encoder_layers": 1,
        "dropout": 0.0,
    }
    options.update(overrides)
    config = preset("small", k=k, depth=depth, **options)
    return RecursiveCascadePolicy(config, ACTION_DIM, {OBJECT: 10})


def observation_batch(batch: int, horizon: int | None = None) -> TensorDict:
    td = TensorDict(
        {
            OBSERVATION: {
                "object-state": torch.randn(batch, 10),
                "anchor": torch.randn(batch, ACTION_DIM),
            }
        },
        batch_size=[batch],
    )
    if horizon is not None:
        td[ACTION_CHUNK] = torch.randn(batch, horizon, ACTION_DIM)
        td[ACTION_IS_PAD] = torch.zeros(batch, horizon, dtype=torch.bool)
    return td


def episode(n=5, image=True, seed=0) -> Episode:
    rng = np.random.default_rng(seed)
    obs = {
        "robot0_joint_pos": rng.normal(size=(n, 7)).astype(np.float32),
        "object-state": rng.normal(size=(n, 10)).astype(np.float32),
    }
    if image:
        obs["agentview_image"] = rng.integers(0, 256, (n, 3, 8, 6), dtype=np.uint8)
    actions = rng.uniform(-1, 1, (n, 8)).astype(np.float32)
    return Episode(
        obs=obs,
        next_obs={k: v.copy() for k, v in obs.items()},
        actions=actions,
        rewards=np.zeros(n, np.float32),
        dones=(np.arange(n) == n - 1).astype(np.int64),
        states=rng.normal(size=(n, 20)),
        model_file="<mujoco/>",
    )


def write(path, episodes, valid_fraction=0.25):
    with RobomimicWriter(path, {"env_name": "Lift", "type": 1}, valid_fraction) as writer:
        for ep in episodes:
            writer.add(ep)
    return path


def load_script(relative_path: str):
    """A script of the repository (not part of the package) as a module, e.g. ``export/to_onnx.py``."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / relative_path
    spec = importlib.util.spec_from_file_location(path.stem, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def load_to_onnx_cli():
    """``export/to_onnx.py`` as a module."""
    return load_script("export/to_onnx.py")
