"""Residual-MLP epsilon predictor with FiLM conditioning: the cheap CPU stand-in for DP's U-Net."""

from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp

from s2l_jax.models.embeddings import sinusoidal_embedding

Dtype = Any


class FiLMResidualBlock(nn.Module):
    """LayerNorm → Dense → FiLM(cond) → Mish → Dense, added back to the input."""

    width: int
    dtype: Dtype = jnp.float32

    @nn.compact
    def __call__(self, h_BxW: jax.Array, cond_BxD: jax.Array) -> jax.Array:
        y = nn.LayerNorm(dtype=self.dtype, name="norm")(h_BxW)
        y = nn.Dense(self.width, dtype=self.dtype, name="dense_0")(y)
        film = nn.Dense(2 * self.width, dtype=self.dtype, name="film")(cond_BxD)
        # (1 + scale) so that a zero-initialised FiLM starts as the identity modulation.
        y = y * (1.0 + film[:, : self.width]) + film[:, self.width :]
        y = jax.nn.mish(y)
        # Zero-init of the last layer makes every block start as the identity (a standard ResNet trick).
        y = nn.Dense(self.width, dtype=self.dtype, kernel_init=nn.initializers.zeros, name="dense_1")(y)
        return h_BxW + y


class ResidualMLPDenoiser(nn.Module):
    """``apply({'params': p}, x_BxHxA, t_B, cond_BxC) -> eps_BxHxA`` on the flattened chunk.

    The condition vector is DP-style ``[MLP(sinusoidal(t)), cond]`` and modulates every block through
    FiLM. With ``encode_cond`` it first goes through a two-layer MLP encoder, and the encoding is also
    concatenated to the network's input, so the observation and context enter the main path and not only
    as per-block affine modulations. ``dtype`` is the compute dtype; params stay float32 and the output
    has the input's dtype.
    """

    width: int = 512
    num_blocks: int = 3
    step_embed_dim: int = 128
    encode_cond: bool = False
    dtype: Dtype = jnp.float32

    @nn.compact
    def __call__(self, x_BxHxA: jax.Array, t_B: jax.Array, cond_BxC: jax.Array) -> jax.Array:
        batch, horizon, action_dim = x_BxHxA.shape
        t_B = jnp.broadcast_to(jnp.asarray(t_B), (batch,))
        emb = sinusoidal_embedding(t_B, self.step_embed_dim)
        emb = nn.Dense(4 * self.step_embed_dim, dtype=self.dtype, name="step_encoder_0")(emb)
        emb = nn.Dense(self.step_embed_dim, dtype=self.dtype, name="step_encoder_1")(jax.nn.mish(emb))
        cond = jax.nn.mish(jnp.concatenate([emb, cond_BxC.astype(emb.dtype)], axis=-1))
        x_flat = x_BxHxA.reshape(batch, horizon * action_dim).astype(self.dtype)
        if self.encode_cond:
            cond = jax.nn.mish(nn.Dense(self.width, dtype=self.dtype, name="cond_encoder_0")(cond))
            cond = jax.nn.mish(nn.Dense(self.width, dtype=self.dtype, name="cond_encoder_1")(cond))
            x_flat = jnp.concatenate([x_flat, cond], axis=-1)
        h = nn.Dense(self.width, dtype=self.dtype, name="input")(x_flat)
        for i in range(self.num_blocks):
            h = FiLMResidualBlock(self.width, self.dtype, name=f"block_{i}")(h, cond)
        h = jax.nn.mish(nn.LayerNorm(dtype=self.dtype, name="out_norm")(h))
        out = nn.Dense(horizon * action_dim, dtype=self.dtype, name="output")(h)
        return out.reshape(batch, horizon, action_dim).astype(x_BxHxA.dtype)
