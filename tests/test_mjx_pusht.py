"""The MJX twin of Push-T: jit/vmap API, reward, reset distribution, JAX noise, jitted rollouts."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from s2l_jax.envs import NoiseConfig, make_batched_env
from s2l_jax.envs import mjx_pusht as mp
from s2l_jax.envs import noise_jax as nj
from s2l_jax.envs import pusht_geometry as geom
from s2l_jax.envs import pusht_geometry_jax as gj
from s2l_jax.envs.mjx_pusht_model import PhysicsParams
from s2l_jax.envs.noise import NoisyEnv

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


@pytest.mark.slow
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
        NoiseConfig(kind="bid_step", level=2.0, seed=5, window=4),
        NoiseConfig(kind="gaussian", level=0.02, seed=1),
        NoiseConfig(kind="gaussian", level=0.02, seed=1, ou_theta=0.3),
        NoiseConfig(kind="bid_step", level=0.0),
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


def test_physics_presets_expand_and_later_items_override():
    from s2l_jax.envs.mjx_pusht_model import parse_physics

    fast = parse_physics("fast")
    assert (fast.timestep, fast.max_contacts, fast.substeps) == (0.02, 8, 5)
    assert fast.iterations == PhysicsParams().iterations
    assert parse_physics("fast,max_contacts=0") == PhysicsParams(timestep=0.02, max_contacts=0)
    assert parse_physics("default") == parse_physics("") == PhysicsParams()
    with pytest.raises(ValueError, match="preset in \\['earlier', 'fast'\\]"):
        parse_physics("fastest")
    with pytest.raises(ValueError, match="does not divide"):
        _ = parse_physics("timestep=0.03").substeps


@pytest.mark.slow
def test_max_contacts_keeps_the_deepest_contacts_and_rebase_carries_the_state():
    """A twin that solves only the 8 deepest of its 34 contact candidates pushes the block like the full
    model (circle pushes, and the bar pressed flat against the left wall by a push at the stem's end)."""
    full = mp.make_env(PhysicsParams(max_contacts=0), max_steps=40)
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
