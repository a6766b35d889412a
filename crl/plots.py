"""The run's learning-curve figure, drawn from its metrics.csv."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

PANELS = (
    ("critic loss", ("train/critic/loss", "val/critic/loss")),
    ("actor", ("train/actor/loss", "train/actor/bc_loss", "val/actor/bc_loss")),
    ("binary accuracy", ("train/critic/binary_accuracy", "val/critic/binary_accuracy")),
    ("success rate", ("eval/success_rate", "eval/random_policy_success_rate")),
)


def read_metrics(path: Path) -> dict[str, list[tuple[int, float]]]:
    """metrics.csv -> {metric: [(step, value), ...]}, skipping empty cells."""
    series: dict[str, list[tuple[int, float]]] = {}
    with open(path, newline="") as f:
        for row in csv.DictReader(f):
            step = int(float(row.get("step") or 0))
            for key, value in row.items():
                if key != "step" and value not in (None, ""):
                    series.setdefault(key, []).append((step, float(value)))
    return series


def learning_curve(metrics_csv: Path, out_png: Path, title: str = "") -> Path:
    series = read_metrics(metrics_csv)
    fig, axes = plt.subplots(1, len(PANELS), figsize=(4 * len(PANELS), 3.2))
    for ax, (name, keys) in zip(axes, PANELS, strict=True):
        for key in keys:
            points = [(s, v) for s, v in series.get(key, []) if math.isfinite(v)]
            if points:
                steps, values = zip(*points, strict=True)
                ax.plot(steps, values, marker="o" if len(points) < 20 else None, label=key, lw=1.2)
        ax.set_title(name)
        ax.set_xlabel("gradient step")
        if ax.lines:
            ax.legend(fontsize=7)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(out_png, dpi=110)
    plt.close(fig)
    return out_png
