"""Stochastic env wrappers: identity at level 0, determinism per seed, hand-checked bid_step noise."""

import numpy as np
import pytest

from s2l_jax.envs import NoiseConfig, make_batched_env

SEEDS = [100000, 100001, 7]


def _target(t: int) -> np.ndarray:
    return np.array([[256.0 + 80 * np.cos(t / 6 + i), 256.0 + 80 * np.sin(t / 6 + i)] for i in range(3)])


def _rollout(noise: NoiseConfig | None, steps: int = 40, every: int = 4):
    """Decides every `every` steps, telling the env a predicted window of `every` + 1 slots (slot 0: the
    previous step's target); every env, plain or noisy, takes `begin_decision`."""
    env = make_batched_env("pusht", len(SEEDS), noise)
    obs = [env.reset(SEEDS)]
    for t in range(steps):
        if t % every == 0:
            env.begin_decision(np.stack([_target(t + j - 1) for j in range(every + 1)], axis=1))
        o, _, _, _ = env.step(_target(t))
        obs.append(o)
    return np.stack(obs)


@pytest.mark.parametrize("kind", ["bid", "bid_step", "gaussian", "push"])
def test_level_zero_is_bit_identical(kind):
    np.testing.assert_array_equal(_rollout(None), _rollout(NoiseConfig(kind=kind, level=0.0)))


@pytest.mark.parametrize(
    ("kind", "level"), [("bid", 1.0), ("bid_step", 1.0), ("gaussian", 0.02), ("push", 0.2)]
)
def test_same_seed_same_trajectory_and_noise_changes_it(kind, level):
    a = _rollout(NoiseConfig(kind=kind, level=level, seed=3))
    b = _rollout(NoiseConfig(kind=kind, level=level, seed=3))
    c = _rollout(NoiseConfig(kind=kind, level=level, seed=4))
    np.testing.assert_array_equal(a, b)
    assert np.abs(a - _rollout(None)).max() > 1e-3
    assert np.abs(a - c).max() > 1e-3


def test_bid_step_noise_matches_hand_recursion():
    cfg = NoiseConfig(kind="bid_step", level=2.0, seed=5, window=4)
    env = make_batched_env("pusht", 1, cfg)
    env.reset([11])
    rng = np.random.default_rng([5, 11])
    n, total, prev = np.zeros(2), np.zeros(2), None
    for t in range(10):
        a = np.array([200.0 + 7 * t, 300.0 - 3 * t * t])
        if t % 4 == 0:
            s = (rng.random(2) + 0.5) * np.where(rng.random(2) < 0.5, -1.0, 1.0)
            total = np.zeros(2)
        prev = a if prev is None else prev
        n = 0.9 * n + 0.1 * (s * (a - prev) * 2.0)
        total = total + n
        prev = a
        _, _, _, info = env.step(a[None])
        np.testing.assert_allclose(info["executed_action"][0], a + total, atol=1e-9)


def test_gaussian_std_scales_with_action_range():
    env = make_batched_env("pusht", 1, NoiseConfig(kind="gaussian", level=0.01, seed=1))
    env.reset([0])
    devs = []
    for _ in range(200):
        _, _, _, info = env.step(np.array([[256.0, 256.0]]))
        devs.append(info["executed_action"][0] - 256.0)
    assert np.std(devs) == pytest.approx(0.01 * 512, rel=0.15)


def test_bad_noise_config():
    with pytest.raises(ValueError, match="unknown noise kind"):
        NoiseConfig(kind="wind")
    with pytest.raises(ValueError, match="probability"):
        NoiseConfig(kind="push", level=2.0)
