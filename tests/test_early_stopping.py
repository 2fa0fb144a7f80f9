"""Early stopping (`train.patience`): a run stops `patience` validations after its best, alone and as one
model of a vmapped step while the others go on, and a resumed stopped run stays where it stopped."""

import json

import pytest
from conftest import write_circle_demos

from experiments.configs import pusht_s2l
from s2l_jax.train.checkpoint import saved_step
from s2l_jax.train.loop import train_and_evaluate
from s2l_jax.train.multi_loop import train_and_evaluate_many


def _config(store, seed=0, patience=1):
    c = pusht_s2l.get_config("smoke").student  # MLP, 40 steps of 10 per call
    c.data.path, c.train.seed = store, seed
    c.train.eval_every, c.train.patience = 10, patience  # validated at 10, 20, 30, 40
    return c


def _scores(*values):
    """A validator that returns `values` in turn, whatever the model."""
    it = iter(values)
    return lambda policy, params, key: {"mean_score": next(it), "success_rate": 0.0}


def _steps(workdir):
    return [json.loads(line)["step"] for line in open(workdir / "metrics.jsonl")]


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    return write_circle_demos(tmp_path_factory.mktemp("store") / "a.zarr", num_episodes=3)


def test_a_run_stops_patience_validations_after_its_best_and_stays_stopped(store, tmp_path):
    # best at step 10, then two worse scores: patience 2 stops at step 30, not 40
    summary = train_and_evaluate(_config(store, patience=2), tmp_path, validate=_scores(0.5, 0.4, 0.3, 0.9))
    assert (summary["steps"], summary["finished"], summary["stopped_early"]) == (30, True, True)
    assert _steps(tmp_path) == [10, 20, 30]
    assert saved_step(tmp_path / "ckpt", "best")["step"] == 10
    assert saved_step(tmp_path / "ckpt", "latest")["step"] == 30
    again = train_and_evaluate(_config(store, patience=2), tmp_path, validate=_scores())  # no validation
    assert (again["steps"], again["resumed_from"], again["stopped_early"]) == (30, 30, True)
    assert _steps(tmp_path) == [10, 20, 30]


def test_without_patience_the_run_trains_to_the_end(store, tmp_path):
    summary = train_and_evaluate(_config(store, patience=0), tmp_path, validate=_scores(0.5, 0.4, 0.3, 0.2))
    assert (summary["steps"], summary["finished"], "stopped_early" in summary) == (40, True, False)


def test_each_model_of_a_vmapped_step_stops_on_its_own(store, tmp_path):
    configs = [_config(store, seed=0), _config(store, seed=1)]
    workdirs = [tmp_path / "improving", tmp_path / "stale"]
    validators = [_scores(0.1, 0.2, 0.3, 0.4), _scores(0.5, 0.4, 0.3, 0.2)]
    improving, stale = train_and_evaluate_many(configs, workdirs, validators, log=lambda *_: None)
    assert (improving["steps"], "stopped_early" in improving) == (40, False)
    assert (stale["steps"], stale["stopped_early"], stale["models_in_step"]) == (20, True, 2)
    assert _steps(workdirs[0]) == [10, 20, 30, 40] and _steps(workdirs[1]) == [10, 20]
    assert saved_step(workdirs[1] / "ckpt", "latest")["step"] == 20


def test_patience_without_validation_is_an_error(store, tmp_path):
    with pytest.raises(ValueError, match="needs validation"):
        train_and_evaluate(_config(store), tmp_path, validate=None)
