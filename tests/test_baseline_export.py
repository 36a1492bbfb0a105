"""ONNX exports of the baselines: ACT at inference and Diffusion's unrolled denoising chain."""

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import InteractionType, set_interaction_type
from torch import nn
from torchrl.modules import DiffusionActor
from torchrl.modules.models import ACTModel

from rcp_modules.baselines.act import ACTPolicy, act_preset
from rcp_modules.baselines.diffusion_schedule import ddim_timesteps
from rcp_modules.deploy.act_export import ACTChunk, export_act
from rcp_modules.deploy.diffusion_export import DenoisingChain, chain_inputs, export_diffusion
from rcp_modules.deploy.flat_observation import FlatObservation, FromObservation
from rcp_modules.deploy.onnx_export import export_graph, random_observations
from rcp_modules.deploy.onnx_policy import OnnxPolicy, session_options
from rcp_modules.keys import ACTION_CHUNK, observation_key
from rcp_modules.policy.encoders import CONV_WIDTHS
from rcp_modules.policy.normalize import Stats

pytest.importorskip("onnxruntime")

TOLERANCE = 1e-4  # raw action units, as RCP's exports
OBS_DIM, ACTION_DIM = 6, 4


def tiny_act() -> ACTPolicy:
    config = act_preset(
        "small",
        chunk_size=8,
        hidden_dim=32,
        num_heads=4,
        encoder_layers=1,
        decoder_layers=2,
        ffn_dim=64,
        dropout=0.0,
    )
    state = {observation_key("object-state"): 10, observation_key("anchor"): ACTION_DIM}
    policy = ACTPolicy(config, ACTION_DIM, state)
    generator = torch.Generator().manual_seed(0)
    stats = {
        key: Stats(torch.randn(d, generator=generator), torch.rand(d, generator=generator) + 0.5)
        for key, d in [*state.items(), ("action", ACTION_DIM)]
    }
    policy.set_stats(stats)
    return policy.eval()


def test_act_onnxruntime_matches_eager(tmp_path):
    policy = tiny_act()
    runtime = OnnxPolicy(export_act(policy, tmp_path / "act.onnx"))
    assert runtime.in_keys == policy.in_keys and runtime.action_horizon == 8
    assert runtime.metadata["policy"] == "act"
    inputs = random_observations(policy, 16, torch.Generator().manual_seed(1))
    with torch.no_grad():
        expected = policy(*inputs)  # [16, 8, A], latent at the prior mean
    for batch in (1, 8):
        for i in range(0, 16, batch):
            got = runtime.run(*(x[i : i + batch].numpy() for x in inputs))
            np.testing.assert_allclose(got, expected[i : i + batch].numpy(), atol=TOLERANCE)
    td = TensorDict(dict(zip(policy.in_keys, inputs, strict=True)), batch_size=[16])
    torch.testing.assert_close(runtime(td)[ACTION_CHUNK], expected, atol=TOLERANCE, rtol=0)


def test_bare_act_model_chunk_matches_eager(tmp_path):
    """ACTChunk: a bare ACTModel's inference chunk (what benchmarks/latency.py exports)."""
    model = tiny_act().model
    chunk = ACTChunk(model).eval()
    path = export_graph(chunk, [torch.randn(2, 14)], tmp_path / "chunk.onnx", ["obs"], "chunk")
    observation = torch.randn(8, 14)
    with torch.no_grad():
        expected = model(observation)[0].numpy()  # [8, 8, A]
    np.testing.assert_allclose(OnnxPolicy(path).run(observation.numpy()), expected, atol=TOLERANCE)


def tiny_diffusion(num_steps: int) -> DiffusionActor:
    torch.manual_seed(0)
    network = nn.Sequential(
        nn.Linear(ACTION_DIM + OBS_DIM + 1, 32), nn.SiLU(), nn.Linear(32, ACTION_DIM)
    )
    return DiffusionActor(action_dim=ACTION_DIM, score_network=network, num_steps=num_steps).eval()


def run_actor(actor: DiffusionActor, observation: torch.Tensor, mode: InteractionType):
    with torch.no_grad(), set_interaction_type(mode):
        return actor(TensorDict({"observation": observation}, [observation.shape[0]]))["action"]


def test_ddpm_chain_is_the_actors_chain():
    """Deterministic: the actor's chain exactly; stochastic: the same chain on the noise the
    actor draws from the same seed (its initial latent, then one draw per step)."""
    actor = tiny_diffusion(12)
    observation = torch.randn(5, OBS_DIM)
    chain = DenoisingChain(actor, stochastic=False)
    with torch.no_grad():
        torch.testing.assert_close(
            chain(observation), run_actor(actor, observation, InteractionType.DETERMINISTIC)
        )
    torch.manual_seed(3)
    expected = run_actor(actor, observation, InteractionType.RANDOM)
    torch.manual_seed(3)
    draws = torch.stack([torch.randn(5, ACTION_DIM) for _ in range(12)], dim=1)  # [B, 12, D]
    with torch.no_grad():
        got = DenoisingChain(actor)(observation, draws)
    torch.testing.assert_close(got, expected)


def test_ddim_timesteps_and_refusals():
    assert ddim_timesteps(100, 10) == [90, 80, 70, 60, 50, 40, 30, 20, 10, 0]
    assert ddim_timesteps(12, 12) == list(reversed(range(12)))
    with pytest.raises(ValueError, match=r"steps must be in \[1, num_steps=12\]"):
        ddim_timesteps(12, 13)
    with pytest.raises(ValueError, match="sampler='ddpm' runs every one of the actor's 12 steps"):
        DenoisingChain(tiny_diffusion(12), sampler="ddpm", steps=4)


def test_ddim_step_is_the_textbook_update():
    """x <- sqrt(a') x0 + sqrt(1 - a') eps with x0 = (x - sqrt(1 - a) eps) / sqrt(a), eta = 0."""
    actor = tiny_diffusion(20)
    chain = DenoisingChain(actor, sampler="ddim", steps=4)
    assert chain.timesteps == [15, 10, 5, 0] and chain.noise_steps == 1
    alpha_bars = actor.module.alphas_cumprod
    observation, noise = torch.randn(3, OBS_DIM), torch.randn(3, 1, ACTION_DIM)
    x = noise[:, 0]
    with torch.no_grad():
        for i, t in enumerate(chain.timesteps):
            a = alpha_bars[t]
            a_prev = alpha_bars[chain.timesteps[i + 1]] if i + 1 < chain.steps else 1.0
            eps = actor.module.score_network(torch.cat([x, observation, torch.full((3, 1), t)], -1))
            x0 = (x - (1 - a).sqrt() * eps) / a.sqrt()
            x = a_prev**0.5 * x0 + (1 - a_prev) ** 0.5 * eps
        torch.testing.assert_close(chain(observation, noise), x)


@pytest.mark.parametrize(
    ("sampler", "steps", "stochastic"),
    [("ddpm", None, True), ("ddim", 4, True), ("ddpm", None, False)],
)
def test_chain_onnxruntime_matches_eager(sampler, steps, stochastic, tmp_path):
    import onnxruntime as ort

    chain = DenoisingChain(tiny_diffusion(8), sampler, steps, stochastic)
    path = export_diffusion(chain, OBS_DIM, tmp_path / "chain.onnx")
    session = ort.InferenceSession(
        str(path), session_options(1), providers=["CPUExecutionProvider"]
    )
    names = [i.name for i in session.get_inputs()]
    assert names == (["observation", "noise"] if stochastic else ["observation"])
    for batch in (1, 8):
        inputs = chain_inputs(chain, torch.randn(batch, OBS_DIM))
        with torch.no_grad():
            expected = chain(*inputs).numpy()
        got = session.run(None, {n: x.numpy() for n, x in zip(names, inputs, strict=True)})[0]
        np.testing.assert_allclose(got, expected, atol=TOLERANCE)
    meta = session.get_modelmeta().custom_metadata_map
    assert meta["rcp.sampler"] == f'"{sampler}"' and meta["rcp.num_train_steps"] == "8"


@pytest.mark.parametrize("head", ["act", "ddim"])
def test_camera_baselines_onnxruntime_match_eager(head, tmp_path):
    """ACT or a denoising chain behind two cameras' conv trunks (what benchmarks/latency.py
    times for obs=rgb): one graph from the proprioception and uint8 images, as eager computes."""
    torch.manual_seed(0)
    proprio_dim, cameras, size, crop = 5, 2, 32, 28
    obs_dim = proprio_dim + cameras * CONV_WIDTHS[-1]
    if head == "act":
        module, noise_shape = ACTChunk(ACTModel(obs_dim, ACTION_DIM, 4, 32, 4, 1, 1, 64)), None
    else:
        chunk = 4 * ACTION_DIM
        network = nn.Sequential(nn.Linear(chunk + obs_dim + 1, 32), nn.SiLU(), nn.Linear(32, chunk))
        actor = DiffusionActor(action_dim=chunk, score_network=network, num_steps=6)
        module = DenoisingChain(actor.eval(), "ddim", steps=3)
        noise_shape = (module.noise_steps, module.action_dim)
    graph = FromObservation(FlatObservation(cameras, crop, "conv"), module).eval()

    def inputs(batch: int) -> list[torch.Tensor]:
        g = torch.Generator().manual_seed(batch)
        images = [
            torch.randint(0, 256, (batch, 3, size, size), generator=g, dtype=torch.uint8)
            for _ in range(cameras)
        ]
        noise = [torch.randn(batch, *noise_shape, generator=g)] if noise_shape else []
        return [torch.randn(batch, proprio_dim, generator=g), *images, *noise]

    names = ["proprio", "agentview_image", "robot0_eye_in_hand_image"]
    names += ["noise"] if noise_shape else []
    runtime = OnnxPolicy(export_graph(graph, inputs(2), tmp_path / "graph.onnx", names, "out"))
    for batch in (1, 3):
        given = inputs(batch)
        with torch.no_grad():
            expected = graph(*given).numpy()
        np.testing.assert_allclose(
            runtime.run(*(x.numpy() for x in given)), expected, atol=TOLERANCE
        )
