"""Fig. 4 across tasks: the Push-T figure's rows beside each RoboMimic pipeline's evaluations.

Each task's part is either a figure's `figure.json` (Push-T's `fig4_pusht`, pooled over its seeds) or a
pipeline run folder whose `report.json` holds the teacher's (open and closed loop) and the student's
evaluations (`lift|can|square_s2l.py`). A part's rows are pooled and paired as `figures.figure_rows`
does, read with the same pre-registered verdicts, and tagged with their task (`setting: {"task": ...}`).
Parts not run yet are listed as missing, so the figure can be built as its tasks come in.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import ml_collections

from s2l_jax.eval.plots import save_figure
from s2l_jax.io import write_json_atomic
from s2l_jax.pipeline.figures import (
    TEACHERS,
    _commit,
    figure_rows,
    plot_rows,
    report_cells,
    verdicts,
    work_devices,
)


def load_part(source: Path) -> dict[str, Any] | None:
    """A task's part from `source` (a figure.json file or a pipeline run folder): its rows,
    verdicts, seeds, device (and a figure's commit); None when it has not been run yet."""
    if source.suffix == ".json":
        if not source.exists():
            return None
        fig = json.loads(source.read_text())
        return {
            "source": str(source),
            "rows": fig["rows"],
            "verdicts": fig["verdicts"],
            "teacher_seeds": fig["teacher_seeds"],
            "student_seeds": fig["student_seeds"],
            "device": fig["device"],
            "commit": fig["commit"],
        }
    if not (source / "report.json").exists():
        return None
    report = json.loads((source / "report.json").read_text())
    rows = figure_rows(report_cells(report, 0))
    return {
        "source": str(source),
        "rows": rows,
        "verdicts": verdicts(rows),
        "teacher_seeds": [int(report["config"]["teacher"]["train"]["seed"])],
        "student_seeds": [int(report["config"]["student"]["train"]["seed"])],
        "device": ", ".join(sorted(work_devices(report, source))),
    }


def run_merged_figure(config: ml_collections.ConfigDict, log=print) -> dict[str, Any]:
    """Writes `<run_dir>/figures/<name>/figure.json` and `figure.png` from `config.figure.sources`
    ({task: figure.json path or run folder}, in the order of `config.figure.tasks`); its `verdicts` are
    "<task>: <claim>" for each task's claims."""
    fig = config.figure
    tasks: dict[str, dict[str, Any]] = {}
    missing: list[str] = []
    for task in fig.tasks:
        source = fig.sources[task]
        part = load_part(Path(source))
        if part is None:
            log(f"{task}: nothing at {source} yet (run its figure or pipeline there first)")
            missing.append(task)
            continue
        tasks[task] = part
    if not tasks:
        raise FileNotFoundError(f"none of the parts of {fig.name} exist: {dict(fig.sources)}")
    rows = [dict(r, setting={"task": t, **r["setting"]}) for t, p in tasks.items() for r in p["rows"]]
    out = {
        "name": fig.name,
        "reading": fig.reading,
        "verdicts": {f"{t}: {claim}": v for t, p in tasks.items() for claim, v in p["verdicts"].items()},
        "tasks": {t: {k: v for k, v in p.items() if k != "rows"} for t, p in tasks.items()},
        "missing": missing,
        "rows": rows,
        "commit": _commit(),
        "device": ", ".join(sorted({p["device"] for p in tasks.values()})),
    }
    folder = Path(config.run_dir) / "figures" / fig.name
    write_json_atomic(folder / "figure.json", out)
    plot_merged(out, folder / "figure.png")
    log(f"wrote {folder / 'figure.json'} and {folder / 'figure.png'} ({len(tasks)} tasks, {len(rows)} rows)")
    return out


def plot_merged(fig: dict[str, Any], path: Path) -> Path:
    """One panel per task: mean score (± 95% CI) per noise setting, one bar per policy."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tasks = list(fig["tasks"])
    f, axes = plt.subplots(1, len(tasks), figsize=(4.2 * len(tasks), 3.5), squeeze=False)
    for ax, task in zip(axes[0], tasks):
        rows = [dict(r, setting={}) for r in fig["rows"] if r["setting"].get("task") == task]
        plot_rows(ax, [r for r in rows if r["policy"] in (*TEACHERS, "student")])
        part = fig["tasks"][task]
        seeds = f"{len(part['teacher_seeds'])} teacher × {len(part['student_seeds'])} student seeds"
        where = ", ".join(x for x in (part["device"], part.get("commit", "")) if x)
        ax.set_title(f"{task}: {seeds}\n{where}", fontsize=8)
    f.suptitle(f"{fig['name']}: the score is Push-T's coverage, RoboMimic's success", fontsize=9)
    return save_figure(f, path)
