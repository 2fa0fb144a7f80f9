"""The pipeline's evaluation cache: a result is reused only if it was sampled and picked the same way, of a
policy made from the same inputs, on as many episodes."""

import dataclasses
import json
import types

import ml_collections
import numpy as np

import s2l_jax.pipeline.stages as stages
from s2l_jax.eval.run import EvalSetup
from s2l_jax.policies.decision import DecisionRule, Sampler


def _fake_stage(tmp_path, monkeypatch):
    """A student checkpoint recipe and its data record, a fake policy (its spec only) and a fake
    `evaluate_policy` that logs each call's rule and n_action_steps and scores 0.1 × the number of calls."""
    ckpt = tmp_path / "student" / "ckpt"
    ckpt.mkdir(parents=True)
    (ckpt / "policy.json").write_text(json.dumps({"config": {"train": {"lr": 1e-4}}}))
    data = {"data": {"collect": {"mode_coef": 0.5}}}
    (ckpt.parent / "inputs.json").write_text(json.dumps(data))
    spec = types.SimpleNamespace(context=0, sampler="ddim", num_inference_steps=3, n_action_steps=8)
    policy = types.SimpleNamespace(spec=spec)
    config = ml_collections.ConfigDict({"train": {"lr": 1e-4}})
    monkeypatch.setattr(stages, "policy_from_recipe", lambda ckpt: (policy, config))
    monkeypatch.setattr(stages, "restore_policy", lambda ckpt: (policy, None, config, None))

    def with_fields(policy, config, n_action_steps=0):  # a closed-loop policy: one action per chunk
        if not n_action_steps:
            return policy
        return types.SimpleNamespace(
            spec=types.SimpleNamespace(**{**vars(spec), "n_action_steps": n_action_steps})
        )

    monkeypatch.setattr(stages, "with_policy_fields", with_fields)
    calls = []

    def fake_evaluate(policy, params, setup, noise, rule, sampler, context_source="commanded"):
        calls.append((rule.num_candidates, policy.spec.n_action_steps))
        return {
            "mean_score": 0.1 * len(calls),
            "mean_score_ci95": 0.0,
            "success_rate": 0.0,
            "noise": {"kind": noise.kind, "level": noise.level},
            "context_source": context_source,
            **({"selection": rule.info()} if rule.info() else {}),
        }

    monkeypatch.setattr(stages, "evaluate_policy", fake_evaluate)
    return ckpt, data, calls


def test_cached_result_is_reused_only_for_the_same_sampler_and_pick(tmp_path, monkeypatch):
    ckpt, data, calls = _fake_stage(tmp_path, monkeypatch)
    ev = ml_collections.ConfigDict({"noise_levels": (0.0,), "noise_kind": "bid", "num_episodes": 2})
    setup = EvalSetup("pusht", num_episodes=2)
    logged = []
    run = lambda rule=DecisionRule(), sampler=Sampler(): stages._eval_stage(
        "student", ckpt, ev, setup, tmp_path / "eval", logged.append, rule, sampler
    )
    first = run()
    assert [n for n, _ in calls] == [1] and "selection" not in first[0]
    assert np.isclose(run()[0]["mean_score"], 0.1) and len(calls) == 1  # same settings: cached
    pick = DecisionRule(16, -0.5)
    picked = run(pick)  # another pick: evaluated again, cache replaced
    assert [n for n, _ in calls] == [1, 16] and np.isclose(picked[0]["mean_score"], 0.2)
    stored = json.loads((tmp_path / "eval" / "student_bid0_commanded.json").read_text())
    assert stored["selection"] == {"num_candidates": 16, "mode_coef": -0.5}
    assert stored["sampler"] == {"method": "ddim", "num_steps": 3}  # the policy's own, as it ran
    run(pick)
    assert len(calls) == 2
    ddim10 = Sampler("ddim", 10)
    run(pick, ddim10)  # another sampler
    assert [n for n, _ in calls] == [1, 16, 16]
    assert "inputs" not in run(pick, ddim10)[0]
    assert len(calls) == 3  # the returned result leaves the inputs to its file
    # another episode count, another policy (its recorded config or its data), a record without inputs:
    # each is evaluated again, the log naming what changed
    again = lambda: run(pick, ddim10)
    setup = dataclasses.replace(setup, num_episodes=3)
    again()
    assert len(calls) == 4 and "cached with other num_episodes" in logged[-2]
    (ckpt / "policy.json").write_text(json.dumps({"config": {"train": {"lr": 3e-4}}}))
    again()
    assert len(calls) == 5 and "cached with other policy.config.train.lr" in logged[-2]
    data["data"]["collect"]["mode_coef"] = 1.0
    (ckpt.parent / "inputs.json").write_text(json.dumps(data))
    again()
    assert len(calls) == 6 and "policy.inputs.data.collect.mode_coef" in logged[-2]
    again()
    assert len(calls) == 6  # unchanged since: cached
    path = tmp_path / "eval" / "student_bid0_commanded.json"
    path.write_text(json.dumps({k: v for k, v in json.loads(path.read_text()).items() if k != "inputs"}))
    again()
    assert len(calls) == 7 and "without a record of its policy and env" in logged[-2]


def test_a_cached_evaluation_is_reused_only_for_as_many_executed_actions(tmp_path, monkeypatch):
    ckpt, _, calls = _fake_stage(tmp_path, monkeypatch)
    ev = ml_collections.ConfigDict({"noise_levels": (0.0,), "noise_kind": "bid", "num_episodes": 2})
    setup = EvalSetup("pusht", num_episodes=2)
    run = lambda n_action_steps=0: stages._eval_stage(
        "teacher", ckpt, ev, setup, tmp_path / "eval", logged.append, n_action_steps=n_action_steps
    )
    logged = []
    run()
    assert calls == [(1, 8)]  # the policy's own 8 executed actions
    run(n_action_steps=1)  # closed loop under the same name: not the open-loop result
    assert calls == [(1, 8), (1, 1)] and "cached with other n_action_steps" in logged[-2]
    run(n_action_steps=1)
    assert len(calls) == 2
    run()  # ... nor the other way round
    assert calls[-1] == (1, 8) and "cached with other n_action_steps" in logged[-2]
    # a result recorded without the count (before it was kept) stands for the policy's own
    path = tmp_path / "eval" / "teacher_bid0_commanded.json"
    res = json.loads(path.read_text())
    del res["inputs"]["n_action_steps"]
    path.write_text(json.dumps(res))
    run()
    assert len(calls) == 3


def test_an_evaluation_from_other_seeds_is_named_by_the_seeds_it_ran(tmp_path, monkeypatch):
    ckpt, _, calls = _fake_stage(tmp_path, monkeypatch)
    ev = ml_collections.ConfigDict({"noise_levels": (0.0,), "noise_kind": "bid", "num_episodes": 2})
    out = tmp_path / "eval"
    stages._eval_stage("teacher", ckpt, ev, EvalSetup("pusht", 2), out, print)
    stages._eval_stage("teacher", ckpt, ev, EvalSetup("pusht", 2, seed_start=200_000), out, print)
    assert len(calls) == 2  # the validation seeds' evaluation does not stand for the test seeds'
    assert sorted(p.name for p in out.iterdir()) == [
        "teacher_bid0_commanded.json",
        "teacher_bid0_commanded_from200000.json",
    ]
    assert (
        json.loads((out / "teacher_bid0_commanded_from200000.json").read_text())["inputs"]["seed_start"]
        == 200_000
    )


def test_cached_results_are_reported_without_the_weights(tmp_path, monkeypatch):
    """The weights are restored once, and only while some result is not cached: a run folder whose
    checkpoint holds only its recipe (carried home from another machine) still reports its evaluations."""
    ckpt, _, calls = _fake_stage(tmp_path, monkeypatch)
    policy, config = stages.policy_from_recipe(ckpt)
    restores = []

    def restore(ckpt):
        restores.append(ckpt)
        return policy, None, config, {"which": "best", "step": 7}

    monkeypatch.setattr(stages, "restore_policy", restore)
    ev = ml_collections.ConfigDict({"noise_levels": (0.0, 1.0), "noise_kind": "bid", "num_episodes": 2})
    setup = EvalSetup("pusht", num_episodes=2)
    first = stages._eval_stage("teacher", ckpt, ev, setup, tmp_path / "eval", print)
    assert len(restores) == 1 and len(calls) == 2 and first[1]["checkpoint"] == {"which": "best", "step": 7}
    again = stages._eval_stage("teacher", ckpt, ev, setup, tmp_path / "eval", print)
    assert len(restores) == 1 and len(calls) == 2
    assert [r["mean_score"] for r in again] == [r["mean_score"] for r in first]
