"""Sinusoidal diffusion-timestep embedding, numerically identical to DP's SinusoidalPosEmb."""

import math

import jax
import jax.numpy as jnp


def sinusoidal_embedding(t_B: jax.Array, dim: int = 256) -> jax.Array:
    """Embeds timesteps as ``[sin(t·f_i), cos(t·f_i)]`` with ``f_i = exp(−i·ln(1e4)/(half−1))``.

    Args:
      t_B: timesteps, any integer or float dtype, shape (B,).
      dim: embedding width (even); DP uses 256, so ``half − 1 = 127``.

    Returns:
      float32 array (B, dim): the first half is sin, the second half cos (DP's order).
    """
    if dim % 2 != 0 or dim < 4:
        raise ValueError(f"embedding dim must be even and >= 4, got {dim}")
    half = dim // 2
    # DP divides by (half - 1), not half, so the last frequency is exactly 1e-4.
    freqs_F = jnp.exp(jnp.arange(half, dtype=jnp.float32) * (-math.log(10000.0) / (half - 1)))
    args_BxF = t_B.astype(jnp.float32)[:, None] * freqs_F[None, :]
    return jnp.concatenate([jnp.sin(args_BxF), jnp.cos(args_BxF)], axis=-1)
