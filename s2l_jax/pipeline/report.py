"""The main job's report: tables of scores and paired gaps, stage times, report.json/md/png."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from s2l_jax.eval.metrics import format_mean_ci, paired_gaps
from s2l_jax.eval.plots import plot_noise_curve
from s2l_jax.io import write_json_atomic
from s2l_jax.io.machine import StageClock, machine_info


def _interval(result: dict[str, Any]) -> str:
    ci = result.get("success_rate_ci95")
    return f"[{ci[0]:.2f}, {ci[1]:.2f}]" if ci else ""


def format_table(report: dict[str, Any]) -> str:
    """Markdown table: policy × noise level → mean score ± CI and success rate [Wilson 95% CI]."""
    rows = [
        "| policy | noise | context | mean score (95% CI) | success [95% CI] | n |",
        "|---|---|---|---|---|---|",
    ]
    for name, results in report["eval"].items():
        for r in results:
            ctx = r.get("context_source", "-") if name.startswith("student") else "-"
            rows.append(
                f"| {name} | {r['noise']['kind']} {r['noise']['level']:g} | {ctx} | "
                f"{format_mean_ci(r['mean_score'], r['mean_score_ci95'])} | "
                f"{r['success_rate']:.2f} {_interval(r)} | {r['n_episodes']} |"
            )
    return "\n".join(rows)


def format_gaps(gaps: list[dict[str, Any]]) -> str:
    """Markdown table of `paired_gaps`; empty without any."""
    if not gaps:
        return ""
    rows = [
        "| policy − baseline | noise | context | paired gap (95% CI) | n |",
        "|---|---|---|---|---|",
    ]
    for g in gaps:
        rows.append(
            f"| {g['policy']} − {g.get('baseline', 'teacher')} | {g['noise']['kind']} {g['noise']['level']:g} | "
            f"{g['context_source']} | "
            f"{format_mean_ci(g['gap'], g['gap_ci95'], signed=True)} | {g['n']} |"
        )
    return "\n".join(rows)


def format_timing(report: dict[str, Any]) -> str:
    """One line of this invocation's stage times, their sum, the CPU seconds and the machine (stages
    found cached take ~0 s; empty for a report written before the times were recorded), and where the run
    folder saw earlier invocations, every invocation's sum (`stage_seconds`)."""
    wall, cpu, machine = report.get("seconds"), report.get("cpu_seconds"), report.get("machine")
    if not wall:
        return ""
    line = ", ".join(f"{k} {v:.0f} s" for k, v in wall.items())
    line = f"stages: {line}; {_minutes(sum(wall.values()))} in all"
    if cpu:
        line += f", {sum(cpu.values()):.0f} CPU s"
    if machine:
        line += f" ({machine['cpu']}, {machine['cores']} cores, {', '.join(sorted(set(machine['devices'])))})"
    runs = report.get("invocations", [])
    if len(runs) > 1:
        line += f"; {len(runs)} invocations, {_minutes(sum(report['stage_seconds'].values()))} in all"
    return line


def _minutes(seconds: float) -> str:
    return f"{int(seconds // 60)}:{int(seconds % 60):02d}"


def stage_history(previous: dict[str, Any], clock: StageClock, machine: dict[str, Any]) -> list[dict]:
    """The stage times of every invocation that wrote a run folder's report, this one (`clock`) last:
    `previous` is the report found on disk, whose entry for this invocation (an earlier write of it) is
    replaced, and whose bare `seconds` (a report from before the history was kept) become one entry."""
    runs = previous.get("invocations")
    if runs is None:
        legacy = {k: previous[k] for k in ("seconds", "cpu_seconds", "machine") if k in previous}
        runs = [{"started": None, **legacy}] if "seconds" in legacy else []
    now = {
        "started": clock.started,
        "seconds": dict(clock.wall),
        "cpu_seconds": dict(clock.cpu),
        "machine": machine,
    }
    return [r for r in runs if r["started"] != clock.started] + [now]


def previous_report(run: Path) -> dict[str, Any]:
    """The report.json an earlier invocation left in `run`; {} if there is none or it is unreadable (its
    stage history is then lost, the run folder's artifacts are not)."""
    try:
        return json.loads((run / "report.json").read_text())
    except (FileNotFoundError, json.JSONDecodeError):
        return {}


def write_report(
    report: dict[str, Any], clock: StageClock, run: Path, config, previous: dict[str, Any]
) -> None:
    """report.json, report.md and report.png (score vs env noise, teacher vs student) in `run`; the report
    also records each stage's wall (`seconds`) and CPU seconds (`cpu_seconds`, user + system of this
    process and its ended worker processes) and the machine (`machine`) of this invocation; and, as a
    re-run finds finished stages cached (~0 s), every invocation's (`invocations`, see `stage_history`;
    `previous` is the report found on disk when this invocation began) with their per-stage sums
    (`stage_seconds`), which is what the run folder's stages cost."""
    report["seconds"] = dict(clock.wall)
    report["cpu_seconds"] = dict(clock.cpu)
    report.setdefault("machine", machine_info())  # once per invocation, not once per write
    report["invocations"] = stage_history(previous, clock, report["machine"])
    totals: dict[str, float] = {}
    for r in report["invocations"]:
        for stage, t in r["seconds"].items():
            totals[stage] = totals.get(stage, 0.0) + t
    report["stage_seconds"] = totals
    report["paired"] = paired_gaps(report)
    tables = (
        format_table(report),
        format_gaps(report["paired"]),
        format_deviations(report.get("deviations", []), report.get("overrides", {})),
    )
    report["table"] = "\n\n".join(t for t in tables if t)
    write_json_atomic(run / "report.json", report)
    (run / "report.md").write_text(report["table"] + "\n\n" + format_timing(report) + "\n")
    curves = {
        name: [r for r in results if r.get("context_source", "commanded") == "commanded"]
        for name, results in report["eval"].items()
        if name in ("teacher", "teacher_closed", "student")
    }
    plot_noise_curve(
        curves,
        run / "report.png",
        title=f"{config.task} S2L: teacher vs student ({config.eval.noise_kind} noise)",
    )


def format_deviations(deviations: list[dict[str, Any]], overrides: dict[str, str] | None = None) -> str:
    """Markdown table of a config's departures from the paper, then the command line's overrides (which
    may add departures of their own); empty without either."""
    rows = []
    if deviations:
        rows = ["| deviation | paper | here | kind | why |", "|---|---|---|---|---|"]
        rows += [
            f"| {d['field']} | {d['paper']} | {d['here']} | {d['kind']} | {d['reason']} |" for d in deviations
        ]
    if overrides:
        rows += ["", "Set on the command line: " + ", ".join(f"`{k}={v}`" for k, v in overrides.items())]
    return "\n".join(rows).strip()
