"""Paired student − teacher gaps: matched by seed, with the normal 95% CI of the per-seed differences."""

import math

from s2l_jax.eval.metrics import paired_gap, paired_gaps
from s2l_jax.pipeline.report import format_gaps


def _result(seeds, scores, kind="none", level=0.0, **extra):
    return {"seeds": seeds, "scores": scores, "noise": {"kind": kind, "level": level}, **extra}


def test_paired_gap_matches_by_seed_not_by_position():
    # b lists its seeds in the other order; per seed the differences are 0.1, 0.2, 0.3
    a = _result([1, 2, 3], [0.5, 0.7, 0.9])
    b = _result([3, 2, 1], [0.6, 0.5, 0.4])
    gap, half, n = paired_gap(a, b)
    assert math.isclose(gap, 0.2)
    assert n == 3
    # sd of (0.1, 0.2, 0.3) with ddof 1 is 0.1; 1.96 * 0.1 / sqrt(3)
    assert math.isclose(half, 1.959963984540054 * 0.1 / math.sqrt(3))


def test_paired_gap_uses_only_shared_seeds_and_none_without_any():
    a = _result([1, 2, 9], [0.5, 0.7, 0.0])
    b = _result([1, 2, 3], [0.4, 0.4, 1.0])
    gap, _, n = paired_gap(a, b)
    assert math.isclose(gap, (0.1 + 0.3) / 2)
    assert n == 2
    assert paired_gap(_result([7], [1.0]), b) is None


def test_report_gaps_pair_each_student_eval_with_the_teacher_at_its_noise():
    report = {
        "eval": {
            "teacher": [_result([1, 2], [0.8, 0.6]), _result([1, 2], [0.5, 0.5], "bid", 1.0)],
            "student": [
                _result([1, 2], [0.7, 0.6], context_source="commanded"),
                _result([1, 2], [0.6, 0.6], "bid", 1.0, context_source="executed"),
                _result([1, 2], [0.1, 0.1], "bid", 2.0, context_source="commanded"),  # no teacher there
            ],
        }
    }
    gaps = paired_gaps(report)
    assert [(g["noise"]["level"], g["context_source"]) for g in gaps] == [
        (0.0, "commanded"),
        (1.0, "executed"),
    ]
    assert math.isclose(gaps[0]["gap"], -0.05) and math.isclose(gaps[1]["gap"], 0.1)
    assert all(g["n"] == 2 for g in gaps)
    assert all(g["baseline"] == "teacher" for g in gaps)  # the report holds no closed-loop teacher
    table = format_gaps(gaps)
    assert "| student − teacher | none 0 | commanded | -0.050 ± 0.098 | 2 |" in table
    assert "| student − teacher | bid 1 | executed | +0.100 ± 0.000 | 2 |" in table
    assert format_gaps([]) == ""


def test_report_gaps_pair_each_student_eval_with_both_teacher_baselines():
    report = {
        "eval": {
            "teacher": [_result([1, 2], [0.8, 0.6])],
            "teacher_closed": [_result([2, 1], [0.9, 0.3]), _result([1, 2], [0.2, 0.4], "bid", 1.0)],
            "student": [
                _result([1, 2], [0.7, 0.6], context_source="commanded"),
                _result([1, 2], [0.6, 0.6], "bid", 1.0, context_source="executed"),
            ],
        }
    }
    gaps = paired_gaps(report)
    # the open-loop teacher's pairs first, then the closed-loop one's; neither baseline is paired itself
    assert [(g["policy"], g["baseline"], g["noise"]["level"], g["context_source"]) for g in gaps] == [
        ("student", "teacher", 0.0, "commanded"),
        ("student", "teacher_closed", 0.0, "commanded"),
        ("student", "teacher_closed", 1.0, "executed"),
    ]
    # per seed against the closed-loop teacher: 0.7 − 0.3, 0.6 − 0.9; under noise 0.4 and 0.2
    assert math.isclose(gaps[0]["gap"], -0.05) and math.isclose(gaps[1]["gap"], 0.05)
    assert math.isclose(gaps[2]["gap"], 0.3)
    table = format_gaps(gaps)
    assert table.splitlines()[0] == "| policy − baseline | noise | context | paired gap (95% CI) | n |"
    assert "| student − teacher_closed | none 0 | commanded | +0.050 ± 0.686 | 2 |" in table
    assert "| student − teacher_closed | bid 1 | executed | +0.300 ± 0.196 | 2 |" in table
    # a gap recorded before the baselines were named was the open-loop teacher's
    old = {k: v for k, v in gaps[0].items() if k != "baseline"}
    assert format_gaps([old]) == format_gaps([gaps[0]])
