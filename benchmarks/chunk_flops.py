"""FLOPs of one action chunk (batch 1) and this machine's fp32 matrix-product peak.

    python benchmarks/chunk_flops.py

Counts with ``torch.utils.flop_counter`` (matrix products and attention; element-wise work is
not counted) for each preset and depth with the Lift state layout, then times a 2048x2048
``torch.mm`` (20 calls after 3 warm-up, median) as the machine's practical sgemm peak; prints
the GFLOP/s a chunk needs for 3, 5 and 10 ms and that as a share of the peak.
"""

from __future__ import annotations

import torch

from rcp_modules.benchmarking import LIFT_STATE, count_flops, sgemm_peak_gflops
from rcp_modules.deploy.onnx_export import random_observations
from rcp_modules.keys import observation_key
from rcp_modules.policy.cascade import RecursiveCascadePolicy
from rcp_modules.policy.presets import preset


def chunk_flops(name: str, depth: int) -> int:
    shapes = {observation_key(k): v for k, v in LIFT_STATE.items()}
    policy = RecursiveCascadePolicy(preset(name), 8, shapes).eval()
    inputs = random_observations(policy, 1)
    return count_flops(lambda: policy(*inputs, depth=depth))


def main() -> None:
    peak = sgemm_peak_gflops()
    print(f"fp32 sgemm 2048x2048, {torch.get_num_threads()} threads: {peak:.0f} GFLOP/s\n")
    print("| preset | depth | MFLOP per chunk | GFLOP/s for 3 / 5 / 10 ms | share of peak |")
    print("|---|---|---|---|---|")
    for name, depth in [("small", 2), ("base", 1), ("base", 2), ("large", 3)]:
        flops = chunk_flops(name, depth)
        need = [flops / (ms * 1e-3) / 1e9 for ms in (3, 5, 10)]
        print(
            f"| {name} | {depth} | {flops / 1e6:.0f} | {' / '.join(f'{g:.0f}' for g in need)} | "
            f"{' / '.join(f'{g / peak:.0%}' for g in need)} |"
        )


if __name__ == "__main__":
    main()
