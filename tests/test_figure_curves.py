"""A figure's rows as curves: the student against the swept value with the teachers as references (fig3a,
fig3b), or every policy against the env's noise level (fig2b); fig4's two levels stay bars."""

import math

from s2l_jax.pipeline.figure_curves import curve_series, is_curve_figure, plot_curves
from s2l_jax.pipeline.results_table import figure_summary


def _row(policy, mean, kind="none", level=0.0, setting=None, ctx=None, ci=0.01):
    ctx = ctx or ("commanded" if policy == "student" else "-")
    return {"setting": setting or {}, "policy": policy, "noise": {"kind": kind, "level": level},
            "context_source": ctx, "mean": mean, "ci95": ci}  # fmt: skip


SIGMA = "policy.context_noise"
SWEEP = {
    "sweep": {"field": SIGMA, "own_value": 0.2},
    "rows": [
        _row("student", 0.90, setting={SIGMA: 0.0}),
        _row("student", 0.85, "bid", 1.0, setting={SIGMA: 0.0}),
        _row("student", 0.70, "bid", 1.0, setting={SIGMA: 0.0}, ctx="executed"),
        _row("student", 0.80),  # the pipeline's own student: σ = 0.2
        _row("student", 0.80, setting={SIGMA: 0.2}),  # the same evaluation, reused by the grid
        _row("student", 0.75, "bid", 1.0),
        _row("teacher", 0.95),
        _row("teacher", 0.60, "bid", 1.0, ci=0.03),
        _row("teacher_closed", 0.93, "bid", 1.0),
    ],
}


def test_a_sweep_figure_is_the_student_against_the_swept_value_beside_the_teachers():
    xname, curves, refs = curve_series(SWEEP)
    assert xname == SIGMA
    assert curves == {
        "bid 1": [(0.0, 0.85, 0.01), (0.2, 0.75, 0.01)],
        "bid 1, executed context": [(0.0, 0.70, 0.01)],
        "static": [(0.0, 0.90, 0.01), (0.2, 0.80, 0.01)],
    }
    assert {k: v[1:] for k, v in refs.items()} == {
        "teacher (open loop), static": (0.95, 0.01),
        "teacher (open loop), bid 1": (0.60, 0.03),
        "teacher (closed loop), bid 1": (0.93, 0.01),
    }
    assert all(math.isnan(v[0]) for v in refs.values())
    assert is_curve_figure(SWEEP)


def test_a_noise_sweep_is_each_policy_against_the_level_from_the_static_env():
    fig = {
        "rows": [
            _row("student", 0.9),
            _row("student", 0.8, "bid", 0.5),
            _row("student", 0.7, "bid", 1.0),
            _row("student", 0.5, "bid", 1.0, ctx="executed"),  # not a curve of its own here
            _row("student", 0.6, "bid_step", 1.0),
            _row("teacher", 0.95),
            _row("teacher", 0.6, "bid", 1.0),
        ]
    }
    xname, curves, refs = curve_series(fig)
    assert xname == "env noise level" and refs == {}
    assert curves == {
        "student, bid": [(0.0, 0.9, 0.01), (0.5, 0.8, 0.01), (1.0, 0.7, 0.01)],
        "student, bid_step": [(0.0, 0.9, 0.01), (1.0, 0.6, 0.01)],
        "teacher, bid": [(0.0, 0.95, 0.01), (1.0, 0.6, 0.01)],
    }
    assert is_curve_figure(fig)
    two_levels = {"rows": [r for r in fig["rows"] if r["noise"]["level"] in (0.0, 1.0)]}
    assert not is_curve_figure(two_levels)  # fig4: bars


def test_the_curves_are_drawn(tmp_path):
    path = plot_curves(SWEEP, tmp_path / "figure.png", "fig3a")
    assert path.stat().st_size > 10_000 and path.read_bytes()[:4] == b"\x89PNG"


def test_a_sweep_figures_headline_is_its_curve():
    fig = {**SWEEP, "teacher_seeds": [0], "student_seeds": [0]}
    fig["rows"] = [{**r, "n_episodes": 500} for r in fig["rows"]]
    assert figure_summary(fig, "fig3a") == (
        "student by policy.context_noise, static / bid 1: 0: 0.900 / 0.850, 0.2: 0.800 / 0.750; "
        "1 teacher × 1 student seeds, ≤ 500 episodes; [figure.png](results/figures/fig3a/figure.png)"
    )
