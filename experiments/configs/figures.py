"""The paper's figures on Push-T: each a set of pipeline runs and student sweeps, one row per cell.

    python -m experiments figure --config experiments/configs/figures.py:fig4_pusht
    python -m experiments figure --config experiments/configs/figures.py:fig4_pusht,smoke   # seconds, CI

The argument is `NAME[,VARIANT]`, VARIANT a pusht_s2l.py variant (default gpu). Every stage is cached in
the figure's folder (`--out`), so a figure builds over several ≤10-minute device calls and sessions; the
command writes `figures/NAME/figure.json` (rows, verdicts) and `figure.png` there. All figures of a variant
share one folder, so fig2b reuses fig4_pusht's runs and the sweeps share teacher seed 0's.

Figures:
  fig4_pusht  teacher (open loop, closed loop) and student, static and under `bid` 1: 2 teacher seeds × 3
              student seeds. On gpu: two `:gpu` pipelines plus 4 more students, ~90 min on one H100.
  fig2b       the env-noise sweep: the same policies under `bid` {0, 0.5, 1, 1.5, 2} and `bid_step` 1.
  fig3a       the student's context noise σ ∈ {0, 0.1, 0.2, 0.3, 0.4} (one teacher seed).
  fig3b       the collection's mode coefficient d ∈ {−0.5, 0, 0.5, 1} (each d collects its own rollouts).

How the results are read, decided before running (SPEC §5, the S2L-study issue):
  static match   the paired student − teacher(open) 95% CI includes 0 and its lower end is ≥ −0.03;
  stochastic win student − teacher(open) > 0 (CI above 0) under `bid` 1, reported beside student −
                 teacher(closed): "reproduced" only if the student also beats the closed-loop teacher,
                 else "reproduced only against the open-loop teacher", else "not reproduced".
  fig2b / 3a / 3b are read as curves: the paper's shape (student above the open-loop teacher as noise
                 grows; a best σ near 0.2; d = 0.5 at or near the best) is stated as seen, with the CIs.
"""

import ml_collections

from experiments.configs import pusht_s2l

READING = (
    "static match: paired student - teacher(open) 95% CI includes 0 and its lower end >= -0.03; "
    "stochastic win: student - teacher(open) > 0 under bid 1 (CI above 0), reported beside student - "
    "teacher(closed)"
)
FIGURES = {
    # name: (teacher seeds, student seeds, sweep field, grid, eval noise levels, extra noises)
    "fig4_pusht": ((0, 1), (0, 1, 2), "", (), (0.0, 1.0), ()),
    "fig2b": ((0, 1), (0, 1, 2), "", (), (0.0, 0.5, 1.0, 1.5, 2.0), (("bid_step", 1.0),)),
    "fig3a": ((0,), (0,), "policy.context_noise", (0.0, 0.1, 0.2, 0.3, 0.4), (0.0, 1.0), ()),
    "fig3b": ((0,), (0,), "collect.rule.mode_coef", (-0.5, 0.0, 0.5, 1.0), (0.0, 1.0), ()),
}


def get_config(arg: str = "fig4_pusht") -> ml_collections.ConfigDict:
    name, _, variant = arg.partition(",")
    if name not in FIGURES:
        raise ValueError(f"unknown figure {name!r}; valid: {tuple(FIGURES)}")
    variant = variant or "gpu"
    c = pusht_s2l.get_config(variant)
    t_seeds, s_seeds, field, grid, levels, extra = FIGURES[name]
    if variant == "smoke":  # one teacher, two students, two grid values: every code path in seconds
        t_seeds, s_seeds, grid = t_seeds[:1], s_seeds[:2], grid[:2]
    c.run_dir = f"runs/pusht_figures_{variant}"  # shared: the figures reuse each other's runs
    c.eval.noise_levels = levels
    if variant in ("gpu", "paper"):
        c.eval.num_episodes = 500  # 500 test seeds (SPEC's default is 100): paired CIs of about ±0.03
    c.figure = ml_collections.ConfigDict(
        {
            "name": name,
            "teacher_seeds": t_seeds,
            "student_seeds": s_seeds,
            "sweep_field": field,
            "sweep_grid": grid,
            "extra_noise": extra,
            "reading": READING,
        }
    )
    return c
