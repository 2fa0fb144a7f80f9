"""K models validated in one unroll (`ClosedLoopValidator.many`) score as each alone, and a vmapped
group of students validates that way: once per validation step, with each model's own key."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import write_circle_demos

from experiments.configs import pusht_s2l
from s2l_jax.envs import NoiseConfig, make_batched_env
from s2l_jax.pipeline import validation
from s2l_jax.pipeline.validation import make_validator
from s2l_jax.policies.decision import make_act_fn, make_act_fn_many
from s2l_jax.policies.unroll import HoverRecorder, unroll
from s2l_jax.train.loop import prepare_run, train_and_evaluate
from s2l_jax.train.multi import stack_states
from s2l_jax.train.multi_loop import train_and_evaluate_many


def _config(store, seed=0, sigma=0.2):
    c = pusht_s2l.get_config("smoke").student  # MLP student with c=8 context, 40 steps of 10 per call
    c.data.path, c.train.seed, c.policy.context_noise = store, seed, sigma
    c.train.eval_every = 20  # validated at 20 and 40
    c.eval.val_episodes = 2
    return c


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    return write_circle_demos(tmp_path_factory.mktemp("store") / "a.zarr", num_episodes=3)


def _val_scores(workdir):
    return [
        r["val_score"] for line in open(workdir / "metrics.jsonl") if "val_score" in (r := json.loads(line))
    ]


def _runs(store, tmp_path, k=3):
    """k untrained smoke students of other seeds and σ: their params, so their actions, differ."""
    return [prepare_run(_config(store, seed=s, sigma=0.1 * s), tmp_path / str(s)) for s in range(k)]


def test_k_policies_decide_in_one_call_as_each_alone(store, tmp_path):
    runs = _runs(store, tmp_path)
    policy_K = jax.tree.map(
        lambda *x: jnp.stack(x), *[r.policy.replace(spec=runs[0].policy.spec) for r in runs]
    )
    params_K = stack_states([r.state for r in runs]).params
    act_K = make_act_fn_many(policy_K, params_K)
    rng = np.random.default_rng(0)
    spec, e = runs[0].policy.spec, 5
    obs = rng.uniform(0, 512, (3 * e, spec.n_obs_steps, spec.obs_dim)).astype(np.float32)
    ctx = rng.uniform(0, 512, (3 * e, spec.context, spec.action_dim)).astype(np.float32)
    mask = rng.random((3 * e, spec.context)) < 0.7
    keys = jax.random.split(jax.random.key(3), 3)
    actions, aux = act_K(obs, ctx, mask, keys)
    for k, r in enumerate(runs):
        rows = slice(k * e, (k + 1) * e)
        alone, aux_alone = make_act_fn(r.policy, r.state.params)(obs[rows], ctx[rows], mask[rows], keys[k])
        np.testing.assert_allclose(actions[rows], alone, rtol=1e-5, atol=1e-3)  # env units (px)
        np.testing.assert_allclose(aux["window"][rows], aux_alone["window"], rtol=1e-5, atol=1e-3)
    assert np.abs(actions[:e] - actions[e : 2 * e]).max() > 1.0  # the models do differ


def test_one_unroll_of_k_models_follows_each_models_own_trajectories(store, tmp_path):
    runs, seeds = _runs(store, tmp_path), np.array([200_000, 200_001])
    policy_K = jax.tree.map(
        lambda *x: jnp.stack(x), *[r.policy.replace(spec=runs[0].policy.spec) for r in runs]
    )
    act_K = make_act_fn_many(policy_K, stack_states([r.state for r in runs]).params)
    keys = jax.random.split(jax.random.key(5), 3)

    def agent_paths(act, k, key):
        rec = HoverRecorder((18, 19))  # keeps the agent's position at every step
        with make_batched_env("pusht", k * len(seeds), NoiseConfig()) as env:
            unroll(env, act, runs[0].policy.spec, np.tile(seeds, k), key, max_steps=30, recorders=[rec])
        return np.stack(rec.positions, axis=1)  # (k·E, steps, 2)

    together = agent_paths(act_K, 3, keys)
    for k, r in enumerate(runs):
        alone = agent_paths(make_act_fn(r.policy, r.state.params), 1, keys[k])
        rows = slice(k * len(seeds), (k + 1) * len(seeds))
        np.testing.assert_allclose(together[rows], alone, rtol=0, atol=1e-2)
    assert np.abs(together[0] - together[2]).max() > 1.0  # other models, other paths


def test_many_models_in_one_validation_score_as_each_alone(store, tmp_path):
    runs = _runs(store, tmp_path)
    validate = make_validator(runs[0].config)
    assert validate == make_validator(runs[2].config)  # σ and seed aside, one validation
    keys = jax.random.split(jax.random.key(7), 3)
    params_K = stack_states([r.state for r in runs]).params
    together = validate.many([r.policy for r in runs], params_K, keys)
    alone = [validate(r.policy, r.state.params, k) for r, k in zip(runs, keys)]
    for t, a in zip(together, alone):
        np.testing.assert_allclose(t["scores"], a["scores"], rtol=0, atol=1e-6)
        assert (t["mean_score"], t["success_rate"]) == pytest.approx((a["mean_score"], a["success_rate"]))
    assert together[0]["scores"][0] > 0.0 == together[0]["scores"][1]  # seed 200000 starts half covered


def test_a_vmapped_group_validates_together_with_the_scores_of_separate_runs(store, tmp_path, monkeypatch):
    calls = []
    many = validation.ClosedLoopValidator.many
    monkeypatch.setattr(
        validation.ClosedLoopValidator,
        "many",
        lambda self, p, w, k: calls.append(len(p)) or many(self, p, w, k),
    )
    configs = [_config(store, seed=0), _config(store, seed=1)]
    workdirs = [tmp_path / "k0", tmp_path / "k1"]
    train_and_evaluate_many(configs, workdirs, [make_validator(c) for c in configs], log=lambda *_: None)
    assert calls == [2, 2]  # steps 20 and 40: both models in one unroll each time
    # the second model (its own key and validation key) scores as its run alone does
    train_and_evaluate(configs[1], tmp_path / "alone", validate=make_validator(configs[1]))
    together, alone = _val_scores(workdirs[1]), _val_scores(tmp_path / "alone")
    assert len(together) == 2
    np.testing.assert_allclose(together, alone, rtol=0, atol=1e-4)
