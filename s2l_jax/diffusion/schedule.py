"""DDPM noise schedules (diffusers' DDPMScheduler numerics) as a pytree of per-timestep arrays."""

import math

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

BETA_SCHEDULES = ("squaredcos_cap_v2", "linear")

# diffusers clamps the fixed_small variance from below so that log/sqrt stay finite at t = 0.
MIN_VARIANCE = 1e-20


@struct.dataclass
class DiffusionSchedule:
    """Per-timestep DDPM quantities, each a float32 array of shape (T,), indexed by t ∈ [0, T).

    ``alphas_cumprod_prev[t]`` is ᾱ_{t−1} with ᾱ_{−1} = 1. The posterior q(x_{t−1} | x_t, x_0) has mean
    ``posterior_mean_coef_x0[t]·x_0 + posterior_mean_coef_xt[t]·x_t`` and the 'fixed_small' variance
    ``posterior_variance[t]`` = β_t(1 − ᾱ_{t−1})/(1 − ᾱ_t), clamped at 1e-20 as diffusers does.
    """

    betas: jax.Array
    alphas: jax.Array
    alphas_cumprod: jax.Array
    alphas_cumprod_prev: jax.Array
    sqrt_alphas_cumprod: jax.Array
    sqrt_one_minus_alphas_cumprod: jax.Array
    posterior_variance: jax.Array
    posterior_mean_coef_x0: jax.Array
    posterior_mean_coef_xt: jax.Array

    @property
    def num_train_steps(self) -> int:
        """T, static under jit because it is a shape."""
        return self.betas.shape[0]


def _cosine_betas(num_train_steps: int, max_beta: float = 0.999) -> np.ndarray:
    """Nichol & Dhariwal's cosine schedule: β_i = min(1 − ᾱ((i+1)/T)/ᾱ(i/T), max_beta)."""

    def alpha_bar(s: float) -> float:
        return math.cos((s + 0.008) / 1.008 * math.pi / 2) ** 2

    return np.array(
        [
            min(1.0 - alpha_bar((i + 1) / num_train_steps) / alpha_bar(i / num_train_steps), max_beta)
            for i in range(num_train_steps)
        ],
        dtype=np.float64,
    )


def make_schedule(
    num_train_steps: int = 100,
    beta_schedule: str = "squaredcos_cap_v2",
    beta_start: float = 1e-4,
    beta_end: float = 0.02,
) -> DiffusionSchedule:
    """Builds the schedule as diffusers' DDPMScheduler does (beta_start/end are used by "linear" only)."""
    if beta_schedule == "squaredcos_cap_v2":
        betas64 = _cosine_betas(num_train_steps)
    elif beta_schedule == "linear":
        betas64 = np.linspace(beta_start, beta_end, num_train_steps, dtype=np.float64)
    else:
        raise ValueError(f"unknown beta_schedule {beta_schedule!r}; valid: {', '.join(BETA_SCHEDULES)}")

    # diffusers stores betas as float32 and takes 1 − β and the cumulative product in float32; doing
    # the same keeps ᾱ_t bit-close to a DP checkpoint's scheduler. Derived terms use float64 math.
    betas = betas64.astype(np.float32)
    alphas = (np.float32(1.0) - betas).astype(np.float32)
    alphas_cumprod = np.cumprod(alphas, dtype=np.float32)
    ab = alphas_cumprod.astype(np.float64)
    ab_prev = np.concatenate([[1.0], ab[:-1]])
    # Written with ᾱ ratios (current α_t = ᾱ_t/ᾱ_{t−1}), the way diffusers' step() forms them.
    current_alpha = ab / ab_prev
    current_beta = 1.0 - current_alpha
    posterior_variance = np.maximum((1.0 - ab_prev) / (1.0 - ab) * current_beta, MIN_VARIANCE)
    coef_x0 = np.sqrt(ab_prev) * current_beta / (1.0 - ab)
    coef_xt = np.sqrt(current_alpha) * (1.0 - ab_prev) / (1.0 - ab)

    f32 = lambda a: jnp.asarray(a, dtype=jnp.float32)
    return DiffusionSchedule(
        betas=f32(betas),
        alphas=f32(alphas),
        alphas_cumprod=f32(alphas_cumprod),
        alphas_cumprod_prev=f32(ab_prev),
        sqrt_alphas_cumprod=f32(np.sqrt(ab)),
        sqrt_one_minus_alphas_cumprod=f32(np.sqrt(1.0 - ab)),
        posterior_variance=f32(posterior_variance),
        posterior_mean_coef_x0=f32(coef_x0),
        posterior_mean_coef_xt=f32(coef_xt),
    )
