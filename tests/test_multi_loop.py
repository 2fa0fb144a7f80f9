"""K runs as one vmapped step (train.multi_loop) end where each run alone ends: checkpoints, best pick,
metrics and summaries, and a resume from mixed steps equals the uninterrupted run bit for bit (slow: ~1 min
on 2 CPU cores; the fast suite checks one model against the plain step, tests/test_multi_model.py)."""

import json
import shutil

import jax
import numpy as np
import pytest
from conftest import write_circle_demos

from experiments.configs import pusht_s2l
from s2l_jax.train.checkpoint import load_policy, saved_step
from s2l_jax.train.loop import train_and_evaluate
from s2l_jax.train.multi_loop import train_and_evaluate_many, why_not_one_step

# (seed, σ, store, steps): the second run has another seed, σ, data (another store, with fewer windows) and
# length (its own learning-rate schedule, frozen for the first run's last call)
RUNS = ((0, 0.2, "a", 40), (1, 0.4, "b", 30))
TIMING = ("train_seconds_this_call", "models_in_step")


@pytest.fixture(scope="module")
def stores(tmp_path_factory):
    folder = tmp_path_factory.mktemp("stores")
    return {
        "a": write_circle_demos(folder / "a.zarr", num_episodes=3),
        "b": write_circle_demos(folder / "b.zarr", num_episodes=2, length=25),
    }


def _config(stores, seed, sigma, store, steps):
    c = pusht_s2l.get_config("smoke").student  # MLP, c=8, 10 steps per call, validated every 20
    c.data.path, c.train.seed, c.policy.context_noise = stores[store], seed, sigma
    c.train.num_steps = steps
    return c


def _validate(policy, params, key):
    """A validation score that depends on the model's key (so on its seed and step) and its params."""
    leaf = jax.tree.leaves(params)[0]
    score = float(jax.random.uniform(key)) + 1e-3 * float(np.tanh(np.asarray(leaf).mean()))
    return {"mean_score": score, "success_rate": 0.0}


def _metrics(workdir):
    return [json.loads(line) for line in open(workdir / "metrics.jsonl")]


@pytest.fixture(scope="module")
def sequential(stores, tmp_path_factory):
    folder = tmp_path_factory.mktemp("sequential")
    for k, run in enumerate(RUNS):
        train_and_evaluate(_config(stores, *run), folder / str(k), validate=_validate)
    return folder


def _train_many(stores, folder, stop_at=None):
    configs = [_config(stores, *run) for run in RUNS]
    workdirs = [folder / str(k) for k in range(len(RUNS))]
    return train_and_evaluate_many(configs, workdirs, [_validate] * len(RUNS), stop_at, log=lambda *_: None)


def _assert_same_run(a, b, steps, atol):
    for which in ("latest", "best"):
        assert saved_step(a / "ckpt", which) == saved_step(b / "ckpt", which)
        for x, y in zip(*(jax.tree.leaves(load_policy(d / "ckpt", which)[1]) for d in (a, b)), strict=True):
            np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=0, atol=atol)
    ma, mb = _metrics(a), _metrics(b)
    assert [m["step"] for m in ma] == [m["step"] for m in mb] == list(range(10, steps + 1, 10))
    for name in ("loss", "grad_norm", "val_score"):
        got, want = [m.get(name, 0.0) for m in ma], [m.get(name, 0.0) for m in mb]
        np.testing.assert_allclose(got, want, rtol=1e-5 if atol else 0, atol=atol)
    recipe = lambda d: json.loads((d / "ckpt" / "policy.json").read_text())
    assert {k: v for k, v in recipe(a).items() if k != "id"} == {
        k: v for k, v in recipe(b).items() if k != "id"
    }


@pytest.fixture(scope="module")
def multi(stores, tmp_path_factory):
    folder = tmp_path_factory.mktemp("multi")
    return folder, _train_many(stores, folder)


@pytest.mark.slow
def test_k_runs_in_one_step_equal_k_separate_runs(sequential, multi):
    folder, summaries = multi
    for k, summary in enumerate(summaries):
        alone = json.loads((sequential / str(k) / "train_summary.json").read_text())
        assert summary["models_in_step"] == len(RUNS) and summary["finished"]
        assert {n: v for n, v in summary.items() if n not in TIMING} == {
            n: v for n, v in alone.items() if n not in TIMING
        }
        assert json.loads((folder / str(k) / "train_summary.json").read_text()) == summary
        _assert_same_run(folder / str(k), sequential / str(k), RUNS[k][-1], atol=1e-6)


@pytest.mark.slow
def test_a_resume_from_mixed_steps_equals_the_uninterrupted_runs_bit_for_bit(stores, multi, tmp_path):
    # interrupted after the step-20 checkpoints, and the last run between its best and latest saves: it
    # starts over while the others resume at 20, and all end where the uninterrupted runs did
    part = _train_many(stores, tmp_path, stop_at=20)
    assert [s["steps"] for s in part] == [20] * len(RUNS) and not any(s["finished"] for s in part)
    shutil.rmtree(tmp_path / str(len(RUNS) - 1) / "ckpt" / "latest")
    rest = _train_many(stores, tmp_path)
    assert [s["resumed_from"] for s in rest] == [20] * (len(RUNS) - 1) + [0]
    assert all(s["finished"] for s in rest)
    for k in range(len(RUNS)):
        _assert_same_run(tmp_path / str(k), multi[0] / str(k), RUNS[k][-1], atol=0)


def test_runs_that_differ_in_what_the_step_computes_are_refused(stores, tmp_path):
    configs = [_config(stores, 0, 0.2, "a", 40) for _ in range(3)]
    configs[1].policy.context, configs[2].train.lr = 4, 1.0
    assert why_not_one_step(configs) == "policy.context, train.lr differ"
    assert why_not_one_step(configs[:1]) == ""
    with pytest.raises(
        ValueError, match=r"cannot train as one vmapped step: policy.context, train.lr differ"
    ):
        train_and_evaluate_many(configs, [tmp_path / str(k) for k in range(3)])
    assert not (tmp_path / "0").exists()
