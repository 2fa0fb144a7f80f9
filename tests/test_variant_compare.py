"""Variant rows of the validation summaries: seed means and paired gaps against hand-computed values."""

import json
import math

import pytest

from s2l_jax.distill.variant_compare import (
    decided_evals,
    eval_command_results,
    format_rows,
    pipeline_seed_evals,
    plot_variant_rows,
    sweep_evals,
    variant_rows,
    write_summary,
)

NOISE = {"kind": "none", "level": 0.0}


def _eval(scores, seeds=(7, 8, 9)):
    return {
        "noise": NOISE,
        "seeds": list(seeds),
        "scores": list(scores),
        "mean_score": sum(scores) / len(scores),
    }


def test_rows_average_scores_and_paired_gaps_over_seeds(tmp_path):
    teacher = _eval([0.5, 0.6, 0.7])
    rows = variant_rows(teacher, {"a": [_eval([0.4, 0.6, 0.8]), _eval([0.5, 0.5, 0.5])]})
    (row,) = rows
    assert row["variant"] == "a"
    assert row["seed_scores"] == pytest.approx([0.6, 0.5])
    assert math.isclose(row["mean_score"], 0.55)
    # per-episode differences: (-0.1, 0, 0.1) → 0; (0, -0.1, -0.2) → -0.1
    assert row["seed_gaps"] == pytest.approx([0.0, -0.1])
    assert math.isclose(row["mean_gap"], -0.05)
    assert format_rows(rows) == "0.550 (0.500-0.600) -0.050  a"
    png = plot_variant_rows(rows, teacher, tmp_path / "s.png", "score")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    teacher["mean_score_ci95"] = 0.1  # a real evaluation carries its CI
    text = write_summary(tmp_path, teacher, {"a": [_eval([0.4, 0.6, 0.8]), _eval([0.5, 0.5, 0.5])]})
    assert text == format_rows(rows)
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["seeds"] == "7..9" and summary["variants"] == rows
    assert (tmp_path / "summary.png").exists()


def test_rows_refuse_other_episode_seeds_than_the_teacher():
    teacher = _eval([0.5, 0.6, 0.7])
    with pytest.raises(ValueError, match="other episode seeds"):
        variant_rows(teacher, {"b": [_eval([0.5, 0.6, 0.7], seeds=(1, 2, 3))]})
    with pytest.raises(ValueError, match="no evaluations"):
        variant_rows(teacher, {"c": []})


def test_evaluations_are_read_from_sweep_and_eval_outputs(tmp_path):
    a, b = _eval([0.1, 0.2, 0.3]), _eval([0.4, 0.5, 0.6])
    sweep = {"runs": {"0.95": {"seeds": {"0": {"eval": [a, b]}, "1": {"eval": [b]}}}}}
    (tmp_path / "sweep.json").write_text(json.dumps(sweep))
    assert sweep_evals(tmp_path / "sweep.json", "0.95", ("0", "1")) == [a, b]
    with pytest.raises(KeyError, match=r"seed\(s\) \['2'\]"):
        sweep_evals(tmp_path / "sweep.json", "0.95", ("0", "2"))
    (tmp_path / "e").mkdir()
    (tmp_path / "e" / "eval.json").write_text(json.dumps({"results": [b, a]}))
    assert eval_command_results([tmp_path / "e"]) == [b]
    for s, e in (("0", a), ("1", b)):
        (tmp_path / "decide" / "k" / f"seed{s}").mkdir(parents=True)
        (tmp_path / "decide" / "k" / f"seed{s}" / "eval.json").write_text(json.dumps({"results": [e]}))
    assert decided_evals(tmp_path, "k", ("1", "0")) == [b, a]


def test_a_pipeline_run_and_its_seed_sweep_give_the_teacher_and_the_seeds_in_order(tmp_path):
    teacher, s0, s1, s2 = (_eval([x, x, x]) for x in (0.7, 0.1, 0.2, 0.3))
    (tmp_path / "report.json").write_text(json.dumps({"eval": {"teacher": [teacher], "student": [s0]}}))
    sweep = {"field": "train.seed", "runs": {"1": {"eval": [s1]}, "2": {"eval": [s2]}}}
    (tmp_path / "seeds.json").write_text(json.dumps(sweep))
    got_teacher, students = pipeline_seed_evals(tmp_path / "report.json", tmp_path / "seeds.json")
    assert got_teacher == teacher and students == [s0, s1, s2]
    (tmp_path / "lr.json").write_text(json.dumps({"field": "train.lr", "runs": {}}))
    with pytest.raises(ValueError, match=r"not the student's train\.seed"):
        pipeline_seed_evals(tmp_path / "report.json", tmp_path / "lr.json")
    sweep["runs"]["0"] = {"eval": [s0]}
    (tmp_path / "seeds.json").write_text(json.dumps(sweep))
    with pytest.raises(ValueError, match="seed-0 student"):
        pipeline_seed_evals(tmp_path / "report.json", tmp_path / "seeds.json")


def test_rows_with_their_own_teachers_are_ordered_by_value_and_paired_with_their_teacher(tmp_path):
    from s2l_jax.distill.variant_compare import paired_rows, write_paired_summary

    weak, strong = _eval([0.5, 0.5, 0.5]), dict(_eval([0.9, 0.9, 0.9]), mean_score_ci95=0.05)
    runs = {
        8000: (strong, [_eval([0.7, 0.8, 0.9]), _eval([0.8, 0.8, 0.8])]),
        4000: (weak, [_eval([0.5, 0.4, 0.6])]),
    }
    first, second = paired_rows(runs)
    assert first["value"] == 4000 and first["teacher_score"] == 0.5 and first["teacher_ci95"] == 0.0
    assert math.isclose(first["mean_gap"], 0.0, abs_tol=1e-12)
    # against its own teacher at 0.9: (-0.2, -0.1, 0) → -0.1, and -0.1
    assert second["seed_gaps"] == pytest.approx([-0.1, -0.1]) and math.isclose(second["mean_gap"], -0.1)
    assert second["teacher_ci95"] == 0.05
    text = write_paired_summary(tmp_path, runs, "teacher steps", "t")
    assert text.splitlines()[1] == "8000: teacher 0.900, student 0.800 (0.800-0.800), mean gap -0.100"
    assert json.loads((tmp_path / "summary.json").read_text())["rows"][1]["value"] == 8000
    assert (tmp_path / "summary.png").read_bytes()[:4] == b"\x89PNG"
