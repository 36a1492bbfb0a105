"""Bad input fails with a ValueError that names the key, the expected and the received shape."""

import pytest
import torch

from rcp_modules.keys import camera_key
from rcp_modules.policy.cascade import CascadeActor, RecursiveCascadePolicy
from rcp_modules.policy.presets import RCPConfig, preset
from rcp_modules.policy.tree import CascadeTree
from tests.helpers import ACTION_DIM, OBJECT, observation_batch

CAMERA = camera_key("agentview")


@pytest.fixture
def camera_actor() -> CascadeActor:
    config = preset("small", embed_dim=32, num_heads=4, num_blocks=1, encoder_layers=1)
    return CascadeActor(
        RecursiveCascadePolicy(config, ACTION_DIM, {OBJECT: 10}, {CAMERA: (32, 32)}).eval()
    )


def with_image(td, image):
    td[CAMERA] = image
    return td


def test_missing_observation_key(camera_actor):
    td = observation_batch(2)
    with pytest.raises(
        ValueError,
        match=r"missing observation keys \[\('observation', 'agentview_image'\)\].*\[\.\.\., 3, 32, 32\] uint8",
    ):
        camera_actor(td)
    del td[OBJECT]
    td[CAMERA] = torch.zeros(2, 3, 32, 32, dtype=torch.uint8)
    with pytest.raises(
        ValueError,
        match=r"missing observation keys \[\('observation', 'object-state'\)\].*\[\.\.\., 10\]",
    ):
        camera_actor(td)


@pytest.mark.parametrize(
    ("shape", "received"),
    [
        ((2, 32, 32, 3), r"\[2, 32, 32, 3\]"),
        ((2, 3, 64, 64), r"\[2, 3, 64, 64\]"),
        ((2, 32, 32), r"\[2, 32, 32\]"),
    ],
)
def test_wrong_image_shape(camera_actor, shape, received):
    td = with_image(observation_batch(2), torch.zeros(shape, dtype=torch.uint8))
    with pytest.raises(
        ValueError,
        match=rf"'agentview_image'\).*expected shape \[\.\.\., 3, 32, 32\], got {received}",
    ):
        camera_actor(td)


def test_wrong_image_dtype(camera_actor):
    td = with_image(observation_batch(2), torch.zeros(2, 3, 32, 32))
    with pytest.raises(
        ValueError, match=r"'agentview_image'\).*expected dtype torch.uint8, got torch.float32"
    ):
        camera_actor(td)


def test_wrong_state_shape(actor):
    td = observation_batch(2)
    td[OBJECT] = torch.zeros(2, 9)
    with pytest.raises(
        ValueError, match=r"'object-state'\).*expected shape \[\.\.\., 10\], got \[2, 9\]"
    ):
        actor(td)


def test_nan_in_observation(actor):
    td = observation_batch(2)
    td[OBJECT][1, 3] = float("nan")
    with pytest.raises(ValueError, match=r"'object-state'\).*contains NaN"):
        actor(td)
    td = observation_batch(2)
    td["observation", "anchor"][0, 0] = float("nan")
    with pytest.raises(ValueError, match=r"'anchor'\).*contains NaN"):
        actor(td)


def test_batch_dimensions_disagree(actor):
    td = observation_batch(2).to_dict()
    td["observation"]["object-state"] = torch.zeros(3, 10)
    with pytest.raises(ValueError, match="batch dimensions"):
        actor.module(td["observation"]["anchor"], td["observation"]["object-state"])


def test_horizon_below_two():
    with pytest.raises(ValueError, match=r"horizon must be an integer >= 2.*got 1"):
        CascadeTree.from_horizon(1, 4)


@pytest.mark.parametrize(
    ("field", "value"),
    [("k", 1), ("depth", 0), ("num_heads", 3), ("embed_dim", 30), ("dropout", 1.0)],
)
def test_invalid_config(field, value):
    with pytest.raises(ValueError, match=rf"RCPConfig.{field}"):
        RCPConfig(**{field: value})
