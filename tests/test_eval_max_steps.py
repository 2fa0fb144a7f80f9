"""`eval.max_steps` ends every episode of an evaluation or validation after that many steps, as an env
whose own limit is that short does, and an evaluation cut short never stands for a full one in the cache."""

import json

import jax
import ml_collections
import numpy as np
import pytest
from test_scan_equals_host import FAST, _tiny_policy

from experiments.configs import pusht_s2l
from s2l_jax.distill.collect_mjx import collect_batch_mjx
from s2l_jax.envs import NoiseConfig, eval_seeds, make_batched_env
from s2l_jax.envs import mjx_pusht as mp
from s2l_jax.envs.mjx_loop import twin_episodes
from s2l_jax.eval.run import EvalSetup, evaluate_policy
from s2l_jax.pipeline.stages import _stale_eval
from s2l_jax.pipeline.sweep import _run_evals
from s2l_jax.pipeline.validation import ClosedLoopValidator
from s2l_jax.policies.decision import DecisionRule, make_act_fn
from s2l_jax.policies.unroll import unroll
from s2l_jax.policies.unroll_scan import policy_unroll


def test_a_host_evaluation_cut_at_max_steps_is_one_on_envs_of_that_limit():
    policy, params = _tiny_policy(context=8)
    res = evaluate_policy(policy, params, EvalSetup("pusht", 2, max_steps=12), sampler=FAST)
    assert res["lengths"] == [12, 12] and res["max_steps"] == 12  # the result says it was cut
    seeds = eval_seeds("pusht", 2)
    act = make_act_fn(policy, params, DecisionRule(), FAST, (18, 19))
    with make_batched_env("pusht", 2, max_steps=12) as env:
        short = unroll(env, act, policy.spec, seeds, jax.random.key(0))
    assert res["scores"] == [float(s) for s in short["scores"]]
    # a limit at or beyond the task's is no cut
    teacher, teacher_params = _tiny_policy()
    full = evaluate_policy(teacher, teacher_params, EvalSetup("pusht", 1, max_steps=10_000), sampler=FAST)
    assert full["lengths"] == [300] and "max_steps" not in full
    assert (
        EvalSetup("pusht", max_steps=300).max_steps == 0
        and EvalSetup("pusht", max_steps=299).max_steps == 299
    )
    with pytest.raises(ValueError, match=r"eval\.max_steps must be >= 0"):
        EvalSetup("pusht", max_steps=-1)


def test_validation_episodes_stop_at_max_steps():
    policy, params = _tiny_policy()
    validate = ClosedLoopValidator("pusht", (200000,), DecisionRule(), FAST, (18, 19), None, max_steps=16)
    out = validate(policy, params, jax.random.key(0))
    act = make_act_fn(policy, params, DecisionRule(), FAST, (18, 19))
    with make_batched_env("pusht", 1, max_steps=16) as env:
        short = unroll(env, act, policy.spec, np.array([200000]), jax.random.key(0))
    np.testing.assert_array_equal(out["scores"], short["scores"])


def test_a_cached_evaluation_of_another_episode_limit_is_stale():
    sampler, inputs = {"method": "ddim"}, {"num_episodes": 3}
    full = json.loads(json.dumps({"sampler": sampler, "selection": None, "inputs": inputs}))
    short_inputs = {**inputs, "max_steps": 100}
    assert _stale_eval(full, sampler, None, inputs) == ""
    assert "episode limit" in _stale_eval(full, sampler, None, short_inputs)
    assert "episode limit" in _stale_eval({**full, "inputs": short_inputs}, sampler, None, inputs)


@pytest.mark.slow
def test_a_twin_evaluation_cut_at_max_steps_is_the_scan_on_a_twin_of_that_limit():
    policy, params = _tiny_policy(context=8)
    res = evaluate_policy(policy, params, EvalSetup("pusht", 2, backend="mjx", max_steps=12), sampler=FAST)
    assert res["lengths"] == [12, 12]
    loop, init, draws = twin_episodes(eval_seeds("pusht", 2), NoiseConfig(), mp.make_env(max_steps=12))
    final, _ = policy_unroll(loop, policy, params, init, draws, jax.random.key(0), sampler=FAST,
                             agent_dims=(18, 19))  # fmt: skip
    np.testing.assert_allclose(res["scores"], np.asarray(final.env.score), atol=1e-6)


@pytest.mark.slow
def test_a_twin_collection_cuts_its_episodes_at_collect_max_steps():
    policy, params = _tiny_policy()
    cfg = pusht_s2l.get_config("smoke").collect
    cfg.max_steps, cfg.sampler.method, cfg.sampler.num_steps = 12, "ddim", 2
    episodes = collect_batch_mjx(policy, params, eval_seeds("pusht", 2), jax.random.key(0), cfg)
    assert [e["meta"]["length"] for e in episodes] == [12, 12]
    assert [len(e["steps"]["action"]) for e in episodes] == [12, 12]


def test_a_sweep_pairs_its_students_only_with_run_results_of_its_episode_limit(tmp_path):
    (tmp_path / "eval").mkdir()
    cut = {"seeds": [100000], "scores": [0.5], "max_steps": 100, "noise": {"kind": "none", "level": 0.0}}
    (tmp_path / "eval" / "teacher_bid0_commanded.json").write_text(json.dumps(cut))
    ev = ml_collections.ConfigDict({"noise_kind": "bid", "seed_start": 0})
    assert _run_evals(tmp_path, ev, "teacher", max_steps=0) == []
    assert _run_evals(tmp_path, ev, "teacher", max_steps=100) == [cut]
