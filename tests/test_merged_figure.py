"""Fig. 4 across tasks (pipeline.merged_figure): a figure's rows and a pipeline report's evaluations, each
read with the pre-registered verdicts and tagged with its task; tasks not run yet are listed."""

import json

import numpy as np
import pytest

from experiments.configs import figures as figure_configs
from s2l_jax.pipeline.figures import figure_rows, verdicts
from s2l_jax.pipeline.merged_figure import run_merged_figure
from s2l_jax.pipeline.results_table import figure_summary

SEEDS = list(range(40))


def _eval(kind, level, successes):
    successes = [bool(s) for s in successes]
    return {
        "noise": {"kind": kind, "level": level},
        "context_source": "commanded" if kind else "-",
        "scores": [float(s) for s in successes],
        "successes": successes,
        "seeds": SEEDS,
    }


def _lift_report(folder):
    """A RoboMimic pipeline folder: success 0/1 per test seed; the student fails 4 static seeds the
    teacher solves, and solves 10 under bid 1 that the open-loop teacher fails."""
    ones, folder = np.ones(40, bool), folder / "lift"
    evals = {
        "teacher": [_eval("none", 0.0, ones), _eval("bid", 1.0, np.arange(40) >= 20)],
        "teacher_closed": [_eval("none", 0.0, ones), _eval("bid", 1.0, np.arange(40) >= 5)],
        "student": [_eval("none", 0.0, np.arange(40) >= 4), _eval("bid", 1.0, np.arange(40) >= 10)],
    }
    report = {
        "config": {"teacher": {"train": {"seed": 0}}, "student": {"train": {"seed": 0}}},
        "eval": evals,
        "invocations": [{"seconds": {"teacher": 5.0}, "machine": {"devices": ["NVIDIA H100 80GB HBM3"]}}],
    }
    folder.mkdir()
    (folder / "report.json").write_text(json.dumps(report))
    return folder


def _pusht_figure(path):
    cells = [
        {"setting": {}, "policy": p, "eval": _eval("none", 0.0, ok), "teacher_seed": 0, "student_seed": 0}
        for p, ok in (("teacher", np.arange(40) >= 2), ("student", np.arange(40) >= 2))
    ]
    rows = figure_rows(cells)
    fig = {"rows": rows, "verdicts": verdicts(rows), "teacher_seeds": [0], "student_seeds": [0]}
    path.write_text(json.dumps({**fig, "device": "NVIDIA H200", "commit": "abc1234"}))
    return path


def test_fig4_merges_each_tasks_part_with_its_own_verdicts(tmp_path):
    config = figure_configs.get_config("fig4")
    config.run_dir = str(tmp_path)
    config.figure.sources.pusht = str(_pusht_figure(tmp_path / "pusht.json"))
    config.figure.sources.lift = str(_lift_report(tmp_path))
    config.figure.sources.can = str(tmp_path / "not_run")
    config.figure.sources.square = str(tmp_path / "not_run" / "figure.json")
    logged = []
    out = run_merged_figure(config, log=logged.append)

    assert list(out["tasks"]) == ["pusht", "lift"] and out["missing"] == ["can", "square"]
    assert any(line.startswith("can: nothing at ") for line in logged)
    saved = json.loads((tmp_path / "figures" / "fig4" / "figure.json").read_text())
    assert saved == json.loads(json.dumps(out))
    assert (tmp_path / "figures" / "fig4" / "figure.png").stat().st_size > 0
    assert {r["setting"]["task"] for r in out["rows"]} == {"pusht", "lift"}

    lift = {(r["policy"], r["noise"]["kind"]): r for r in out["rows"] if r["setting"]["task"] == "lift"}
    assert lift[("student", "none")]["success"] == pytest.approx(36 / 40)
    assert lift[("student", "bid")]["minus_teacher"]["mean"] == pytest.approx(10 / 40)
    assert lift[("student", "bid")]["minus_teacher_closed"]["mean"] == pytest.approx(-5 / 40)
    assert lift[("student", "none")]["minus_teacher"]["mean"] == pytest.approx(-4 / 40)
    v = out["verdicts"]
    assert v["pusht: static_match"]["verdict"] == "reproduced"  # the same episodes: a gap of 0 ± 0
    assert v["lift: static_match"]["verdict"] == "not reproduced"  # −0.10, its CI below −0.03
    assert v["lift: stochastic_win"]["verdict"] == "reproduced only against the open-loop teacher"
    assert out["tasks"]["lift"]["device"] == "NVIDIA H100 80GB HBM3"
    assert out["tasks"]["pusht"]["commit"] == "abc1234"

    summary = figure_summary(out, "fig4")
    assert summary.startswith("pusht: static: student − teacher +0.000")
    assert "lift: static: student − teacher -0.100 ± " in summary
    assert "not yet run: can, square" in summary


def test_fig4_without_any_part_says_so(tmp_path):
    config = figure_configs.get_config("fig4")
    config.run_dir = str(tmp_path)
    for task in config.figure.tasks:
        config.figure.sources[task] = str(tmp_path / task)
    with pytest.raises(FileNotFoundError, match="none of the parts of fig4 exist"):
        run_merged_figure(config, log=lambda *_: None)
