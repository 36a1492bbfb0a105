"""Latency per action chunk: RCP against TorchRL's ACT and our Diffusion Policy, each in torch eager
and in onnxruntime, the paper's Table B.2 protocol on this CPU; RCP in int8; chunks per second
for batches of parallel envs.

    python benchmarks/latency.py                 # writes docs/results/latency.{json,md,png}
    python benchmarks/latency.py --quick --out-dir /tmp/latency --onnx-dir /tmp/latency/onnx
                                                 # state at H=16 and 64, fewer calls, no DP or
                                                 # batch rows: issue 48's goal rows in minutes
    python benchmarks/latency.py --compile ...   # RCP and ACT also under torch.compile (inductor)

Random weights, dummy observations in the Lift layout, batch 1, every model in interleaved blocks
(a pause before each block) so that machine drift hits all alike: ratios are within one run.
Observation sets (the recipe's ``obs=`` groups, RCP built with their camera settings as the
recipe builds it): ``state`` (end-effector pose, gripper, object state and the anchor), ``rgb``
(agentview and robot0_eye_in_hand at 84x84, centre crop 76, the conv trunk, one token of 32
keypoints per camera, plus proprioception) and ``rgb224`` (agentview at 224x224, centre crop
200, ResNet-18, the map's tokens, plus proprioception).

- RCP base (k=4), L=1/2/3 for H=4/16/64: eager; onnxruntime on its export; for ``state``,
  onnxruntime on its int8 quantizations, per tensor and per channel (``rcp_modules.deploy.quantize``).
- TorchRL ``ACTModel`` at the paper's ACT size (hidden 512, 8 heads, 4 encoder / 7 decoder
  layers, FFN 3200), chunk H, at inference (latent at the prior mean, no CVAE encoder): eager
  and onnxruntime (``rcp_modules.deploy.act_export``). It takes one flat vector: with cameras,
  the obs group's trunk per camera (``obs.trunk``: the conv trunk for ``rgb``, ResNet-18 for
  ``rgb224``, as RCP uses it; same centre crop) with global average pooling, timed with it.
- Diffusion Policy (``rcp_modules.baselines.diffusion``, Chi et al.'s conditional U-Net) on the
  state observations of its two observed steps, denoising a chunk of H: the paper's size
  (``DIFFUSION_PRESETS["paper"]``, widths 256/512/1024) against RCP base and the grid's
  (``small``) against RCP small at H=16, each with DDPM over its 100 timesteps (``DP-100``) and
  DDIM over 10 of them (``DP-10``) from the same weights. Eager: the policy; onnxruntime: its
  chain unrolled (``rcp_modules.deploy.diffusion_export``), fresh noise per call. A DDPM-100
  chunk takes 100 U-Net calls, so DP is timed in a run of its own, with fewer calls, together
  with RCP and ACT in onnxruntime at the same H: its ratios are within that run.
- The success grid's sizes (``docs/results/success.md``), state at H=16: RCP small against ACT
  small (``ACT_PRESETS["small"]``: RCP small's width, ACT's layers), eager and onnxruntime, RCP
  small also in int8.
- Batched chunks: RCP (fp32, int8 per tensor and per channel) and ACT in onnxruntime, both
  sizes, state, H=16, batches of 1, 8 and 64 (one observation per parallel env), chunks per
  second, in a run of their own.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Callable
from copy import deepcopy
from pathlib import Path

import numpy as np
import torch
from omegaconf import OmegaConf
from torch import Tensor, nn

from rcp_modules.benchmarking import (
    LIFT_PROPRIO,
    LIFT_STATE,
    TIMING_PROTOCOL,
    count_flops,
    interleaved_median_ms,
    machine,
    sgemm_peak_gflops,
)
from rcp_modules.deploy.benchmark_models import ACTION_DIM, DEPTHS, act_chunk, state_dp, state_rcp
from rcp_modules.deploy.diffusion_export import DenoisingChain, export_chain
from rcp_modules.deploy.flat_observation import FlatObservation, FromObservation
from rcp_modules.deploy.onnx_export import export_graph, export_onnx, random_observations
from rcp_modules.deploy.onnx_policy import OnnxPolicy
from rcp_modules.deploy.profiling import onnx_op_profile
from rcp_modules.deploy.quantize import INT8, INT8_PER_CHANNEL, QUANTIZATION_ARGS, quantize_int8
from rcp_modules.keys import camera_key, observation_key
from rcp_modules.policy.cascade import RecursiveCascadePolicy
from rcp_modules.policy.encoders import trunk_channels
from rcp_modules.policy.presets import camera_settings, preset
from rcp_modules.train.threads import configure_threads

ROOT = Path(__file__).resolve().parents[1]
OBS_SETS = ("state", "rgb", "rgb224")
BATCHES = (1, 8, 64)
DP_CHAINS = {"DP-100": ("ddpm", None), "DP-10": ("ddim", 10)}  # column -> sampler, steps
EAGER, ORT, ORT_INT8 = "torch eager", "onnxruntime", "onnxruntime int8"
COMPILED = "torch compile"  # --compile: torch.compile (inductor), batch 1, static shapes
ORT_INT8_CHANNEL = "onnxruntime int8 per channel"
SIZES = {"base": "paper", "small": "small"}  # RCP preset -> the ACT_PRESETS size set against it
ACT_MODELS = {"paper": "ACT", "small": "ACT small"}  # row names by ACT_PRESETS size
DP_MODELS = {"paper": "DP", "small": "DP small"}  # row names by DIFFUSION_PRESETS size
SIZE_PAIRS = {f"RCP {rcp}": ACT_MODELS[act] for rcp, act in SIZES.items()}  # row names
GRID_SIZES_HORIZON = 16  # RCP small and ACT small (the success grid's policies): state at this H
FLOPS_NOTE = (
    "GFLOP/s counts matrix products, attention and convolutions as `torch.utils.flop_counter` "
    "does (direct-convolution FLOPs) in the model's eager call, camera trunks and every "
    "denoising step included: onnxruntime's convolution kernels do fewer operations, so camera "
    "rows can show more than 100% of the sgemm peak. The int8 rows count their fp32 FLOPs."
)

Runner = Callable[[], object]


def params(*modules: nn.Module) -> int:
    return sum(p.numel() for m in modules for p in m.parameters())


def obs_config(name: str):
    """The recipe's ``obs=<name>`` group: cameras, image size, crop."""
    return OmegaConf.load(ROOT / "recipes" / "config" / "obs" / f"{name}.yaml")


def describe(name: str) -> str:
    cfg = obs_config(name)
    if not cfg.cameras:
        return f"{name}: " + ", ".join([*LIFT_STATE, "anchor"])
    cams = " + ".join(cfg.cameras)
    size = cfg.image_size
    tokens = f"{cfg.keypoints} keypoints per camera" if cfg.get("keypoints") else "map tokens"
    return (
        f"{name}: {cams} at {size}x{size} (centre crop {cfg.crop}, {trunk_name(name)} trunk; "
        f"RCP: {tokens}) + proprioception + anchor"
    )


def trunk_name(obs: str) -> str:
    """The camera trunk of the recipe's ``obs=<name>`` group (``obs.trunk``)."""
    return obs_config(obs).get("trunk", "resnet18")


def flat_inputs(obs: str, batch: int = 1) -> tuple[list[Tensor], list[str], int]:
    """Dummy raw inputs for ACT and Diffusion, their graph names, and the flat vector's size."""
    cfg = obs_config(obs)
    names = LIFT_PROPRIO if cfg.cameras else tuple(LIFT_STATE)
    proprio = torch.randn(batch, ACTION_DIM + sum(LIFT_STATE[k] for k in names))
    size = (cfg.image_size, cfg.image_size)
    images = [torch.randint(0, 256, (batch, 3, *size), dtype=torch.uint8) for _ in cfg.cameras]
    input_names = ["proprio", *(f"{c}_image" for c in cfg.cameras)]
    channels = trunk_channels(trunk_name(obs)) if cfg.cameras else 0
    return [proprio, *images], input_names, proprio.shape[-1] + channels * len(cfg.cameras)


def rcp_policy(depth: int, obs: str, size: str = "base") -> RecursiveCascadePolicy:
    if obs == "state":
        return state_rcp(depth, size)
    cfg = obs_config(obs)
    names = LIFT_PROPRIO if cfg.cameras else tuple(LIFT_STATE)
    state = {observation_key(n): LIFT_STATE[n] for n in names}
    cameras = {camera_key(c): (cfg.image_size, cfg.image_size) for c in cfg.cameras}
    config = preset(size, depth=depth, **camera_settings(cfg))
    return RecursiveCascadePolicy(config, ACTION_DIM, state, cameras).eval()


def dp_model(size: str, chain: str) -> str:
    """The row name of Diffusion Policy at ``size`` (a ``DIFFUSION_PRESETS`` name) with a chain."""
    return f"{DP_MODELS[size]} ({'100 DDPM' if chain == 'DP-100' else '10 DDIM'} steps)"


def build_dp(horizon: int, sizes: list[str], out_dir: Path) -> tuple[dict[str, Runner], dict]:
    """Diffusion Policy's runners and facts, state, at ``horizon``, for each RCP size in ``sizes``
    (the DP size set against it), both chains from the same weights."""
    runners, facts = {}, {}
    for size in (SIZES[rcp] for rcp in sizes):
        policy = state_dp(horizon, size)
        inputs = random_observations(policy, 1)
        arrays = [x.numpy() for x in inputs]
        for chain, (sampler, steps) in DP_CHAINS.items():
            policy.sampler, policy.inference_steps = sampler, steps
            model, graph = dp_model(size, chain), DenoisingChain(policy)
            run = lambda p=policy, s=sampler, n=steps, i=inputs: p.sample(  # noqa: E731
                p.flat_observation(*i)[0], torch.randn(1, horizon, ACTION_DIM), s, n
            )
            fact = {"params": params(policy), "flops": count_flops(run)}
            path = export_chain(
                policy, out_dir / f"latency_state_h{horizon}_{model_stem(model)}.onnx"
            )
            noise = (1, graph.draws, horizon, ACTION_DIM)
            key = f"{model} | {{}} | state | {horizon}"
            runners[key.format(EAGER)], facts[key.format(EAGER)] = run, fact
            runners[key.format(ORT)] = ort_runner(session(path), arrays, noise)
            facts[key.format(ORT)] = {**fact, "onnx": str(path)}
    return runners, facts


def model_stem(model: str) -> str:
    return model.lower().replace(" (", "_").replace(" steps)", "").replace(" ", "_")


def graph_path(stem: Path, family: str, size: str, quantization: str | None = None) -> Path:
    """``<stem>_<family>[_<size>][_<quantization>].onnx``; RCP base and ACT at the paper's size
    keep the names without a size."""
    parts = [family, *([] if size in ("base", SIZES["base"]) else [size])]
    parts += [quantization] if quantization else []
    return Path(f"{stem}_{'_'.join(parts)}.onnx")


def session(path: Path) -> OnnxPolicy:
    """An onnxruntime session on as many intra-op threads as torch has (``--threads``)."""
    return OnnxPolicy(path, torch.get_num_threads())


def ort_runner(runtime: OnnxPolicy, arrays: list[np.ndarray], noise: tuple | None = None) -> Runner:
    """One onnxruntime call on ``arrays``, with fresh standard-normal ``noise`` of that shape."""
    if noise is None:
        return lambda: runtime.run(*arrays)
    rng = np.random.default_rng(0)
    return lambda: runtime.run(*arrays, rng.standard_normal(noise, dtype=np.float32))


def build(
    horizon: int, obs: str, out_dir: Path, compiled: bool = False
) -> tuple[dict[str, Runner], dict]:
    """Runners and their facts (params, FLOPs, ONNX path) for one horizon and observation set;
    with ``compiled``, RCP and ACT compiled by ``torch.compile`` too (compiled in the first
    warm-up call, which is not timed)."""
    runners, facts = {}, {}

    def add(model: str, runtime: str, run: Runner, **fact) -> None:
        key = f"{model} | {runtime} | {obs} | {horizon}"
        runners[key], facts[key] = run, fact

    stem = out_dir / f"latency_{obs}_h{horizon}"
    sizes = SIZES if obs == "state" and horizon == GRID_SIZES_HORIZON else ["base"]
    for size in sizes:
        model = f"RCP {size}"
        policy = rcp_policy(DEPTHS[horizon], obs, size)
        inputs = random_observations(policy, 1)
        arrays = [x.numpy() for x in inputs]
        path = export_onnx(policy, graph_path(stem, "rcp", size), DEPTHS[horizon])
        run = lambda p=policy, i=inputs: p(*i)  # noqa: E731
        fact = {"params": params(policy), "flops": count_flops(run)}
        add(model, EAGER, run, **fact)
        if compiled:
            add(model, COMPILED, compiled_runner(policy, inputs), **fact)
        add(model, ORT, ort_runner(session(path), arrays), **fact, onnx=str(path))
        if obs == "state":
            for runtime, name in ((ORT_INT8, INT8), (ORT_INT8_CHANNEL, INT8_PER_CHANNEL)):
                int8 = graph_path(stem, "rcp", size, name)
                quantize_int8(path, int8, **QUANTIZATION_ARGS[name], name=name)
                run = ort_runner(session(int8), arrays)
                add(model, runtime, run, **fact, onnx=str(int8))

    raw, names, obs_dim = flat_inputs(obs)
    raw_arrays = [x.numpy() for x in raw]
    cfg = obs_config(obs)
    flat = FlatObservation(
        len(cfg.cameras), cfg.crop if cfg.cameras else None, trunk_name(obs)
    ).eval()
    for size in (SIZES[rcp] for rcp in sizes):
        model = ACT_MODELS[size]
        act = FromObservation(flat, act_chunk(horizon, size, obs_dim)).eval()
        example = flat_inputs(obs, 2)[0]
        path = export_graph(act, example, graph_path(stem, "act", size), names, "action_chunk")
        run = lambda a=act: a(*raw)  # noqa: E731
        fact = {"params": params(act), "flops": count_flops(run)}
        add(model, EAGER, run, **fact)
        if compiled:
            add(model, COMPILED, compiled_runner(act, raw), **fact)
        add(model, ORT, ort_runner(session(path), raw_arrays), **fact, onnx=str(path))

    return runners, facts


def compiled_runner(module: nn.Module, inputs: list[Tensor]) -> Runner:
    """One call of a ``torch.compile``'d copy of ``module`` (static shapes: batch 1)."""
    copy = deepcopy(module)
    copy.compile(dynamic=False)
    return lambda: copy(*inputs)


def batched_runners(out_dir: Path) -> dict[str, Runner]:
    """RCP (fp32, both int8) and ACT in onnxruntime at every batch size, state, H=16, at both
    sizes: ``model | runtime | batch``."""
    stem = out_dir / "latency_state_h16"
    graphs = {}  # (model, runtime): (session, batch -> its inputs)
    for size in SIZES:
        policy = rcp_policy(2, "state", size)
        inputs = lambda batch, p=policy: random_observations(p, batch)  # noqa: E731
        graphs[(f"RCP {size}", ORT)] = (session(graph_path(stem, "rcp", size)), inputs)
        for runtime, name in ((ORT_INT8, INT8), (ORT_INT8_CHANNEL, INT8_PER_CHANNEL)):
            graphs[(f"RCP {size}", runtime)] = (
                session(graph_path(stem, "rcp", size, name)),
                inputs,
            )
    for size in SIZES.values():
        act_inputs = lambda batch: flat_inputs("state", batch)[0]  # noqa: E731
        graphs[(ACT_MODELS[size], ORT)] = (session(graph_path(stem, "act", size)), act_inputs)
    runners = {}
    for batch in BATCHES:
        for (model, runtime), (runtime_session, inputs) in graphs.items():
            arrays = [x.numpy() for x in inputs(batch)]
            runners[f"{model} | {runtime} | {batch}"] = ort_runner(runtime_session, arrays)
    return runners


def dp_goals(rows: dict) -> list[tuple[str, float, bool]]:
    """Issue 45's goals, from the DP run's rows (RCP and DP timed together): RCP base in
    onnxruntime against DP at the paper's size, H=16, state."""
    rcp = rows.get(f"RCP base | {ORT} | state | 16")
    out = []
    for chain, bound in (("DP-100", 10.0), ("DP-10", 1.0)):
        dp = rows.get(f"{dp_model('paper', chain)} | {ORT} | state | 16")
        if rcp and dp:
            ratio = dp["median_ms"] / rcp["median_ms"]
            goal = f"RCP base onnxruntime >= {bound:g}x faster than {chain} (paper size) onnxruntime at H=16 (state)"
            out.append((goal, ratio, ratio >= bound))
    return out


def with_bounds(rows: dict, peak: float) -> dict:
    """Each row with its chunk's FLOP bound (its FLOPs at the sgemm ``peak`` of the same run, in
    GFLOP/s) and the measured time's share of it."""
    for row in rows.values():
        if "flops" in row:
            row["bound_ms"] = row["flops"] / (peak * 1e9) * 1e3
            row["share_of_bound"] = row["bound_ms"] / row["median_ms"]
    return rows


def goals(rows: dict) -> list[tuple[str, float, bool]]:
    """Issue 48's CPU goals, from rows timed in one run (:func:`with_bounds`): RCP base's share
    of its FLOP bound, its speed-up over ACT at the paper's size, int8 against fp32."""

    def row(model: str, runtime: str, h: int) -> dict | None:
        return rows.get(f"{model} | {runtime} | state | {h}")

    out = []
    for runtime, bound in ((ORT, 0.5), (COMPILED, 0.25)):
        rcp = row("RCP base", runtime, 16)
        if rcp is not None and "share_of_bound" in rcp:
            share = rcp["share_of_bound"]
            goal = f"RCP base {runtime} state H=16 >= {bound:.0%} of its FLOP bound"
            out.append((goal, share, share >= bound))
    for h, bound in ((16, 2.0), (64, 2.5)):
        rcp, act = row("RCP base", ORT, h), row("ACT", ORT, h)
        if rcp is not None and act is not None:
            ratio = act["median_ms"] / rcp["median_ms"]
            goal = (
                f"RCP base onnxruntime >= {bound:g}x faster than ACT (paper size) at H={h} (state)"
            )
            out.append((goal, ratio, ratio >= bound))
    fp32 = row("RCP base", ORT, 16)
    for runtime in (ORT_INT8, ORT_INT8_CHANNEL):
        int8 = row("RCP base", runtime, 16)
        if fp32 is not None and int8 is not None:
            gain = fp32["median_ms"] / int8["median_ms"]
            goal = f"RCP base {runtime} >= 1.5x faster than fp32 at H=16 (state; one run of 3)"
            out.append((goal, gain, gain >= 1.5))
    return out


def ratio_rows(rows: dict) -> list[dict]:
    """Per RCP size, observation set and H: how many times slower each baseline is than RCP,
    runtime by runtime, and how many times RCP's FLOPs it computes (RCP base against ACT and DP
    at the paper's sizes, RCP small against ACT small and DP small), for the baselines in
    ``rows``."""
    out = []
    for key in rows:
        model, runtime, obs, h = key.split(" | ")
        if model not in SIZE_PAIRS or runtime != ORT:
            continue
        entry = {"RCP": model, "ACT": SIZE_PAIRS[model], "obs": obs, "H": int(h)}
        size = SIZES[model.removeprefix("RCP ")]
        baselines = {"ACT": SIZE_PAIRS[model]}
        baselines.update({chain: dp_model(size, chain) for chain in DP_CHAINS})
        for column, baseline in baselines.items():
            for backend in (EAGER, COMPILED, ORT):
                base = rows.get(f"{baseline} | {backend} | {obs} | {h}")
                rcp = rows.get(f"{model} | {backend} | {obs} | {h}")
                if base and rcp:
                    entry[f"{column} / RCP, {backend}"] = base["median_ms"] / rcp["median_ms"]
            base = rows.get(f"{baseline} | {ORT} | {obs} | {h}", {})  # a model's count, any runtime
            if "flops" in base and "flops" in rows[key]:
                entry[f"{column} / RCP, FLOPs"] = base["flops"] / rows[key]["flops"]
        out.append(entry)
    return out


def plot(rows: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(OBS_SETS), figsize=(15, 5), sharey=True)
    labels = sorted({" | ".join(key.split(" | ")[:2]) for key in rows})
    colors = dict(zip(labels, plt.get_cmap("tab20").colors, strict=False))
    for ax, obs in zip(axes, OBS_SETS, strict=True):
        series = {}
        for key, row in rows.items():
            model, backend, row_obs, h = key.split(" | ")
            if row_obs == obs:
                series.setdefault(f"{model} | {backend}", []).append((int(h), row["median_ms"]))
        for label, points in sorted(series.items()):
            style = "--" if EAGER in label else "-"
            ax.plot(
                *zip(*sorted(points), strict=True),
                style,
                marker="o",
                color=colors[label],
                label=label.replace(" | ", " ("),
            )
        ax.set_xscale("log", base=4)
        ax.set_yscale("log")
        ax.set_xlabel("chunk length H")
        ax.set_title(f"{obs}, batch 1")
        ax.grid(alpha=0.3, which="both")
    axes[0].set_ylabel("ms per chunk (median)")
    handles = {}
    for ax in axes:
        for handle, label in zip(*ax.get_legend_handles_labels(), strict=True):
            handles.setdefault(f"{label})", handle)
    fig.legend(handles.values(), handles.keys(), loc="lower center", ncol=4, fontsize=8)
    fig.tight_layout(rect=(0, 0.14, 1, 1))
    fig.savefig(path, dpi=120)
    plt.close(fig)


def markdown(results: dict, calls: int, warmup: int, batch_calls: int) -> list[str]:
    peak = results["sgemm_peak_gflops"]
    lines = [
        "# Latency per chunk (`python benchmarks/latency.py`)",
        "",
        f"{results['machine']}; torch {results['torch']}, onnxruntime {results['onnxruntime']}, "
        f"{results['threads']} threads each; {results['protocol']}; {calls} timed and "
        f"{warmup * 4} warm-up calls per model. fp32 sgemm peak (2048x2048 `torch.mm`): "
        f"{peak:.0f} GFLOP/s before the timed calls, "
        f"{results['sgemm_peak_gflops_after']:.0f} after them.",
        "",
        "Observation sets:",
        "",
        *(f"- {describe(obs)}" for obs in OBS_SETS),
        "",
        *rows_table(results["rows"], peak),
        "",
        FLOPS_NOTE,
        "",
        "Baseline ms over RCP ms, each in the same runtime, and baseline FLOPs over RCP FLOPs per "
        "chunk (where a chunk's time follows its FLOPs, the ms ratio approaches the FLOP ratio):",
        "",
    ]
    lines += ratio_table(results["ratios"])
    lines += [
        "",
        f"Chunks per second, state, H=16, onnxruntime, one observation per parallel env (a "
        f"separate interleaved run, {batch_calls} timed calls each):",
        "",
        "| model | runtime | " + " | ".join(f"batch {b}" for b in BATCHES) + " |",
        "|---|---|" + "---|" * len(BATCHES),
    ]
    table: dict[tuple[str, str], dict[int, float]] = {}
    for key, row in results["batched"].items():
        model, backend, batch = key.split(" | ")
        table.setdefault((model, backend), {})[int(batch)] = row["chunks_per_s"]
    for (model, backend), rates in table.items():
        cells = " | ".join(f"{rates[b]:.0f}" for b in BATCHES)
        lines.append(f"| {model} | {backend} | {cells} |")
    if results.get("dp", {}).get("rows"):
        lines += dp_markdown(results["dp"], peak)
    lines += ["", "| goal | measured | holds |", "|---|---|---|"]
    for g in results["goals"]:
        if "peak" in g["goal"] or "bound" in g["goal"]:
            value = f"{g['measured']:.1%}"
        elif "faster" in g["goal"]:
            value = f"{g['measured']:.2f}x"
        else:
            value = f"{g['measured']:.2f} ms"
        lines.append(f"| {g['goal']} | {value} | {'yes' if g['holds'] else 'no'} |")
    if "profile_h16" in results:
        lines += [
            "",
            "Where RCP's H=16 onnxruntime time goes (onnxruntime profiler, kernel time):",
            "",
        ]
        if "profile_h16_kernel_share" in results:
            share = results["profile_h16_kernel_share"]
            lines += [
                f"Kernels: {share:.0%} of the session's run time; the rest is between nodes.",
                "",
            ]
        lines += [
            "| operator | nodes | share |",
            "|---|---|---|",
        ]
        lines += [
            f"| {p['op']} | {p['nodes']} | {p['share']:.0%} |" for p in results["profile_h16"]
        ]
    lines += ["", "![latency](latency.png)", ""]
    return lines


def timed_rows(timed: dict, facts: dict) -> dict:
    """Each timed model's row: its facts, its timing, per action, per second and GFLOP/s."""
    rows = {}
    for key, t in timed.items():
        h = int(key.split(" | ")[-1])
        row = {**facts[key], **t}
        row["ms_per_action"] = t["median_ms"] / h
        row["hz_per_chunk"] = 1e3 / t["median_ms"]
        if "flops" in row:
            row["gflops"] = row["flops"] / (t["median_ms"] * 1e-3) / 1e9
        rows[key] = row
    return rows


def time_dp(
    horizons: list[int], runners: dict[str, Runner], facts: dict, onnx_dir: Path, calls: int
) -> dict:
    """Diffusion Policy's rows, state, per horizon in a run of their own beside RCP's and ACT's
    onnxruntime runners at that horizon (timed again there, so that ratios are within one run)."""
    rows = {}
    for horizon in horizons:
        sizes = list(SIZES) if horizon == GRID_SIZES_HORIZON else ["base"]
        print(f"exporting Diffusion Policy, H={horizon}", flush=True)
        dp_runners, dp_facts = build_dp(horizon, sizes, onnx_dir)
        references = {
            key: run
            for key, run in runners.items()
            if key.split(" | ")[1:] == [ORT, "state", str(horizon)]
            and key.split(" | ")[0] in (*SIZE_PAIRS, *SIZE_PAIRS.values())
        }
        timed = interleaved_median_ms(
            {**references, **dp_runners}, calls=calls, warmup=1, progress=True
        )
        rows.update(timed_rows(timed, {**facts, **dp_facts}))
    return rows


def rows_table(rows: dict, peak: float) -> list[str]:
    """One markdown row per timed model: ms per chunk and per action, Hz, params, GFLOP/s and
    the chunk's FLOP bound (its FLOPs at the sgemm peak)."""
    lines = [
        "| model | runtime | obs | H | ms / chunk | ms / action | Hz / chunk | params | GFLOP/s (share of peak) | FLOP bound ms |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for key, row in rows.items():
        model, backend, obs, h = key.split(" | ")
        rate = f"{row['gflops']:.0f} ({row['gflops'] / peak:.0%})" if "gflops" in row else ""
        bound = f"{row['bound_ms']:.2f}" if "bound_ms" in row else ""
        lines.append(
            f"| {model} | {backend} | {obs} | {h} | {row['median_ms']:.2f} | "
            f"{row['ms_per_action']:.3f} | {row['hz_per_chunk']:.0f} | "
            f"{row['params'] / 1e6:.1f} M | {rate} | {bound} |"
        )
    return lines


def ratio_table(ratios: list[dict]) -> list[str]:
    """The :func:`ratio_rows` as a markdown table, one column per baseline and runtime."""
    labels = ("RCP", "ACT", "obs", "H")
    names = sorted({k for r in ratios for k in r if k not in labels})
    lines = [
        "| RCP | ACT | obs | H | " + " | ".join(names) + " |",
        "|---|---|---|---|" + "---|" * len(names),
    ]
    for r in ratios:
        cells = [f"{r[n]:.1f}x" if n in r else "" for n in names]
        lines.append(
            f"| {r['RCP']} | {r['ACT']} | {r['obs']} | {r['H']} | " + " | ".join(cells) + " |"
        )
    return lines


def dp_markdown(dp: dict, peak: float) -> list[str]:
    """The DP run's rows and its baseline-over-RCP ratios."""
    return [
        "",
        f"Diffusion Policy, state, in a run of its own with RCP and ACT in onnxruntime at the "
        f"same H ({dp['calls']} timed calls and 4 warm-up calls per model; a DP-100 chunk is 100 "
        "U-Net calls):",
        "",
        *rows_table(dp["rows"], peak),
        "",
        *ratio_table(dp["ratios"]),
    ]


def main() -> None:
    import onnxruntime

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--quick",
        action="store_true",
        help="state, H=16 and 64, 40 timed calls, no DP or batch rows: every issue-48 goal row",
    )
    parser.add_argument("--out-dir", type=Path, default=ROOT / "docs" / "results")
    parser.add_argument("--onnx-dir", type=Path, default=ROOT / "outputs" / "onnx")
    parser.add_argument(
        "--obs",
        nargs="+",
        choices=OBS_SETS,
        default=None,
        help="observation sets (default: all; --quick: state)",
    )
    parser.add_argument(
        "--compile", action="store_true", help="also time RCP and ACT under torch.compile"
    )
    parser.add_argument(
        "--threads", type=int, default=None,
        help="torch threads (default: OMP_NUM_THREADS, else the cores idle at the start)",
    )  # fmt: skip
    args = parser.parse_args()
    threads_chosen = configure_threads(args.threads, "--threads")
    print(threads_chosen, flush=True)
    horizons = [16, 64] if args.quick else [4, 16, 64]
    obs_sets = args.obs or (["state"] if args.quick else list(OBS_SETS))
    extras = "state" in obs_sets and not args.quick  # DP's run and the batched run
    calls, warmup = (40, 5) if args.quick else (200, 13)  # warm-up per block; 4 blocks
    dp_calls, batch_calls = 12, 100  # a DP-100 chunk at the paper's size takes seconds
    runners, facts = {}, {}
    for obs in obs_sets:
        for horizon in horizons:
            print(f"exporting the models for {obs}, H={horizon}", flush=True)
            r, f = build(horizon, obs, args.onnx_dir, args.compile)
            runners.update(r)
            facts.update(f)
    print(f"timing {len(runners)} models", flush=True)
    peak = sgemm_peak_gflops()
    timed = interleaved_median_ms(runners, calls=calls, warmup=warmup, progress=True)
    rows = with_bounds(timed_rows(timed, facts), peak)
    batched = {}
    if extras:
        batched = interleaved_median_ms(
            batched_runners(args.onnx_dir), calls=batch_calls, warmup=3, progress=True
        )
    for key, t in batched.items():
        t["chunks_per_s"] = int(key.split(" | ")[-1]) * 1e3 / t["median_ms"]
    dp_rows = time_dp(horizons, runners, facts, args.onnx_dir, dp_calls) if extras else {}
    with_bounds(dp_rows, peak)
    peak_after = sgemm_peak_gflops()  # a machine that got busier during the run shows it here
    results = {
        "machine": machine(),
        "torch": torch.__version__,
        "onnxruntime": onnxruntime.__version__,
        "threads": torch.get_num_threads(),  # torch's and every onnxruntime session's
        "threads_chosen": threads_chosen,
        "sgemm_peak_gflops": peak,
        "sgemm_peak_gflops_after": peak_after,
        "protocol": f"batch 1, random weights, dummy observations; {TIMING_PROTOCOL}",
        "observations": {obs: describe(obs) for obs in OBS_SETS},
        "rows": rows,
        "ratios": ratio_rows(rows),
        "batched": batched,
        "goals": [
            {"goal": g, "measured": m, "holds": ok}
            for g, m, ok in [*goals(rows), *dp_goals(dp_rows)]
        ],
        "dp": {"calls": dp_calls, "rows": dp_rows, "ratios": ratio_rows(dp_rows)},
    }
    missed = any(not g["holds"] for g in results["goals"] if "FLOP bound" in g["goal"])
    profile_key = f"RCP base | {ORT} | state | 16"
    if missed and profile_key in rows:
        profile = onnx_op_profile(rows[profile_key]["onnx"])
        results["profile_h16"] = [
            {"op": op, "nodes": n, "share": share} for op, n, share in profile.rows[:8]
        ]
        results["profile_h16_kernel_share"] = profile.kernel_share
    args.out_dir.mkdir(parents=True, exist_ok=True)
    (args.out_dir / "latency.json").write_text(json.dumps(results, indent=2))
    plot(rows, args.out_dir / "latency.png")
    lines = markdown(results, calls, warmup, batch_calls)
    (args.out_dir / "latency.md").write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
