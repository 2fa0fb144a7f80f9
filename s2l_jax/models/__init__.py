"""Denoiser networks (DP's 1-D U-Net and a residual MLP)."""

import flax.linen as nn
import jax.numpy as jnp
import ml_collections

from s2l_jax.models.embeddings import sinusoidal_embedding
from s2l_jax.models.mlp import ResidualMLPDenoiser
from s2l_jax.models.unet import ConditionalUnet1D, dp_key_to_param_path, params_from_dp_state_dict

DENOISER_KINDS = ("unet", "mlp")

_DTYPES = {"float32": jnp.float32, "bfloat16": jnp.bfloat16, "float16": jnp.float16}


def _dtype(name: str):
    if name not in _DTYPES:
        raise ValueError(f"unknown dtype {name!r}; valid: {sorted(_DTYPES)}")
    return _DTYPES[name]


def make_denoiser(config: ml_collections.ConfigDict) -> nn.Module:
    """Builds an epsilon predictor ``apply({'params': p}, x_BxHxA, t_B, cond_BxC) -> eps_BxHxA``.

    Fields (missing ones take the defaults shown):
      kind: "unet" | "mlp".
      dtype: compute dtype name, "float32" (default) | "bfloat16" | "float16"; params stay float32.
      unet: down_dims=(256, 512, 1024), kernel_size=5, n_groups=8, diffusion_step_embed_dim=256
        (DP's Push-T U-Net; the action dim and cond dim are taken from the inputs), conv_impl="matmul"
        ("matmul" | "shift" | "xla": how stride-1 convs run; same params and numerics, see unet.Conv1d),
        resample_impl="xla" ("xla" | "matmul": how the stride-2 down- and up-sampling convs run, see
        unet.Downsample1d / unet.Upsample1d). Its GroupNorms are unet.GroupNorm1d: nn.GroupNorm's
        forward pass with a hand-written backward.
      mlp: width=512, num_blocks=3, step_embed_dim=128, encode_cond=False (True: an MLP encoder of the
        condition whose output also joins the input layer; see ResidualMLPDenoiser).
    """
    kind = config.get("kind", None)
    dtype = _dtype(config.get("dtype", "float32"))
    if kind == "unet":
        return ConditionalUnet1D(
            down_dims=tuple(config.get("down_dims", (256, 512, 1024))),
            kernel_size=config.get("kernel_size", 5),
            n_groups=config.get("n_groups", 8),
            diffusion_step_embed_dim=config.get("diffusion_step_embed_dim", 256),
            conv_impl=config.get("conv_impl", "matmul"),
            resample_impl=config.get("resample_impl", "xla"),
            dtype=dtype,
        )
    if kind == "mlp":
        return ResidualMLPDenoiser(
            width=config.get("width", 512),
            num_blocks=config.get("num_blocks", 3),
            step_embed_dim=config.get("step_embed_dim", 128),
            encode_cond=config.get("encode_cond", False),
            dtype=dtype,
        )
    raise ValueError(f"unknown denoiser kind {kind!r}; valid kinds: {', '.join(DENOISER_KINDS)}")


__all__ = [
    "DENOISER_KINDS",
    "ConditionalUnet1D",
    "ResidualMLPDenoiser",
    "dp_key_to_param_path",
    "make_denoiser",
    "params_from_dp_state_dict",
    "sinusoidal_embedding",
]
