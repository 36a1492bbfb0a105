import time

import pytest
import torch
from tensordict import TensorDict

from rcp_modules.keys import ACTION_CHUNK, ACTION_IS_PAD, ANCHOR, OBSERVATION, camera_key
from rcp_modules.policy.cascade import CascadeActor, RecursiveCascadePolicy
from rcp_modules.policy.loss import RCPLoss
from rcp_modules.policy.normalize import compute_stats
from rcp_modules.policy.presets import preset
from tests.helpers import ACTION_DIM, OBJECT, observation_batch, tiny_policy

CAMERA = camera_key("agentview")


def camera_policy() -> RecursiveCascadePolicy:
    config = preset("small", embed_dim=32, num_heads=4, num_blocks=2, encoder_layers=1, dropout=0.0)
    return RecursiveCascadePolicy(config, ACTION_DIM, {OBJECT: 10}, {CAMERA: (32, 32)})


def camera_batch(batch: int) -> TensorDict:
    td = observation_batch(batch, horizon=16)
    td[CAMERA] = torch.randint(0, 256, (batch, 3, 32, 32), dtype=torch.uint8)
    return td


@pytest.mark.parametrize("mode", ["segment", "cascade"])
def test_every_parameter_gets_a_gradient(mode):
    policy = camera_policy().train()
    loss = RCPLoss(policy, segments_per_sample=8)
    out = loss(camera_batch(8), mode=mode)
    (key,) = [k for k in out.keys() if k.startswith("loss_")]
    assert key == f"loss_{mode}"
    out[key].backward()
    # Segment mode (paper Alg. 1) conditions on the null latent: the aggregator takes no part.
    unused = ("aggregator.",) if mode == "segment" else ()
    for name, param in policy.named_parameters():
        if name.startswith(unused):
            assert param.grad is None, name
            continue
        assert param.grad is not None, f"{name} got no gradient in {mode} mode"
        assert param.grad.abs().sum() > 0, f"{name} got a zero gradient in {mode} mode"


def test_cascade_mode_reports_each_level():
    loss = RCPLoss(tiny_policy(depth=3), level_weights=[1.0, 2.0, 3.0])
    out = loss(observation_batch(4, horizon=64), mode="cascade")
    levels = torch.stack([out[f"l1_level{lv}"] for lv in range(3)])
    torch.testing.assert_close(
        out["loss_cascade"].detach(), (levels * torch.tensor([1.0, 2.0, 3.0])).sum()
    )
    assert not any(out[f"l1_level{lv}"].requires_grad for lv in range(3))


@pytest.mark.parametrize("mode", ["segment", "cascade"])
def test_padded_steps_are_masked(mode):
    policy = tiny_policy().eval()
    loss = RCPLoss(policy, segments_per_sample=4, open_end_prob=0.0)
    td = observation_batch(4, horizon=16)
    td[ACTION_IS_PAD][:, 10:] = True
    other = td.clone()
    other[ACTION_CHUNK][:, 10:] += (
        100.0  # garbage where padded (the anchors there are ends, not targets)
    )
    torch.manual_seed(1)
    a = loss(td, mode=mode)[f"loss_{mode}"]
    torch.manual_seed(1)
    b = loss(other, mode=mode)[f"loss_{mode}"]
    if mode == "cascade":
        torch.testing.assert_close(a, b)  # the cascade reads only its own predictions
    unpadded = td.clone()
    unpadded[ACTION_IS_PAD].zero_()
    unpadded[ACTION_CHUNK][:, 10:] += 100.0
    torch.manual_seed(1)
    c = loss(unpadded, mode=mode)[f"loss_{mode}"]
    assert c > a + 1.0


def test_segment_mode_uses_ground_truth_anchors():
    """A segment's end anchor comes from the data: changing it changes the loss."""
    policy = tiny_policy(k=4, depth=2).eval()
    loss = RCPLoss(policy, segments_per_sample=16, open_end_prob=0.0)
    td = observation_batch(2, horizon=16)
    other = td.clone()
    other[ACTION_CHUNK][:, 4] += 5.0  # end of level-1 segment 0, start of segment 1
    torch.manual_seed(3)
    a = loss(td, mode="segment")["loss_segment"]
    torch.manual_seed(3)
    b = loss(other, mode="segment")["loss_segment"]
    assert not torch.allclose(a, b)


def test_mode_is_drawn_with_segment_ratio():
    loss = RCPLoss(tiny_policy(), segment_ratio=0.8)
    td = observation_batch(2, horizon=16)
    modes = ["loss_segment" in loss(td).keys() for _ in range(200)]
    assert 0.65 < sum(modes) / len(modes) < 0.95
    assert all(
        "loss_cascade" in RCPLoss(tiny_policy(), segment_ratio=0.0)(td).keys() for _ in range(5)
    )


def test_loss_accepts_actor_and_lists_keys():
    policy = tiny_policy()
    loss = RCPLoss(CascadeActor(policy))
    assert loss.policy is policy
    assert set(loss.in_keys) == {ANCHOR, OBJECT, ACTION_CHUNK, ACTION_IS_PAD}
    loss.set_keys(action_chunk="expert")
    td = observation_batch(2, horizon=16).rename_key_(ACTION_CHUNK, "expert")
    assert loss(td, mode="cascade")["loss_cascade"].isfinite()


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"segment_ratio": 1.5}, "segment_ratio"),
        ({"open_end_prob": -0.1}, "open_end_prob"),
        ({"level_weights": [1.0]}, "level_weights"),
        ({"segments_per_sample": 0}, "segments_per_sample"),
    ],
)
def test_invalid_loss_options(kwargs, match):
    with pytest.raises(ValueError, match=match):
        RCPLoss(tiny_policy(), **kwargs)


def test_wrong_mode_and_horizon():
    loss = RCPLoss(tiny_policy())
    with pytest.raises(ValueError, match="mode"):
        loss(observation_batch(2, horizon=16), mode="both")
    with pytest.raises(
        ValueError, match=r"action_chunk.*expected shape \[B, 16, 8\].*got \[2, 10, 8\]"
    ):
        loss(observation_batch(2, horizon=10), mode="cascade")


def smooth_trajectories(n: int = 8, horizon: int = 16) -> TensorDict:
    """``n`` phase-shifted sinusoids; the observation tells the phase, the anchor is the step before."""
    t = torch.arange(-1, horizon).float()
    phase = torch.rand(n, 1, 1) * 2 * torch.pi
    freq = 0.5 + torch.rand(n, 1, 1)
    trajectory = torch.sin(
        0.3 * freq * t[None, :, None] + phase + 0.7 * torch.arange(ACTION_DIM)
    )  # [n, H+1, A]
    state = torch.cat(
        [phase.view(n, 1).cos(), phase.view(n, 1).sin(), freq.view(n, 1), torch.randn(n, 7)], -1
    )
    return TensorDict(
        {
            OBSERVATION: {"object-state": state, "anchor": trajectory[:, 0]},
            ACTION_CHUNK: trajectory[:, 1:],
            ACTION_IS_PAD: torch.zeros(n, horizon, dtype=torch.bool),
        },
        batch_size=[n],
    )


@pytest.mark.slow  # 15-145 s by the machine: 500 steps of the small preset
def test_small_preset_overfits_smooth_trajectories():
    """The small preset drives the L1 (z-scored) below 0.05 on 8 trajectories.

    Regularisation is off (dropout 0): this measures what the model and the loss can fit.
    Took about 14 s on the 2-core CI machine; the assertion is on the loss, not the time.
    """
    data = smooth_trajectories()
    policy = RecursiveCascadePolicy(preset("small", dropout=0.0), ACTION_DIM, {OBJECT: 10})
    stats = compute_stats(data, [ANCHOR, OBJECT])
    stats["action"] = compute_stats(data, [ACTION_CHUNK])[ACTION_CHUNK]
    policy.set_stats(stats)
    loss = RCPLoss(policy)
    steps = 500
    optimizer = torch.optim.AdamW(loss.parameters(), lr=1e-3, betas=(0.9, 0.95), weight_decay=0.0)
    schedule = torch.optim.lr_scheduler.CosineAnnealingLR(optimizer, steps)
    start = time.perf_counter()
    for _ in range(steps):
        out = loss(data)
        total = sum(v for k, v in out.items() if k.startswith("loss_"))
        optimizer.zero_grad()
        total.backward()
        torch.nn.utils.clip_grad_norm_(loss.parameters(), 3.0)
        optimizer.step()
        schedule.step()
    elapsed = time.perf_counter() - start
    policy.eval()
    with torch.no_grad():
        cascade = loss(data, mode="cascade")["loss_cascade"].item()
        segment = loss(data, mode="segment")["loss_segment"].item()
        chunk = CascadeActor(policy)(data.exclude(ACTION_CHUNK))[ACTION_CHUNK]
    actions = policy.action_normalizer
    inference_l1 = (actions(chunk) - actions(data[ACTION_CHUNK])).abs().mean().item()
    print(
        f"overfit: {steps} steps in {elapsed:.1f} s; cascade L1 {cascade:.4f}, segment L1 {segment:.4f}"
    )
    assert cascade < 0.05
    assert segment < 0.05
    assert inference_l1 < 0.05
