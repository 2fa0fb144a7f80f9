"""The error bars of the score plots: a 95% CI, or the seed range of a mean over training seeds."""

import math

from s2l_jax.eval.plots import error_bar


def test_plot_bars_are_the_seed_range_of_a_seed_mean_and_the_ci_otherwise():
    below, above = error_bar({"mean_score": 0.6, "seed_scores": [0.5, 0.6, 0.7], "mean_score_ci95": 0.01})
    assert math.isclose(below, 0.1) and math.isclose(above, 0.1)
    below, above = error_bar({"mean_score": 0.6, "seed_scores": [0.55, 0.55, 0.7]})
    assert math.isclose(below, 0.05) and math.isclose(above, 0.1)
    assert error_bar({"mean_score": 0.6, "mean_score_ci95": 0.04}) == (0.04, 0.04)
    assert error_bar({"mean_score": 0.6}) == (0.0, 0.0)  # teacher rollouts: no interval
