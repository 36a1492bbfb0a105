"""Small policies and batches shared by the tests."""

import torch
from tensordict import TensorDict

from rcp_modules.cascade import RecursiveCascadePolicy
from rcp_modules.keys import ACTION_CHUNK, ACTION_IS_PAD, OBSERVATION, observation_key
from rcp_modules.presets import preset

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
