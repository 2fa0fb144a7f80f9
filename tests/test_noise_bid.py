"""`bid` noise (BID's runner: once per decision, from the policy's predicted window), checked by hand;
the JAX functions against the host wrapper; `bid_step` against numbers of the former `bid`."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from s2l_jax.envs import BatchedEnv
from s2l_jax.envs import noise_jax as nj
from s2l_jax.envs.noise import NoiseConfig, NoisyEnv

ENV_SEEDS = [11, 12]
# The seed vectors s = (u + 0.5)·(±1) of np.random.default_rng([5, env_seed]), decision by decision
# (per decision: u for both dims, then the sign draws for both dims); rows: env seeds 11 and 12.
S1 = np.array([[0.9419466171728386, 0.8211256350053837], [1.3785838459107298, -1.4056373065213668]])
S2 = np.array([[0.9021076188985622, 1.4348825492376012], [1.2516535992314188, 1.2912500969895215]])
S3 = np.array([[0.752742498938615, -1.01633076966827], [0.6277055095375736, 1.2020094486584065]])

# A predicted window of T = 4 slots (A = 2) and its slot differences p_{j+1} − p_j
P1 = np.array([[10.0, 20.0], [11.0, 22.0], [13.0, 22.0], [16.0, 20.0]])  # diffs (1, 2) (2, 0) (3, −2)
P2 = np.array([[16.0, 20.0], [20.0, 20.0], [20.0, 25.0], [18.0, 25.0]])  # diffs (4, 0) (0, 5) (−2, 0)
# Commanded actions, unrelated to the windows: the noise comes from the window only
C = np.array([[100.0, 200.0], [101.0, 201.0], [102.0, 202.0]])


class Recorder:
    """A `BatchedEnv` stand-in that records the actions it is asked to execute."""

    def __init__(self, batch_size: int):
        self.batch_size, self.envs = batch_size, []
        self.seeds = np.zeros(batch_size, np.int64)
        self.done = np.zeros(batch_size, bool)
        self.received: list[np.ndarray] = []

    def reset(self, seeds):
        self.seeds = np.asarray(seeds)
        return np.zeros((self.batch_size, 1))

    def step(self, actions):
        self.received.append(np.array(actions))
        return np.zeros((self.batch_size, 1)), np.zeros(self.batch_size), self.done, {}


def _env(cfg: NoiseConfig, seeds=ENV_SEEDS, noise_dims=None) -> NoisyEnv:
    env = NoisyEnv(Recorder(len(seeds)), cfg, np.zeros(2), np.full(2, 512.0), noise_dims)
    env.reset(seeds)
    return env


def _both(x: np.ndarray) -> np.ndarray:
    return np.broadcast_to(x, (2, *x.shape)).copy()


def _step(env: NoisyEnv, commanded: np.ndarray) -> np.ndarray:
    executed = env.step(_both(commanded))[3]["executed_action"]
    np.testing.assert_array_equal(env.env.received[-1], executed)  # what the env got
    return executed


BID = NoiseConfig(kind="bid", level=0.5, seed=5)


def test_seed_vectors_follow_the_stream():
    for i, env_seed in enumerate(ENV_SEEDS):
        rng = np.random.default_rng([5, env_seed])
        for want in (S1, S2, S3):
            u = rng.random(2)
            sign = np.where(rng.random(2) < 0.5, -1.0, 1.0)
            np.testing.assert_array_equal((u + 0.5) * sign, want[i])


def test_first_decision_at_full_strength():
    env = _env(BID)
    env.begin_decision(_both(P1))
    # e = step = σ·s·diffs; cum = σ·s·(1, 2), σ·s·(3, 2), σ·s·(6, 0); the k-th step adds cum_k
    for k, cum_over_s in enumerate([[0.5, 1.0], [1.5, 1.0], [3.0, 0.0]]):
        np.testing.assert_allclose(_step(env, C[k]), C[k] + S1 * cum_over_s, rtol=0, atol=1e-12)
    # e.g. env 12, third step: 102 + 1.3785838459107298·3 = 106.13575153773219, 202 + 0
    np.testing.assert_allclose(env.env.received[-1][1], [106.13575153773219, 202.0], atol=1e-12)


def test_second_decision_blends_point_nine_old_point_one_new():
    env = _env(BID)
    env.begin_decision(_both(P1))
    for k in range(3):
        _step(env, C[k])
    env.begin_decision(_both(P2))
    # e = 0.9·(0.5·s1·d1) + 0.1·(0.5·s2·d2) = 0.45·s1·d1 + 0.05·s2·d2, summed along the window:
    # cum_0 = 0.45·s1·(1, 2) + 0.05·s2·(4, 0); cum_1 = 0.45·s1·(3, 2) + 0.05·s2·(4, 5);
    # cum_2 = 0.45·s1·(6, 0) + 0.05·s2·(2, 5)
    a1 = [[0.45, 0.9], [1.35, 0.9], [2.7, 0.0]]
    a2 = [[0.2, 0.0], [0.2, 0.25], [0.1, 0.25]]
    for k in range(3):
        np.testing.assert_allclose(_step(env, C[k]), C[k] + S1 * a1[k] + S2 * a2[k], rtol=0, atol=1e-12)
    # A still window (zero step): e decays to 0.9·e, so cum does too
    env.begin_decision(_both(np.full((4, 2), 7.0)))
    for k in range(3):
        want = C[k] + 0.9 * (S1 * a1[k] + S2 * a2[k])
        np.testing.assert_allclose(_step(env, C[k]), want, rtol=0, atol=1e-12)


def test_cumulative_sum_slots_and_step_limit():
    env = _env(BID)
    with pytest.raises(ValueError, match="begin_decision"):
        env.step(_both(C[0]))
    env.begin_decision(_both(P1))
    # one step only: the executed action gets slot 0 of cum, whatever the decision's offset
    np.testing.assert_allclose(_step(env, C[0]), C[0] + S1 * [0.5, 1.0], rtol=0, atol=1e-12)
    # the next decision blends e over the whole window, executed or not: the same cum as if all 3 ran
    env.begin_decision(_both(P2))
    for k, (a1, a2) in enumerate([([0.45, 0.9], [0.2, 0.0]), ([1.35, 0.9], [0.2, 0.25])]):
        np.testing.assert_allclose(_step(env, C[k]), C[k] + S1 * a1 + S2 * a2, rtol=0, atol=1e-12)
    np.testing.assert_allclose(_step(env, C[2]), C[2] + S1 * [2.7, 0.0] + S2 * [0.1, 0.25], atol=1e-12)
    with pytest.raises(ValueError, match="at most 3 steps"):  # T = 4 slots: 3 steps per decision
        env.step(_both(C[0]))


def test_reset_starts_a_fresh_episode():
    env = _env(BID)
    for p in (P1, P2):
        env.begin_decision(_both(p))
        for k in range(3):
            _step(env, C[k])
    env.reset(ENV_SEEDS)
    env.begin_decision(_both(P2))  # full strength again, with the episode's first seed vector
    for k, cum_over_s in enumerate([[2.0, 0.0], [2.0, 2.5], [1.0, 2.5]]):
        np.testing.assert_allclose(_step(env, C[k]), C[k] + S1 * cum_over_s, rtol=0, atol=1e-12)
    env.reset([12, 11])  # the streams follow the env seeds
    env.begin_decision(_both(P1))
    np.testing.assert_allclose(_step(env, C[0]), C[0] + S1[::-1] * [0.5, 1.0], rtol=0, atol=1e-12)


def test_window_of_one_slot_uses_the_previous_commanded_action():
    env = _env(NoiseConfig(kind="bid", level=2.0, seed=5))
    # first decision, before any step: p = [window, window], a zero step, so no noise
    env.begin_decision(_both(np.array([[30.0, 40.0]])))
    np.testing.assert_array_equal(_step(env, np.array([30.0, 40.0])), _both(np.array([30.0, 40.0])))
    with pytest.raises(ValueError, match="at most 1 steps"):
        env.step(_both(np.array([30.0, 40.0])))
    # p = [(30, 40) commanded, (33, 44)]: step = 2·s2·(3, 4), e = 0.9·0 + 0.1·step = s2·(0.6, 0.8)
    env.begin_decision(_both(np.array([[33.0, 44.0]])))
    np.testing.assert_allclose(_step(env, np.array([33.0, 44.0])), [33.0, 44.0] + S2 * [0.6, 0.8], atol=1e-12)
    # p = [(33, 44), (33, 50)]: step = 2·s3·(0, 6), e = 0.9·s2·(0.6, 0.8) + 0.1·s3·(0, 12)
    env.begin_decision(_both(np.array([[33.0, 50.0]])))
    want = [33.0, 50.0] + S2 * [0.54, 0.72] + S3 * [0.0, 1.2]
    np.testing.assert_allclose(_step(env, np.array([33.0, 50.0])), want, rtol=0, atol=1e-12)


def test_noise_dims_level_zero_and_bad_windows():
    # BID's runner perturbs the whole action vector: a task's noise_dims (RoboMimic's position dims,
    # which bid_step and gaussian keep to) do not mask it; first step: S1 ⊙ (p1 − p0) · σ = S1 ⊙ (0.5, 1)
    env = _env(BID, noise_dims=(1,))
    env.begin_decision(_both(P1))
    np.testing.assert_allclose(_step(env, C[0]), C[0] + S1 * [0.5, 1.0], rtol=0, atol=1e-12)
    with pytest.raises(ValueError, match="changed length"):
        env.begin_decision(_both(P1[:3]))
    with pytest.raises(ValueError, match="window must be"):
        env.begin_decision(P1)
    flat = _env(NoiseConfig(kind="bid", level=0.0, seed=5))  # identity, bit for bit
    flat.begin_decision(_both(P1))
    for k in range(5):  # level 0 does not count steps either
        np.testing.assert_array_equal(_step(flat, C[k % 3]), _both(C[k % 3]))


def test_other_envs_and_kinds_ignore_begin_decision():
    from s2l_jax.envs.mjx_host import MJXHostEnv

    assert MJXHostEnv.begin_decision(None, np.zeros((1, 16, 2))) is None
    assert BatchedEnv(lambda: None, 1).begin_decision(np.zeros((1, 16, 2))) is None
    for kind in ("bid_step", "gaussian"):
        plain, told = (
            _env(NoiseConfig(kind=kind, level=0.1, seed=3)),
            _env(NoiseConfig(kind=kind, level=0.1, seed=3)),
        )
        for t in range(6):
            told.begin_decision(_both(P1 * t))
            np.testing.assert_array_equal(_step(plain, C[0] + t * t), _step(told, C[0] + t * t))


def test_bid_step_reproduces_the_former_bid():
    """Numbers of the former `bid` (per-step recursion), recorded before the rename."""
    cfg = NoiseConfig(kind="bid_step", level=1.5, seed=3, window=3)
    env = NoisyEnv(Recorder(2), cfg, np.zeros(3), np.full(3, 10.0), noise_dims=(0, 2))
    env.reset([11, 12])
    got = []
    for t in range(7):
        a = np.array([[1.0 + t * t, 2.0 - t, 0.5 * t], [3.0 - 2 * t, 1.0 + 0.5 * t * t, -t]])
        got.append(env.step(a)[3]["executed_action"])
    old = {
        1: [[2.1774869689882013, 1.0, 0.43298196255363497], [1.2123530609771973, 1.5, -1.1114062489376608]],
        2: [[5.869686148042186, 0.0, 0.8056476914055415], [-0.38417612316612815, 3.0, -2.3230781219192163]],
        4: [[15.134941252657779, -2.0, 1.4975089755238604], [-5.263294554048366, 9.0, -4.984362113228858]],
        6: [[32.81552859802595, -4.0, 2.6084821324591556], [-9.284521641694328, 19.0, -6.507433241853094]],
    }
    np.testing.assert_array_equal(got[0], [[1.0, 2.0, 0.0], [3.0, 1.0, 0.0]])
    for t, want in old.items():
        np.testing.assert_allclose(got[t], want, rtol=1e-14, atol=0)


def _windows(d: int, b: int, horizon: int) -> np.ndarray:
    """(B, T, 2) smooth predicted windows of decision d, slot j at time 3d + j − 1."""
    t = 3 * d + np.arange(horizon)[None, :] - 1.0
    i = np.arange(b)[:, None]
    return np.stack([256 + 90 * np.cos(t / 4 + i), 256 + 90 * np.sin(t / 5 + 2 * i)], -1)


@pytest.mark.parametrize(
    ("cfg", "horizon", "per_decision"),
    [
        (NoiseConfig(kind="bid", level=1.0, seed=2), 5, 3),
        (NoiseConfig(kind="bid", level=2.0, seed=2), 1, 1),
        (NoiseConfig(kind="bid_step", level=1.0, seed=2, window=4), 5, 3),
    ],
)
def test_jax_bid_equals_host(cfg, horizon, per_decision):
    seeds = np.array([100000, 100001, 7])
    b, decisions = len(seeds), 5
    host = _env(cfg, seeds)
    draws = nj.host_draws(cfg, seeds, decisions * per_decision, 2)
    if cfg.kind == "bid":  # exactly the host's stream, in the host's order
        for i, s in enumerate(seeds):
            rng = np.random.default_rng([cfg.seed, int(s)])
            for d in range(decisions * per_decision):
                u = rng.random(2)
                want = (u + 0.5) * np.where(rng.random(2) < 0.5, -1.0, 1.0)
                np.testing.assert_array_equal(np.asarray(draws.bid_seed[i, d]), want.astype(np.float32))
    rng_A = jnp.full(2, 512.0)
    state = jax.vmap(lambda _: nj.init_state(2, horizon))(jnp.arange(b))
    begin = jax.jit(jax.vmap(lambda d, s, w: nj.begin_decision(cfg, d, s, w)))
    apply = jax.jit(jax.vmap(lambda d, s, a: nj.apply_action_noise(cfg, d, s, a, rng_A)))
    want, got, commanded = [], [], []
    for d in range(decisions):
        window = _windows(d, b, horizon)
        host.begin_decision(window)
        state = begin(draws, state, jnp.asarray(window, jnp.float32))
        for k in range(per_decision):
            commanded.append(window[:, min(k + 1, horizon - 1)])
            want.append(host.step(commanded[-1])[3]["executed_action"])
            executed, state = apply(draws, state, jnp.asarray(commanded[-1], jnp.float32))
            got.append(np.asarray(executed))
    want, got = np.stack(want), np.stack(got)
    np.testing.assert_allclose(got, want, rtol=0, atol=2e-4)  # float32 against float64, 512-px values
    assert np.abs(want - np.stack(commanded)).max() > 1.0
    if cfg.kind == "bid":  # steps left in the window, then one more: NaN, where the host raises
        for _ in range(max(horizon - 1, 1) - per_decision):
            executed, state = apply(draws, state, jnp.zeros((b, 2)))
            assert np.isfinite(np.asarray(executed)).all()
        executed, _ = apply(draws, state, jnp.zeros((b, 2)))
        assert np.isnan(np.asarray(executed)).all()


def test_jax_begin_decision_checks_the_state_and_key_draws():
    cfg = NoiseConfig(kind="bid", level=1.0)
    draws = nj.key_draws(cfg, jax.random.key(0), 4, 10, 2)
    assert draws.bid_seed.shape == (4, 10, 2) and draws.bid_sign.shape == (4, 0, 2)
    mag = np.abs(np.asarray(draws.bid_seed))
    assert mag.min() >= 0.5 and mag.max() < 1.5 and (np.asarray(draws.bid_seed) < 0).any()
    one = jax.tree.map(lambda x: x[0], draws)
    with pytest.raises(ValueError, match="window=16"):
        nj.begin_decision(cfg, one, nj.init_state(2), jnp.zeros((16, 2)))
    other = NoiseConfig(kind="gaussian", level=0.1)
    state = nj.init_state(2)
    assert nj.begin_decision(other, one, state, jnp.zeros((16, 2))) is state
    assert nj.host_draws(other, np.array([1]), 10, 2).bid_seed.shape == (1, 0, 2)
