"""Scores with their 95% CI in the printed tables, and a one-episode evaluation, which has none."""

import numpy as np

from s2l_jax.eval.metrics import format_mean_ci, summarize
from s2l_jax.pipeline.report import format_table


def test_mean_and_interval_are_printed_to_three_decimals():
    assert format_mean_ci(0.64344, 0.07324) == "0.643 ± 0.073"
    assert format_mean_ci(-0.0561, 0.0821, signed=True) == "-0.056 ± 0.082"
    assert format_mean_ci(0.0124, 0.08, signed=True) == "+0.012 ± 0.080"


def test_one_episode_says_it_has_no_interval_instead_of_nan():
    res = summarize(np.array([0.5]), np.array([False]), np.array([300]), np.array([100000]))
    assert np.isnan(res["mean_score_ci95"])
    res["noise"] = {"kind": "none", "level": 0.0}
    table = format_table({"eval": {"teacher": [res]}})
    assert "| teacher | none 0 | - | 0.500 (one episode: no CI) | 0.00 [" in table
    assert "nan" not in table
