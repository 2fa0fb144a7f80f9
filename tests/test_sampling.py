"""DDPM/DDIM samplers against independent NumPy loops, oracle denoisers, and jit/vmap contracts."""

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from s2l_jax.diffusion import ddim_sample, ddpm_sample, inference_timesteps, make_schedule, sample

SCHEDULE = make_schedule(100)
SHAPE = (3, 8, 2)


def _key(seed: int) -> jax.Array:
    # rbg keys compile about twice as fast as threefry on CPU and the samplers do not care which impl
    # a key has; the vmap and same-key tests keep the default threefry keys the rollouts use.
    return jax.random.key(seed, impl="rbg")


# Jitted once per (denoise_fn, static args), so the many calls below compile a handful of times only.
_STATIC = ("denoise_fn", "shape", "clip", "num_steps", "spacing", "method")
_ddpm = jax.jit(ddpm_sample, static_argnames=_STATIC[:5])
_ddim = jax.jit(ddim_sample, static_argnames=_STATIC[:5])
_sample = jax.jit(sample, static_argnames=_STATIC)


def _eps_fn(x, t_B, cond):
    # A smooth, t- and cond-dependent stand-in for a trained denoiser.
    return jnp.tanh(1.3 * x) * 0.7 + 0.02 * t_B[:, None, None] / 100.0 + cond[:, None, :]


def _eps_np(x, t, cond):
    return np.tanh(1.3 * x) * 0.7 + 0.02 * t / 100.0 + cond[:, None, :]


def _cond():
    return jnp.array([[0.1, -0.2], [0.0, 0.3], [-0.1, 0.05]], jnp.float32)


def _noises(key, num_steps):
    """The sampler's documented key use: normal(key, (k+1, *shape)) = [x_init, z_step_0, ...]."""
    z = np.asarray(jax.random.normal(key, (num_steps + 1, *SHAPE)), np.float64)
    return z[0], list(z[1:])


def _alpha_bars():
    return np.cumprod(1 - np.asarray(SCHEDULE.betas, np.float64))


def test_inference_timesteps_leading_and_trailing():
    assert inference_timesteps(100, 1).tolist() == [0]
    assert inference_timesteps(100, 3).tolist() == [66, 33, 0]
    assert inference_timesteps(100, 8).tolist() == [84, 72, 60, 48, 36, 24, 12, 0]
    assert inference_timesteps(100, 15).tolist() == list(range(84, -1, -6))
    assert inference_timesteps(100, 100).tolist() == list(range(99, -1, -1))
    assert inference_timesteps(100, 3, "trailing").tolist() == [99, 66, 32]
    assert inference_timesteps(100, 1, "trailing").tolist() == [99]
    with pytest.raises(ValueError):
        inference_timesteps(100, 0)
    with pytest.raises(ValueError, match="leading"):
        inference_timesteps(100, 5, "linspace")


def test_ddim_full_eta0_equals_independent_loop():
    key = _key(3)
    out = np.asarray(_ddim(_eps_fn, _cond(), key, SHAPE, SCHEDULE, num_steps=100, eta=0.0))
    x, _ = _noises(key, 100)
    ab = _alpha_bars()
    cond = np.asarray(_cond(), np.float64)
    for t in range(99, -1, -1):
        ab_prev = ab[t - 1] if t > 0 else 1.0
        eps = _eps_np(x, t, cond)
        x0 = np.clip((x - math.sqrt(1 - ab[t]) * eps) / math.sqrt(ab[t]), -1, 1)
        x = math.sqrt(ab_prev) * x0 + math.sqrt(1 - ab_prev) * eps
    np.testing.assert_allclose(out, x, atol=2e-5)


@pytest.mark.parametrize("num_steps", [100, 10])
def test_ddim_eta1_is_ddpm_without_clipping(num_steps):
    # With eta = 1 DDIM's step noise is DDPM's posterior std, and sqrt(ab_prev)·x0 + dir·eps is DDPM's
    # posterior mean once eps is written through x0 (both unclipped): the two samplers are one, on any
    # common sub-sequence, given the same key (both draw all their noise as normal(key, (k+1, *shape)).
    key = _key(5)
    kw = dict(shape=SHAPE, schedule=SCHEDULE, num_steps=num_steps, clip=False)
    ddim = np.asarray(_ddim(_eps_fn, _cond(), key, eta=1.0, **kw))
    ddpm = np.asarray(_ddpm(_eps_fn, _cond(), key, **kw))
    assert np.abs(ddpm).max() > 0.5  # not two samples collapsed to zero
    # unclipped, this stand-in denoiser lets x grow to ~1e3, so float32 agreement is relative
    np.testing.assert_allclose(ddim, ddpm, rtol=1e-5, atol=1e-5)
    # with eta = 0 the noise is gone and they differ (the test can tell them apart)
    assert np.abs(np.asarray(_ddim(_eps_fn, _cond(), key, eta=0.0, **kw)) - ddpm).max() > 1e-2


def test_ddpm_equals_independent_ancestral_loop():
    key = _key(11)
    out = np.asarray(_ddpm(_eps_fn, _cond(), key, SHAPE, SCHEDULE))
    x, zs = _noises(key, 100)
    betas = np.asarray(SCHEDULE.betas, np.float64)
    ab = _alpha_bars()
    cond = np.asarray(_cond(), np.float64)
    for i, t in enumerate(range(99, -1, -1)):
        ab_prev = ab[t - 1] if t > 0 else 1.0
        eps = _eps_np(x, t, cond)
        x0 = np.clip((x - math.sqrt(1 - ab[t]) * eps) / math.sqrt(ab[t]), -1, 1)
        mean = (betas[t] * math.sqrt(ab_prev) * x0 + math.sqrt(1 - betas[t]) * (1 - ab_prev) * x) / (
            1 - ab[t]
        )
        var = betas[t] * (1 - ab_prev) / (1 - ab[t])
        x = mean + (math.sqrt(var) * zs[i] if t > 0 else 0.0)
    np.testing.assert_allclose(out, x, atol=5e-5)


def test_oracle_denoiser_recovers_x0():
    x0 = jnp.asarray(np.random.RandomState(0).uniform(-0.9, 0.9, SHAPE), jnp.float32)
    sab, s1m = SCHEDULE.sqrt_alphas_cumprod, SCHEDULE.sqrt_one_minus_alphas_cumprod

    def oracle(x, t_B, cond):
        # The exact noise that maps x0 to x at level t.
        return (x - sab[t_B][:, None, None] * x0) / s1m[t_B][:, None, None]

    key = _key(0)
    np.testing.assert_allclose(_ddpm(oracle, None, key, SHAPE, SCHEDULE), x0, atol=1e-4)
    for k in (3, 15):
        np.testing.assert_allclose(_ddim(oracle, None, key, SHAPE, SCHEDULE, k), x0, atol=1e-4)


def test_one_step_is_the_clipped_x0_estimate():
    # Leading spacing with k = 1 visits only t = 0, where x̂_0 = x_init / sqrt(ᾱ_0) for a zero denoiser.
    key = _key(5)
    zero = lambda x, t, c: jnp.zeros_like(x)
    x_init, _ = _noises(key, 1)
    expected = np.clip(x_init / math.sqrt(float(SCHEDULE.alphas_cumprod[0])), -1, 1)
    for method in ("ddpm", "ddim"):
        out = _sample(zero, None, key, SHAPE, SCHEDULE, method=method, num_steps=1)
        np.testing.assert_allclose(out, expected, atol=1e-5)


def test_vmap_over_candidates_equals_python_loop():
    keys = jax.random.split(jax.random.key(42), 16)
    cond = _cond()
    for fn in (
        functools.partial(ddpm_sample, _eps_fn, cond, shape=SHAPE, schedule=SCHEDULE),
        functools.partial(ddim_sample, _eps_fn, cond, shape=SHAPE, schedule=SCHEDULE, num_steps=8, eta=0.5),
    ):
        batched = jax.jit(jax.vmap(fn))(keys)
        assert batched.shape == (16, *SHAPE)
        one = jax.jit(fn)
        looped = np.stack([np.asarray(one(k)) for k in keys])
        np.testing.assert_allclose(batched, looped, atol=1e-5)
        # Different candidates really differ.
        assert float(jnp.abs(batched[0] - batched[1]).max()) > 1e-2


def test_same_key_same_sample():
    run = jax.jit(lambda k: ddpm_sample(_eps_fn, _cond(), k, SHAPE, SCHEDULE))
    a, b = run(jax.random.key(9)), run(jax.random.key(9))
    np.testing.assert_array_equal(a, b)
    assert float(jnp.abs(run(jax.random.key(10)) - a).max()) > 1e-2
    # eta may be traced; eta = 0 is deterministic given the key, and eta > 0 injects noise.
    ddim = jax.jit(lambda k, e: ddim_sample(_eps_fn, _cond(), k, SHAPE, SCHEDULE, 15, eta=e))
    d0 = ddim(jax.random.key(9), 0.0)
    np.testing.assert_array_equal(d0, ddim(jax.random.key(9), 0.0))
    assert float(jnp.abs(ddim(jax.random.key(9), 1.0) - d0).max()) > 1e-2


def test_clip_keeps_samples_in_range():
    wild = lambda x, t, c: jnp.full_like(x, -3.0)  # pushes x̂_0 far outside [−1, 1]
    key = _key(1)
    for method, k in (("ddpm", None), ("ddim", 8)):
        out = _sample(wild, None, key, SHAPE, SCHEDULE, method=method, num_steps=k)
        assert float(jnp.abs(out).max()) <= 1.0 + 1e-6
        unclipped = _sample(wild, None, key, SHAPE, SCHEDULE, method=method, num_steps=k, clip=False)
        assert float(jnp.abs(unclipped).max()) > 10.0


def test_step_counts_give_finite_samples():
    key = _key(0)
    # DDIM at every k the experiments use; strided DDPM at the extremes (its code path is k-agnostic).
    for method, ks in (("ddim", (1, 3, 8, 15, 100)), ("ddpm", (3, 100))):
        for k in ks:
            out = _sample(_eps_fn, _cond(), key, SHAPE, SCHEDULE, method=method, num_steps=k)
            assert out.shape == SHAPE and out.dtype == jnp.float32
            assert bool(jnp.all(jnp.isfinite(out)))
    with pytest.raises(ValueError, match="ddim"):
        sample(_eps_fn, _cond(), key, SHAPE, SCHEDULE, method="euler")


def test_init_scale_scales_the_start_of_a_linear_sampler():
    # For x_0 ~ N(0, v) the exact ε̂(x_t) = sqrt(1−ᾱ_t)·x_t / (ᾱ_t·v + 1 − ᾱ_t) is linear in x_t, so an
    # unclipped deterministic DDIM run is a linear map of its start: scaling the start by s scales the
    # sample by s.
    v = 0.3
    ab = SCHEDULE.alphas_cumprod

    def eps(x, t, cond):
        a = ab[t][:, None, None]
        return jnp.sqrt(1.0 - a) * x / (a * v + 1.0 - a)

    shape, key = (3, 4, 2), jax.random.key(5)
    run = functools.partial(
        sample, eps, None, key, shape, SCHEDULE, method="ddim", num_steps=10, clip=False, spacing="trailing"
    )
    one, half, zero = run(init_scale=1.0), run(init_scale=0.5), run(init_scale=0.0)
    assert float(jnp.abs(one - zero).max()) > 0.1  # the start matters
    np.testing.assert_allclose(half, 0.5 * one, rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(zero, 0.0, atol=1e-9)  # no start, no noise: the mean, 0
