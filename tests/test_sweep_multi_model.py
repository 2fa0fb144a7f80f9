"""A student sweep's students trained as one vmapped step (`sweep.multi_model`) leave what the one-by-one
sweep leaves; an interrupted one resumes; students of other shapes fall back to one by one. Evaluation and
closed-loop validation are replaced by fakes (the students' training is what differs)."""

import json
from pathlib import Path

import jax
import numpy as np
import pytest
from conftest import write_circle_demos

import s2l_jax.pipeline.sweep as sweep
from experiments.configs import pusht_sweep
from s2l_jax.pipeline import stages
from s2l_jax.train.checkpoint import load_policy, saved_step

QUIET = lambda *_: None
TIMING = ("train_seconds_this_call", "models_in_step")


def _fake_validator(cfg):
    def validate(policy, params, key):  # depends on the model's key (seed, step) and its params
        leaf = np.asarray(jax.tree.leaves(params)[0])
        return {
            "mean_score": float(jax.random.uniform(key)) + 1e-3 * float(np.tanh(leaf.mean())),
            "success_rate": 0.0,
        }

    return validate


def _fake_eval(name, ckpt, ev, setup, out, log, rule, sampler):
    step = saved_step(ckpt)["step"]
    return [
        {"noise": {"kind": "none", "level": 0.0}, "context_source": "commanded", "mean_score": step / 100,
         "mean_score_ci95": 0.1, "success_rate": 0.0, "success_rate_ci95": [0.0, 0.1], "n_episodes": 1},
    ]  # fmt: skip


@pytest.fixture
def fakes(monkeypatch):
    monkeypatch.setattr(stages, "make_validator", _fake_validator)
    monkeypatch.setattr(sweep, "_eval_stage", _fake_eval)


def _sweep_config(run: Path, name: str, grid, seeds=(), multi_model=True):
    """A sweep over a run folder of circling demos as its rollouts and a teacher recipe (no teacher
    state: the students neither start from it nor are compared with it)."""
    if not (run / "rollouts" / "rollouts.zarr").exists():
        write_circle_demos(run / "rollouts" / "rollouts.zarr")
        (run / "rollouts" / "summary.json").write_text("{}")
        (run / "teacher" / "ckpt").mkdir(parents=True)
        (run / "teacher" / "ckpt" / "policy.json").write_text(json.dumps({"id": "t" * 32, "config": {}}))
    c = pusht_sweep.get_config(f"{name},smoke")
    c.run_dir, c.sweep.grid, c.sweep.seeds, c.sweep.num_steps = str(run), grid, seeds, 20
    c.sweep.multi_model = multi_model
    return c


def _student_folders(run: Path, field: str) -> list[Path]:
    return sorted(p.parent for p in (run / f"sweep_{field}").glob("**/student/train_summary.json"))


def _assert_same_students(a: Path, b: Path, field: str, atol: float, skip=TIMING) -> None:
    folders = _student_folders(a, field)
    assert [p.relative_to(a) for p in folders] == [p.relative_to(b) for p in _student_folders(b, field)]
    for fa in folders:
        fb = b / fa.relative_to(a)
        for which in ("latest", "best"):
            assert saved_step(fa / "ckpt", which) == saved_step(fb / "ckpt", which)
            leaves = [jax.tree.leaves(load_policy(f / "ckpt", which)[1]) for f in (fa, fb)]
            for x, y in zip(*leaves, strict=True):
                np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=0, atol=atol)
        metrics = [[json.loads(line) for line in open(f / "metrics.jsonl")] for f in (fa, fb)]
        assert [m["step"] for m in metrics[0]] == [m["step"] for m in metrics[1]] == [10, 20]
        for name in ("loss", "val_score"):
            got, want = ([m.get(name, 0.0) for m in ms] for ms in metrics)
            np.testing.assert_allclose(got, want, rtol=1e-5 if atol else 0, atol=atol)
        summary = [json.loads((f / "train_summary.json").read_text()) for f in (fa, fb)]
        assert {k: v for k, v in summary[0].items() if k not in skip} == {
            k: v for k, v in summary[1].items() if k not in skip
        }


@pytest.mark.slow
def test_a_multi_model_sweep_equals_the_one_by_one_sweep_and_resumes(fakes, tmp_path, monkeypatch):
    """Two σ values × two seeds: four students, one vmapped step of σ, seed and init per model."""
    field, grid, seeds = "policy.context_noise", (0.1, 0.3), (0, 1)
    logged = []
    multi = sweep.run_student_sweep(
        _sweep_config(tmp_path / "multi", "context_noise", grid, seeds), logged.append
    )
    assert "sweep: 4 students train as one vmapped step" in logged
    one_by_one = sweep.run_student_sweep(
        _sweep_config(tmp_path / "one", "context_noise", grid, seeds, multi_model=False), QUIET
    )
    assert all(r["train"]["models_in_step"] == 4 for r in multi["runs"].values())
    assert all("models_in_step" not in r["train"] for r in one_by_one["runs"].values())
    _assert_same_students(tmp_path / "multi", tmp_path / "one", field, atol=1e-6)
    assert multi["table"] == one_by_one["table"]  # the fake evaluation reads each student's best step
    # interrupted after the step-10 save (the step's runs stop there, unfinished), then run again
    many = stages.train_and_evaluate_many
    monkeypatch.setattr(stages, "train_and_evaluate_many", lambda *a, **k: many(*a, **k, stop_at=10))
    config = _sweep_config(tmp_path / "resumed", "context_noise", grid, seeds)
    part = sweep.run_student_sweep(config, QUIET)
    assert {r["train"]["steps"] for r in part["runs"].values()} == {10}
    monkeypatch.setattr(stages, "train_and_evaluate_many", many)
    rest = sweep.run_student_sweep(config, QUIET)
    assert all(r["train"]["resumed_from"] == 10 for r in rest["runs"].values())
    _assert_same_students(tmp_path / "resumed", tmp_path / "multi", field, 0, (*TIMING, "resumed_from"))
    # a third run finds every student cached
    logged.clear()
    sweep.run_student_sweep(config, logged.append)
    assert sum(line.endswith("cached (20 steps)") for line in logged) == 4
    assert not any("vmapped" in line for line in logged)


def _fake_trainers(monkeypatch):
    """Training replaced by fakes that write what `_train_stage` reads back; returns the calls, as
    ("one", workdir name) for `train_and_evaluate` and ("many", [its workdirs]) for a vmapped step."""
    calls = []

    def summary(cfg, wd, **extra):
        ckpt = Path(wd) / "ckpt"
        ckpt.mkdir(parents=True, exist_ok=True)
        (ckpt / "policy.json").write_text(
            json.dumps({"id": "0" * 32, "config": json.loads(cfg.to_json_best_effort())})
        )
        out = {"steps": cfg.train.num_steps, "finished": True, **extra}
        (Path(wd) / "train_summary.json").write_text(json.dumps(out))
        return out

    def one(cfg, wd, validate=None):
        calls.append(("one", Path(wd).parent.name))
        return summary(cfg, wd)

    def many(configs, workdirs, validators, log):
        calls.append(("many", [Path(w).parent.name for w in workdirs]))
        return [summary(c, w, models_in_step=len(configs)) for c, w in zip(configs, workdirs)]

    monkeypatch.setattr(stages, "train_and_evaluate", one)
    monkeypatch.setattr(stages, "train_and_evaluate_many", many)
    monkeypatch.setattr(sweep, "_eval_stage", lambda *a, **k: [])
    return calls


def test_students_of_other_shapes_or_past_max_models_fall_back_to_one_by_one(tmp_path, monkeypatch):
    calls = _fake_trainers(monkeypatch)
    monkeypatch.setattr(sweep, "plot_noise_curve", lambda *a, **k: None)
    monkeypatch.setattr(sweep, "plot_value_curve", lambda *a, **k: None)
    monkeypatch.setattr(sweep, "sweep_table", lambda results: [])
    # σ × seeds share a step, 3 at a time: one step of 3, and the fourth student alone
    config = _sweep_config(tmp_path / "a", "context_noise", (0.1, 0.3), seeds=(0, 1))
    config.sweep.max_models = 3
    sweep.run_student_sweep(config, QUIET)
    assert calls == [("many", ["0.1", "seed1", "0.3"]), ("one", "seed1")]
    # other context lengths do not: one by one, saying why
    calls.clear()
    logged = []
    sweep.run_student_sweep(_sweep_config(tmp_path / "b", "context", (2, 4)), logged.append)
    assert calls == [("one", "2"), ("one", "4")]
    assert "sweep: 2 groups of students train one after another (policy.context differ)" in logged
    # nor does anything without multi_model
    calls.clear()
    sweep.run_student_sweep(_sweep_config(tmp_path / "c", "seed", (0, 1), multi_model=False), QUIET)
    assert calls == [("one", "0"), ("one", "1")]
    # and a student already trained is not trained again
    calls.clear()
    sweep.run_student_sweep(_sweep_config(tmp_path / "c", "seed", (0, 1, 2)), QUIET)
    assert calls == [("one", "2")]
