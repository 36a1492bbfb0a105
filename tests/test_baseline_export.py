"""ONNX exports of ACT at inference (Diffusion Policy's chain: tests/test_diffusion_export.py)."""

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.modules.models import ACTModel

from rcp_modules.baselines.act import ACTPolicy, act_preset
from rcp_modules.deploy.act_export import ACTChunk, export_act
from rcp_modules.deploy.flat_observation import FlatObservation, FromObservation
from rcp_modules.deploy.onnx_export import export_graph, random_observations
from rcp_modules.deploy.onnx_policy import OnnxPolicy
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


def test_camera_act_onnxruntime_matches_eager(tmp_path):
    """ACT behind two cameras' conv trunks (what benchmarks/latency.py times for obs=rgb): one
    graph from the proprioception and uint8 images, as eager computes."""
    torch.manual_seed(0)
    proprio_dim, cameras, size, crop = 5, 2, 32, 28
    obs_dim = proprio_dim + cameras * CONV_WIDTHS[-1]
    module = ACTChunk(ACTModel(obs_dim, ACTION_DIM, 4, 32, 4, 1, 1, 64))
    graph = FromObservation(FlatObservation(cameras, crop, "conv"), module).eval()

    def inputs(batch: int) -> list[torch.Tensor]:
        g = torch.Generator().manual_seed(batch)
        images = [
            torch.randint(0, 256, (batch, 3, size, size), generator=g, dtype=torch.uint8)
            for _ in range(cameras)
        ]
        return [torch.randn(batch, proprio_dim, generator=g), *images]

    names = ["proprio", "agentview_image", "robot0_eye_in_hand_image"]
    runtime = OnnxPolicy(export_graph(graph, inputs(2), tmp_path / "graph.onnx", names, "out"))
    for batch in (1, 3):
        given = inputs(batch)
        with torch.no_grad():
            expected = graph(*given).numpy()
        np.testing.assert_allclose(
            runtime.run(*(x.numpy() for x in given)), expected, atol=TOLERANCE
        )
