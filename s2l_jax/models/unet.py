"""DP's ConditionalUnet1D in flax.linen, laid out so a DP PyTorch state_dict maps onto it one-to-one."""

import functools
from collections.abc import Mapping, Sequence
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from s2l_jax.models.embeddings import sinusoidal_embedding

# Submodule names are DP's torch module paths with the dots between a name and its Sequential /
# ModuleList indices replaced by "_". Within one ConditionalResidualBlock1D (here
# `down_modules_0_0`; DP key prefix `model.down_modules.0.0.`):
#
#   DP state_dict key                     shape (torch)   our param path                    conversion
#   blocks.0.block.0.weight               (out, in, k)    blocks_0/block_0/kernel (k,in,out) w.transpose(2,1,0)
#   blocks.0.block.0.bias                 (out,)          blocks_0/block_0/bias              as is
#   blocks.0.block.1.weight  (GroupNorm)  (out,)          blocks_0/block_1/scale             as is
#   blocks.0.block.1.bias    (GroupNorm)  (out,)          blocks_0/block_1/bias              as is
#   blocks.1.block.{0,1}.*                                blocks_1/block_{0,1}/*             as above
#   cond_encoder.1.weight    (Linear)     (2·out, cond)   cond_encoder_1/kernel (cond,2·out) w.T
#   cond_encoder.1.bias                   (2·out,)        cond_encoder_1/bias                as is
#   residual_conv.weight     (1×1 conv)   (out, in, 1)    residual_conv/kernel (1,in,out)    w.transpose(2,1,0)
#
# Elsewhere: `diffusion_step_encoder.{1,3}` -> `diffusion_step_encoder_{1,3}` (Linear, w.T);
# `down_modules.{0,1}.2.conv` (Downsample1d) -> `down_modules_{0,1}_2/conv` (Conv1d, transpose(2,1,0));
# `up_modules.{0,1}.2.conv` (Upsample1d, ConvTranspose1d) -> `up_modules_{0,1}_2/conv`;
# `final_conv.0.block.*` -> `final_conv_0/block_*`; `final_conv.1` -> `final_conv_1` (1×1 Conv1d).
#
# ConvTranspose1d: torch stores (in, out, k) and computes y[o, i·s − p + j] += x[c, i]·w[c, o, j]. That
# equals a stride-1 correlation of the stride-dilated input, padded by k−1−p on both sides, with the
# kernel flipped along k and its in/out axes swapped. flax's ConvTranspose with transpose_kernel=True
# does exactly that flip and swap itself, on a kernel stored as (k, out, in); so the torch weight
# converts by the same w.transpose(2,1,0) as a regular conv, without any manual flip, and explicit
# padding (k−1−p, k−1−p) = (2, 2) gives torch's output length (T−1)·2 − 2·1 + 4 = 2T.
# Checked against torch 2.13 (a scratch script, not a committed test): ConvTranspose1d alone matched
# exactly, and a torch DP-layout U-Net mapped by params_from_dp_state_dict matched to ≤ 1.1e-6 for
# down_dims (256, 512, 1024), (32, 64, 128) and (16, 32), with both conv impls.

Dtype = Any

# torch's default Conv/Linear init is U(±1/sqrt(fan_in)) = variance_scaling(1/3, fan_in, uniform); we
# match it so training from scratch starts where DP's does (biases start at 0 instead of uniform).
_torch_like_init = nn.initializers.variance_scaling(1.0 / 3.0, "fan_in", "uniform")


CONV_IMPLS = ("matmul", "shift", "xla")
RESAMPLE_IMPLS = ("xla", "matmul")


def _conv_params(
    module: nn.Module, x: jax.Array, kernel_size: int, out_features: int, dtype: Dtype
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """A conv's ``kernel`` (k, in, out) and ``bias`` params, declared as nn.Conv does, and x, kernel,
    bias cast to the compute dtype."""
    shape = (kernel_size, x.shape[-1], out_features)
    kernel = module.param("kernel", _torch_like_init, shape, jnp.float32)
    bias = module.param("bias", nn.initializers.zeros, (out_features,), jnp.float32)
    return nn.dtypes.promote_dtype(x, kernel, bias, dtype=dtype)


class Conv1d(nn.Module):
    """Stride-1 Conv1d with torch's padding k//2; params ``kernel`` (k, in, out) and ``bias``, as nn.Conv.

    impl="xla" is lax.conv_general_dilated (what nn.Conv runs). impl="matmul" concatenates the k
    shifted copies of the padded input along channels and does one (B·T, k·in) × (k·in, out) matmul:
    the same sum, but XLA:CPU runs these wide, short convs ~75× faster as a matmul (measured: 2.8 s
    vs 38 ms for B=16, T=4, 2048→512, k=5), and the copies are tiny at T ≤ 16. impl="shift" multiplies
    the unshifted input by all k taps at once and sums the shifted products: no input copies, which saves
    a kernel per conv where launches dominate (batch-1 sampling on a GPU).
    """

    features: int
    kernel_size: int
    impl: str = "matmul"
    dtype: Dtype = jnp.float32

    @nn.compact
    def __call__(self, x_BxTxC: jax.Array) -> jax.Array:
        k, in_features = self.kernel_size, x_BxTxC.shape[-1]
        x, kernel, bias = _conv_params(self, x_BxTxC, k, self.features, self.dtype)
        pad = k // 2
        if self.impl == "xla":
            y = jax.lax.conv_general_dilated(
                x, kernel, (1,), ((pad, pad),), dimension_numbers=("NWC", "WIO", "NWC")
            )
        elif self.impl == "matmul":
            length = x.shape[1]
            x_pad = jnp.pad(x, ((0, 0), (pad, pad), (0, 0))) if pad else x
            # Column j holds x[t + j − pad], matching kernel tap j; flattening (k, in) row-major
            # lines the columns up with kernel.reshape(k·in, out).
            cols = jnp.concatenate([x_pad[:, j : j + length] for j in range(k)], axis=-1) if k > 1 else x_pad
            y = cols @ kernel.reshape(k * in_features, self.features)
        elif self.impl == "shift":
            # The same sum the other way round: one matmul gives every tap's contribution at every
            # position, z[:, s, j] = x[s] · kernel[j]; then y[t] = Σ_j z[t + j − pad, j]. The shift-add
            # is an elementwise slice sum that XLA fuses into its consumer, so no input copies exist.
            length = x.shape[1]
            z = x @ kernel.transpose(1, 0, 2).reshape(in_features, k * self.features)
            z = z.reshape(*x.shape[:2], k, self.features)
            z = jnp.pad(z, ((0, 0), (pad, pad), (0, 0), (0, 0))) if pad else z
            y = sum(z[:, j : j + length, j] for j in range(k))
        else:
            raise ValueError(f"unknown conv impl {self.impl!r}; valid: {', '.join(CONV_IMPLS)}")
        return y + bias


def _per_channel(v_BxG: jax.Array, channels: int) -> jax.Array:
    """(B, G) group values repeated over each group's channels, as (B, 1, C)."""
    return jnp.repeat(v_BxG, channels // v_BxG.shape[-1], axis=-1)[:, None, :]


def _group_norm_fwd(x, scale, bias, groups, epsilon):
    """nn.GroupNorm(dtype=x.dtype)'s forward pass, the same ops in the same order (float32 statistics by
    E[x²] − E[x]² clipped at 0, output in x's dtype; in bf16 XLA's fusions may round them differently, as
    they do flax's own), and the residuals of `_group_norm_bwd`. Where the clip binds, flax passes no
    gradient through the variance and `_group_norm_bwd` does; both outputs are meaningless there."""
    batch, length, channels = x.shape
    grouped = x.astype(jnp.float32).reshape(batch, length, groups, -1)
    mean = grouped.mean((1, 3))
    var = jnp.maximum(0.0, jnp.square(grouped).mean((1, 3)) - jnp.square(mean))
    rstd = jax.lax.rsqrt(var + epsilon)
    y = (x.astype(jnp.float32) - _per_channel(mean, channels)) * (_per_channel(rstd, channels) * scale) + bias
    return y.astype(x.dtype), (x, scale, mean, rstd)


def _group_norm_bwd(groups, epsilon, residuals, dy):
    """The input, scale and bias gradients, every sum taken over T per (sample, channel) first, then
    over the batch or each group's channels: no array is transposed (autodiff of the grouped view
    transposes it inside slow column reductions; see benchmarks/profile_unet.py)."""
    del epsilon
    x, scale, mean, rstd = residuals
    batch, length, channels = x.shape
    n = length * (channels // groups)
    rstd_c = _per_channel(rstd, channels)
    xhat = (x.astype(jnp.float32) - _per_channel(mean, channels)) * rstd_c
    dy32 = dy.astype(jnp.float32)
    sum_dy, sum_dy_xhat = dy32.sum(1), (dy32 * xhat).sum(1)  # (B, C)
    group_mean = lambda v: _per_channel((v * scale).reshape(batch, groups, -1).sum(-1) / n, channels)
    dx = rstd_c * (dy32 * scale - group_mean(sum_dy) - xhat * group_mean(sum_dy_xhat))
    return dx.astype(x.dtype), sum_dy_xhat.sum(0), sum_dy.sum(0)


@functools.partial(jax.custom_vjp, nondiff_argnums=(3, 4))
def group_norm(x: jax.Array, scale: jax.Array, bias: jax.Array, groups: int, epsilon: float) -> jax.Array:
    """GroupNorm of (B, T, C) over (T, C/groups): nn.GroupNorm's numbers, with a hand-written backward."""
    return _group_norm_fwd(x, scale, bias, groups, epsilon)[0]


group_norm.defvjp(_group_norm_fwd, _group_norm_bwd)


class GroupNorm1d(nn.Module):
    """nn.GroupNorm(num_groups, epsilon, dtype=x.dtype) on (B, T, C): the same params (``scale``,
    ``bias``, float32) and forward pass, with `group_norm`'s backward (reverse mode only: custom_vjp)."""

    num_groups: int
    epsilon: float = 1e-5

    @nn.compact
    def __call__(self, x_BxTxC: jax.Array) -> jax.Array:
        channels = x_BxTxC.shape[-1]
        scale = self.param("scale", nn.initializers.ones, (channels,), jnp.float32)
        bias = self.param("bias", nn.initializers.zeros, (channels,), jnp.float32)
        return group_norm(x_BxTxC, scale, bias, self.num_groups, self.epsilon)


def _block_settings(module: nn.Module) -> dict[str, Any]:
    """The conv-block settings a U-Net module passes down to the blocks it builds."""
    names = ("kernel_size", "n_groups", "conv_impl", "dtype")
    return {name: getattr(module, name) for name in names}


class Conv1dBlock(nn.Module):
    """Conv1d(k, padding k//2) → GroupNorm → Mish on (B, T, C) inputs (DP's Conv1dBlock)."""

    features: int
    kernel_size: int
    n_groups: int = 8
    conv_impl: str = "matmul"
    dtype: Dtype = jnp.float32

    @nn.compact
    def __call__(self, x_BxTxC: jax.Array) -> jax.Array:
        h = Conv1d(self.features, self.kernel_size, self.conv_impl, self.dtype, name="block_0")(x_BxTxC)
        # GroupNorm over (T, C/G) per sample and group, like torch's; h is in the compute dtype
        h = GroupNorm1d(self.n_groups, 1e-5, name="block_1")(h)
        return jax.nn.mish(h)


class ConditionalResidualBlock1D(nn.Module):
    """Two Conv1dBlocks with FiLM (scale, bias) from the global condition between them."""

    features: int
    kernel_size: int
    n_groups: int = 8
    conv_impl: str = "matmul"
    dtype: Dtype = jnp.float32

    @nn.compact
    def __call__(
        self, x_BxTxC: jax.Array, cond_BxD: jax.Array | None, film_Bx2C: jax.Array | None = None
    ) -> jax.Array:
        conv_block = lambda name: Conv1dBlock(self.features, **_block_settings(self), name=name)
        out = conv_block("blocks_0")(x_BxTxC)
        if film_Bx2C is None:
            embed = nn.Dense(
                2 * self.features, dtype=self.dtype, kernel_init=_torch_like_init, name="cond_encoder_1"
            )(jax.nn.mish(cond_BxD))
        else:  # precomputed by film_tables (same numbers, no per-step matmul)
            embed = film_Bx2C.astype(out.dtype)
        # DP reshapes to (B, 2, C, 1): scale is the first C channels, bias the last C.
        scale_Bx1xC = embed[:, None, : self.features]
        bias_Bx1xC = embed[:, None, self.features :]
        out = scale_Bx1xC * out + bias_Bx1xC
        out = conv_block("blocks_1")(out)
        if x_BxTxC.shape[-1] != self.features:
            residual = Conv1d(self.features, 1, self.conv_impl, self.dtype, name="residual_conv")(x_BxTxC)
        else:
            residual = x_BxTxC
        return out + residual


def _check_resample_impl(impl: str) -> None:
    if impl not in RESAMPLE_IMPLS:
        raise ValueError(f"unknown resample impl {impl!r}; valid: {', '.join(RESAMPLE_IMPLS)}")


class Downsample1d(nn.Module):
    """Conv1d(C, C, k3, stride 2, padding 1): T → T/2 (param ``conv/kernel`` (3, C, C), ``conv/bias``).

    impl="xla" runs nn.Conv; "matmul" gathers the three taps of every output step (x[2m−1..2m+1])
    along channels and does one (B·T/2, 3C) × (3C, C) matmul: the same sum as one GEMM. In the H200
    profile of batch-1 sampling (results/gpu_h200/profile_unet.json) each of the cuDNN kernels that the
    four resampling convs run took 6–10 µs, the U-Net's GEMMs 2–5 µs; on the CPU the two are alike.
    """

    impl: str = "xla"
    dtype: Dtype = jnp.float32

    @nn.compact
    def __call__(self, x_BxTxC: jax.Array) -> jax.Array:
        channels = x_BxTxC.shape[-1]
        if self.impl == "xla":
            return nn.Conv(
                channels,
                (3,),
                strides=(2,),
                padding=((1, 1),),
                dtype=self.dtype,
                kernel_init=_torch_like_init,
                name="conv",
            )(x_BxTxC)
        _check_resample_impl(self.impl)
        return _MatmulResample(False, self.dtype, name="conv")(x_BxTxC)


class Upsample1d(nn.Module):
    """ConvTranspose1d(C, C, k4, stride 2, padding 1) with torch's numerics: T → 2T (see module notes).

    impl="xla" runs nn.ConvTranspose. "matmul" splits the output into its even and odd steps: with the
    kernel stored (k, out, in) and W_j = kernel[j].T, torch's y[2m] = x[m]·W_1 + x[m−1]·W_3 and
    y[2m+1] = x[m]·W_2 + x[m+1]·W_0, so one matmul of x with all four taps gives both, interleaved by a
    reshape.
    """

    impl: str = "xla"
    dtype: Dtype = jnp.float32

    @nn.compact
    def __call__(self, x_BxTxC: jax.Array) -> jax.Array:
        k, p = 4, 1
        channels = x_BxTxC.shape[-1]
        if self.impl == "xla":
            return nn.ConvTranspose(
                channels,
                (k,),
                strides=(2,),
                padding=((k - 1 - p, k - 1 - p),),
                transpose_kernel=True,
                dtype=self.dtype,
                kernel_init=_torch_like_init,
                name="conv",
            )(x_BxTxC)
        _check_resample_impl(self.impl)
        return _MatmulResample(True, self.dtype, name="conv")(x_BxTxC)


def _downsample_matmul(x: jax.Array, kernel: jax.Array, bias: jax.Array) -> jax.Array:
    """nn.Conv(k3, stride 2, padding 1) on (B, T, C) as one (B·T/2, 3C) × (3C, C) matmul."""
    batch, length, channels = x.shape
    out_length = (length - 1) // 2 + 1
    # output m reads x[2m − 1 + j] for taps j = 0, 1, 2; with one zero step in front, x_pad[2m + j]
    x_pad = jnp.pad(x, ((0, 0), (1, 2 * out_length + 1 - length), (0, 0)))
    pairs = x_pad[:, : 2 * out_length + 2].reshape(batch, out_length + 1, 2 * channels)
    # pairs[m] = (x_pad[2m], x_pad[2m+1]): taps 0, 1 come from pairs[m], tap 2 from pairs[m+1]'s first half
    cols = jnp.concatenate([pairs[:, :out_length], pairs[:, 1:, :channels]], axis=-1)
    return cols @ kernel.reshape(3 * channels, -1) + bias


def _upsample_matmul(x: jax.Array, kernel: jax.Array, bias: jax.Array) -> jax.Array:
    """Upsample1d's transposed conv (kernel (4, out, in)) on (B, T, C) as one (B·T, C) × (C, 4C) matmul.

    z[m, j] = x[m]·W_j for every tap at once (the einsum reads the kernel in place: no weights are
    rebuilt per call); the even and odd outputs are then shifted sums of z, which XLA fuses.
    """
    batch, length, channels = x.shape
    z = jnp.einsum("btc,koc->btko", x, kernel)
    z = jnp.pad(z, ((0, 0), (1, 1), (0, 0), (0, 0)))  # z[:, m + 1] is step m; steps −1 and T are zero
    even = z[:, 1:-1, 1] + z[:, :-2, 3]  # y[2m] = x[m]·W_1 + x[m−1]·W_3
    odd = z[:, 1:-1, 2] + z[:, 2:, 0]  # y[2m+1] = x[m]·W_2 + x[m+1]·W_0
    return jnp.stack([even, odd], axis=2).reshape(batch, 2 * length, channels) + bias


class _MatmulResample(nn.Module):
    """A stride-2 resampling conv with nn.Conv's / nn.ConvTranspose's params (``kernel``, ``bias``),
    computed as one matmul (Downsample1d / Upsample1d with impl="matmul")."""

    up: bool
    dtype: Dtype = jnp.float32

    @nn.compact
    def __call__(self, x_BxTxC: jax.Array) -> jax.Array:
        x, kernel, bias = _conv_params(self, x_BxTxC, 4 if self.up else 3, x_BxTxC.shape[-1], self.dtype)
        return (_upsample_matmul if self.up else _downsample_matmul)(x, kernel, bias)


class ConditionalUnet1D(nn.Module):
    """DP's 1-D temporal U-Net epsilon predictor on channels-last chunks.

    ``apply({'params': p}, x_BxHxA, t_B, cond_BxC) -> eps_BxHxA``. The output width equals the input's
    action dim. H must be divisible by 2**(len(down_dims) − 1). ``dtype`` is the compute dtype; params
    are always float32 and the output is cast back to the input's dtype. ``conv_impl`` picks how the
    stride-1 convs run ("matmul", "shift" or "xla", see Conv1d) and ``resample_impl`` how the stride-2
    down/up-sampling convs do ("xla" or "matmul"); every choice shares one param layout and numerics.
    """

    down_dims: Sequence[int] = (256, 512, 1024)
    kernel_size: int = 5
    n_groups: int = 8
    diffusion_step_embed_dim: int = 256
    conv_impl: str = "matmul"
    resample_impl: str = "xla"
    dtype: Dtype = jnp.float32

    @nn.compact
    def __call__(
        self,
        x_BxHxA: jax.Array,
        t_B: jax.Array,
        cond_BxC: jax.Array,
        film: Mapping[str, jax.Array] | None = None,
    ) -> jax.Array:
        """``film``: optional {block name: (B, 2C) FiLM embedding} from ``film_tables``, replacing the
        timestep encoder and every block's cond_encoder (then ``t_B`` and ``cond_BxC`` are unused)."""
        batch, horizon, action_dim = x_BxHxA.shape
        n_levels = len(self.down_dims)
        if horizon % (2 ** (n_levels - 1)) != 0:
            raise ValueError(f"horizon {horizon} must be divisible by {2 ** (n_levels - 1)}")
        global_feature = None
        if film is None:
            t_B = jnp.broadcast_to(jnp.asarray(t_B), (batch,))
            dsed = self.diffusion_step_embed_dim
            emb = sinusoidal_embedding(t_B, dsed)
            emb = nn.Dense(
                4 * dsed, dtype=self.dtype, kernel_init=_torch_like_init, name="diffusion_step_encoder_1"
            )(emb)
            emb = nn.Dense(
                dsed, dtype=self.dtype, kernel_init=_torch_like_init, name="diffusion_step_encoder_3"
            )(jax.nn.mish(emb))
            global_feature = jnp.concatenate([emb, cond_BxC.astype(emb.dtype)], axis=-1)

        def res_block(features: int, name: str):
            block = ConditionalResidualBlock1D(features, **_block_settings(self), name=name)
            return lambda x, g: block(x, g, None if film is None else film[name])

        x = x_BxHxA.astype(self.dtype)
        skips = []
        for level, dim_out in enumerate(self.down_dims):
            x = res_block(dim_out, f"down_modules_{level}_0")(x, global_feature)
            x = res_block(dim_out, f"down_modules_{level}_1")(x, global_feature)
            skips.append(x)
            if level < n_levels - 1:
                x = Downsample1d(self.resample_impl, self.dtype, name=f"down_modules_{level}_2")(x)

        for i in range(2):
            x = res_block(self.down_dims[-1], f"mid_modules_{i}")(x, global_feature)

        # Up level j pairs with down level n−1−j; DP never pops the level-0 skip, so it is unused.
        for j, dim_in in enumerate(reversed(self.down_dims[:-1])):
            x = jnp.concatenate([x, skips.pop()], axis=-1)
            x = res_block(dim_in, f"up_modules_{j}_0")(x, global_feature)
            x = res_block(dim_in, f"up_modules_{j}_1")(x, global_feature)
            x = Upsample1d(self.resample_impl, self.dtype, name=f"up_modules_{j}_2")(x)

        x = Conv1dBlock(self.down_dims[0], **_block_settings(self), name="final_conv_0")(x)
        x = Conv1d(action_dim, 1, self.conv_impl, self.dtype, name="final_conv_1")(x)
        return x.astype(x_BxHxA.dtype)


def film_tables(
    params: Mapping[str, Any], cond_BxC: jax.Array, num_train_steps: int, dtype: Dtype = jnp.float32
) -> tuple[dict[str, jax.Array], dict[str, jax.Array]]:
    """Every residual block's FiLM embedding, split into a timestep part and a condition part.

    A block's FiLM is ``mish([emb(t), cond]) @ K + b`` and mish acts elementwise, so it equals
    ``mish(emb(t)) @ K[:D] + (mish(cond) @ K[D:] + b)``: a (T, 2C) table over the T train timesteps and
    a (B, 2C) term fixed for a whole sample. A sampler computes both once, before its loop, and each
    denoising step then only adds ``time[t] + cond`` (see ``film_at``) instead of running the timestep
    MLP and twelve small matmuls. Exact up to float rounding.

    Returns:
      (time_tables {name: (T, 2C)}, cond_terms {name: (B, 2C)}), float32.
    """
    enc1, enc3 = params["diffusion_step_encoder_1"], params["diffusion_step_encoder_3"]
    dsed = enc3["kernel"].shape[-1]
    cast = lambda a: jnp.asarray(a).astype(dtype)
    emb = sinusoidal_embedding(jnp.arange(num_train_steps), dsed).astype(dtype)
    emb = emb @ cast(enc1["kernel"]) + cast(enc1["bias"])
    emb = jax.nn.mish(jax.nn.mish(emb) @ cast(enc3["kernel"]) + cast(enc3["bias"]))
    cond = jax.nn.mish(cond_BxC.astype(dtype))
    time_tables, cond_terms = {}, {}
    for name, block in params.items():
        if not (isinstance(block, Mapping) and "cond_encoder_1" in block):
            continue
        kernel, bias = cast(block["cond_encoder_1"]["kernel"]), cast(block["cond_encoder_1"]["bias"])
        time_tables[name] = (emb @ kernel[:dsed]).astype(jnp.float32)
        cond_terms[name] = (cond @ kernel[dsed:] + bias).astype(jnp.float32)
    return time_tables, cond_terms


def film_at(
    tables: tuple[dict[str, jax.Array], dict[str, jax.Array]], t_B: jax.Array
) -> dict[str, jax.Array]:
    """{block name: (B, 2C)} FiLM embeddings at timesteps ``t_B`` from ``film_tables``' output."""
    time_tables, cond_terms = tables
    return {name: time_tables[name][t_B] + cond_terms[name] for name in time_tables}


def dp_key_to_param_path(key: str) -> tuple[str, ...]:
    """Maps a DP state_dict key (with or without the ``model.`` prefix) to our param path.

    Numeric segments are glued to the name before them ("down_modules.0.0" → "down_modules_0_0");
    ``weight`` becomes ``kernel``, except in GroupNorms (``block.1``), where it becomes ``scale``.
    """
    parts = key.removeprefix("model.").split(".")
    leaf, parts = parts[-1], parts[:-1]
    modules: list[str] = []
    for part in parts:
        if part.isdigit() and modules:
            modules[-1] += f"_{part}"
        else:
            modules.append(part)
    if leaf == "weight":
        leaf = "scale" if modules[-1] == "block_1" else "kernel"
    return (*modules, leaf)


def params_from_dp_state_dict(state_dict: Mapping[str, Any]) -> dict:
    """Converts a DP ConditionalUnet1D state_dict (numpy-convertible tensors) to our params tree.

    Conv1d (out, in, k) and ConvTranspose1d (in, out, k) weights both become ``w.transpose(2, 1, 0)``
    (see the module notes for why that is enough for the transposed conv); Linear weights are
    transposed; biases and GroupNorm affine params are copied. Keys outside the U-Net (e.g. the
    normalizer's) are ignored.
    """
    params: dict = {}
    for key, value in state_dict.items():
        key = key.removeprefix("model.")
        if not key.startswith(
            ("diffusion_step_encoder", "down_modules", "up_modules", "mid_modules", "final_conv")
        ):
            continue
        w = np.asarray(value, dtype=np.float32)
        path = dp_key_to_param_path(key)
        if path[-1] == "kernel":
            w = w.transpose(2, 1, 0) if w.ndim == 3 else w.T
        node = params
        for name in path[:-1]:
            node = node.setdefault(name, {})
        node[path[-1]] = jnp.asarray(w)
    return params
