"""Variants of a student compared over training seeds on the teacher's episodes: the rows and the dot plot
of the results folders' validation summaries (e.g. results/cpu_2core_student_val_s36/summary.py)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from s2l_jax.distill.sweep import seed_means
from s2l_jax.eval.metrics import paired_gaps
from s2l_jax.eval.run import error_bar


def sweep_evals(
    sweep_json: Path, value: str, seeds: tuple[str, ...] = ("0", "1", "2")
) -> list[dict[str, Any]]:
    """The first evaluation (the static env's, commanded context) of each training seed's student of one
    swept value, from a sweep's JSON (`run_student_sweep` with ``sweep.seeds``)."""
    run = json.loads(Path(sweep_json).read_text())["runs"][value]
    missing = [s for s in seeds if s not in run["seeds"]]
    if missing:
        raise KeyError(f"{sweep_json}: value {value} has no student of seed(s) {missing}")
    return [run["seeds"][s]["eval"][0] for s in seeds]


def eval_command_results(folders: list[Path]) -> list[dict[str, Any]]:
    """The first result of each folder's ``eval.json`` (written by ``python -m experiments eval --out``)."""
    return [json.loads((Path(f) / "eval.json").read_text())["results"][0] for f in folders]


def variant_rows(teacher: dict[str, Any], variants: dict[str, list[dict[str, Any]]]) -> list[dict[str, Any]]:
    """One row per variant: each training seed's mean score, their mean, each seed's paired gap to the
    teacher and the mean gap. `variants` maps a name to one evaluation result per seed (static env,
    the ``results`` of `evaluate_policy`), each on exactly the teacher's episode seeds."""
    rows = []
    for name, evals in variants.items():
        if not evals:
            raise ValueError(f"variant {name!r} has no evaluations")
        for e in evals:
            if list(e["seeds"]) != list(teacher["seeds"]):
                raise ValueError(f"variant {name!r} was evaluated on other episode seeds than the teacher")
        # one {"eval", "paired"} record per seed, averaged as a sweep averages its seeds
        per_seed = [
            {"eval": [e], "paired": paired_gaps({"eval": {"teacher": [teacher], "student": [e]}})}
            for e in evals
        ]
        (mean,) = seed_means(per_seed)
        rows.append(
            {
                "variant": name,
                "seed_scores": mean["seed_scores"],
                "mean_score": mean["mean_score"],
                "seed_gaps": mean["seed_gaps"],
                "mean_gap": mean["gap"],
            }
        )
    return rows


def plot_variant_rows(rows: list[dict[str, Any]], teacher: dict[str, Any], path: Path, xlabel: str) -> Path:
    """A dot per variant at its seeds' mean score, bars over the seed range, with the teacher's score and
    the teacher − 0.05 line; written to `path` (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 0.3 * len(rows) + 2.0))
    y = np.arange(len(rows))[::-1]
    ax.errorbar(
        [r["mean_score"] for r in rows],
        y,
        xerr=np.array([error_bar(r) for r in rows]).T,
        fmt="o",
        capsize=3,
        label=f"student, mean of {len(rows[0]['seed_scores'])} seeds (bars: range)",
    )
    ax.axvline(teacher["mean_score"], color="k", ls="--", lw=1, label=f"teacher {teacher['mean_score']:.3f}")
    ax.axvline(teacher["mean_score"] - 0.05, color="grey", ls=":", lw=1, label="teacher − 0.05")
    ax.set_yticks(y, [r["variant"] for r in rows], fontsize=7)
    ax.set_xlabel(xlabel)
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.18), ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def format_rows(rows: list[dict[str, Any]]) -> str:
    """One line per variant: mean (seed range) and mean paired gap."""
    return "\n".join(
        f"{r['mean_score']:.3f} ({min(r['seed_scores']):.3f}-{max(r['seed_scores']):.3f}) "
        f"{r['mean_gap']:+.3f}  {r['variant']}"
        for r in rows
    )


def write_summary(folder: Path, teacher: dict[str, Any], variants: dict[str, list[dict[str, Any]]]) -> str:
    """`variant_rows` of `variants` with the teacher's score, written to ``folder/summary.json``, and their
    plot to ``folder/summary.png``; returns `format_rows` of them."""
    rows = variant_rows(teacher, variants)
    seeds = f"{teacher['seeds'][0]}..{teacher['seeds'][-1]}"
    out = {
        "seeds": seeds,
        "teacher": {"mean_score": teacher["mean_score"], "mean_score_ci95": teacher["mean_score_ci95"]},
        "variants": rows,
    }
    (Path(folder) / "summary.json").write_text(json.dumps(out, indent=1) + "\n")
    plot_variant_rows(
        rows, teacher, Path(folder) / "summary.png", f"mean score, validation seeds {seeds}, static"
    )
    return format_rows(rows)
