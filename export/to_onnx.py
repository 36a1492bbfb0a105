"""Export a Recursive Cascade Policy, unrolled to a fixed depth, as one ONNX graph.

    python export/to_onnx.py --depth 2                                  # untrained small preset
    python export/to_onnx.py --depth 2 --preset base --obs rgb          # untrained, two cameras
    python export/to_onnx.py --horizon 100 --verify                     # untrained, 100 actions
    python export/to_onnx.py --checkpoint outputs/<run>/checkpoint.pt --depth 2 --verify
    python export/to_onnx.py --checkpoint outputs/<run>/checkpoint.pt --quantize int8 --verify

Writes ``<out>.onnx`` and ``<out>.json`` (inputs, output, opset, parity, latency). ``--verify``
compares onnxruntime with PyTorch on 100 random and 100 dataset observations at batch 1 and 8
and exits non-zero above 1e-4 (raw action units). ``--quantize int8`` also writes
``<out>_int8.onnx`` and ``<out>_int8.json`` (onnxruntime's dynamic quantization, its parity
in action units, eager, fp32 and int8 timed in one run). Docs: docs/export.md.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from rcp_modules.deploy.quantize import QUANTIZATIONS

CONFIG_DIR = Path(__file__).resolve().parents[1] / "recipes" / "config"
TOLERANCE = 1e-4
N_OBSERVATIONS = 100


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog="to_onnx.py", description=__doc__, formatter_class=argparse.RawTextHelpFormatter
    )
    parser.add_argument("--depth", type=int, help="cascade depth to unroll (default: the model's)")
    parser.add_argument("--checkpoint", type=Path, help="a checkpoint.pt of recipes/bc_rcp.py")
    parser.add_argument("--out", type=Path, help="the .onnx to write (default: see docs)")
    parser.add_argument("--preset", default="small", help="without --checkpoint: small|base|large")
    parser.add_argument("--obs", default="state", help="without --checkpoint: state|rgb|rgb224")
    parser.add_argument(
        "--horizon", type=int, help="without --checkpoint: actions per chunk (model.horizon)"
    )
    parser.add_argument(
        "--env", default="Lift", help="without --checkpoint: the observation layout"
    )
    parser.add_argument(
        "--verify", action="store_true", help="check parity on 100+100 observations"
    )
    parser.add_argument(
        "--data", type=Path, help="robomimic HDF5 for --verify (default: the run's)"
    )
    parser.add_argument(
        "--threads", type=int, help="torch and onnxruntime threads (default: torch's)"
    )
    parser.add_argument("--timing-calls", type=int, default=200, help="timed calls per runtime")
    parser.add_argument(
        "--quantize",
        choices=QUANTIZATIONS,
        help="also write <out>_<quantization>.onnx (dynamic int8; int8_channel: per-channel scales)",
    )
    parser.add_argument(
        "--null-parent-latents",
        action="store_true",
        help="every level reads the null latent (for a policy trained with train.segment_ratio=1.0)",
    )
    return parser.parse_args(argv)


def recipe_config(env: str, preset: str, obs: str, horizon: int | None = None):
    """The recipe's configuration for an env/preset/obs/horizon choice (the files bc_rcp.py reads)."""
    from hydra import compose, initialize_config_dir

    overrides = [f"env={env}", f"model={preset}", f"obs={obs}"]
    if horizon is not None:
        overrides.append(f"model.horizon={horizon}")
    with initialize_config_dir(str(CONFIG_DIR), version_base=None):
        return compose("bc_rcp", overrides)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    import torch
    from omegaconf import OmegaConf

    from rcp_modules.deploy.onnx_export import quantized_path, random_observations
    from rcp_modules.deploy.onnx_parity import export_and_check
    from rcp_modules.train.spec import load_policy

    if args.threads:
        torch.set_num_threads(args.threads)
    if args.checkpoint:
        if args.horizon is not None:
            raise ValueError("--horizon is for untrained exports: a checkpoint has its own")
        policy, payload = load_policy(args.checkpoint)
        if "config" not in payload:
            raise ValueError(f"{args.checkpoint}: no recipe config in the checkpoint")
        cfg = OmegaConf.create(payload["config"])
        default_out = args.checkpoint.parent / "policy_depth{depth}.onnx"
    else:
        from rcp_modules.train.recipe import untrained_spec

        cfg = recipe_config(args.env, args.preset, args.obs, args.horizon)
        policy = untrained_spec(cfg).build().eval()
        horizon = "" if args.horizon is None else f"_h{args.horizon}"
        default_out = (
            Path("outputs/onnx")
            / f"rcp_{args.preset}_{args.obs}_{args.env}{horizon}_depth{{depth}}.onnx"
        )
    policy.parent_latents = not args.null_parent_latents
    depth = policy.config.depth if args.depth is None else args.depth
    policy._check_depth(depth)
    out = args.out or Path(str(default_out).format(depth=depth))

    observations = None
    if args.verify:
        generator = torch.Generator().manual_seed(0)
        observations = {"random": random_observations(policy, N_OBSERVATIONS, generator)}
        if args.data is not None or args.checkpoint:
            from rcp_modules.train.recipe import dataset_observations

            observations["dataset"] = dataset_observations(
                cfg, policy.in_keys, N_OBSERVATIONS, args.data
            )
        else:
            print("--verify: untrained export without --data, random observations only")

    record = export_and_check(
        policy,
        out,
        depth,
        observations,
        threads=args.threads,
        timing_calls=args.timing_calls,
        tolerance=TOLERANCE,
        quantize=args.quantize,
    )
    if args.quantize:
        print_record(json.loads(out.with_suffix(".json").read_text()), out, depth)
        out = quantized_path(out, args.quantize)
    print_record(record, out, depth)
    return 0


def print_record(record: dict, out: Path, depth: int) -> None:
    """What a record says, in a few lines."""
    inputs = ", ".join(f"{i['name']} {i['shape']} {i['dtype']}" for i in record["inputs"])
    kind = f", {record['quantization']['type']}" if "quantization" in record else ""
    print(f"wrote {out} (opset {record['opset']}, depth {depth} of {record['model_depth']}{kind})")
    print(f"  inputs: {inputs}")
    print(f"  output: {record['output']['name']} {record['output']['shape']}")
    if "max_abs_err" in record:
        sources = record["parity"]["sources"]
        listed = ", ".join(f"{s} {p['n']}" for s, p in sources.items())
        spread = max(p["max_err_over_action_std"] for p in sources.values())
        print(
            f"  parity: max abs err {record['max_abs_err']:.2e} raw action units, "
            f"{spread:.2e} of the action std ({listed}; batch 1 and 8)"
        )
    if "latency_batch1" in record:
        t = record["latency_batch1"]
        fp32 = (
            f", {t['speedup_over_fp32']:.2f}x over fp32 {t['onnxruntime_fp32_ms']:.2f} ms"
            if "onnxruntime_fp32_ms" in t
            else ""
        )
        print(
            f"  batch 1: torch eager {t['torch_eager_ms']:.2f} ms, onnxruntime "
            f"{t['onnxruntime_ms']:.2f} ms per chunk ({t['speedup']:.2f}x{fp32}, "
            f"{t['onnxruntime_intra_op_threads']} threads, median of {t['timed_calls']} calls)"
        )
    print(f"  record: {out.with_suffix('.json')}")


def run(argv: list[str] | None = None) -> int:
    """``main`` with bad input reported as one line and exit status 2."""
    from rcp_modules.train.checkpoint import CheckpointError

    try:
        return main(argv)
    except (ValueError, FileNotFoundError, CheckpointError) as error:
        print(f"to_onnx.py: error: {error}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(run())
