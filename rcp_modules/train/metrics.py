"""A run's scalars: logged to a TorchRL logger and one wide ``metrics.csv``, read back, plotted."""

from __future__ import annotations

import csv
from collections import defaultdict
from pathlib import Path

from rcp_modules.files import AtomicTarget

__all__ = ["MetricsLog", "read_metrics", "save_training_curve"]


def read_metrics(path: Path) -> dict[int, dict[str, float]]:
    """A run's ``metrics.csv``: step -> {name: value}."""
    rows: dict[int, dict[str, float]] = {}
    with open(path, newline="") as f:
        for row in csv.DictReader(f):
            step = int(row.pop("step"))
            rows[step] = {k: float(v) for k, v in row.items() if v != ""}
    return rows


class MetricsLog:
    """Scalars to a TorchRL logger (CSV or wandb) and to one wide ``metrics.csv``."""

    def __init__(
        self, out_dir: Path, backend: str, project: str = "rcp", mode: str = "offline"
    ) -> None:
        from torchrl.record.loggers import get_logger

        if backend not in ("csv", "wandb"):
            raise ValueError(f"logger.backend must be 'csv' or 'wandb', got {backend!r}")
        kwargs = {}
        if backend == "wandb":
            kwargs = {"wandb_kwargs": {"project": project, "mode": mode, "dir": str(out_dir)}}
        out_dir.mkdir(parents=True, exist_ok=True)
        self.logger = get_logger(
            backend, logger_name=str(out_dir / "logs"), experiment_name="rcp", **kwargs
        )
        self.rows: dict[int, dict[str, float]] = defaultdict(dict)
        self.path = out_dir / "metrics.csv"

    def __call__(self, name: str, value: float, step: int) -> None:
        self.logger.log_scalar(name, value, step=step)
        self.rows[step][name] = value

    def load(self, path: Path) -> None:
        """Earlier rows (a resumed run's ``metrics.csv``), so the file covers the whole run."""
        if path.is_file():
            for step, row in read_metrics(path).items():
                self.rows[step].update(row)

    def close(self) -> None:
        if hasattr(self.logger, "experiment") and hasattr(self.logger.experiment, "finish"):
            self.logger.experiment.finish()

    def write(self) -> None:
        """Rewrite ``metrics.csv`` whole (a resumed run reloads it: a crash must not halve it)."""
        names = sorted({n for row in self.rows.values() for n in row})
        with AtomicTarget(self.path) as tmp, open(tmp, "w", newline="") as f:
            writer = csv.writer(f)
            writer.writerow(["step", *names])
            for step in sorted(self.rows):
                writer.writerow([step, *(self.rows[step].get(n, "") for n in names)])


def save_training_curve(rows: dict[int, dict[str, float]], path: Path) -> None:
    """Training losses and validation L1 against step (log scale) from ``MetricsLog.rows``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    names = ("train/loss_segment", "train/loss_cascade", "train/l1_reconstruction")
    names += tuple(sorted({n for row in rows.values() for n in row if n.startswith("valid/")}))
    for name in names:
        points = [(s, r[name]) for s, r in sorted(rows.items()) if name in r]
        if points:
            ax.plot(
                *zip(*points, strict=True),
                label=name,
                marker="o" if name.startswith("valid") else None,
            )
    ax.set_xlabel("step")
    ax.set_ylabel("L1 (z-scored actions)")
    ax.set_yscale("log")
    ax.legend()
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
