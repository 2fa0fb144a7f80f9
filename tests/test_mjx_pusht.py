"""The MJX twin of Push-T: jit/vmap API, reward, reset distribution, JAX noise, jitted rollouts."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from experiments.configs import pusht_s2l, pusht_teacher
from s2l_jax.data.normalizer import min_max
from s2l_jax.envs import NoiseConfig, make_batched_env
from s2l_jax.envs import mjx_pusht as mp
from s2l_jax.envs import noise_jax as nj
from s2l_jax.envs import pusht_geometry as geom
from s2l_jax.envs import pusht_geometry_jax as gj
from s2l_jax.envs.mjx_host import MJXHostEnv
from s2l_jax.envs.mjx_pusht_model import PhysicsParams
from s2l_jax.envs.noise import NoisyEnv
from s2l_jax.eval.jax_rollout import policy_rollout
from s2l_jax.eval.rollout import make_act_fn, rollout
from s2l_jax.policies.diffusion_policy import make_policy

SEEDS = np.array([100000, 100001, 100002])
RANGE = np.full(2, 512.0)


@pytest.fixture(scope="module")
def env():
    return mp.make_env(max_steps=12)


def _circle_actions(steps: int, b: int = 3) -> np.ndarray:
    t = np.arange(steps)[:, None]
    i = np.arange(b)[None]
    return np.stack([256 + 90 * np.cos(t / 4 + i), 256 + 90 * np.sin(t / 4 + i)], -1).astype(np.float32)


def _run(env, init, actions):
    state = mp.batch_reset_jit(env, jnp.asarray(init, jnp.float32))
    states = [state]
    for a in actions:
        state = mp.batch_step_jit(env, state, jnp.asarray(a))
        states.append(state)
    return states


def test_jit_vmap_shapes_no_nan_deterministic(env):
    init = mp.initial_states(SEEDS)
    acts = _circle_actions(12)
    a, b = _run(env, init, acts), _run(env, init, acts)
    last = a[-1]
    assert last.obs.shape == (3, 20) and last.obs.dtype == jnp.float32
    assert last.reward.shape == (3,) and last.done.dtype == jnp.bool_
    assert not np.isnan(np.stack([np.asarray(s.obs) for s in a])).any()
    np.testing.assert_array_equal(np.asarray(last.obs), np.asarray(b[-1].obs))
    # the time limit ends every episode at 12 steps, and a finished env is frozen
    np.testing.assert_array_equal(np.asarray(last.steps), 12)
    assert np.asarray(last.done).all()
    frozen = mp.batch_step_jit(env, last, jnp.asarray(acts[0]))
    np.testing.assert_array_equal(np.asarray(frozen.obs), np.asarray(last.obs))
    # the agent follows the PD law exactly (kinematic): same position as the pymunk env's agent
    host = make_batched_env("pusht", 3)
    host.reset(SEEDS)
    for act in acts:
        obs, _, _, _ = host.step(act)
    np.testing.assert_allclose(np.asarray(last.obs)[:, 18:], obs[:, 18:], atol=1e-2)
    # open_loop is the same steps as one jitted scan: every step's obs and reward
    obs_t, rew_t = jax.jit(lambda i, x: mp.open_loop(env, i, x))(jnp.asarray(init, jnp.float32), acts)
    np.testing.assert_allclose(np.asarray(obs_t), np.stack([np.asarray(s.obs) for s in a[1:]]), atol=1e-4)
    np.testing.assert_allclose(np.asarray(rew_t), np.stack([np.asarray(s.reward) for s in a[1:]]), atol=1e-6)


def test_reset_matches_pymunk_initial_obs(env):
    host = make_batched_env("pusht", 3)
    obs = host.reset(SEEDS)
    state = mp.batch_reset_jit(env, jnp.asarray(mp.initial_states(SEEDS), jnp.float32))
    np.testing.assert_allclose(np.asarray(state.obs), obs, atol=2e-4)
    cov = np.array([geom.coverage(p) for p in mp.initial_states(SEEDS)[:, 2:]])
    np.testing.assert_allclose(np.asarray(state.coverage), cov, atol=1e-5)


def test_reward_is_one_at_goal_and_coverage_matches_shapely():
    goal = jnp.asarray(geom.GOAL_POSE, jnp.float32)
    assert float(jax.jit(gj.reward_from_coverage)(jax.jit(gj.coverage)(goal))) == 1.0
    rng = np.random.default_rng(0)
    poses = np.concatenate(
        [
            geom.GOAL_POSE + rng.normal(0, [8, 8, 0.2], (200, 3)),
            np.stack([rng.uniform(120, 390, 200), rng.uniform(120, 390, 200), rng.uniform(-4, 4, 200)], 1),
        ]
    )
    ref = np.array([geom.coverage(p) for p in poses])
    got = np.asarray(jax.jit(jax.vmap(gj.coverage))(jnp.asarray(poses, jnp.float32)))
    assert np.abs(got - ref).max() < 5e-6
    assert (ref > 0.5).sum() > 100 and (ref == 0).sum() > 20  # both regimes are exercised


@pytest.mark.parametrize(
    "cfg",
    [
        NoiseConfig(kind="bid", level=2.0, seed=5, window=4),
        NoiseConfig(kind="gaussian", level=0.02, seed=1),
        NoiseConfig(kind="gaussian", level=0.02, seed=1, ou_theta=0.3),
        NoiseConfig(kind="bid", level=0.0),
    ],
)
def test_jax_noise_equals_numpy_noise(cfg):
    class Recorder:  # a BatchedEnv stand-in that only records what it is asked to execute
        batch_size, seeds, envs = 3, SEEDS, []
        done = np.zeros(3, bool)

        def reset(self, seeds):
            self.seeds = np.asarray(seeds)
            return np.zeros((3, 20))

        def step(self, actions):
            return np.zeros((3, 20)), np.zeros(3), self.done, {}

    host = NoisyEnv(Recorder(), cfg, np.zeros(2), RANGE)
    host.reset(SEEDS)
    acts = _circle_actions(13)
    want = np.stack([host.step(a)[3].get("executed_action", a) for a in acts])
    draws = nj.host_draws(cfg, SEEDS, 13, 2)
    state = jax.vmap(lambda _: nj.init_state(2))(jnp.arange(3))
    apply = jax.jit(jax.vmap(lambda d, s, a: nj.apply_action_noise(cfg, d, s, a, jnp.asarray(RANGE))))
    got = []
    for a in acts:
        ex, state = apply(draws, state, jnp.asarray(a))
        got.append(np.asarray(ex))
    np.testing.assert_allclose(np.stack(got), want, atol=2e-3)  # float32 vs float64 on 512-px values
    if cfg.level == 0:
        np.testing.assert_array_equal(np.stack(got), acts)
    else:
        assert np.abs(want - acts).max() > 1.0


def test_displace_block_matches_pymunk():
    from s2l_jax.envs.pusht import PushTEnv, block_pose

    host = PushTEnv()
    host.reset(seed=3)
    host.displace_object(12.0, -7.0, 0.3)
    env = mp.make_env()
    state = mp.reset(env, jnp.asarray(mp.initial_states([3])[0], jnp.float32))
    moved = mp.displace_block(state, jnp.array([12.0, -7.0, 0.3]))
    np.testing.assert_allclose(np.asarray(mp.block_pose(moved)), block_pose(host.bodies), atol=2e-3)


def _tiny_policy(context: int = 0):
    c = pusht_teacher.get_config("smoke")
    if context:
        c = pusht_s2l.student_from(c)
    obs_norm = min_max(np.stack([np.zeros(20), np.full(20, 512.0)]))
    act_norm = min_max(np.stack([np.zeros(2), np.full(2, 512.0)]))
    policy = make_policy(c, obs_norm, act_norm)
    return policy, policy.init_params(jax.random.key(0))


@pytest.mark.slow
def test_student_scan_equals_host_loop(env):
    policy, params = _tiny_policy(context=8)
    noise = NoiseConfig(kind="bid", level=1.0, seed=2)
    init = mp.initial_states(SEEDS)
    draws = nj.host_draws(noise, SEEDS, env.max_steps + 16, 2)
    final, traces = policy_rollout(
        env,
        policy,
        params,
        jnp.asarray(init, jnp.float32),
        draws,
        jax.random.key(4),
        noise,
        "executed",
        num_steps=2,
        method="ddim",
    )
    host = NoisyEnv(MJXHostEnv(env, 3), noise, np.zeros(2), RANGE)
    out = rollout(
        host,
        make_act_fn(policy, params, num_steps=2, method="ddim"),
        SEEDS,
        jax.random.key(4),
        2,
        2,
        context=8,
        context_source="executed",
    )
    np.testing.assert_allclose(np.asarray(final.score), out["scores"], atol=1e-4)
    # The scan and the host loop fuse float32 ops differently, and contacts + policy amplify rounding:
    # the obs may differ by as much as a start-state change of a few float32 ulps (1e-4 px) makes the
    # scan itself differ (measured: 0.012 px after 12 steps, against 0.0135 between scan and host).
    nudged, _ = policy_rollout(
        env, policy, params, jnp.asarray(init + 1e-4, jnp.float32), draws, jax.random.key(4), noise,
        "executed", num_steps=2, method="ddim",
    )  # fmt: skip
    sensitivity = np.abs(np.asarray(nudged.obs) - np.asarray(final.obs)).max()
    assert np.abs(np.asarray(final.obs) - host.env.obs).max() <= max(1e-2, 2 * sensitivity)
    assert traces["action"].shape == (3, 12, 2) and np.asarray(traces["active"]).all()


@pytest.mark.slow
def test_farthest_pick_scan_equals_host_loop(env):
    """The scan and the host loop decide alike with the 'farthest' pick among 3 draws (static env)."""
    policy, params = _tiny_policy(context=8)
    noise = NoiseConfig()
    init = mp.initial_states(SEEDS)
    draws = nj.host_draws(noise, SEEDS, env.max_steps + 16, 2)
    rule = {"num_candidates": 3, "mode_coef": 0.0, "num_steps": 2, "method": "ddim", "pick": "farthest"}
    final, _ = policy_rollout(
        env, policy, params, jnp.asarray(init, jnp.float32), draws, jax.random.key(4), noise, "commanded",
        agent_dims=(18, 19), **rule,
    )  # fmt: skip
    host = NoisyEnv(MJXHostEnv(env, 3), noise, np.zeros(2), RANGE)
    act = make_act_fn(policy, params, agent_dims=(18, 19), **rule)
    out = rollout(host, act, SEEDS, jax.random.key(4), 2, 2, context=8)
    np.testing.assert_allclose(np.asarray(final.score), out["scores"], atol=1e-4)
    # the same trajectories, up to float rounding (the test above measures how much the two may drift)
    assert np.abs(np.asarray(final.obs) - host.env.obs).max() <= 5e-2


@pytest.mark.slow
def test_teacher_scan_with_mode_seeking_runs(env):
    policy, params = _tiny_policy()
    noise = NoiseConfig()
    init = jnp.asarray(mp.initial_states(SEEDS[:2]), jnp.float32)
    draws = nj.host_draws(noise, SEEDS[:2], env.max_steps + 16, 2)
    final, traces = policy_rollout(
        env,
        policy,
        params,
        init,
        draws,
        jax.random.key(0),
        noise,
        num_candidates=16,
        mode_coef=0.5,
        n_modes=3,
        num_steps=2,
        method="ddim",
    )
    assert traces["action"].shape == (2, 12, 2) and not np.isnan(np.asarray(traces["block_pose"])).any()
    np.testing.assert_array_equal(np.asarray(final.steps), 12)
    # each decision's 8 actions are one chunk's executed part: consecutive decisions differ
    acts = np.asarray(traces["action"])
    assert np.abs(acts[:, 8] - acts[:, 7]).max() > 0


def test_backend_switch_rejects_unknown_backend_and_eval_config_loads():
    from experiments.configs import eval as eval_config
    from s2l_jax.eval.run import evaluate_policy

    assert eval_config.get_config("mjx").env.backend == "mjx"
    assert pusht_teacher.get_config("smoke").env.backend == "pymunk"
    policy, params = _tiny_policy()
    with pytest.raises(ValueError, match=r"unknown env\.backend 'bullet'"):
        evaluate_policy(policy, params, "pusht", 1, NoiseConfig(), backend="bullet")


@pytest.mark.slow
def test_evaluate_policy_on_mjx_backend():
    from s2l_jax.eval.run import evaluate_policy

    policy, params = _tiny_policy(context=8)
    res = evaluate_policy(
        policy, params, "pusht", 2, NoiseConfig(), num_steps=2, method="ddim", backend="mjx"
    )
    assert res["backend"] == "mjx" and res["n_episodes"] == 2 and res["seeds"] == [100000, 100001]
    assert all(0.0 <= s <= 1.0 for s in res["scores"]) and res["lengths"] == [300, 300]
    # hovering is counted as on the host backends: steps after which the agent moves < 5 px in 8 steps
    assert len(res["still_steps"]) == 2 and all(0 <= n <= 300 - 8 for n in res["still_steps"])
    assert res["still_fraction"] == sum(res["still_steps"]) / 600


def _collect_cfg(**kw):
    cfg = pusht_s2l.get_config("smoke").collect
    cfg.update(
        {"num_episodes": 3, "num_envs": 2, "num_candidates": 4, "method": "ddim", "num_steps": 2, **kw}
    )
    return cfg


@pytest.mark.slow
def test_mjx_teacher_collection_store_and_stall_rule(tmp_path):
    from s2l_jax.data.replay_store import load_replay
    from s2l_jax.distill.collect_mjx import collect_teacher_rollouts_mjx

    env40 = mp.make_env(max_steps=40)  # 5 decisions of 8 steps
    policy, params = _tiny_policy()
    # a gain of 0.5 coverage never happens: every episode stalls after 1 + patience decisions
    cfg = _collect_cfg(seed_start=100000, stall_patience=2, stall_min_improvement=0.5)
    summary = collect_teacher_rollouts_mjx(policy, params, cfg, "pusht", tmp_path / "r", env=env40)
    assert summary["num_episodes"] == 3 and summary["stall_rate"] == 1.0 and summary["backend"] == "mjx"
    replay = load_replay(tmp_path / "r" / "rollouts.zarr")
    assert replay.episode_lengths.tolist() == [24, 24, 24]
    for i, seed in enumerate(SEEDS):
        ep = replay.episode(i)
        meta = replay.episodes[i]
        assert meta["seed"] == seed and meta["stalled"] and meta["length"] == 24
        start = mp.initial_states([seed])[0]
        start[4] %= 2 * np.pi  # the stored state is DP's, angle mod 2π, like the pymunk env's get_state
        np.testing.assert_allclose(ep["state"][0], start, atol=1e-3)
        np.testing.assert_allclose(ep["obs"][0], host_obs(seed), atol=1e-2)
        # the executed actions are the chosen chunks' executed slice (DP's offset 1, 8 steps)
        assert ep["chunk"].shape == (3, 16, 2) and ep["density"].shape == (3, 4)
        np.testing.assert_allclose(ep["action"], ep["chunk"][:, 1:9].reshape(24, 2), atol=1e-5)
    # resuming skips the committed seeds
    again = collect_teacher_rollouts_mjx(policy, params, cfg, "pusht", tmp_path / "r", env=env40)
    assert again["num_episodes"] == 3


def host_obs(seed: int) -> np.ndarray:
    env = make_batched_env("pusht", 1)
    return env.reset([seed])[0]


def test_env_physics_config_picks_the_twin():
    from s2l_jax.eval.mjx_eval import twin
    from s2l_jax.eval.run import evaluate_policy

    assert twin("") is twin("") and twin("").params == PhysicsParams()
    slow = twin("iterations=10")
    assert slow.params.iterations == 10 and slow.params.timestep == PhysicsParams().timestep
    with pytest.raises(ValueError, match=r"only applies to env\.backend='mjx'"):
        evaluate_policy(None, None, "pusht", 1, NoiseConfig(), physics="iterations=10")
    with pytest.raises(ValueError, match="act_fn applies to the host backends only"):
        evaluate_policy(None, None, "pusht", 1, NoiseConfig(), backend="mjx", act_fn=lambda *a: None)


def test_physics_presets_expand_and_later_items_override():
    from s2l_jax.envs.mjx_pusht_model import parse_physics

    fast = parse_physics("fast")
    assert (fast.timestep, fast.max_contacts, fast.substeps) == (0.02, 8, 5)
    assert fast.iterations == PhysicsParams().iterations
    assert parse_physics("fast,max_contacts=0") == PhysicsParams(timestep=0.02)
    assert parse_physics("default") == parse_physics("") == PhysicsParams()
    with pytest.raises(ValueError, match="preset in \\['fast'\\]"):
        parse_physics("fastest")
    with pytest.raises(ValueError, match="does not divide"):
        _ = parse_physics("timestep=0.03").substeps


def test_max_contacts_keeps_the_deepest_contacts_and_rebase_carries_the_state():
    """A twin that solves only the 8 deepest of its 34 contact candidates pushes the block like the full
    model (circle pushes, and the bar pressed flat against the left wall by a push at the stem's end)."""
    full = mp.make_env(max_steps=40)
    cut = mp.make_env(PhysicsParams(max_contacts=8), max_steps=40)
    assert mp.batch_reset_jit(full, jnp.zeros((1, 5))).data._impl.contact.dist.shape == (1, 34)
    assert mp.batch_reset_jit(cut, jnp.zeros((1, 5))).data._impl.contact.dist.shape == (1, 8)
    # a T whose bar lies 5 px from the left wall (at x = 7), pushed at its stem end until it presses on it
    wall = np.array([[160.0, 250.0, 12.0, 250.0, -np.pi / 2]])
    init = np.concatenate([mp.initial_states(SEEDS), wall])
    actions = np.concatenate([_circle_actions(30), np.tile([[[140.0, 250.0]]], (30, 1, 1))], 1)
    poses = []
    for env in (full, cut):
        states = _run(env, init, actions)
        poses.append(np.stack([np.asarray(mp.block_pose(s)) for s in states]))
    moved = np.abs(poses[0][-1] - poses[0][0]).max(-1)
    assert (moved > 4.0).all(), moved  # every block was pushed
    np.testing.assert_allclose(poses[1], poses[0], atol=1e-2)
    # rebase: the full model's state on the cut model's layout steps on like the full model
    s_full = _run(full, init, actions[:5])[-1]
    s_cut = jax.vmap(mp.rebase, in_axes=(None, 0))(cut, s_full)
    assert s_cut.data._impl.contact.dist.shape == (4, 8)
    a = mp.batch_step_jit(cut, s_cut, jnp.asarray(actions[5]))
    b = mp.batch_step_jit(full, s_full, jnp.asarray(actions[5]))
    np.testing.assert_allclose(np.asarray(mp.block_pose(a)), np.asarray(mp.block_pose(b)), atol=1e-3)
