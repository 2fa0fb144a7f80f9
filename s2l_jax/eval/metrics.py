"""Episode metrics with 95% confidence intervals (normal for mean score, Wilson for success rate)."""

from __future__ import annotations

from typing import Any

import numpy as np

Z95 = 1.959963984540054


def mean_ci(x: np.ndarray) -> tuple[float, float]:
    """Mean and the half-width of its normal-approximation 95% CI."""
    x = np.asarray(x, np.float64)
    if x.size == 0:
        raise ValueError("mean_ci of an empty array")
    half = Z95 * x.std(ddof=1) / np.sqrt(x.size) if x.size > 1 else float("nan")
    return float(x.mean()), float(half)


def format_mean_ci(mean: float, half: float, signed: bool = False) -> str:
    """A mean with its 95% CI half-width, "0.643 ± 0.073" (a gap, with `signed`: "+0.012 ± 0.080"). A mean
    of one episode has no interval (`mean_ci` gives NaN) and says so instead of printing "± nan"."""
    m = f"{mean:+.3f}" if signed else f"{mean:.3f}"
    return f"{m} (one episode: no CI)" if np.isnan(half) else f"{m} ± {half:.3f}"


def paired_gap(a: dict[str, Any], b: dict[str, Any]) -> tuple[float, float, int] | None:
    """Mean of a's score minus b's over the episodes they share by seed, its 95% CI half-width and the
    number of shared seeds: the gap between two policies with the seed's difficulty taken out. None if
    they share no seed."""
    b_by_seed = dict(zip(b["seeds"], b["scores"], strict=True))
    diff = [s - b_by_seed[seed] for seed, s in zip(a["seeds"], a["scores"], strict=True) if seed in b_by_seed]
    return (*mean_ci(np.asarray(diff)), len(diff)) if diff else None


# the teacher evaluations a student is compared with: open loop (its own h executed actions per decision)
# and closed loop (one action per decision, the same sampler)
BASELINES = ("teacher", "teacher_closed")


def paired_gaps(report: dict[str, Any]) -> list[dict[str, Any]]:
    """Every other evaluation minus each teacher baseline's (`BASELINES`) at the same env noise, paired
    over their shared seeds (`paired_gap`): what "student within x of the teacher" is read from."""
    gaps = []
    for base in BASELINES:
        teacher = {(r["noise"]["kind"], r["noise"]["level"]): r for r in report["eval"].get(base, [])}
        for name, results in report["eval"].items():
            for r in results if name not in BASELINES else ():
                t = teacher.get((r["noise"]["kind"], r["noise"]["level"]))
                gap = paired_gap(r, t) if t is not None and "seeds" in r and "seeds" in t else None
                if gap is not None:
                    gaps.append(
                        {
                            "policy": name,
                            "baseline": base,
                            "noise": r["noise"],
                            "context_source": r.get("context_source", "-"),
                            "gap": gap[0],
                            "gap_ci95": gap[1],
                            "n": gap[2],
                        }
                    )
    return gaps


def wilson_ci(successes: int, n: int) -> tuple[float, float]:
    """Wilson score 95% interval (low, high) for a success rate."""
    if n == 0:
        raise ValueError("wilson_ci with n = 0")
    p = successes / n
    denom = 1 + Z95**2 / n
    centre = (p + Z95**2 / (2 * n)) / denom
    half = Z95 * np.sqrt(p * (1 - p) / n + Z95**2 / (4 * n * n)) / denom
    return float(centre - half), float(centre + half)


def summarize(
    score: np.ndarray, success: np.ndarray, length: np.ndarray, seeds: np.ndarray
) -> dict[str, Any]:
    """The numbers every evaluation reports, plus the per-episode values for later analysis."""
    mean, half = mean_ci(score)
    n = len(score)
    lo, hi = wilson_ci(int(np.sum(success)), n)
    return {
        "n_episodes": n,
        "mean_score": mean,
        "mean_score_ci95": half,
        "success_rate": float(np.mean(success)),
        "success_rate_ci95": [lo, hi],
        "mean_length": float(np.mean(length)),
        "seeds": [int(s) for s in seeds],
        "scores": [float(s) for s in score],
        "successes": [bool(s) for s in success],
        "lengths": [int(v) for v in length],
    }


def still_summary(still_steps: np.ndarray, lengths: np.ndarray) -> dict[str, Any]:
    """Per-episode hovering steps and their share of all episode steps (`policies.unroll.HoverRecorder`)."""
    still_steps = np.asarray(still_steps, np.int64)
    total = max(int(np.sum(lengths)), 1)
    return {"still_steps": still_steps.tolist(), "still_fraction": float(still_steps.sum() / total)}
