"""diffusion_loss against hand-built noise/timesteps, oracle and masked cases, and gradients."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from s2l_jax.diffusion import diffusion_loss, make_schedule, q_sample

SCHEDULE = make_schedule(100)
SHAPE = (64, 16, 2)


def _key(seed: int) -> jax.Array:
    # rbg keys compile faster on CPU; the loss only needs split/randint/normal, which any impl has.
    return jax.random.key(seed, impl="rbg")


def _data():
    rng = np.random.RandomState(0)
    x0 = jnp.asarray(rng.uniform(-1, 1, SHAPE), jnp.float32)
    cond = jnp.asarray(rng.randn(SHAPE[0], 4), jnp.float32)
    return x0, cond


def _expected_t_and_noise(key):
    """The documented key use: key_t, key_noise = split(key)."""
    key_t, key_noise = jax.random.split(key)
    t = jax.random.randint(key_t, (SHAPE[0],), 0, 100, dtype=jnp.int32)
    return np.asarray(t), np.asarray(jax.random.normal(key_noise, SHAPE), np.float64)


_loss = jax.jit(diffusion_loss, static_argnames=("apply_fn",))


def test_zero_predictor_loss_is_noise_power():
    x0, cond = _data()
    key = _key(0)
    zero = lambda p, x, t, c: jnp.zeros_like(x)
    loss, metrics = _loss(zero, None, x0, cond, key, SCHEDULE)
    _, noise = _expected_t_and_noise(key)
    assert float(loss) == pytest.approx(np.mean(noise**2), rel=1e-5)
    assert float(metrics["loss"]) == float(loss)
    assert float(metrics["eps_pred_rms"]) == 0.0
    # 2048 standard normals: E[ε²] = 1 within a few standard errors (sqrt(2/2048) ≈ 0.03).
    assert abs(float(loss) - 1.0) < 0.15


def test_timesteps_uniform_and_from_key_t():
    x0, cond = _data()
    key = _key(1)
    # Predicting ε̂ = t makes the loss a known function of the drawn timesteps.
    as_t = lambda p, x, t, c: jnp.broadcast_to(t[:, None, None].astype(jnp.float32), x.shape)
    loss, _ = _loss(as_t, None, x0, cond, key, SCHEDULE)
    t, noise = _expected_t_and_noise(key)
    assert float(loss) == pytest.approx(np.mean((t[:, None, None] - noise) ** 2), rel=1e-5)
    assert t.min() >= 0 and t.max() < 100 and len(np.unique(t)) > 20


def test_timestep_subset_draws_only_those_levels():
    x0, cond = _data()
    subset = jnp.asarray([99, 66, 32], jnp.int32)

    def oracle_on_subset(p, x_t, t, c):
        # the exact noise at every t, plus 1 wherever t is outside the subset
        eps = (
            x_t - SCHEDULE.sqrt_alphas_cumprod[t][:, None, None] * x0
        ) / SCHEDULE.sqrt_one_minus_alphas_cumprod[t][:, None, None]
        outside = ~jnp.isin(t, subset)
        return eps + outside[:, None, None].astype(jnp.float32)

    as_t = lambda p, x, t, c: jnp.broadcast_to(t[:, None, None].astype(jnp.float32), x.shape)
    for seed in range(3):
        key = _key(10 + seed)
        loss, _ = _loss(oracle_on_subset, None, x0, cond, key, SCHEDULE, timesteps=subset)
        assert float(loss) < 1e-6
        # the documented draw: an index into the subset from key_t, uniform over its K levels
        key_t, key_noise = jax.random.split(key)
        t = np.asarray(subset)[np.asarray(jax.random.randint(key_t, (SHAPE[0],), 0, 3))]
        noise = np.asarray(jax.random.normal(key_noise, SHAPE), np.float64)
        loss_t, _ = _loss(as_t, None, x0, cond, key, SCHEDULE, timesteps=subset)
        assert float(loss_t) == pytest.approx(np.mean((t[:, None, None] - noise) ** 2), rel=1e-5)
        assert set(t.tolist()) == {99, 66, 32}
    full, _ = _loss(oracle_on_subset, None, x0, cond, _key(10), SCHEDULE)
    # without the subset nearly every row's t lies outside it, each adding 1 to the squared error
    assert float(full) > 0.9


def test_oracle_predictor_has_zero_loss():
    x0, cond = _data()

    def oracle(p, x_t, t, c):
        return (
            x_t - SCHEDULE.sqrt_alphas_cumprod[t][:, None, None] * x0
        ) / SCHEDULE.sqrt_one_minus_alphas_cumprod[t][:, None, None]

    loss, _ = _loss(oracle, None, x0, cond, _key(2), SCHEDULE)
    # The oracle divides by sqrt(1 − ᾱ_0) ≈ 0.025, which amplifies float32 rounding of x_t.
    assert float(loss) < 1e-6


def test_mask_averages_only_kept_elements():
    x0, cond = _data()
    key = _key(3)
    zero = lambda p, x, t, c: jnp.zeros_like(x)
    _, noise = _expected_t_and_noise(key)
    mask = np.zeros(SHAPE, np.float32)
    mask[:, :4] = 1.0  # keep the first 4 horizon steps
    loss, _ = _loss(zero, None, x0, cond, key, SCHEDULE, jnp.asarray(mask))
    assert float(loss) == pytest.approx(np.mean(noise[:, :4] ** 2), rel=1e-5)
    # A broadcastable (B, H, 1) mask works too; an all-zero mask gives 0, not NaN.
    loss_b, _ = _loss(zero, None, x0, cond, key, SCHEDULE, jnp.asarray(mask[:, :, :1]))
    assert float(loss_b) == pytest.approx(float(loss), rel=1e-6)
    loss_0, _ = _loss(zero, None, x0, cond, key, SCHEDULE, jnp.zeros(SHAPE))
    assert float(loss_0) == 0.0


def test_q_sample_formula():
    x0, _ = _data()
    noise = jnp.ones(SHAPE)
    t = jnp.full((SHAPE[0],), 50, jnp.int32)
    ab = float(SCHEDULE.alphas_cumprod[50])
    np.testing.assert_allclose(
        q_sample(SCHEDULE, x0, t, noise), np.sqrt(ab) * x0 + np.sqrt(1 - ab), rtol=1e-5
    )


def test_gradient_of_an_affine_predictor_by_hand():
    x0, cond = _data()
    key = _key(4)
    # ε̂ = w·x_t + b has loss mean((w·x_t + b − ε)²), so ∂/∂b = 2·mean(r) and ∂/∂w = 2·mean(r·x_t).
    affine = lambda p, x, t, c: p["w"] * x + p["b"]
    params = {"w": jnp.float32(0.3), "b": jnp.float32(-0.1)}
    grads = jax.jit(jax.grad(lambda p: diffusion_loss(affine, p, x0, cond, key, SCHEDULE)[0]))(params)
    t, noise = _expected_t_and_noise(key)
    ab = np.asarray(SCHEDULE.alphas_cumprod, np.float64)[t][:, None, None]
    x_t = np.sqrt(ab) * np.asarray(x0, np.float64) + np.sqrt(1 - ab) * noise
    r = 0.3 * x_t - 0.1 - noise
    assert float(grads["b"]) == pytest.approx(2 * np.mean(r), rel=1e-4)
    assert float(grads["w"]) == pytest.approx(2 * np.mean(r * x_t), rel=1e-4)
