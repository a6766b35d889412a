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


# ----------------------------------------------------------------------------------------- experiment suites
def suite_figures(suite, table: list[dict], rows: list[dict], folder: Path, setting: dict | None = None) -> list[Path]:
    """The figures of a `crl.bench` suite: success bars with seed error bars (the paper's Figs. 2 and 3) or
    success against the swept value (its appendix sweeps), and learning curves of success and binary accuracy;
    titled with the suite's `setting` (its `suite.json`: preset and overrides) where given."""
    title = suite_title(suite, setting)
    written = [_bars(suite, table, folder, title) if suite.figure == "bars" else _sweep(suite, table, folder, title)]
    written.append(_suite_curves(suite, rows, folder, title))
    return written


def suite_title(suite, setting: dict | None = None) -> str:
    """The suite's name and description, and the preset and overrides it ran with: a figure of `algo=gcbc` or of
    `task.collect.transitions=250000` says so itself, apart from its results.md."""
    title = f"{suite.name}\n{suite.description}"
    if setting and setting.get("preset"):
        title += f"\npreset={setting['preset']}" + "".join(f" {o}" for o in setting.get("overrides", ()))
    return title


def seed_error_bars(rows: list[dict]) -> list[float]:
    """Each bar's error bar: the std over seeds, none (NaN) where one seed gives no spread to show, so that a bar
    on one seed is not drawn as a bar with no spread."""
    return [t["std"] if t["n"] > 1 else math.nan for t in rows]


def _bars(suite, table: list[dict], folder: Path, title: str) -> Path:
    tasks = list(dict.fromkeys(t["task"] for t in table))
    cells = [c.name for c in suite.cells if any(t["cell"] == c.name for t in table)]
    fig, ax = plt.subplots(figsize=(max(5.0, 1.2 + 0.45 * len(tasks) * len(cells)), 3.6))
    width = 0.8 / max(1, len(cells))
    partial = len({t["n"] for t in table}) > 1  # a suite part-way through: say which bars stand on fewer seeds
    for j, cell in enumerate(cells):
        xs, mine = [], []
        for i, task in enumerate(tasks):
            for t in table:
                if t["task"] == task and t["cell"] == cell:
                    xs.append(i + (j - (len(cells) - 1) / 2) * width)
                    mine.append(t)
        ax.bar(xs, [t["mean"] for t in mine], width * 0.95, yerr=seed_error_bars(mine), capsize=2, label=cell)
        if partial:
            for x, t in zip(xs, mine, strict=True):
                ax.text(x, t["mean"] + t["std"] + 0.01, f"n={t['n']}", ha="center", va="bottom", fontsize=5)
    for i, task in enumerate(tasks):
        randoms = [t["random"] for t in table if t["task"] == task and t["random"] is not None]
        if randoms:
            ax.hlines(randoms[0], i - 0.45, i + 0.45, colors="black", linestyles=":", lw=1.2,
                      label="random policy" if i == 0 else None)
    ax.set_xticks(range(len(tasks)), tasks, fontsize=8, rotation=15)
    ax.set_ylim(0, 1.02)
    ax.set_ylabel("success rate (mean ± std over seeds)")
    ax.set_title(title, fontsize=8)
    ax.legend(fontsize=6, ncol=min(4, len(cells) + 1))
    fig.tight_layout()
    out = folder / f"{suite.name}.png"
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def _sweep(suite, table: list[dict], folder: Path, title: str) -> Path:
    fig = sweep_figure(suite, table, title)
    out = folder / f"{suite.name}.png"
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def sweep_figure(suite, table: list[dict], title: str | None = None):
    """Success against the swept value with seed error bars and random's level; with `suite.accuracy_axis`
    (`dataset_size`) the held-out binary accuracy on a second axis, as the paper's appendix plots it."""
    fig, ax = plt.subplots(figsize=(5.5, 3.6))
    for task in dict.fromkeys(t["task"] for t in table):
        mine = sorted((t for t in table if t["task"] == task), key=lambda t: t["x"])
        line, *_ = ax.errorbar([t["x"] for t in mine], [t["mean"] for t in mine], yerr=seed_error_bars(mine),
                               marker="o", capsize=3, label=f"{task}: success")
        randoms = [t["random"] for t in mine if t["random"] is not None]
        if randoms:  # as the bars have it: the level every swept value must clear to show the critic helping
            ax.axhline(randoms[0], color=line.get_color(), ls=":", lw=1.2, label=f"{task}: random policy")
        accuracy = [(t["x"], t["binary_accuracy"]) for t in mine if t["binary_accuracy"] is not None]
        if accuracy and suite.accuracy_axis:
            twin = ax.twinx()
            twin.plot(*zip(*accuracy, strict=True), color="tab:red", marker="s", ls="--",
                      label=f"{task}: held-out binary accuracy")
            twin.set_ylim(0, 1.02)  # success's scale: an auto-scaled axis makes a 0.01 wobble look like a trend
            twin.set_ylabel("held-out binary accuracy", color="tab:red")
            twin.legend(fontsize=6, loc="lower right")
    xs = [t["x"] for t in table]
    if xs and min(xs) > 0 and max(xs) / min(xs) >= 100:
        ax.set_xscale("log")
    ax.set_ylim(0, 1.02)
    ax.set_xlabel(suite.x_label)
    ax.set_ylabel("success rate (mean ± std over seeds)")
    ax.set_title(suite_title(suite) if title is None else title, fontsize=8)
    ax.legend(fontsize=6, loc="upper left")
    fig.tight_layout()
    return fig


def _mean_curve(curves: list[list[tuple[float, float]]]) -> list[tuple[float, float]]:
    """The mean over seeds at each step that every seed logged."""
    common = set.intersection(*(set(s for s, _ in c) for c in curves)) if curves else set()
    return [(s, sum(dict(c)[s] for c in curves) / len(curves)) for s in sorted(common)]


def _suite_curves(suite, rows: list[dict], folder: Path, title: str) -> Path:
    tasks = list(dict.fromkeys(r["task"] for r in rows))
    fig, axes = plt.subplots(len(tasks), 2, figsize=(10, 3.0 * len(tasks)), squeeze=False)
    for (ax_success, ax_accuracy), task in zip(axes, tasks, strict=True):
        for cell in suite.cells:
            mine = [r for r in rows if r["task"] == task and r["cell"] == cell.name]
            for ax, key in ((ax_success, "success"), (ax_accuracy, "binary_accuracy")):
                curve = _mean_curve([r["curves"][key] for r in mine if r["curves"][key]])
                if curve:
                    ax.plot(*zip(*curve, strict=True), marker="o" if len(curve) < 20 else None, lw=1.2,
                            label=cell.name)
        ax_success.set_ylim(-0.02, 1.02)
        for ax, name in ((ax_success, "success rate"), (ax_accuracy, "held-out binary accuracy")):
            ax.set_title(f"{task}: {name} (mean over seeds)", fontsize=9)
            ax.set_xlabel("gradient step")
            if ax.lines:
                ax.legend(fontsize=6)
    fig.suptitle(title.replace("\n", ": ", 1).replace("\n", "; "), fontsize=8)
    fig.tight_layout()
    out = folder / f"{suite.name}-curves.png"
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
