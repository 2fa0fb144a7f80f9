"""The jitted unroll on the MJX twin decides and steps as the host unroll does on the same twin, env noise
(BID's per-decision `bid` included) and picks alike; the twin backend and collection work end to end."""

import jax
import numpy as np
import pytest

from experiments.configs import pusht_s2l, pusht_teacher
from s2l_jax.data.normalizer import min_max
from s2l_jax.envs import NoiseConfig
from s2l_jax.envs import mjx_pusht as mp
from s2l_jax.envs.mjx_host import MJXHostEnv
from s2l_jax.envs.mjx_loop import twin, twin_episodes
from s2l_jax.envs.noise import NoisyEnv
from s2l_jax.eval.run import EvalSetup, evaluate_policy
from s2l_jax.policies.decision import DecisionRule, Sampler, make_act_fn
from s2l_jax.policies.diffusion_policy import make_policy
from s2l_jax.policies.unroll import unroll
from s2l_jax.policies.unroll_scan import policy_unroll

SEEDS = np.array([100000, 100001, 100002])
RANGE = np.full(2, 512.0)
FAST = Sampler("ddim", 2)


@pytest.fixture(scope="module")
def env():
    return mp.make_env(max_steps=12)


def _tiny_policy(context: int = 0):
    c = pusht_teacher.get_config("smoke")
    if context:
        c = pusht_s2l.student_from(c)
    obs_norm = min_max(np.stack([np.zeros(20), np.full(20, 512.0)]))
    act_norm = min_max(np.stack([np.zeros(2), np.full(2, 512.0)]))
    policy = make_policy(c, obs_norm, act_norm)
    return policy, policy.init_params(jax.random.key(0))


def _both(env, policy, params, noise, rule=DecisionRule(), context_source="commanded", start_shift=0.0):
    """(final twin state of the scan, host unroll output, host env) for the same episodes and keys."""
    loop, init, draws = twin_episodes(SEEDS, noise, env)
    final, traces = policy_unroll(
        loop, policy, params, init + start_shift, draws, jax.random.key(4),
        rule=rule, sampler=FAST, agent_dims=(18, 19), context_source=context_source,
    )  # fmt: skip
    host = (
        NoisyEnv(MJXHostEnv(env, 3), noise, np.zeros(2), RANGE)
        if noise.kind != "none"
        else MJXHostEnv(env, 3)
    )
    act = make_act_fn(policy, params, rule, FAST, (18, 19))
    out = unroll(host, act, policy.spec, SEEDS, jax.random.key(4), context_source)
    return final.env, traces, out, host


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["bid", "bid_step"])
def test_student_scan_equals_host_loop(env, kind):
    policy, params = _tiny_policy(context=8)
    noise = NoiseConfig(kind=kind, level=1.0, seed=2)
    final, traces, out, host = _both(env, policy, params, noise, context_source="executed")
    np.testing.assert_allclose(np.asarray(final.score), out["scores"], atol=1e-4)
    # The scan and the host loop fuse float32 ops differently, and contacts + policy amplify rounding:
    # the obs may differ by as much as a start-state change of a few float32 ulps (1e-4 px) moves the scan.
    nudged, *_ = _both(env, policy, params, noise, context_source="executed", start_shift=1e-4)
    sensitivity = np.abs(np.asarray(nudged.obs) - np.asarray(final.obs)).max()
    inner = host.env if isinstance(host, NoisyEnv) else host
    assert np.abs(np.asarray(final.obs) - inner.obs).max() <= max(1e-2, 2 * sensitivity)
    assert traces["action"].shape == (3, 12, 2) and np.asarray(traces["active"]).all()


@pytest.mark.slow
def test_farthest_pick_scan_equals_host_loop(env):
    policy, params = _tiny_policy(context=8)
    rule = DecisionRule(num_candidates=3, mode_coef=0.0, pick="farthest")
    final, _, out, host = _both(env, policy, params, NoiseConfig(), rule)
    np.testing.assert_allclose(np.asarray(final.score), out["scores"], atol=1e-4)
    assert np.abs(np.asarray(final.obs) - host.obs).max() <= 5e-2


@pytest.mark.slow
def test_teacher_scan_with_mode_seeking_runs(env):
    policy, params = _tiny_policy()
    loop, init, draws = twin_episodes(SEEDS[:2], NoiseConfig(), env)
    final, traces = policy_unroll(
        loop, policy, params, init, draws, jax.random.key(0), rule=DecisionRule(16, 0.5), sampler=FAST
    )
    assert traces["action"].shape == (2, 12, 2) and not np.isnan(np.asarray(traces["block_pose"])).any()
    np.testing.assert_array_equal(np.asarray(final.env.steps), 12)
    acts = np.asarray(traces["action"])  # each decision's 8 actions are one chunk's: decisions differ
    assert np.abs(acts[:, 8] - acts[:, 7]).max() > 0


@pytest.mark.slow
def test_evaluate_policy_on_mjx_backend():
    policy, params = _tiny_policy(context=8)
    res = evaluate_policy(policy, params, EvalSetup("pusht", 2, backend="mjx"), sampler=FAST)
    assert res["backend"] == "mjx" and res["n_episodes"] == 2 and res["seeds"] == [100000, 100001]
    assert res["lengths"] == [300, 300]
    # hovering is counted as on the host backends: steps after which the agent moves < 5 px in 8 steps
    assert len(res["still_steps"]) == 2 and res["still_fraction"] == sum(res["still_steps"]) / 600


def test_backend_and_physics_settings_are_checked():
    assert twin("") is twin("") and twin("iterations=10").params.iterations == 10
    with pytest.raises(ValueError, match=r"unknown env\.backend 'bullet'"):
        EvalSetup("pusht", backend="bullet")
    with pytest.raises(ValueError, match=r"only applies to env\.backend='mjx'"):
        EvalSetup("pusht", physics="iterations=10")
    policy, params = _tiny_policy()
    with pytest.raises(ValueError, match="host backends only"):
        evaluate_policy(policy, params, EvalSetup("pusht", 1, backend="mjx"), act_fn=lambda *a: None)


def test_every_level_of_a_noise_kind_shares_one_compiled_unroll(env):
    policy, params = _tiny_policy()

    def run(level):
        loop, init, draws = twin_episodes(SEEDS, NoiseConfig(kind="bid", level=level, seed=2), env)
        final, _ = policy_unroll(loop, policy, params, init, draws, jax.random.key(4), sampler=FAST)
        return np.asarray(final.env.obs)

    low = run(0.5)
    compiled = policy_unroll._cache_size()
    high = run(2.0)
    assert policy_unroll._cache_size() == compiled  # no new program for another level
    assert np.abs(high - low).max() > 1.0  # px: and the level is the one given


def test_a_batch_of_mixed_levels_is_noised_as_each_level_alone():
    """Envs of different levels in one batch: the level is per-env data, so each env's executed actions
    are those of a batch of its own level (the physics then steps each env on its own actions)."""
    import jax.numpy as jnp

    from s2l_jax.envs import noise_jax as nj

    actions = jnp.asarray(np.random.default_rng(0).uniform(100, 400, (6, len(SEEDS), 2)), jnp.float32)
    rng = jnp.asarray(RANGE, jnp.float32)
    step = jax.jit(jax.vmap(nj.apply_action_noise, in_axes=(None, 0, 0, 0, None)), static_argnums=0)

    def executed(cfg, draws, reps):
        state = jax.vmap(lambda _: nj.init_state(2))(jnp.arange(len(SEEDS) * reps))
        out = []
        for a in actions:
            e, state = step(cfg, draws, state, jnp.tile(a, (reps, 1)), rng)
            out.append(np.asarray(e))
        return np.stack(out)

    for kind, level in (("gaussian", 0.1), ("bid_step", 1.0)):
        configs = [NoiseConfig(kind, 0.0, seed=2), NoiseConfig(kind, level, seed=2)]
        draws = [nj.host_draws(c, SEEDS, len(actions), 2) for c in configs]
        alone = [executed(c, d, 1) for c, d in zip(configs, draws)]
        mixed = executed(configs[1], jax.tree.map(lambda a, b: jnp.concatenate([a, b]), *draws), 2)
        n = len(SEEDS)
        np.testing.assert_array_equal(mixed[:, :n], np.asarray(actions))  # level 0: the commanded actions
        np.testing.assert_array_equal(mixed[:, :n], alone[0])
        np.testing.assert_array_equal(mixed[:, n:], alone[1])
        assert np.abs(mixed[:, n:] - mixed[:, :n]).max() > 1.0  # px: the other level is noised
