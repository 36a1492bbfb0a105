import pytest
import torch
from tensordict import TensorDict
from torchrl.modules import MultiStepActorWrapper

from rcp_modules.keys import ACTION_CHUNK, ANCHOR
from rcp_modules.policy.cascade import CascadeActor
from rcp_modules.policy.normalize import Stats
from rcp_modules.policy.tree import split_segments
from tests.helpers import ACTION_DIM, OBJECT, observation_batch, tiny_policy


def encoded(policy, td):
    return policy.prepare(*(td.get(key) for key in policy.in_keys))[:2]


def per_segment_unroll(policy, memory, anchor, depth):
    """Paper Alg. 3 one segment at a time, written independently of ``split_segments``."""
    k = policy.config.k
    memory_kv = policy.generator.project_memory(memory)
    segments = [(anchor[:, None], anchor[:, None], True, None)]  # start, end, open, latent
    for level in range(depth):
        children, outputs = [], []
        for start, end, is_open, latent in segments:
            waypoints, aggregated = policy.refine(
                memory_kv, level, start, end, torch.tensor([is_open]), latent
            )
            outputs.append(waypoints)  # [B, 1, k, A]
            for i in range(k):
                last = i == k - 1
                child_end = end if last else waypoints[:, :, i + 1]
                children.append(
                    (waypoints[:, :, i], child_end, is_open if last else False, aggregated)
                )
        segments = children
    return torch.cat(outputs, dim=1)  # [B, k**(depth-1), k, A]


@pytest.mark.parametrize(("k", "depth"), [(4, 1), (4, 2), (2, 3), (3, 2)])
def test_level_batched_equals_per_segment(k, depth):
    policy = tiny_policy(k=k, depth=depth).eval()
    memory, anchor = encoded(policy, observation_batch(3))
    with torch.no_grad():
        batched = policy.unroll(memory, anchor)[-1]
        reference = per_segment_unroll(policy, memory, anchor, depth)
    assert batched.shape == (3, k ** (depth - 1), k, ACTION_DIM)
    assert (batched - reference).abs().max() <= 1e-5


@pytest.mark.parametrize(("k", "depth", "horizon"), [(4, 1, 4), (4, 2, 16), (4, 3, 64), (2, 4, 16)])
def test_generator_sequence_is_k_plus_3_at_every_level(k, depth, horizon):
    policy = tiny_policy(k=k, depth=depth).eval()
    shapes = []
    policy.generator.blocks[0].register_forward_hook(
        lambda mod, args, out: shapes.append((args[0].shape[0], *args[2:4]))  # rows, N, P
    )
    chunk = policy(*(observation_batch(2).get(key) for key in policy.in_keys))
    assert chunk.shape == (2, horizon, ACTION_DIM)
    assert len(shapes) == depth  # one batched generator call per level
    for level, (rows, n, p) in enumerate(shapes):
        assert (rows, n, p) == (2 * k**level * (k + 3), k**level, k + 3)


@pytest.mark.parametrize("level", [0, 1, 2])
def test_conditional_independence(level):
    """Changing one segment's anchors changes that segment and its descendants only."""
    k, depth, j = 3, 3, 0 if level == 0 else 2
    policy = tiny_policy(k=k, depth=depth).eval()
    memory, anchor = encoded(policy, observation_batch(2))
    memory_kv = policy.generator.project_memory(memory)

    def run_from(starts, ends, end_is_open, latents):
        outputs = []
        for lv in range(level, depth):
            waypoints, aggregated = policy.refine(memory_kv, lv, starts, ends, end_is_open, latents)
            outputs.append(waypoints)
            starts, ends, end_is_open = split_segments(waypoints, ends, end_is_open)
            latents = aggregated.repeat_interleave(k, dim=1)
        return outputs

    with torch.no_grad():
        starts = ends = anchor[:, None]
        end_is_open, latents = policy.tree.end_is_open(0), None
        for lv in range(level):
            waypoints, aggregated = policy.refine(memory_kv, lv, starts, ends, end_is_open, latents)
            starts, ends, end_is_open = split_segments(waypoints, ends, end_is_open)
            latents = aggregated.repeat_interleave(k, dim=1)
        base = run_from(starts, ends, end_is_open, latents)
        starts2, ends2 = starts.clone(), ends.clone()
        starts2[:, j] += 1.0
        ends2[:, j] -= 1.0
        perturbed = run_from(starts2, ends2, end_is_open, latents)

    for depth_below, (a, b) in enumerate(zip(base, perturbed, strict=True)):
        width = k**depth_below
        changed = (a - b).abs().amax(dim=(0, 2, 3))  # [N] per segment
        inside = torch.zeros_like(changed, dtype=torch.bool)
        inside[j * width : (j + 1) * width] = True
        assert (changed[inside] > 1e-4).all(), (
            f"descendants at level {level + depth_below} did not change"
        )
        assert (changed[~inside] <= 1e-6).all(), (
            f"non-descendants at level {level + depth_below} changed"
        )


@pytest.mark.parametrize("batch", [(), (3,), (2, 3)])
def test_actor_in_tensordict_any_batch_shape(actor, batch):
    full = observation_batch(6).reshape(2, 3)
    td = full[0, 0] if batch == () else full[0] if batch == (3,) else full
    chunks = actor(td.clone())[ACTION_CHUNK]
    assert chunks.shape == (*batch, 16, ACTION_DIM)
    flat = actor(full.reshape(-1).clone())[ACTION_CHUNK]  # [6, 16, A]
    torch.testing.assert_close(
        chunks.reshape(-1, 16, ACTION_DIM), flat[: chunks.reshape(-1, 16, ACTION_DIM).shape[0]]
    )


def test_levels_are_the_shallower_depths(policy):
    inputs = [observation_batch(2).get(key) for key in policy.in_keys]
    with torch.no_grad():
        levels = policy.levels(*inputs)
        assert [lv.shape for lv in levels] == [(2, 4, ACTION_DIM), (2, 16, ACTION_DIM)]
        torch.testing.assert_close(levels[0], policy(*inputs, depth=1))
        torch.testing.assert_close(levels[1], policy(*inputs))


def test_shallower_depth_gives_coarse_anchors(policy):
    inputs = [observation_batch(2).get(key) for key in policy.in_keys]
    with torch.no_grad():
        coarse = policy(*inputs, depth=1)
        memory, anchor, _ = policy.prepare(*inputs)
        level0 = policy.action_normalizer.inverse(policy.unroll(memory, anchor)[0].flatten(1, 2))
    assert coarse.shape == (2, 4, ACTION_DIM)
    torch.testing.assert_close(coarse, level0)
    with pytest.raises(ValueError, match=r"depth must be in \[1, 2\].*got 3"):
        policy(*inputs, depth=3)


def test_raw_actions_out_with_statistics():
    """Normalisation lives inside: outputs follow the action statistics, in env units."""
    policy = tiny_policy().eval()
    mean, std = torch.linspace(-50, 50, ACTION_DIM), torch.full((ACTION_DIM,), 1e-3)
    policy.set_stats(
        {
            "action": Stats(mean, std),
            ANCHOR: Stats(torch.zeros(ACTION_DIM), torch.ones(ACTION_DIM)),
            OBJECT: Stats(torch.zeros(10), torch.ones(10)),
        }
    )
    chunk = CascadeActor(policy)(observation_batch(4))[ACTION_CHUNK]
    torch.testing.assert_close(chunk.mean(dim=(0, 1)), mean, atol=0.05, rtol=0)


def test_multistep_wrapper_executes_the_chunk(actor):
    wrapper = MultiStepActorWrapper(actor, n_steps=16)
    td = observation_batch(1)
    td["is_init"] = torch.ones(1, 1, dtype=torch.bool)
    out = wrapper(td)
    assert out["action"].shape == (1, ACTION_DIM)


def test_state_dict_round_trip(policy):
    other = tiny_policy().eval()
    other.load_state_dict(policy.state_dict())
    inputs = [observation_batch(2).get(key) for key in policy.in_keys]
    torch.testing.assert_close(other(*inputs), policy(*inputs))


def test_in_keys_and_out_keys(actor):
    assert actor.in_keys == [ANCHOR, OBJECT]
    assert actor.out_keys == [ACTION_CHUNK]
    assert isinstance(actor(observation_batch(1)), TensorDict)


def refined_alike(plain, *others):
    """Level-1 ``refine`` of ``plain`` and of ``others`` given its weights, on the same random
    starts and ends: ``(starts [3, 4, A], waypoints [3, 4, k, A] of each, plain's first)``."""
    memory, _ = encoded(plain, observation_batch(3))
    with torch.no_grad():
        kv = plain.generator.project_memory(memory)
        starts = torch.randn(3, 4, ACTION_DIM)
        ends = torch.randn(3, 4, ACTION_DIM)
        is_open = torch.tensor([False, False, False, True])
        outputs = []
        for policy in (plain, *others):
            policy.load_state_dict(plain.state_dict())
            outputs.append(policy.eval().refine(kv, 1, starts, ends, is_open, None)[0])
    return starts, outputs


def test_start_residual_offsets_every_segment_from_its_start():
    """Same weights with and without ``start_residual``: the root's waypoints differ by the
    anchor; a child's by its own start, the parent's prediction."""
    plain, residual = tiny_policy().eval(), tiny_policy(start_residual=True)
    starts, (offsets, waypoints) = refined_alike(plain, residual)
    torch.testing.assert_close(waypoints, offsets + starts.unsqueeze(2))
    memory, anchor = encoded(plain, observation_batch(3))
    with torch.no_grad():
        root = residual.unroll(memory, anchor)[0]  # [3, 1, k, A]
        torch.testing.assert_close(root, plain.unroll(memory, anchor)[0] + anchor[:, None, None])


def test_residual_dims_offset_only_the_named_action_dims():
    """With ``residual_dims`` naming the arm, the gripper (last) decodes as without offsets;
    without ``start_residual`` the dims change nothing."""
    arm = tuple(range(ACTION_DIM - 1))
    residual = tiny_policy(start_residual=True, residual_dims=list(arm))
    switched_off = tiny_policy(residual_dims=list(arm))
    starts, (offsets, waypoints, unchanged) = refined_alike(tiny_policy(), residual, switched_off)
    torch.testing.assert_close(waypoints[..., -1], offsets[..., -1])
    torch.testing.assert_close(waypoints[..., :-1], offsets[..., :-1] + starts[:, :, None, :-1])
    torch.testing.assert_close(unchanged, offsets)
    assert residual.config.residual_dims == arm


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        ({"start_residual": True, "residual_dims": []}, "non-empty"),
        ({"start_residual": True, "residual_dims": [-1]}, "action dims >= 0"),
        ({"start_residual": True, "residual_dims": [0, ACTION_DIM]}, "index the 8 action dims"),
    ],
)
def test_residual_dims_refuse_what_they_cannot_offset(overrides, message):
    with pytest.raises(ValueError, match=message):
        tiny_policy(**overrides)
