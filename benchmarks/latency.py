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
from rcp_modules.deploy.latency_report import (
    ACT_MODELS,
    BATCHES,
    COMPILED,
    DP_CHAINS,
    EAGER,
    FLOPS_NOTE,
    ORT,
    ORT_INT8,
    ORT_INT8_CHANNEL,
    SIZE_PAIRS,
    SIZES,
    batched_table,
    dp_goals,
    dp_markdown,
    dp_model,
    goals,
    goals_table,
    plot,
    ratio_rows,
    ratio_table,
    rows_table,
    timed_rows,
)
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
GRID_SIZES_HORIZON = 16  # RCP small and ACT small (the success grid's policies): state at this H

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
        *batched_table(results["batched"]),
    ]
    if results.get("dp", {}).get("rows"):
        lines += dp_markdown(results["dp"], peak)
    lines += ["", *goals_table(results["goals"])]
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


def time_dp(
    horizons: list[int],
    runners: dict[str, Runner],
    facts: dict,
    onnx_dir: Path,
    calls: int,
    peak: float,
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
        rows.update(timed_rows(timed, {**facts, **dp_facts}, peak))
    return rows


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
    rows = timed_rows(timed, facts, peak)
    batched = {}
    if extras:
        batched = interleaved_median_ms(
            batched_runners(args.onnx_dir), calls=batch_calls, warmup=3, progress=True
        )
    for key, t in batched.items():
        t["chunks_per_s"] = int(key.split(" | ")[-1]) * 1e3 / t["median_ms"]
    dp_rows = time_dp(horizons, runners, facts, args.onnx_dir, dp_calls, peak) if extras else {}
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
    plot(rows, args.out_dir / "latency.png", OBS_SETS)
    lines = markdown(results, calls, warmup, batch_calls)
    (args.out_dir / "latency.md").write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
