"""The main job's report, with its stages replaced by fakes: which evaluations it runs and how, its
declared deviations, and the paired gaps against both teacher baselines (pipeline.main_job, .report)."""

import importlib
import json

import numpy as np
import pytest

import s2l_jax.pipeline.main_job as main_job
from experiments.configs import lift_s2l, pusht_s2l
from s2l_jax.eval.metrics import summarize
from s2l_jax.pipeline.report import format_deviations, format_gaps, format_table
from s2l_jax.pipeline.results_table import sweep_table
from s2l_jax.policies.decision import DecisionRule, Sampler

SEEDS = [100_000, 100_001]
# per-seed scores of each evaluation, at every noise level: student − teacher 0.1, 0.2 (mean 0.15);
# student − teacher_closed 0.2, 0.5 (mean 0.35)
SCORES = {
    "teacher": [0.5, 0.7],
    "teacher_closed": [0.4, 0.4],
    "student": [0.6, 0.9],
    "student_ddim3": [0.5, 0.5],
}


def _fake_eval_stage(calls):
    def stage(
        name, ckpt, ev, setup, out, log, rule=DecisionRule(), sampler=Sampler(), levels=None, n_action_steps=0
    ):
        calls.append({"name": name, "rule": rule, "sampler": sampler, "levels": levels, "n_action_steps": n_action_steps,
                      "num_episodes": setup.num_episodes})  # fmt: skip
        scores = np.array(SCORES[name])
        results = []
        for level in ev.noise_levels if levels is None else levels:
            r = summarize(scores, scores > 0.8, np.full(2, 300), np.array(SEEDS))
            r["noise"] = {"kind": ev.noise_kind if level else "none", "level": float(level)}
            r["context_source"] = "commanded"
            results.append(r)
        return results

    return stage


def _run(tmp_path, monkeypatch, variant="cpu_plus", edit=None, overrides=None, **eval_overrides):
    """`run_pipeline` of `variant` in tmp_path/run with every stage faked (`edit(config)` first, as a
    command-line override would); returns (report, eval calls, config)."""
    c = pusht_s2l.get_config(variant)
    c.run_dir = str(tmp_path / "run")
    c.eval.num_episodes = 2
    c.eval.update(eval_overrides)
    if edit is not None:
        edit(c)
    calls = []
    monkeypatch.setattr(
        main_job, "collect_expert_demos", lambda *a, **k: {"num_episodes": 4, "success_rate": 1.0}
    )
    monkeypatch.setattr(main_job, "_train_stage", lambda *a: {"finished": True})
    monkeypatch.setattr(main_job, "collect_stage", lambda *a: {"num_episodes": 4, "mean_score": 0.25})
    monkeypatch.setattr(main_job, "_eval_stage", _fake_eval_stage(calls))
    return main_job.run_pipeline(c, log=lambda *_: None, overrides=overrides), calls, c


def test_the_report_evaluates_both_teachers_and_the_student_as_configured(tmp_path, monkeypatch):
    report, calls, _ = _run(tmp_path, monkeypatch, student_ddim_steps=(3,))
    assert list(report["eval"]) == ["teacher", "teacher_closed", "student", "student_ddim3"]
    by_name = {call["name"]: call for call in calls}
    # the teacher decides as it was trained, open loop (its own 8 actions) and closed loop (1 action)
    assert by_name["teacher"]["n_action_steps"] == 0 and by_name["teacher_closed"]["n_action_steps"] == 1
    assert by_name["teacher_closed"]["levels"] == (1.0,)  # cpu scale: the closed-loop bar at bid 1 only
    for name in ("teacher", "teacher_closed"):
        assert (by_name[name]["rule"], by_name[name]["sampler"]) == (DecisionRule(), Sampler())
    # the student decides by its own rule (cpu_plus: the farthest of 4 draws), with its own sampler ...
    assert by_name["student"]["rule"] == DecisionRule(4, 0.0, "farthest")
    assert by_name["student"]["sampler"] == Sampler() and by_name["student"]["levels"] is None
    # ... and, for the paper's k axis, with k DDIM steps in the static env
    assert (by_name["student_ddim3"]["sampler"], by_name["student_ddim3"]["levels"]) == (
        Sampler("ddim", 3),
        (0.0,),
    )
    assert all(call["num_episodes"] == 2 for call in calls)
    saved = json.loads((tmp_path / "run" / "report.json").read_text())
    assert saved["eval"] == report["eval"] and saved["config"]["task"] == "pusht"
    assert (tmp_path / "run" / "report.png").exists()


def test_the_report_declares_the_configs_deviations(tmp_path, monkeypatch):
    report, _, c = _run(tmp_path, monkeypatch)
    assert report["deviations"] == [dict(d) for d in c.deviations]
    assert {d["kind"] for d in report["deviations"]} == {"scale", "method"}
    rule = next(d for d in report["deviations"] if d["field"] == "student.eval.rule")
    assert (rule["kind"], rule["here"]) == ("method", str(c.student.eval.rule.to_dict()))
    tail = next(d for d in report["deviations"] if d["field"] == "student.data.stall_tail_steps")
    assert (tail["paper"], tail["here"], tail["kind"]) == ("0", "120", "method")
    md = (tmp_path / "run" / "report.md").read_text()
    assert format_deviations(report["deviations"]) in md and report["table"] in md
    assert (
        "| student.data.stall_tail_steps | 0 | 120 | method | stalled rollouts lose their stalled tail |"
        in md
    )
    assert report["table"] == "\n\n".join(
        (format_table(report), format_gaps(report["paired"]), format_deviations(report["deviations"]))
    )


def test_deviations_report_the_values_the_run_uses_and_the_command_lines_overrides(tmp_path, monkeypatch):
    def edit(c):  # as --config.collect.num_episodes=40 --config.student.train.num_epochs=300 ... set them
        c.collect.num_episodes, c.student.train.num_epochs, c.teacher.train.warmup_steps = 40, 300, 100

    cli = {"collect.num_episodes": 40, "student.train.num_epochs": 300, "teacher.train.warmup_steps": 100}
    report, _, _ = _run(tmp_path, monkeypatch, variant="cpu", edit=edit, overrides=cli)
    by_field = {d["field"]: d for d in report["deviations"]}
    # declared 150 episodes, run with 40: the table says 40, and why it differs from the declaration
    episodes = by_field["collect.num_episodes"]
    assert (episodes["paper"], episodes["here"], episodes["kind"]) == ("500", "40", "scale")
    assert episodes["reason"] == "CPU time (declared 150, overridden)"
    assert "student.train.num_epochs" not in by_field  # set back to the paper's 300: no departure
    assert report["overrides"] == {k: repr(v) for k, v in cli.items()}
    md = (tmp_path / "run" / "report.md").read_text()
    assert "| collect.num_episodes | 500 | 40 | scale | CPU time (declared 150, overridden) |" in md
    assert "Set on the command line: `collect.num_episodes=40`, `student.train.num_epochs=300`, " in md
    assert "`teacher.train.warmup_steps=100`" in md  # undeclared, but listed


def test_a_config_without_deviations_reports_none_and_no_table_of_them(tmp_path, monkeypatch):
    report, _, _ = _run(tmp_path, monkeypatch, variant="smoke")
    assert report["deviations"] == [] and format_deviations([]) == ""
    assert report["table"] == format_table(report) + "\n\n" + format_gaps(report["paired"])


def test_the_report_pairs_every_student_evaluation_with_both_teacher_baselines(tmp_path, monkeypatch):
    # the closed-loop teacher at every level (cpu_plus evaluates it at bid 1 only)
    report, _, _ = _run(tmp_path, monkeypatch, student_ddim_steps=(3,), teacher_closed_levels=())
    got = [(g["policy"], g["baseline"], g["noise"]["level"], g["n"]) for g in report["paired"]]
    assert got == [
        ("student", "teacher", 0.0, 2),
        ("student", "teacher", 1.0, 2),
        ("student_ddim3", "teacher", 0.0, 2),
        ("student", "teacher_closed", 0.0, 2),
        ("student", "teacher_closed", 1.0, 2),
        ("student_ddim3", "teacher_closed", 0.0, 2),
    ]
    gaps = {(g["policy"], g["baseline"], g["noise"]["level"]): g["gap"] for g in report["paired"]}
    assert gaps[("student", "teacher", 1.0)] == pytest.approx(0.15)
    assert gaps[("student", "teacher_closed", 0.0)] == pytest.approx(0.35)
    assert gaps[("student_ddim3", "teacher", 0.0)] == pytest.approx(-0.1)
    md = (tmp_path / "run" / "report.md").read_text()
    assert "| student − teacher | bid 1 | commanded | +0.150 ± 0.098 | 2 |" in md
    assert "| student − teacher_closed | none 0 | commanded | +0.350 ± 0.294 | 2 |" in md


def test_without_the_closed_loop_teacher_the_student_is_paired_with_the_open_loop_one(tmp_path, monkeypatch):
    report, calls, _ = _run(tmp_path, monkeypatch, teacher_closed_loop=False)
    assert [call["name"] for call in calls] == ["teacher", "student"]
    assert list(report["eval"]) == ["teacher", "student"]
    assert {g["baseline"] for g in report["paired"]} == {"teacher"} and len(report["paired"]) == 2


def test_a_deviation_without_its_record_or_of_another_kind_is_refused_before_any_stage(tmp_path, monkeypatch):
    c = pusht_s2l.get_config("smoke")
    c.run_dir = str(tmp_path / "run")
    c.deviations = ({"field": "train.lr", "paper": "1e-4", "here": "1e-3", "kind": "scale"},)
    with pytest.raises(ValueError, match=r"lacks \['reason'\]"):
        main_job.run_pipeline(c, log=lambda *_: None)
    c.deviations = ({"field": "train.lr", "paper": "1e-4", "here": "1e-3", "kind": "taste", "reason": "-"},)
    with pytest.raises(
        ValueError, match=r"deviation train\.lr: kind 'taste' is not one of \('scale', 'method'\)"
    ):
        main_job.run_pipeline(c, log=lambda *_: None)
    assert not (tmp_path / "run").exists()


def test_a_sweeps_gap_column_is_the_open_loop_teachers():
    ev = {"noise": {"kind": "none", "level": 0.0}, "context_source": "commanded", "mean_score": 0.6,
          "mean_score_ci95": 0.1, "success_rate": 0.5}  # fmt: skip
    pair = lambda base, gap: {"baseline": base, "noise": ev["noise"], "context_source": "commanded", "gap": gap,
                              "gap_ci95": 0.05}  # fmt: skip
    run = {"seed": 0, "eval": [ev], "paired": [pair("teacher", -0.04), pair("teacher_closed", 0.2)]}
    rows = sweep_table({"field": "policy.context_noise", "runs": {"0.2": run}})
    assert rows[2] == "| 0.2 | 0 | none 0 | commanded | 0.600 ± 0.100 | 0.50 | -0.040 ± 0.050 | - |"


@pytest.mark.parametrize("module", ["pusht_s2l", "lift_s2l", "can_s2l", "square_s2l"])
def test_every_variant_declares_the_values_it_runs_with(module):
    configs = importlib.import_module(f"experiments.configs.{module}")
    for variant in pusht_s2l.VARIANTS if module == "pusht_s2l" else lift_s2l.VARIANTS:
        c = configs.get_config(variant)
        declared = [dict(d) for d in c.get("deviations", ())]
        assert main_job.check_deviations(declared, c) == declared, f"{module}:{variant}"
