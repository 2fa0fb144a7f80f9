"""Training loop: EMA formula, bit-identical resume, NaN guard, checkpoint restore and evaluation."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from experiments.configs import pusht_teacher
from s2l_jax.eval.run import evaluate_checkpoint
from s2l_jax.train.checkpoint import load_policy
from s2l_jax.train.loop import _check_finite, train_and_evaluate
from s2l_jax.train.state import ema_decay


def test_ema_decay_formula():
    steps = jnp.array([0, 1, 9, 10**8])
    expected = [0.0, 1 - 2**-0.75, 1 - 10**-0.75, 0.9999]
    np.testing.assert_allclose(np.asarray(ema_decay(steps)), expected, rtol=1e-6)


def _smoke_config(path):
    c = pusht_teacher.get_config("smoke")
    c.data.path = path
    c.eval.val_episodes = 0  # resume equality is about the optimizer state, not the evaluator
    return c


def _leaves(tree):
    return [np.asarray(x) for x in jax.tree.leaves(tree)]


def test_resume_is_bit_identical(circle_demos, tmp_path):
    c = _smoke_config(circle_demos)
    full = train_and_evaluate(c, tmp_path / "full")
    part = train_and_evaluate(c, tmp_path / "resumed", stop_at=20)  # "killed" after the step-20 checkpoint
    assert part["steps"] == 20 and not part["finished"]
    rest = train_and_evaluate(c, tmp_path / "resumed")
    assert rest["resumed_from"] == 20 and rest["finished"] and full["finished"]
    _, ema_full, _ = load_policy(tmp_path / "full" / "ckpt", which="latest")
    _, ema_res, _ = load_policy(tmp_path / "resumed" / "ckpt", which="latest")
    for a, b in zip(_leaves(ema_full), _leaves(ema_res), strict=True):
        np.testing.assert_array_equal(a, b)
    losses = [json.loads(line)["loss"] for line in open(tmp_path / "full" / "metrics.jsonl")]
    assert len(losses) == 4 and all(np.isfinite(losses))


def test_nan_guard_names_the_step():
    with pytest.raises(FloatingPointError, match="step 7"):
        _check_finite({"loss": float("nan"), "grad_norm": 1.0}, 7)


def test_checkpoint_restore_and_eval(circle_demos, tmp_path):
    c = _smoke_config(circle_demos)
    c.eval.val_episodes = 2
    train_and_evaluate(c, tmp_path / "run")
    report = evaluate_checkpoint(
        tmp_path / "run" / "ckpt",
        tmp_path / "eval",
        {"eval": {"num_episodes": 2, "noise_levels": (0.0, 1.0)}},
    )
    assert [r["noise"]["level"] for r in report["results"]] == [0.0, 1.0]
    for r in report["results"]:
        assert r["n_episodes"] == 2 and 0.0 <= r["mean_score"] <= 1.0
    assert (tmp_path / "eval" / "eval.json").exists() and (tmp_path / "eval" / "eval.png").exists()


def test_missing_checkpoint_is_a_clear_error(tmp_path):
    with pytest.raises(FileNotFoundError, match=r"policy\.json is missing"):
        load_policy(tmp_path / "nothing")
