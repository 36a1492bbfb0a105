import pytest
import torch

from rcp_modules.keys import camera_key, observation_key
from rcp_modules.policy.encoders import CameraTokenizer, ObservationEncoder, sinusoidal_positions_2d
from rcp_modules.policy.normalize import Stats

FRONT, WRIST = camera_key("agentview"), camera_key("robot0_eye_in_hand")
JOINTS, OBJECT = observation_key("robot0_joint_pos"), observation_key("object-state")


def encoder(states, cameras):
    return ObservationEncoder(states, cameras, dim=32, num_heads=4, num_layers=1, ffn_dim=64).eval()


def images(batch, size=64):
    return torch.randint(0, 256, (batch, 3, size, size), dtype=torch.uint8)


@pytest.mark.parametrize(
    ("states", "cameras", "tokens"),
    [
        ({JOINTS: 7, OBJECT: 10}, {}, 2),  # state only: one token per key
        ({}, {FRONT: (64, 64)}, 4),  # camera only: a 2x2 feature map
        ({JOINTS: 7}, {FRONT: (64, 64), WRIST: (96, 96)}, 1 + 4 + 9),  # both, two cameras
    ],
)
def test_token_count(states, cameras, tokens):
    enc = encoder(states, cameras)
    inputs = [torch.randn(2, d) for d in states.values()] + [
        images(2, hw[0]) for hw in cameras.values()
    ]
    out = enc(*inputs)
    assert out.shape == (2, tokens, 32)
    assert enc.num_tokens == tokens
    assert enc.in_keys == [*states, *cameras]


def test_key_embedding_tells_keys_apart():
    """Two keys with identical values still give different tokens."""
    enc = encoder({JOINTS: 3, OBJECT: 3}, {})
    enc.states[1].load_state_dict(enc.states[0].state_dict())
    x = torch.randn(2, 3)
    out = enc(x, x)
    assert not torch.allclose(out[:, 0], out[:, 1])


def test_state_is_z_scored_inside():
    enc = encoder({JOINTS: 2}, {})
    x = torch.randn(4, 2)
    reference = enc(x)
    enc.normalizers[JOINTS].set_stats(Stats(torch.tensor([100.0, -3.0]), torch.tensor([10.0, 0.5])))
    torch.testing.assert_close(
        enc(x * torch.tensor([10.0, 0.5]) + torch.tensor([100.0, -3.0])), reference
    )


def test_camera_tokens_carry_positions():
    cam = CameraTokenizer((64, 64), dim=32).eval()
    assert cam.feature_size == (2, 2)
    uniform = torch.full((1, 3, 64, 64), 128, dtype=torch.uint8)
    tokens = cam(uniform)[0]  # [4, 32]
    assert torch.cdist(tokens, tokens).fill_diagonal_(1.0).min() > 1e-3


def test_sinusoidal_positions_are_distinct():
    pos = sinusoidal_positions_2d(7, 7, 64)
    assert pos.shape == (49, 64)
    assert torch.cdist(pos, pos).fill_diagonal_(1.0).min() > 1e-2
    with pytest.raises(ValueError, match="divisible by 4"):
        sinusoidal_positions_2d(2, 2, 30)


def test_frozen_batchnorm_has_no_trainable_norm():
    cam = CameraTokenizer((64, 64), dim=32, frozen_batchnorm=True)
    assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in cam.modules())


def test_needs_an_input():
    with pytest.raises(ValueError, match="at least one"):
        encoder({}, {})
