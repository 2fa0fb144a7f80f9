"""Epsilon-prediction DDPM training loss (DP's objective)."""

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp

from s2l_jax.diffusion.schedule import DiffusionSchedule


def q_sample(
    schedule: DiffusionSchedule, x0_BxHxA: jax.Array, t_B: jax.Array, noise_BxHxA: jax.Array
) -> jax.Array:
    """Forward process x_t = sqrt(ᾱ_t)·x_0 + sqrt(1 − ᾱ_t)·ε (diffusers' add_noise)."""
    a = schedule.sqrt_alphas_cumprod[t_B][:, None, None]
    s = schedule.sqrt_one_minus_alphas_cumprod[t_B][:, None, None]
    return a * x0_BxHxA + s * noise_BxHxA


def diffusion_loss(
    apply_fn: Callable[..., jax.Array],
    params: Any,
    x0_BxHxA: jax.Array,
    cond_BxC: jax.Array,
    key: jax.Array,
    schedule: DiffusionSchedule,
    mask_BxHxA: jax.Array | None = None,
    timesteps: jax.Array | None = None,
) -> tuple[jax.Array, dict[str, jax.Array]]:
    """MSE between the true and predicted noise at t ~ U{0, …, T−1}, or, with `timesteps` (K,), at t drawn
    uniformly among those K (the levels a few-step sampler visits).

    ``apply_fn`` is called as ``apply_fn(params, x_t, t_B, cond)``, so ``model.apply`` with
    ``params={'params': p}`` works directly. ``mask_BxHxA`` (broadcastable to x0; 1 = counts) gives a
    masked mean over the kept elements; without it the loss is the plain mean, as in DP.

    Returns:
      (loss, metrics) with metrics {'loss', 'eps_pred_rms'}; 'eps_pred_rms' near 1 means the model
      predicts noise of the right scale.
    """
    key_t, key_noise = jax.random.split(key)
    batch = x0_BxHxA.shape[0]
    if timesteps is None:
        t_B = jax.random.randint(key_t, (batch,), 0, schedule.num_train_steps, dtype=jnp.int32)
    else:
        timesteps = jnp.asarray(timesteps, jnp.int32)
        t_B = timesteps[jax.random.randint(key_t, (batch,), 0, timesteps.shape[0])]
    noise = jax.random.normal(key_noise, x0_BxHxA.shape, dtype=jnp.float32)
    x_t = q_sample(schedule, x0_BxHxA.astype(jnp.float32), t_B, noise)
    eps_pred = apply_fn(params, x_t, t_B, cond_BxC).astype(jnp.float32)
    sq_err = jnp.square(eps_pred - noise)
    if mask_BxHxA is None:
        loss = jnp.mean(sq_err)
    else:
        mask = jnp.broadcast_to(mask_BxHxA, sq_err.shape).astype(jnp.float32)
        # The floor keeps an all-masked batch at loss 0 instead of NaN.
        loss = jnp.sum(sq_err * mask) / jnp.maximum(jnp.sum(mask), 1.0)
    metrics = {"loss": loss, "eps_pred_rms": jnp.sqrt(jnp.mean(jnp.square(eps_pred)))}
    return loss, metrics
