"""Plots of evaluation results: mean score with its interval against a swept value, one line per policy."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np


def plot_noise_curve(curves: dict[str, list[dict[str, Any]]], path: Path, title: str = "") -> Path:
    """Mean score (± 95% CI) against env-noise level, one line per policy."""
    return plot_score_curves(curves, path, title, "env noise level", lambda r: r["noise"]["level"])


def error_bar(point: dict[str, Any]) -> tuple[float, float]:
    """(below, above) the point's mean score: the seed range of a seed mean, else its 95% CI."""
    mean, seeds = point["mean_score"], point.get("seed_scores")
    if seeds:
        return mean - min(seeds), max(seeds) - mean
    half = point.get("mean_score_ci95", 0.0)
    return half, half


def plot_score_curves(
    curves: dict[str, list[dict[str, Any]]],
    path: Path,
    title: str,
    xlabel: str,
    x_of: Callable[[dict[str, Any]], float],
) -> Path:
    """Mean score against `x_of(point)`, one line per entry of `curves`, with bars for its
    `mean_score_ci95` where a point has one, or the range of its `seed_scores` (a mean over training
    seeds, whose few values make a normal CI misleading)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3.5))
    for name, results in curves.items():
        ax.errorbar(
            [x_of(r) for r in results],
            [r["mean_score"] for r in results],
            yerr=np.array([error_bar(r) for r in results]).T,
            marker="o",
            capsize=3,
            label=name,
        )
    ax.set_xlabel(xlabel)
    ax.set_ylabel("mean score")
    ax.set_ylim(0, 1.02)
    ax.set_title(title, fontsize=8)
    ax.legend(fontsize=7)
    return save_figure(fig, path)


def save_figure(fig: Any, path: Path) -> Path:
    """A matplotlib figure laid out, written to `path` (its folder made) at 120 dpi, and closed."""
    import matplotlib.pyplot as plt

    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
