"""Diffusion Policy's acting chain in ONNX: its three traced parts unrolled over the chain's
timesteps, with the noise a graph input that OnnxPolicy draws as the eager policy does."""

import numpy as np
import onnx
import pytest
import torch
from tensordict import TensorDict

from rcp_modules.baselines.diffusion import DiffusionPolicy, diffusion_preset
from rcp_modules.baselines.diffusion_schedule import draw_noise
from rcp_modules.deploy.diffusion_export import (
    DenoisingChain,
    export_chain,
    export_diffusion_for_acting,
)
from rcp_modules.deploy.onnx_compose import GraphAssembly
from rcp_modules.deploy.onnx_export import random_observations
from rcp_modules.deploy.onnx_policy import OnnxPolicy
from rcp_modules.keys import ACTION_CHUNK, observation_key
from rcp_modules.policy.normalize import Stats

pytest.importorskip("onnxruntime")

TOLERANCE = 1e-4  # raw action units, as RCP's exports
ACTION_DIM = 3
TINY = {
    "down_dims": (8, 16),
    "step_embed_dim": 8,
    "groups": 4,
    "horizon": 8,
    "n_action_steps": 4,
    "train_timesteps": 6,
    "validation_steps": 3,
}
CHAINS = [("ddpm", None), ("ddim", 3)]


def tiny_policy(sampler: str = "ddpm", steps: int | None = None) -> DiffusionPolicy:
    torch.manual_seed(0)
    config = diffusion_preset("small", **TINY, sampler=sampler, inference_steps=steps)
    state = {observation_key("object-state"): 10, observation_key("anchor"): 2 * ACTION_DIM}
    policy = DiffusionPolicy(config, ACTION_DIM, state)
    generator = torch.Generator().manual_seed(1)
    stats = {
        key: Stats(
            torch.randn(d, generator=generator),
            torch.ones(d),
            low=-1 - torch.rand(d, generator=generator),
            high=1 + torch.rand(d, generator=generator),
        )
        for key, d in [*state.items(), ("action", ACTION_DIM)]
    }
    policy.set_stats(stats)
    return policy.eval()


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    """Each chain's graph, exported once for the tests that read it: ``sampler -> path``."""
    folder = tmp_path_factory.mktemp("chains")
    return {
        sampler: export_chain(tiny_policy(sampler, steps), folder / f"{sampler}.onnx")
        for sampler, steps in CHAINS
    }


def eager(policy: DiffusionPolicy, inputs: list[torch.Tensor], seed: int) -> torch.Tensor:
    torch.manual_seed(seed)
    with torch.no_grad():
        return policy(*inputs)


@pytest.mark.parametrize(("sampler", "steps"), CHAINS)
def test_the_chain_is_the_policys_forward_with_its_draws_as_an_input(sampler, steps):
    policy = tiny_policy(sampler, steps)
    chain = DenoisingChain(policy)
    assert chain.draws == (6 if sampler == "ddpm" else 1)  # the latent, then one per t > 0
    inputs = random_observations(policy, 5, torch.Generator().manual_seed(2))
    torch.manual_seed(7)
    noise = draw_noise(chain.draws, (5, 8, ACTION_DIM))
    with torch.no_grad():
        torch.testing.assert_close(chain(*inputs, noise), eager(policy, inputs, 7))


@pytest.mark.parametrize(("sampler", "steps"), CHAINS)
def test_the_unrolled_graph_matches_eager_and_draws_its_own_noise(sampler, steps, exported):
    policy = tiny_policy(sampler, steps)
    chain = DenoisingChain(policy)
    runtime = OnnxPolicy(exported[sampler], threads=1)
    assert runtime.in_keys == policy.in_keys  # the noise input is drawn, not read
    assert runtime.noise_shape == (chain.draws, 8, ACTION_DIM)
    assert runtime.action_horizon == 4 and runtime.metadata["sampler"] == sampler
    assert runtime.metadata["timesteps"] == chain.timesteps
    for batch in (1, 3):
        inputs = random_observations(policy, batch, torch.Generator().manual_seed(batch))
        torch.manual_seed(11)
        noise = draw_noise(chain.draws, (batch, 8, ACTION_DIM))
        got = runtime.run(*(x.numpy() for x in inputs), noise.numpy())
        np.testing.assert_allclose(got, eager(policy, inputs, 11).numpy(), atol=TOLERANCE)
    inputs = random_observations(policy, 4, torch.Generator().manual_seed(3))
    leading = {key: x.reshape(2, 2, -1) for key, x in zip(policy.in_keys, inputs, strict=True)}
    td = TensorDict(leading, batch_size=[2, 2])
    torch.manual_seed(5)
    acted = runtime(td)[ACTION_CHUNK]  # [2, 2, 4, A]
    expected = eager(policy, inputs, 5).reshape(2, 2, 4, ACTION_DIM)
    torch.testing.assert_close(acted, expected, atol=TOLERANCE, rtol=0)


def test_the_steps_share_one_copy_of_the_weights(exported):
    policy = tiny_policy("ddpm")
    model = onnx.load(exported["ddpm"])
    weights = sum(p.numel() for p in policy.unet.parameters())
    stored = sum(
        onnx.numpy_helper.to_array(i).size
        for i in model.graph.initializer
        if i.name.startswith("step/")
    )
    assert 0.5 * weights < stored < 1.5 * weights  # once, not once per step (6 steps)
    assert not any(n.metadata_props for n in model.graph.node)


def test_the_acting_export_refuses_int8_before_exporting(tmp_path):
    with pytest.raises(ValueError, match="exported in fp32 only"):
        export_diffusion_for_acting(tiny_policy(), tmp_path / "int8.onnx", quantize="int8")
    assert not (tmp_path / "int8.onnx").exists()


def test_the_assembly_refuses_a_part_bound_to_the_wrong_inputs(exported):
    model = onnx.load(exported["ddim"])
    with pytest.raises(ValueError, match="got 1 bindings"):
        GraphAssembly().inline(model, ["x"], "p/", "w/")
