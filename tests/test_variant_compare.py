"""Variant rows of the validation summaries: seed means and paired gaps against hand-computed values."""

import json
import math

import pytest

from s2l_jax.distill.variant_compare import (
    eval_command_results,
    format_rows,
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
