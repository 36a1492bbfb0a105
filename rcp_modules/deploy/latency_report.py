"""The latency benchmark's rows and report (``benchmarks/latency.py``): each timed model's row
with its chunk's FLOP bound, the goals read from rows of one run, the baseline-over-RCP ratios,
and the markdown tables and figure.

A row's key is ``model | runtime | obs | H`` (batched rows: ``model | runtime | batch``); its
value holds ``median_ms`` and the model's facts (``params``, ``flops``, ``onnx``).
"""

from __future__ import annotations

from pathlib import Path

__all__ = [
    "ACT_MODELS",
    "BATCHES",
    "COMPILED",
    "DP_CHAINS",
    "DP_MODELS",
    "EAGER",
    "FLOPS_NOTE",
    "ORT",
    "ORT_INT8",
    "ORT_INT8_CHANNEL",
    "SIZES",
    "SIZE_PAIRS",
    "batched_table",
    "dp_goals",
    "dp_markdown",
    "dp_model",
    "goals",
    "goals_table",
    "plot",
    "ratio_rows",
    "ratio_table",
    "rows_table",
    "timed_rows",
]

BATCHES = (1, 8, 64)
DP_CHAINS = {"DP-100": ("ddpm", None), "DP-10": ("ddim", 10)}  # column -> sampler, steps
EAGER, ORT, ORT_INT8 = "torch eager", "onnxruntime", "onnxruntime int8"
COMPILED = "torch compile"  # torch.compile (inductor), batch 1, static shapes
ORT_INT8_CHANNEL = "onnxruntime int8 per channel"
SIZES = {"base": "paper", "small": "small"}  # RCP preset -> the ACT_PRESETS size set against it
ACT_MODELS = {"paper": "ACT", "small": "ACT small"}  # row names by ACT_PRESETS size
DP_MODELS = {"paper": "DP", "small": "DP small"}  # row names by DIFFUSION_PRESETS size
SIZE_PAIRS = {f"RCP {rcp}": ACT_MODELS[act] for rcp, act in SIZES.items()}  # row names
FLOPS_NOTE = (
    "GFLOP/s counts matrix products, attention and convolutions as `torch.utils.flop_counter` "
    "does (direct-convolution FLOPs) in the model's eager call, camera trunks and every "
    "denoising step included: onnxruntime's convolution kernels do fewer operations, so camera "
    "rows can show more than 100% of the sgemm peak. The int8 rows count their fp32 FLOPs."
)


def dp_model(size: str, chain: str) -> str:
    """The row name of Diffusion Policy at ``size`` (a ``DIFFUSION_PRESETS`` name) with a chain."""
    return f"{DP_MODELS[size]} ({'100 DDPM' if chain == 'DP-100' else '10 DDIM'} steps)"


def timed_rows(timed: dict, facts: dict, peak: float) -> dict:
    """Each timed model's row: its facts, its timing, per action, per second and GFLOP/s, and
    its chunk's FLOP bound (its FLOPs at the sgemm ``peak`` of the same run, in GFLOP/s) with
    the measured time's share of it."""
    rows = {}
    for key, t in timed.items():
        h = int(key.split(" | ")[-1])
        row = {**facts[key], **t}
        row["ms_per_action"] = t["median_ms"] / h
        row["hz_per_chunk"] = 1e3 / t["median_ms"]
        if "flops" in row:
            row["gflops"] = row["flops"] / (t["median_ms"] * 1e-3) / 1e9
            row["bound_ms"] = row["flops"] / (peak * 1e9) * 1e3
            row["share_of_bound"] = row["bound_ms"] / row["median_ms"]
        rows[key] = row
    return rows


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


def goals(rows: dict) -> list[tuple[str, float, bool]]:
    """Issue 48's CPU goals, from rows timed in one run (:func:`timed_rows`): RCP base's share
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


def batched_table(batched: dict) -> list[str]:
    """Chunks per second of the batched rows, a column per batch size."""
    lines = [
        "| model | runtime | " + " | ".join(f"batch {b}" for b in BATCHES) + " |",
        "|---|---|" + "---|" * len(BATCHES),
    ]
    table: dict[tuple[str, str], dict[int, float]] = {}
    for key, row in batched.items():
        model, backend, batch = key.split(" | ")
        table.setdefault((model, backend), {})[int(batch)] = row["chunks_per_s"]
    for (model, backend), rates in table.items():
        cells = " | ".join(f"{rates[b]:.0f}" for b in BATCHES)
        lines.append(f"| {model} | {backend} | {cells} |")
    return lines


def goals_table(goals: list[dict]) -> list[str]:
    """The goals (``goal``, ``measured``, ``holds``) as a markdown table."""
    lines = ["| goal | measured | holds |", "|---|---|---|"]
    for g in goals:
        if "peak" in g["goal"] or "bound" in g["goal"]:
            value = f"{g['measured']:.1%}"
        elif "faster" in g["goal"]:
            value = f"{g['measured']:.2f}x"
        else:
            value = f"{g['measured']:.2f} ms"
        lines.append(f"| {g['goal']} | {value} | {'yes' if g['holds'] else 'no'} |")
    return lines


def plot(rows: dict, path: Path, obs_sets: tuple[str, ...]) -> None:
    """ms per chunk against H, one panel per observation set, a line per model and runtime."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(obs_sets), figsize=(15, 5), sharey=True)
    labels = sorted({" | ".join(key.split(" | ")[:2]) for key in rows})
    colors = dict(zip(labels, plt.get_cmap("tab20").colors, strict=False))
    for ax, obs in zip(axes, obs_sets, strict=True):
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
