"""Diffusion Policy's denoising chain as one ONNX graph: raw observations and the chain's noise in,
the raw executed actions out, the U-Net unrolled over the chain's fixed timesteps.

The chain is the one the policy acts with (:meth:`~rcp_modules.baselines.diffusion.DiffusionPolicy.acting_chain`):
DDPM over every training timestep, or deterministic DDIM over ``inference_steps`` of them, from
the same weights. Noise is a graph input (onnxruntime's CPU provider has no ``RandomNormalLike``
at opset 23): ``noise`` ``[B, draws, horizon, A]`` holds the initial latent and, for DDPM, the
noise added after each step ``t > 0``, in the order the eager policy draws them, so that
:func:`~rcp_modules.baselines.diffusion_schedule.draw_noise` after ``torch.manual_seed(s)`` gives the graph the eager policy's own draws.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

from rcp_modules.baselines.diffusion import DiffusionPolicy
from rcp_modules.baselines.diffusion_schedule import draw_noise
from rcp_modules.deploy.onnx_compose import GraphAssembly
from rcp_modules.deploy.onnx_export import (
    BATCH_AXIS,
    RunOnnx,
    export_graph,
    random_observations,
    save_checked,
)
from rcp_modules.deploy.onnx_parity import baseline_record, batch1_latency, parity_entry
from rcp_modules.keys import ACTION_CHUNK, flat_name

__all__ = [
    "NOISE_INPUT",
    "ChainEnd",
    "ChainStart",
    "DenoiseStep",
    "DenoisingChain",
    "chain_errors",
    "chain_latency",
    "chain_metadata",
    "export_chain",
    "export_diffusion_for_acting",
]

NOISE_INPUT = "noise"


class ChainStart(nn.Module):
    """Raw observations (``in_keys`` order) to the U-Net's condition ``[B, G]``."""

    def __init__(self, policy: DiffusionPolicy) -> None:
        super().__init__()
        self.policy = policy

    def forward(self, *observations: Tensor) -> Tensor:
        return self.policy.flat_observation(*observations)[0]


class DenoiseStep(nn.Module):
    """One reverse step of any timestep: ``x`` ``[B, horizon, A]``, the condition, the timestep
    ``t`` (a scalar), its :meth:`~rcp_modules.baselines.diffusion_schedule.NoiseSchedule.step_coefficients`
    ``[6]`` and ``fresh`` noise like ``x`` to the next ``x``
    (:meth:`~rcp_modules.baselines.diffusion.DiffusionPolicy.denoise_step`)."""

    def __init__(self, policy: DiffusionPolicy) -> None:
        super().__init__()
        self.policy = policy

    def forward(
        self, x: Tensor, cond: Tensor, t: Tensor, coefficients: Tensor, fresh: Tensor
    ) -> Tensor:
        return self.policy.denoise_step(x, cond, t, coefficients, fresh)


class ChainEnd(nn.Module):
    """The denoised normalised chunk to the raw executed actions ``[B, n_action_steps, A]``."""

    def __init__(self, policy: DiffusionPolicy) -> None:
        super().__init__()
        self.policy = policy

    def forward(self, x: Tensor) -> Tensor:
        return self.policy.executed(x)


class DenoisingChain(nn.Module):
    """A :class:`DiffusionPolicy`'s acting chain over its fixed timesteps: raw observations
    (``in_keys`` order) and ``noise`` ``[B, draws, horizon, A]`` to the raw executed actions
    ``[B, n_action_steps, A]``, the policy's forward with its random draws made an input. Its
    graph (:func:`export_chain`) is :class:`ChainStart`, one :class:`DenoiseStep` per timestep
    and :class:`ChainEnd`, each traced once."""

    def __init__(self, policy: DiffusionPolicy) -> None:
        super().__init__()
        self.policy = policy
        self.sampler, self.timesteps = policy.acting_chain()
        self.start, self.step, self.end = ChainStart(policy), DenoiseStep(policy), ChainEnd(policy)

    @property
    def draws(self) -> int:
        """Noise tensors the chain reads: the initial latent, plus DDPM's one per step ``t > 0``."""
        return sum(1 for t in self.timesteps if t) + 1 if self.sampler == "ddpm" else 1

    def steps(self) -> list[tuple[int, Tensor, int | None]]:
        """Per reverse step: its timestep, its coefficients and the draw of its fresh noise
        (``None``: none, the posterior mean or DDIM)."""
        coefficients = self.policy.schedule.chain_coefficients(self.sampler, self.timesteps)
        out, draw = [], 1
        for t, row in zip(self.timesteps, coefficients, strict=True):
            fresh = None
            if self.sampler == "ddpm" and t:
                fresh, draw = draw, draw + 1
            out.append((t, row, fresh))
        return out

    def forward(self, *inputs: Tensor) -> Tensor:
        *observations, noise = inputs
        cond = self.start(*observations)  # [B, G]
        x = noise[:, 0]  # [B, horizon, A]
        for t, coefficients, draw in self.steps():
            fresh = x if draw is None else noise[:, draw]  # DDIM's and t = 0's weigh 0
            x = self.step(x, cond, torch.tensor(t), coefficients, fresh)
        return self.end(x)


def chain_metadata(chain: DenoisingChain) -> dict[str, Any]:
    """The facts a chain's graph carries (``metadata_props``): ``noise`` tells
    :class:`~rcp_modules.deploy.onnx_policy.OnnxPolicy` which input it draws itself."""
    config = chain.policy.config
    return {
        "policy": "dp",
        "sampler": chain.sampler,
        "steps": len(chain.timesteps),
        "timesteps": chain.timesteps,
        "num_train_steps": config.train_timesteps,
        "horizon": config.horizon,
        "n_obs_steps": config.n_obs_steps,
        "n_action_steps": config.n_action_steps,
        "action_dim": chain.policy.action_dim,
        "output_timesteps": list(range(config.n_action_steps)),
        "noise": {"input": NOISE_INPUT, "draws": chain.draws},
    }


def export_chain(policy: DiffusionPolicy, path: str | os.PathLike) -> Path:
    """Write ``policy``'s acting chain (put in eval mode) to ``path``: inputs named after the
    observation keys (``flat_name``) and ``noise``, output the raw ``action_chunk``
    ``[B, n_action_steps, A]``. The three parts are traced once each and the steps unrolled
    in ONNX (:class:`~rcp_modules.deploy.onnx_compose.GraphAssembly`)."""
    import onnx

    chain = DenoisingChain(policy.eval())
    config, names = policy.config, [flat_name(key) for key in policy.in_keys]
    observations = random_observations(policy, 2)
    with torch.no_grad():
        cond = chain.start(*observations)
    x = torch.randn(2, config.horizon, policy.action_dim)
    t, coefficients, _ = chain.steps()[0]
    with tempfile.TemporaryDirectory() as tmp:
        parts = {
            "start": (chain.start, observations, names, "cond", ()),
            "step": (
                chain.step,
                [
                    x,
                    cond,
                    torch.tensor(t),
                    coefficients,
                    torch.randn_like(x),
                ],  # not x: traced as one
                ["x", "cond", "t", "coefficients", "fresh"],
                "x_next",
                (2, 3),
            ),
            "end": (chain.end, [x], ["x"], flat_name(ACTION_CHUNK), ()),
        }
        graphs = {
            name: onnx.load(
                export_graph(
                    module,
                    example,
                    Path(tmp) / f"{name}.onnx",
                    inputs,
                    output,
                    static_inputs=static,
                )
            )
            for name, (module, example, inputs, output, static) in parts.items()
        }
    return save_checked(unrolled(chain, graphs), path, chain_metadata(chain))


def unrolled(chain: DenoisingChain, graphs: dict[str, Any]) -> Any:
    """The chain's graph from its parts' graphs (``start``, ``step``, ``end``)."""
    from onnx import TensorProto, helper

    config, action_dim = chain.policy.config, chain.policy.action_dim
    graph = GraphAssembly()
    observations = [graph.add_input(value) for value in graphs["start"].graph.input]
    noise = graph.add_input(
        helper.make_tensor_value_info(
            NOISE_INPUT, TensorProto.FLOAT, [BATCH_AXIS, chain.draws, config.horizon, action_dim]
        )
    )

    def draw(index: int) -> str:
        at = graph.constant(f"draw{index}", np.array(index, dtype=np.int64))
        return graph.node("Gather", [noise, at], f"noise{index}", axis=1)  # [B, horizon, A]

    (cond,) = graph.inline(graphs["start"], observations, "start/", "start/")
    x = draw(0)
    for i, (t, coefficients, fresh) in enumerate(chain.steps()):
        bindings = [
            x,
            cond,
            graph.constant(f"t{i}", np.array(t, dtype=np.int64)),
            graph.constant(f"coefficients{i}", coefficients.numpy()),
            x if fresh is None else draw(fresh),
        ]
        (x,) = graph.inline(graphs["step"], bindings, f"step{i}/", "step/")
    (action,) = graph.inline(graphs["end"], [x], "end/", "end/")
    output = onnx_output(graphs["end"], action)
    return graph.model([output])


def onnx_output(part: Any, name: str) -> Any:
    """``part``'s only output, renamed ``name``."""
    from onnx import ValueInfoProto

    value = ValueInfoProto()
    value.CopyFrom(part.graph.output[0])
    value.name = name
    return value


def chain_errors(
    chain: DenoisingChain,
    run_onnx: RunOnnx,
    observations: Sequence[Tensor],
    batch: int,
    seed: int = 0,
) -> np.ndarray:
    """|onnxruntime - eager| of the executed actions ``[N, n_action_steps, A]``, each batch of
    ``batch`` run by the eager policy and by the chain's graph from the same seed (the same
    draws)."""
    policy = chain.policy
    config, draws = policy.config, chain.draws
    errors = []
    for i in range(0, observations[0].shape[0], batch):
        inputs = [x[i : i + batch] for x in observations]
        torch.manual_seed(seed + i)
        with torch.inference_mode():
            expected = policy(*inputs).numpy()  # [b, n_action_steps, A]
        torch.manual_seed(seed + i)
        noise = draw_noise(draws, (inputs[0].shape[0], config.horizon, policy.action_dim))
        errors.append(np.abs(run_onnx(*(x.numpy() for x in inputs), noise.numpy()) - expected))
    return np.concatenate(errors)


def chain_latency(chain: DenoisingChain, runtime: Any, calls: int) -> dict[str, Any]:
    """Median ms per chunk at batch 1 of the eager policy and the chain's graph (``runtime``,
    an :class:`~rcp_modules.deploy.onnx_policy.OnnxPolicy`), timed in one interleaved run."""
    policy = chain.policy
    inputs = random_observations(policy, 1)
    arrays = [x.numpy() for x in inputs]
    shape = (1, chain.draws, policy.config.horizon, policy.action_dim)
    rng = np.random.default_rng(0)
    return batch1_latency(
        lambda: policy(*inputs),
        lambda: runtime.run(*arrays, rng.standard_normal(shape, dtype=np.float32)),
        runtime.threads,
        calls,
    )


def export_diffusion_for_acting(
    policy: DiffusionPolicy,
    path: str | os.PathLike,
    quantize: str | None = None,
    tolerance: float = 1e-4,
    threads: int | None = None,
    timing_calls: int = 20,
    n_observations: int = 16,
) -> dict[str, Any]:
    """Export ``policy``'s acting chain for ``eval.backend=onnx``, check it against the eager
    policy on ``n_observations`` random observations in batches of 1 and 8 (the same draws; each
    call runs the whole chain, 100 U-Net calls with DDPM), time both at batch 1, write the record
    to ``<path without .onnx>.json`` and return it; raises ``ValueError`` beyond ``tolerance``
    (raw action units), after writing the record."""
    from rcp_modules.deploy.onnx_policy import OnnxPolicy

    if quantize is not None:
        raise ValueError(
            f"eval.quantize={quantize}: Diffusion Policy's graph is exported in fp32 only"
        )
    path = export_chain(policy, path)
    runtime, chain = OnnxPolicy(path, threads), DenoisingChain(policy)
    observations = random_observations(policy, n_observations, torch.Generator().manual_seed(0))
    by_batch = {b: float(chain_errors(chain, runtime.run, observations, b).max()) for b in (1, 8)}
    sources = {"random": {"n": n_observations, "max_abs_err_by_batch": by_batch}}
    return baseline_record(
        path,
        runtime,
        chain_metadata(chain),
        (policy.config.n_action_steps, policy.action_dim),
        parity_entry(sources, tolerance, "PyTorch eager (fp32), the same noise draws"),
        (lambda: chain_latency(chain, runtime, timing_calls)) if timing_calls else None,
        tolerance,
    )
