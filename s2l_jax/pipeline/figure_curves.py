"""A figure's rows as curves: the student's score against the swept value (fig3a's σ, fig3b's d) or the
env's noise level (fig2b), with the teachers beside it. `curve_series` picks the numbers (pure, tested);
`plot_curves` draws them.

In a sweep figure the teachers are one policy whatever the swept student setting, so they are horizontal
lines (open loop dotted, closed loop dash-dotted), in the colour of the env they were evaluated in. The
pipeline's own student (setting `{}`) stands at the run's own value of the swept field.
"""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path
from typing import Any

from s2l_jax.eval.plots import save_figure

Point = tuple[float, float, float]  # (x, mean score, 95% CI half-width)


def _env_label(row: dict[str, Any]) -> str:
    kind, level = row["noise"]["kind"], row["noise"]["level"]
    env = "static" if kind == "none" else f"{kind} {level:g}"
    return env if row["context_source"] in ("-", "commanded") else f"{env}, {row['context_source']} context"


def sweep_values(fig: dict[str, Any]) -> tuple[str, Any] | None:
    """(the swept field, the run's own value of it) of a sweep figure, else None."""
    sweep = fig.get("sweep") or {}
    return (sweep["field"], sweep.get("own_value")) if sweep.get("field") else None


def curve_series(fig: dict[str, Any]) -> tuple[str, dict[str, list[Point]], dict[str, Point]]:
    """(x-axis name, {curve label: points sorted by x}, {reference label: (nan, mean, ci)}).

    A sweep figure: one curve per env (and context source) of the student against the swept value, the
    teachers as references per env. Otherwise (fig2b): one curve per policy and noise kind against the
    noise level, with the static env as level 0 of every kind it was evaluated in; no references.
    """
    rows = fig["rows"]
    curves: dict[str, dict[float, Point]] = defaultdict(dict)  # {label: {x: point}}
    refs: dict[str, Point] = {}
    sweep = sweep_values(fig)
    if sweep is not None:
        field, own = sweep
        for r in rows:
            if r["policy"] == "student":
                x = r["setting"].get(field, own if not r["setting"] else None)
                if x is not None:  # the own value's reused and {} rows are one evaluation
                    curves[_env_label(r)][float(x)] = (float(x), r["mean"], r["ci95"])
            elif not r["setting"]:
                loop = "closed loop" if r["policy"].endswith("closed") else "open loop"
                refs[f"teacher ({loop}), {_env_label(r)}"] = (float("nan"), r["mean"], r["ci95"])
        xname = field
    else:
        kinds = sorted({r["noise"]["kind"] for r in rows} - {"none"})
        for r in rows:
            if r["setting"] or r["context_source"] not in ("-", "commanded"):
                continue
            level = float(r["noise"]["level"])
            for kind in kinds if r["noise"]["kind"] == "none" else [r["noise"]["kind"]]:
                curves[f"{r['policy']}, {kind}"][level] = (level, r["mean"], r["ci95"])
        # a policy never evaluated in some noise kind has no curve of it (its static point alone)
        curves = {k: v for k, v in curves.items() if any(x > 0 for x in v)}
        xname = "env noise level"
    return xname, {k: [v[x] for x in sorted(v)] for k, v in sorted(curves.items())}, refs


def is_curve_figure(fig: dict[str, Any]) -> bool:
    """A sweep figure, or one with more than two levels of some env noise, the static env counted (fig2b)."""
    if sweep_values(fig) is not None:
        return True
    levels = defaultdict(set)
    for r in fig["rows"]:
        levels[r["noise"]["kind"]].add(r["noise"]["level"])
    return any(len(v | {0.0}) > 2 for k, v in levels.items() if k != "none")  # the static env is level 0


def plot_curves(fig: dict[str, Any], path: Path, title: str) -> Path:
    """`curve_series` of `fig` drawn: curves with 95% CI bars, references as horizontal lines with bands."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    xname, curves, refs = curve_series(fig)
    f, ax = plt.subplots(figsize=(6, 3.8))
    colours: dict[str, Any] = {}
    for label, points in curves.items():
        xs, ys, es = zip(*points)
        style = "--" if label.endswith("context") else "-"
        line = ax.errorbar(xs, ys, yerr=es, marker="o", capsize=3, linestyle=style, label=f"student, {label}")
        colours[label] = line[0].get_color()
    for label, (_, mean, half) in refs.items():
        env = label.split("), ", 1)[1]
        colour = colours.get(env, "grey")
        ax.axhline(mean, color=colour, linestyle=":" if "open" in label else "-.", linewidth=1.2, label=label)
        ax.axhspan(mean - half, mean + half, color=colour, alpha=0.08)
    ax.set_xlabel(xname)
    ax.set_ylabel("mean score")
    lows = [m - e for pts in curves.values() for _, m, e in pts] + [m - e for _, m, e in refs.values()]
    ax.set_ylim(max(0.0, min(lows, default=0.0) - 0.1), 1.02)  # room below for the legend
    ax.set_title(title, fontsize=8)
    ax.legend(fontsize=6, loc="lower left", ncol=2)
    return save_figure(f, path)
