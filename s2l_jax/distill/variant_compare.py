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


def decided_evals(folder: Path, kind: str, seeds: tuple[str, ...] = ("0", "1", "2")) -> list[dict[str, Any]]:
    """`eval_command_results` of ``folder/decide/<kind>/seed<s>`` for each seed: the students of one
    variant's decision rule, evaluated by ``python -m experiments eval --out`` into that layout."""
    return eval_command_results([Path(folder) / "decide" / kind / f"seed{s}" for s in seeds])


def pipeline_seed_evals(
    report_json: Path, seed_sweep_json: Path
) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """The teacher's and the students' first evaluations (static env, commanded context) of one pipeline
    run: its report's teacher, its report's student (training seed 0), then the students of its seed
    sweep (``pusht_sweep.py:seed``) in the order of the sweep's values."""
    report = json.loads(Path(report_json).read_text())
    sweep = json.loads(Path(seed_sweep_json).read_text())
    if sweep.get("field") != "train.seed":
        raise ValueError(f"{seed_sweep_json} sweeps {sweep.get('field')!r}, not the student's train.seed")
    if "0" in sweep["runs"]:
        raise ValueError(f"{seed_sweep_json} has a seed-0 student, which is the pipeline's own")
    students = [report["eval"]["student"][0]] + [sweep["runs"][v]["eval"][0] for v in sweep["runs"]]
    return report["eval"]["teacher"][0], students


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


def _student_bars(rows: list[dict[str, Any]]) -> tuple[list[float], np.ndarray, str]:
    """The rows' seed-mean scores, their seed-range bars (2, n) and the legend label, for an errorbar."""
    bars = np.array([error_bar(r) for r in rows]).T
    counts = sorted({len(r["seed_scores"]) for r in rows})
    seeds = f"{counts[0]} seeds" if len(counts) == 1 else f"its {counts[0]}-{counts[-1]} seeds"
    return ([r["mean_score"] for r in rows], bars, f"student, mean of {seeds} (bars: range)")


def plot_variant_rows(rows: list[dict[str, Any]], teacher: dict[str, Any], path: Path, xlabel: str) -> Path:
    """A dot per variant at its seeds' mean score, bars over the seed range, with the teacher's score and
    the teacher − 0.05 line; written to `path` (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 0.3 * len(rows) + 2.0))
    y = np.arange(len(rows))[::-1]
    means, bars, label = _student_bars(rows)
    ax.errorbar(means, y, xerr=bars, fmt="o", capsize=3, label=label)
    ax.axvline(teacher["mean_score"], color="k", ls="--", lw=1, label=f"teacher {teacher['mean_score']:.3f}")
    ax.axvline(teacher["mean_score"] - 0.05, color="grey", ls=":", lw=1, label="teacher − 0.05")
    ax.set_yticks(y, [r["variant"] for r in rows], fontsize=7)
    ax.set_xlabel(xlabel)
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.18), ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=120, bbox_inches="tight")  # long variant names would push the legend out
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


def paired_rows(runs: dict[float, tuple[dict[str, Any], list[dict[str, Any]]]]) -> list[dict[str, Any]]:
    """`variant_rows` for variants that each have their own teacher (e.g. teachers trained for other step
    counts): `runs` maps a numeric value to (teacher evaluation, one student evaluation per training
    seed); each row also holds the value and its teacher's score and CI, in the order of the values."""
    rows = []
    for value in sorted(runs):
        teacher, students = runs[value]
        (row,) = variant_rows(teacher, {f"{value:g}": students})
        row.update(
            value=value, teacher_score=teacher["mean_score"], teacher_ci95=teacher.get("mean_score_ci95", 0.0)
        )
        rows.append(row)
    return rows


def plot_paired_rows(rows: list[dict[str, Any]], path: Path, xlabel: str, title: str) -> Path:
    """Teacher score (95% CI) and the students' seed-mean score (bars: seed range) against each row's
    value, with the teacher − 0.05 line; written to `path` (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    x = np.array([r["value"] for r in rows])
    teacher = np.array([r["teacher_score"] for r in rows])
    fig, ax = plt.subplots(figsize=(5.5, 3.8))
    ax.errorbar(x, teacher, yerr=[r["teacher_ci95"] for r in rows], fmt="s-", capsize=3, label="teacher")
    ax.plot(x, teacher - 0.05, ":", color="grey", lw=1, label="teacher − 0.05")
    means, bars, label = _student_bars(rows)
    ax.errorbar(x, means, yerr=bars, fmt="o-", capsize=3, label=label)
    for r in rows:
        ax.annotate(f"{r['mean_gap']:+.3f}", (r["value"], r["mean_score"]), textcoords="offset points",
                    xytext=(6, -12), fontsize=7)  # fmt: skip
    ax.set_xticks(x)
    ax.set_xlabel(xlabel)
    ax.set_ylabel("mean score")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def write_paired_summary(
    folder: Path, runs: dict[float, tuple[dict[str, Any], list[dict[str, Any]]]], xlabel: str, title: str
) -> str:
    """`paired_rows` of `runs` written to ``folder/summary.json`` and plotted to ``folder/summary.png``;
    returns one line per row: the value, the teacher's score, the students' mean (seed range) and mean
    paired gap."""
    rows = paired_rows(runs)
    (Path(folder) / "summary.json").write_text(json.dumps({"xlabel": xlabel, "rows": rows}, indent=1) + "\n")
    plot_paired_rows(rows, Path(folder) / "summary.png", xlabel, title)
    return "\n".join(
        f"{r['value']:g}: teacher {r['teacher_score']:.3f}, student {r['mean_score']:.3f} "
        f"({min(r['seed_scores']):.3f}-{max(r['seed_scores']):.3f}), mean gap {r['mean_gap']:+.3f}"
        for r in rows
    )
