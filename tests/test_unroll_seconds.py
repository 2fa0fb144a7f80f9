"""The host unroll says where its wall time went: deciding (`policy_seconds`) and stepping (`env_seconds`),
and an evaluation carries the split into its result."""

import time

import jax
import numpy as np
from test_scan_equals_host import FAST, _tiny_policy

from s2l_jax.envs import make_batched_env
from s2l_jax.eval.run import EvalSetup, evaluate_policy
from s2l_jax.policies.unroll import unroll

PAUSE_S = 0.02


def test_the_unroll_times_its_decisions_and_its_env_steps_apart():
    policy, _ = _tiny_policy()  # a chunk policy: 8 actions per decision
    spec = policy.spec
    calls = []

    def act(obs, ctx, mask, key):  # a policy that takes PAUSE_S to decide, then commands the agent's spot
        calls.append(len(obs))
        time.sleep(PAUSE_S)
        window = np.repeat(obs[:, -1:, 18:20], spec.horizon, axis=1).astype(np.float32)
        return window[:, : spec.n_action_steps], {"window": window}

    t0 = time.perf_counter()
    with make_batched_env("pusht", 2, max_steps=40) as env:
        out = unroll(env, act, spec, np.array([0, 1]), jax.random.key(0))
    wall = time.perf_counter() - t0
    assert len(calls) == 40 // spec.n_action_steps == 5
    assert PAUSE_S * 5 <= out["policy_seconds"] < PAUSE_S * 5 + 0.5
    assert 0 < out["env_seconds"] and out["policy_seconds"] + out["env_seconds"] <= wall


def test_an_evaluation_reports_its_time_split():
    policy, params = _tiny_policy()
    res = evaluate_policy(policy, params, EvalSetup("pusht", 2, max_steps=16, max_envs=1), sampler=FAST)
    split = res["seconds_split"]
    assert set(split) == {"policy", "env"} and split["policy"] > 0 and split["env"] > 0
