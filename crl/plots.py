"""The run's learning-curve figure, drawn from its metrics.csv: one axis per scale, success in [0, 1] with the
random policy's level as a line, categorical accuracy (not the B²-dominated binary accuracy) with its 1/B chance
line, and the positive and negative logits whose gap is the critic's discrimination."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

PANELS = (
    ("critic loss", ("train/critic/loss", "val/critic/loss")),
    ("categorical accuracy", ("train/critic/categorical_accuracy", "val/critic/categorical_accuracy")),
    ("logits (positive / negative pairs)", ("val/critic/logits_pos", "val/critic/logits_neg")),
    ("actor loss", ("train/actor/loss",)),
    ("BC negative log-likelihood", ("train/actor/bc_loss", "val/actor/bc_loss")),
    ("success rate", ("eval/success_rate", "eval/success_rate_mean_action")),
)
RANDOM_KEY = "eval/random_policy_success_rate"
GROUP_PREFIX = "eval/success_rate/"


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


def _plot(ax, series: dict, key: str, **style) -> None:
    points = [(s, v) for s, v in series.get(key, []) if math.isfinite(v)]
    if points:
        steps, values = zip(*points, strict=True)
        ax.plot(steps, values, marker="o" if len(points) < 20 else None, label=key, lw=1.2, **style)


def learning_curve(metrics_csv: Path, out_png: Path, title: str = "", batch_size: int | None = None) -> Path:
    fig = learning_curve_figure(read_metrics(metrics_csv), title, batch_size)
    fig.savefig(out_png, dpi=110)
    plt.close(fig)
    return out_png


def learning_curve_figure(series: dict[str, list[tuple[int, float]]], title: str = "",
                          batch_size: int | None = None) -> plt.Figure:
    fig, axes = plt.subplots(2, 3, figsize=(12, 6.4))
    for ax, (name, keys) in zip(axes.flat, PANELS, strict=True):
        for key in keys:
            _plot(ax, series, key)
        if name == "categorical accuracy" and batch_size:
            ax.axhline(1 / batch_size, color="grey", ls=":", lw=1, label=f"chance 1/B = 1/{batch_size}")
        if name == "success rate":
            for key in sorted(k for k in series if k.startswith(GROUP_PREFIX)):
                _plot(ax, series, key, ls="--", alpha=0.7)
            if series.get(RANDOM_KEY):
                ax.axhline(series[RANDOM_KEY][-1][1], color="black", ls=":", lw=1.2, label="random policy")
            ax.set_ylim(-0.02, 1.02)
        ax.set_title(name, fontsize=10)
        ax.set_xlabel("gradient step")
        if ax.lines:
            ax.legend(fontsize=6)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    return fig
