"""The paper's figures as commands: pipeline runs per teacher seed, student sweeps, one row per cell.

A figure config is a pipeline config plus `figure` (experiments/configs/figures.py): teacher training
seeds (one run folder each), student seeds, an optional swept student or collection field, and extra env
noises every policy is also evaluated in. Every stage is the pipeline's or the sweep's, cached in the
figure's folder, so a figure builds over several calls. Where they can, the sweep's students train with
the pipeline's student as one vmapped step (`pipeline_companions`). `figure.json` holds one row per (setting, policy,
noise, context source): the mean score over all training seeds' episodes with its 95% CI, the success rate
with its Wilson interval, and, for students, the paired differences to the open- and closed-loop teacher.
"""

from __future__ import annotations

import copy
import json
import subprocess
from collections import defaultdict
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import ml_collections
import numpy as np

from s2l_jax.eval.metrics import mean_ci, wilson_ci
from s2l_jax.eval.plots import plot_score_curves, save_figure
from s2l_jax.io import write_json_atomic
from s2l_jax.pipeline.checkpoint_eval import eval_setup
from s2l_jax.pipeline.figure_curves import is_curve_figure, plot_curves
from s2l_jax.pipeline.main_job import run_pipeline
from s2l_jax.pipeline.stages import _eval_stage
from s2l_jax.pipeline.sweep import _slug, run_student_sweep, sweep_training_jobs
from s2l_jax.pipeline.sweep_fields import collection_field, field_parent
from s2l_jax.policies.decision import DecisionRule, Sampler

TEACHERS = ("teacher", "teacher_closed")


def _commit() -> str:
    try:
        out = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=True
        )
        return out.stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def _run_config(config: ml_collections.ConfigDict, teacher_seed: int) -> ml_collections.ConfigDict:
    """The pipeline config of one teacher seed, in its own folder under the figure's."""
    run = copy.deepcopy(config)
    with run.unlocked():
        del run["figure"]
        run.run_dir = str(Path(config.run_dir) / f"teacher_seed{teacher_seed}")
        run.teacher.train.seed = teacher_seed
        run.eval.extra_noise = tuple(tuple(kl) for kl in config.figure.extra_noise)
    return run


def _extra_noise_evals(run: ml_collections.ConfigDict, ckpts: dict[str, tuple[Path, int, Any]], log) -> list:
    """Every policy of `ckpts` ({name: (checkpoint, n_action_steps, rule-and-sampler)}) evaluated in the
    figure's extra env noises; returns (name, eval) pairs."""
    out = []
    setup = eval_setup(run, run.eval)
    for kind, level in run_extra_noise(run):
        ev = ml_collections.ConfigDict(run.eval.to_dict())
        ev.noise_kind = kind
        for name, (ckpt, n_action, (rule, sampler)) in ckpts.items():
            folder = Path(run.run_dir) / "eval"
            res = _eval_stage(
                name, ckpt, ev, setup, folder, log, rule, sampler, levels=(level,), n_action_steps=n_action
            )
            out += [(name, r) for r in res]
    return out


def run_extra_noise(run: ml_collections.ConfigDict) -> tuple[tuple[str, float], ...]:
    return tuple((str(k), float(v)) for k, v in run.eval.get("extra_noise", ()))


def _student_rule(student: ml_collections.ConfigDict) -> tuple[DecisionRule, Sampler]:
    return DecisionRule.from_config(student.eval.rule), Sampler.from_config(student.eval.sampler)


def run_figure(
    config: ml_collections.ConfigDict, log=print, overrides: dict[str, Any] | None = None
) -> dict[str, Any]:
    """Builds the figure of `config.figure` from runs in `config.run_dir`; writes
    `figures/<name>/figure.json` and `figure.png` there; a scaling figure (fig2a) is `scaling`'s, a
    merged one (fig4 across tasks) `merged_figure`'s.
    `overrides` (the command line's `--config.*` values) go into each pipeline's report."""
    fig = config.figure
    if fig.get("kind", "") == "scaling":
        from s2l_jax.pipeline.scaling import run_scaling_figure  # (it builds on this module)

        return run_scaling_figure(config, log)
    if fig.get("kind", "") == "merged":
        from s2l_jax.pipeline.merged_figure import run_merged_figure  # (it builds on this module)

        return run_merged_figure(config, log)
    cells: list[dict[str, Any]] = []  # one per (setting, policy, eval), before pooling over seeds
    devices: set[str] = set()
    curves: dict[str, list[dict[str, float]]] = {}  # the validation points of the figure's trainings
    for t_seed in fig.teacher_seeds:
        run = _run_config(config, int(t_seed))
        # every policy also in the figure's extra noises (eval.extra_noise); the figure's other students
        # train with the pipeline's
        report = run_pipeline(run, log, companions=pipeline_companions(run, fig, log), overrides=overrides)
        base = {"teacher_seed": int(t_seed)}
        cells += report_cells(report, int(t_seed)) + _sweep_cells(run, fig, base, report, log)
        devices |= work_devices(report, Path(run.run_dir))
        curves |= validation_curves(
            Path(config.run_dir), f"teacher_seed{int(t_seed)}", figure_trainings(run, fig)
        )
    rows = figure_rows(cells)
    out = {
        "name": fig.name,
        "reading": fig.reading,
        "verdicts": verdicts(rows),
        "rows": rows,
        "commit": _commit(),
        "device": ", ".join(sorted(devices)) or jax.devices()[0].device_kind,
        "teacher_seeds": list(fig.teacher_seeds),
        "student_seeds": list(fig.student_seeds),
        "validation": curves,
    }
    if fig.sweep_field:  # the pipeline's own student stands for the run's own value of the field
        out["sweep"] = {"field": fig.sweep_field, "own_value": own_value(run, fig.sweep_field)}
    folder = Path(config.run_dir) / "figures" / fig.name
    write_json_atomic(folder / "figure.json", out)
    plot_figure(out, folder / "figure.png")
    if curves:
        plot_score_curves(
            curves, folder / "validation.png", f"{fig.name}: validation score of each training", "epoch",
            lambda r: r["epoch"],
        )  # fmt: skip
    log(f"wrote {folder / 'figure.json'} and {folder / 'figure.png'} ({len(rows)} rows)")
    return out


def report_cells(report: dict[str, Any], teacher_seed: int) -> list[dict[str, Any]]:
    """A pipeline report's evaluations of its teacher (open and closed loop) and its student (seed 0) as
    figure cells."""
    return [
        {"setting": {}, "policy": name, "eval": r, "teacher_seed": teacher_seed, "student_seed": 0}
        for name in (*TEACHERS, "student")
        for r in report.get("eval", {}).get(name, [])
    ]


def figure_trainings(run: ml_collections.ConfigDict, fig) -> tuple[str, ...]:
    """The folders (relative to the teacher seed's folder, `run.run_dir`) that hold the figure's trainings:
    the teacher, the pipeline's student and the figure's sweep, not other sweeps run in the same folder."""
    cfg, _ = sweep_config(run, fig)
    return ("teacher", "student") + ((f"sweep_{_slug(cfg.sweep.field)}",) if cfg is not None else ())


def validation_curves(
    root: Path, under: str, only: tuple[str, ...] | None = None
) -> dict[str, list[dict[str, float]]]:
    """The validation points of every training below `root / under` (teacher, students, the sweeps'), or
    of those below its subfolders `only`: {its folder relative to `root`: [{step, epoch, mean_score}]},
    epochs from its `train_summary.json`."""
    out = {}
    folders = [root / under] if only is None else [root / under / o for o in only]
    for metrics in sorted(m for f in folders for m in f.glob("**/metrics.jsonl")):
        summary = metrics.parent / "train_summary.json"
        per_step = 0.0
        if summary.exists():
            s = json.loads(summary.read_text())
            per_step = s["epochs"] / s["num_steps"] if s.get("num_steps") else 0.0
        records = [json.loads(line) for line in metrics.read_text().splitlines() if line.strip()]
        points = [
            {"step": r["step"], "epoch": r["step"] * per_step, "mean_score": r["val_score"]}
            for r in records
            if "val_score" in r
        ]
        if points:
            out[metrics.parent.relative_to(root).as_posix()] = points
    return out


def work_devices(report: dict[str, Any], run_dir: Path) -> set[str]:
    """The devices that computed a run folder's results, not the one that assembles the figure from its
    cache: per pipeline stage, the machine of the invocation that spent the longest on it, and the
    device of every training (`train_summary.json`) under `run_dir`, the sweep's students included."""
    out: set[str] = set()
    runs = report.get("invocations", [])
    for stage in {s for r in runs for s in r.get("seconds", {})}:
        main = max(runs, key=lambda r: r.get("seconds", {}).get(stage, 0.0))
        out.update(main.get("machine", {}).get("devices", []))
    for summary in run_dir.glob("**/train_summary.json"):
        if device := json.loads(summary.read_text()).get("device"):
            out.add(device)
    return out


_NOT_REUSED = object()


def sweep_config(run: ml_collections.ConfigDict, fig) -> tuple[ml_collections.ConfigDict | None, Any]:
    """(the sweep config of the figure's students beyond the pipeline's, or None when there are none;
    the grid value the pipeline's student stands for, or `_NOT_REUSED`). The figure sweeps a field over
    a grid, or more training seeds of the run's own student. A grid value that is the run's own setting,
    trained with the run's own seed only, is the pipeline's student: it is not trained again."""
    field, grid = fig.sweep_field, tuple(fig.sweep_grid)
    seeds = tuple(int(s) for s in fig.student_seeds)
    reused: Any = _NOT_REUSED
    if not field:  # the run's own seed is the pipeline's student
        field, grid, seeds = "train.seed", tuple(s for s in seeds if s != run.student.train.seed), ()
    elif (own := own_value(run, field)) in grid and set(seeds) <= {int(run.student.train.seed)}:
        reused, grid = own, tuple(v for v in grid if v != own)
    if not grid:
        return None, reused
    cfg = copy.deepcopy(run)
    with cfg.unlocked():
        cfg.sweep = ml_collections.ConfigDict({"field": field, "grid": grid, "num_steps": 0, "seeds": seeds})
    return cfg, reused


def pipeline_companions(run: ml_collections.ConfigDict, fig, log) -> Callable[[], list[tuple]] | None:
    """The figure's further students as `run_pipeline`'s companions: they train with the run's student
    as one vmapped step, and the sweep finds them cached. A collection sweep's rollouts are collected
    when the pipeline asks for them, right after its own collection, so the teacher's work ends before
    any student trains (a session can stop there and carry the rollouts to the next)."""
    cfg, _ = sweep_config(run, fig)
    if cfg is None:
        return None
    return lambda: sweep_training_jobs(cfg, log)


def _sweep_cells(
    run: ml_collections.ConfigDict, fig, base: dict[str, int], report: dict[str, Any], log
) -> list[dict[str, Any]]:
    """The cells of the figure's students beyond the pipeline's (`sweep_config`), evaluated as the
    pipeline's student is; a grid value the pipeline's student stands for takes its evaluations."""
    sweep_cfg, reused = sweep_config(run, fig)
    cells = []
    if reused is not _NOT_REUSED:
        for e in report["eval"].get("student", []):
            cells.append(
                {
                    "setting": {fig.sweep_field: reused},
                    "policy": "student",
                    "eval": e,
                    **base,
                    "student_seed": 0,
                }
            )
    if sweep_cfg is None:
        return cells
    field = sweep_cfg.sweep.field
    results = run_student_sweep(sweep_cfg, log)
    for value, entry in results["runs"].items():
        per_seed = entry.get("seeds") or {str(entry["seed"]): entry}
        setting = {} if field == "train.seed" else {field: entry_value(results, value)}
        for s, r in per_seed.items():
            seed = int(value) if field == "train.seed" else int(s)
            for e in r["eval"]:
                cells.append(
                    {"setting": setting, "policy": "student", "eval": e, **base, "student_seed": seed}
                )
        cells += _sweep_extra(run, fig, field, value, per_seed, setting, base, log)
    return cells


def own_value(run: ml_collections.ConfigDict, field: str) -> Any:
    """The run's own setting of a sweep field (its student's, or its collection's for `collect.*`); None
    for a "+"-joined field."""
    if "+" in field:
        return None
    inner = collection_field(field)
    node, leaf = field_parent(run.collect if inner else run.student, inner or field)
    value = node[leaf]
    return tuple(value) if isinstance(value, (list, tuple)) else value


def entry_value(results: dict[str, Any], key: str) -> Any:
    """The swept value whose string is `key`, as the grid gave it."""
    return next(v for v in results["values"] if str(v) == key)


def _sweep_extra(run, fig, field, value, per_seed, setting, base, log) -> list[dict[str, Any]]:
    """The sweep's students in the figure's extra env noises."""
    if not fig.extra_noise:
        return []
    folder = Path(run.run_dir) / f"sweep_{_slug(field)}" / _slug(value)
    cells = []
    for s in per_seed:
        wd = folder if int(s) == run.student.train.seed or field == "train.seed" else folder / f"seed{s}"
        ckpt = wd / "student" / "ckpt"
        sub = copy.deepcopy(run)
        with sub.unlocked():
            sub.run_dir = str(wd)
        for name, r in _extra_noise_evals(sub, {"student": (ckpt, 0, _student_rule(run.student))}, log):
            seed = int(value) if field == "train.seed" else int(s)
            cells.append({"setting": setting, "policy": name, "eval": r, **base, "student_seed": seed})
    return cells


def _key(cell: dict[str, Any]) -> tuple:
    e = cell["eval"]
    ctx = e.get("context_source", "commanded") if cell["policy"] == "student" else "-"
    return (
        tuple(sorted(cell["setting"].items())),
        cell["policy"],
        e["noise"]["kind"],
        float(e["noise"]["level"]),
        ctx,
    )


def figure_rows(cells: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per (setting, policy, noise, context source), pooling the episodes of every training seed,
    plus each student row's paired differences to the open- and closed-loop teacher of its teacher seed
    (by test seed, averaged over student seeds first)."""
    groups: dict[tuple, list[dict[str, Any]]] = defaultdict(list)
    for c in cells:
        groups[_key(c)].append(c)
    rows = []
    for key, members in groups.items():
        setting, policy, kind, level, ctx = key
        scores = np.concatenate([m["eval"]["scores"] for m in members])
        successes = np.concatenate([m["eval"]["successes"] for m in members]).astype(bool)
        mean, half = mean_ci(scores)
        lo, hi = wilson_ci(int(successes.sum()), len(successes))
        row = {
            "setting": dict(setting),
            "policy": policy,
            "noise": {"kind": kind, "level": level},
            "context_source": ctx,
            "mean": mean,
            "ci95": half,
            "success": float(successes.mean()),
            "success_ci95": [lo, hi],
            "n_episodes": len(scores),
            "seeds": sorted({(m["teacher_seed"], m["student_seed"]) for m in members}),
        }
        if policy == "student":
            for base in TEACHERS:
                gap = _paired(members, groups.get(((), base, kind, level, "-"), []))
                if gap is not None:
                    row[f"minus_{base}"] = gap
        rows.append(row)
    return sorted(
        rows, key=lambda r: (str(r["setting"]), r["policy"], r["noise"]["kind"], r["noise"]["level"])
    )


def _paired(students: list[dict[str, Any]], teachers: list[dict[str, Any]]) -> dict[str, float] | None:
    """Mean over test seeds of (student − teacher) with its 95% CI, each teacher seed's students against
    that teacher; None without a shared test seed."""
    teacher = {
        (t["teacher_seed"], s): v for t in teachers for s, v in zip(t["eval"]["seeds"], t["eval"]["scores"])
    }
    per_episode: dict[tuple, list[float]] = defaultdict(list)
    for m in students:
        for s, v in zip(m["eval"]["seeds"], m["eval"]["scores"]):
            if (m["teacher_seed"], s) in teacher:
                per_episode[(m["teacher_seed"], s)].append(v - teacher[(m["teacher_seed"], s)])
    if not per_episode:
        return None
    diffs = np.array([np.mean(v) for v in per_episode.values()])
    mean, half = mean_ci(diffs)
    return {"mean": mean, "ci95": half, "n": len(diffs)}


def _gap_row(rows: list[dict[str, Any]], kind: str, level: float) -> dict[str, Any] | None:
    return next(
        (r for r in rows if r["policy"] == "student" and not r["setting"] and r["context_source"] == "commanded"
         and r["noise"]["kind"] == kind and r["noise"]["level"] == level and "minus_teacher" in r),
        None,
    )  # fmt: skip


def verdicts(rows: list[dict[str, Any]], noise_kind: str = "bid") -> dict[str, dict[str, Any]]:
    """The paper's two claims read from a figure's rows as pre-registered (experiments/configs/figures.py):
    static match when the paired student − teacher(open) CI includes 0 and its lower end is ≥ −0.03;
    stochastic win when student − teacher(open) > 0 (CI above 0) under `noise_kind` 1, "reproduced" only
    if it also beats the closed-loop teacher, else "reproduced only against the open-loop teacher"."""
    out: dict[str, dict[str, Any]] = {}
    static = _gap_row(rows, "none", 0.0)
    if static is not None:
        g = static["minus_teacher"]
        lo, hi = g["mean"] - g["ci95"], g["mean"] + g["ci95"]
        ok = lo <= 0.0 <= hi and lo >= -0.03
        out["static_match"] = {"verdict": "reproduced" if ok else "not reproduced", "minus_teacher": g}
    noisy = _gap_row(rows, noise_kind, 1.0)
    if noisy is not None:
        g, c = noisy["minus_teacher"], noisy.get("minus_teacher_closed")
        open_win = g["mean"] - g["ci95"] > 0
        closed_win = c is not None and c["mean"] - c["ci95"] > 0
        verdict = "not reproduced"
        if open_win:
            verdict = "reproduced" if closed_win else "reproduced only against the open-loop teacher"
        out["stochastic_win"] = {"verdict": verdict, "minus_teacher": g, "minus_teacher_closed": c}
    return out


def plot_figure(fig: dict[str, Any], path: Path) -> Path:
    """Mean score (± 95% CI) per cell. A sweep or noise-sweep figure as curves against the swept value
    (`figure_curves`); otherwise one group of bars per setting and noise, one bar per policy."""
    seeds = f"{len(fig['teacher_seeds'])} teacher × {len(fig['student_seeds'])} student seeds"
    title = f"{fig['name']}: {seeds}\n{fig['device']}, {fig['commit']}"
    if is_curve_figure(fig):
        return plot_curves(fig, path, title)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    shown = [r for r in fig["rows"] if r["context_source"] in ("-", "commanded")]
    n_groups = len({(str(r["setting"]), r["noise"]["kind"], r["noise"]["level"]) for r in shown})
    f, ax = plt.subplots(figsize=(max(5, 0.9 * n_groups + 2), 3.5))
    plot_rows(ax, fig["rows"])
    ax.set_title(title, fontsize=8)
    return save_figure(f, path)


def plot_rows(ax, rows: list[dict[str, Any]]) -> None:
    """Figure rows as bars on `ax`: one group per setting and noise (the static env first), one bar (±
    95% CI) per policy; commanded-context students only."""
    rows = [r for r in rows if r["context_source"] in ("-", "commanded")]
    groups = sorted(  # per setting: the static env first, then each noise kind by level
        {(str(r["setting"]), r["noise"]["kind"], r["noise"]["level"]) for r in rows},
        key=lambda g: (g[0], g[1] != "none", g[1], g[2]),
    )
    policies = sorted({r["policy"] for r in rows})
    width = 0.8 / max(len(policies), 1)
    at = {(r["policy"], str(r["setting"]), r["noise"]["kind"], r["noise"]["level"]): r for r in rows}
    for j, p in enumerate(policies):
        cells = [(i, at[(p, *g)]) for i, g in enumerate(groups) if (p, *g) in at]
        xs = [i + j * width for i, _ in cells]
        es = [0.0 if np.isnan(r["ci95"]) else r["ci95"] for _, r in cells]
        ax.bar(xs, [r["mean"] for _, r in cells], width, yerr=es, capsize=2, label=p)
    labels = [f"{s if s != '{}' else ''} {k} {lv:g}".strip() for s, k, lv in groups]
    ax.set_xticks(
        [i + 0.4 - width / 2 for i in range(len(groups))], labels, rotation=30, ha="right", fontsize=7
    )
    ax.set_ylabel("mean score")
    ax.set_ylim(0, 1.02)
    ax.legend(fontsize=7)
