"""Denoiser shapes, DP's exact parameter count, the DP key mapping, and embedding values."""

import math
import re

import flax.linen as nn
import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
import pytest

from s2l_jax.models import (
    ConditionalUnet1D,
    ResidualMLPDenoiser,
    dp_key_to_param_path,
    make_denoiser,
    params_from_dp_state_dict,
    sinusoidal_embedding,
)
from s2l_jax.models import unet as unet_module
from s2l_jax.models.mlp import FiLMResidualBlock
from s2l_jax.models.unet import Conv1d, Downsample1d, GroupNorm1d, Upsample1d

TINY_UNET = dict(down_dims=(16, 32), kernel_size=3, diffusion_step_embed_dim=32)
# One jitted apply shared by the tests, so the tiny U-Net compiles once per input shape.
_TINY_APPLY = jax.jit(ConditionalUnet1D(**TINY_UNET).apply)


def _inputs(batch=3, horizon=8, action_dim=2, cond_dim=6):
    rng = np.random.RandomState(0)
    x = jnp.asarray(rng.randn(batch, horizon, action_dim), jnp.float32)
    t = jnp.asarray(rng.randint(0, 100, batch), jnp.int32)
    c = jnp.asarray(rng.randn(batch, cond_dim), jnp.float32)
    return x, t, c


def _numpy_params(model, x, t, c, seed=0):
    """Random params of the right shapes without model.init, whose threefry calls take ~10 s to compile."""
    rng = np.random.RandomState(seed)
    shapes = jax.eval_shape(lambda: model.init(jax.random.key(0), x, t, c))["params"]
    return jax.tree.map(lambda s: jnp.asarray(0.2 * rng.randn(*s.shape), jnp.float32), shapes)


def _count(tree) -> int:
    return sum(int(np.prod(leaf.shape)) for leaf in jax.tree.leaves(tree))


def test_embedding_values_by_hand():
    emb = np.asarray(sinusoidal_embedding(jnp.array([0, 1, 5]), 256))
    assert emb.shape == (3, 256)
    # t = 0: all sines 0, all cosines 1.
    np.testing.assert_allclose(emb[0, :128], 0.0)
    np.testing.assert_allclose(emb[0, 128:], 1.0)
    # t = 1: frequency i is exp(−i·ln(1e4)/127); f_0 = 1, f_1 = 0.93004495, f_127 = 1e-4.
    assert emb[1, 0] == pytest.approx(0.84147098, abs=1e-6)  # sin(1)
    assert emb[1, 1] == pytest.approx(0.80164681, abs=1e-6)  # sin(0.93004495)
    assert emb[1, 127] == pytest.approx(1e-4, rel=1e-4)  # sin(1e-4)
    assert emb[1, 128] == pytest.approx(0.54030231, abs=1e-6)  # cos(1)
    assert emb[2, 0] == pytest.approx(-0.95892427, abs=1e-5)  # sin(5)
    assert emb[2, 255] == pytest.approx(0.99999988, abs=1e-6)  # cos(5e-4)
    assert emb[2, 10] == pytest.approx(math.sin(5 * math.exp(-10 * math.log(1e4) / 127)), abs=1e-5)
    with pytest.raises(ValueError):
        sinusoidal_embedding(jnp.array([0]), 7)


def test_conv1d_impls_match_a_torch_style_loop():
    # torch Conv1d(padding=k//2) is a cross-correlation: y[t, o] = b[o] + Σ_j Σ_i x[t + j − k//2, i]·w[j, i, o].
    rng = np.random.RandomState(0)
    x = rng.randn(2, 6, 3).astype(np.float32)
    w = rng.randn(5, 3, 4).astype(np.float32)
    b = rng.randn(4).astype(np.float32)
    x_pad = np.pad(x, ((0, 0), (2, 2), (0, 0)))
    expected = b + sum(np.einsum("bti,io->bto", x_pad[:, j : j + 6], w[j]) for j in range(5))
    params = {"params": {"kernel": jnp.asarray(w), "bias": jnp.asarray(b)}}
    for impl in ("matmul", "shift", "xla"):
        # "highest" so that a GPU's TF32 matmuls do not blur the comparison.
        with jax.default_matmul_precision("highest"):
            out = Conv1d(4, 5, impl).apply(params, jnp.asarray(x))
        np.testing.assert_allclose(out, expected, rtol=1e-5, atol=1e-5)
    with pytest.raises(ValueError, match="matmul"):
        Conv1d(4, 5, "fft").apply(params, jnp.asarray(x))


def test_resampling_impls_match_torch_style_loops():
    # torch Conv1d(k3, stride 2, padding 1): y[m] = b + Σ_j x[2m − 1 + j]·w[j]; ConvTranspose1d(k4, stride 2,
    # padding 1) with its weight stored (k, out, in): y[2i − 1 + j] += w[j] @ x[i], output length 2T.
    rng = np.random.RandomState(1)
    length, channels = 6, 3
    x = rng.randn(2, length, channels).astype(np.float32)
    w3, w4 = (
        rng.randn(3, channels, channels).astype(np.float32),
        rng.randn(4, channels, channels).astype(np.float32),
    )
    b = rng.randn(channels).astype(np.float32)
    x_pad = np.pad(x, ((0, 0), (1, 1), (0, 0)))
    down = b + sum(np.einsum("bti,io->bto", x_pad[:, j : j + 2 * (length // 2) : 2], w3[j]) for j in range(3))
    up = np.zeros((2, 2 * length + 2, channels), np.float32)  # output index n + 1, trimmed below
    for i in range(length):
        for j in range(4):
            up[:, 2 * i - 1 + j + 1] += np.einsum("bi,oi->bo", x[:, i], w4[j])
    up = up[:, 1 : 2 * length + 1] + b
    for impl in ("matmul", "xla"):
        with jax.default_matmul_precision("highest"):
            got_down = Downsample1d(impl).apply(
                {"params": {"conv": {"kernel": w3, "bias": b}}}, jnp.asarray(x)
            )
            got_up = Upsample1d(impl).apply({"params": {"conv": {"kernel": w4, "bias": b}}}, jnp.asarray(x))
        np.testing.assert_allclose(got_down, down, rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(got_up, up, rtol=1e-5, atol=1e-5)


def _group_norm_reference(x, scale, bias, groups, eps=1e-5):
    """torch's GroupNorm on (B, T, C) in float64: statistics over (T, C/groups) per sample and group."""
    b, t, c = x.shape
    grouped = x.reshape(b, t, groups, c // groups)
    mean = grouped.mean(axis=(1, 3), keepdims=True)
    var = grouped.var(axis=(1, 3), keepdims=True)
    return ((grouped - mean) / np.sqrt(var + eps)).reshape(b, t, c) * scale + bias


@pytest.mark.parametrize("shape,groups", [((3, 8, 16), 8), ((2, 4, 12), 3), ((1, 1, 8), 2)])
def test_group_norm_vjp_matches_float64_torch_style_and_flax(shape, groups):
    rng = np.random.RandomState(2)
    x = rng.randn(*shape) * 3 + 1
    scale, bias = rng.randn(shape[-1]), rng.randn(shape[-1])
    probe = rng.randn(*shape)  # loss = Σ probe ⊙ y, so dL/dy = probe
    params = {"params": {"scale": jnp.asarray(scale, jnp.float32), "bias": jnp.asarray(bias, jnp.float32)}}

    def loss(module):
        return lambda p, xx: jnp.sum(jnp.asarray(probe, jnp.float32) * module.apply(p, xx))

    xj = jnp.asarray(x, jnp.float32)
    ours, flax_gn = GroupNorm1d(groups), nn.GroupNorm(num_groups=groups, epsilon=1e-5)
    np.testing.assert_allclose(
        ours.apply(params, xj), _group_norm_reference(x, scale, bias, groups), atol=2e-5
    )
    np.testing.assert_array_equal(ours.apply(params, xj), flax_gn.apply(params, xj))  # the same forward ops
    grads = jax.grad(loss(ours), argnums=(0, 1))(params, xj)
    flax_grads = jax.grad(loss(flax_gn), argnums=(0, 1))(params, xj)
    # float64 references: x's gradient by central differences of the reference (accurate to ~1e-6 at
    # this step); bias's and scale's in closed form, Σ probe and Σ probe · x̂ over batch and time
    ref = lambda xx: float(np.sum(probe * _group_norm_reference(xx, scale, bias, groups)))
    dx_ref = np.zeros_like(x)
    for i in np.ndindex(x.shape):
        step = np.zeros_like(x)
        step[i] = 1e-5
        dx_ref[i] = (ref(x + step) - ref(x - step)) / 2e-5
    xhat = _group_norm_reference(x, np.ones_like(scale), np.zeros_like(bias), groups)
    np.testing.assert_allclose(grads[1], dx_ref, atol=5e-4)
    np.testing.assert_allclose(grads[0]["params"]["bias"], probe.sum((0, 1)), rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(grads[0]["params"]["scale"], (probe * xhat).sum((0, 1)), rtol=1e-4, atol=1e-4)
    for got, want in zip(jax.tree.leaves(grads), jax.tree.leaves(flax_grads)):
        np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-4)


def test_group_norm_vjp_under_jit_vmap_and_bf16_matches_flax():
    # training vmaps the jitted step over K models' stacked params; the :gpu U-Net computes in bf16
    rng = np.random.RandomState(3)
    x = jnp.asarray(rng.randn(2, 4, 8, 16), jnp.float32)  # (K, B, T, C)
    params = {"params": {"scale": jnp.asarray(1 + rng.randn(2, 16), jnp.float32),
                         "bias": jnp.asarray(rng.randn(2, 16), jnp.float32)}}  # fmt: skip
    probe = jnp.asarray(rng.randn(4, 8, 16), jnp.float32)

    def grads(module, dtype):
        loss = lambda p, xx: jnp.sum(probe * module.apply(p, xx.astype(dtype)).astype(jnp.float32))
        return jax.jit(jax.vmap(jax.grad(loss, argnums=(0, 1))))(params, x)

    # bf16 keeps 8 bits: the two backward passes, summing in other orders, round a few % apart
    for dtype, tol in ((jnp.float32, 1e-5), (jnp.bfloat16, 5e-2)):
        got = grads(GroupNorm1d(4), dtype)
        want = grads(nn.GroupNorm(num_groups=4, epsilon=1e-5, dtype=dtype), dtype)
        for g, w in zip(jax.tree.leaves(got), jax.tree.leaves(want)):
            assert g.dtype == w.dtype
            scale = float(jnp.abs(w.astype(jnp.float32)).max())
            np.testing.assert_allclose(np.asarray(g, np.float32), np.asarray(w, np.float32), atol=tol * scale)


def test_unet_group_norms_run_the_hand_written_backward_with_flax_numbers(monkeypatch):
    x, t, c = _inputs()
    model = ConditionalUnet1D(**TINY_UNET)
    params = _numpy_params(model, x, t, c)
    norms = [
        p for p in jax.tree_util.tree_flatten_with_path(params)[0] if "scale" in jax.tree_util.keystr(p[0])
    ]
    jaxpr = str(jax.make_jaxpr(lambda p: model.apply({"params": p}, x, t, c))(params))
    assert len(norms) == jaxpr.count("custom_vjp_call") == 17  # 8 residual blocks × 2, and the final conv
    loss = lambda p: jnp.sum(jnp.sin(model.apply({"params": p}, x, t, c)))
    ours = jax.jit(jax.value_and_grad(loss))(params)
    # the same U-Net with flax's GroupNorm in every block (same params): same loss and gradients
    flax_norm = lambda groups, eps, name: nn.GroupNorm(num_groups=groups, epsilon=eps, name=name)
    monkeypatch.setattr(unet_module, "GroupNorm1d", flax_norm)
    flax_jaxpr = str(jax.make_jaxpr(lambda p: model.apply({"params": p}, x, t, c))(params))
    assert "custom_vjp_call" not in flax_jaxpr
    theirs = jax.jit(jax.value_and_grad(loss))(params)
    np.testing.assert_allclose(ours[0], theirs[0], rtol=1e-6)
    for got, want in zip(jax.tree.leaves(ours[1]), jax.tree.leaves(theirs[1])):
        np.testing.assert_allclose(got, want, rtol=1e-3, atol=1e-5 * float(np.abs(want).max()))


def test_dp_pusht_unet_has_exact_parameter_count():
    model = ConditionalUnet1D()  # DP defaults: (256, 512, 1024), kernel 5, step embed 256
    x, t = jnp.zeros((1, 16, 2)), jnp.zeros((1,), jnp.int32)
    shapes = jax.eval_shape(lambda: model.init(jax.random.key(0), x, t, jnp.zeros((1, 40))))["params"]
    assert _count(shapes) == 65_783_298
    # Spot-check the layout a DP state_dict is mapped onto.
    assert shapes["up_modules_0_2"]["conv"]["kernel"].shape == (4, 512, 512)
    assert shapes["down_modules_0_2"]["conv"]["kernel"].shape == (3, 256, 256)
    assert shapes["down_modules_0_0"]["residual_conv"]["kernel"].shape == (1, 2, 256)
    assert "residual_conv" not in shapes["down_modules_0_1"]
    assert shapes["up_modules_0_0"]["blocks_0"]["block_0"]["kernel"].shape == (5, 2048, 512)
    assert shapes["mid_modules_1"]["cond_encoder_1"]["kernel"].shape == (296, 2048)
    assert shapes["final_conv_1"]["kernel"].shape == (1, 256, 2)
    assert "up_modules_2_0" not in shapes  # only two up levels: the level-0 skip is unused


def test_tiny_unet_shapes_dtypes_and_errors():
    model = ConditionalUnet1D(**TINY_UNET)
    x, t, c = _inputs()
    params = _numpy_params(model, x, t, c)
    eps = _TINY_APPLY({"params": params}, x, t, c)
    assert eps.shape == x.shape and eps.dtype == jnp.float32
    # A scalar timestep broadcasts over the batch, as in DP.
    assert jax.eval_shape(model.apply, {"params": params}, x, jnp.int32(7), c).shape == x.shape
    bf16 = ConditionalUnet1D(**TINY_UNET, dtype=jnp.bfloat16)
    out16 = jax.jit(bf16.apply)({"params": params}, x, t, c)
    assert out16.dtype == jnp.float32
    bf16_shapes = jax.eval_shape(lambda: bf16.init(jax.random.key(0), x, t, c))
    assert all(p.dtype == jnp.float32 for p in jax.tree.leaves(bf16_shapes))
    assert float(jnp.abs(out16 - eps).max()) < 0.1 * float(jnp.abs(eps).max()) + 0.05
    with pytest.raises(ValueError, match="divisible"):
        jax.eval_shape(lambda: model.init(jax.random.key(0), jnp.zeros((1, 7, 2)), t[:1], c[:1]))


def test_dp_key_mapping_and_state_dict_roundtrip():
    assert dp_key_to_param_path("model.down_modules.0.0.blocks.0.block.0.weight") == (
        "down_modules_0_0",
        "blocks_0",
        "block_0",
        "kernel",
    )
    assert dp_key_to_param_path("model.mid_modules.1.blocks.1.block.1.weight")[-2:] == ("block_1", "scale")
    assert dp_key_to_param_path("up_modules.1.2.conv.bias") == ("up_modules_1_2", "conv", "bias")
    assert dp_key_to_param_path("diffusion_step_encoder.3.weight") == ("diffusion_step_encoder_3", "kernel")
    assert dp_key_to_param_path("final_conv.1.weight") == ("final_conv_1", "kernel")

    # Build a torch-layout state_dict from our own params by the inverse conversion; it must map back.
    model = ConditionalUnet1D(**TINY_UNET)
    x, t, c = _inputs()
    params = _numpy_params(model, x, t, c, seed=1)
    state_dict = {"normalizer.params_dict.action.scale": np.ones(2)}  # non-U-Net keys are ignored
    for path, leaf in jax.tree_util.tree_flatten_with_path(params)[0]:
        names = [p.key for p in path]
        w = np.asarray(leaf)
        if names[-1] == "kernel":
            w = w.transpose(2, 1, 0) if w.ndim == 3 else w.T
        leaf_name = "bias" if names[-1] == "bias" else "weight"
        modules = [re.sub(r"_(\d+)", r".\1", n) for n in names[:-1]]
        state_dict["model." + ".".join([*modules, leaf_name])] = w
    assert "model.up_modules.0.2.conv.weight" in state_dict
    converted = params_from_dp_state_dict(state_dict)
    assert jax.tree.structure(converted) == jax.tree.structure(params)
    np.testing.assert_allclose(
        _TINY_APPLY({"params": converted}, x, t, c), _TINY_APPLY({"params": params}, x, t, c)
    )


def test_mlp_shapes_and_identity_init():
    model = ResidualMLPDenoiser(width=64, num_blocks=2, step_embed_dim=16)
    x, t, c = _inputs(batch=4, horizon=16, action_dim=2, cond_dim=40)
    params = _numpy_params(model, x, t, c)
    eps = jax.jit(model.apply)({"params": params}, x, t, c)
    assert eps.shape == (4, 16, 2) and eps.dtype == jnp.float32
    # A zero-initialised last layer makes each residual block the identity at init.
    block = FiLMResidualBlock(width=8)
    h, cond = jnp.ones((2, 8)), jnp.ones((2, 3))
    block_params = block.init(jax.random.key(0, impl="rbg"), h, cond)  # rbg: faster to compile
    assert float(jnp.abs(block_params["params"]["dense_1"]["kernel"]).max()) == 0.0
    np.testing.assert_allclose(block.apply(block_params, h, cond), h)
    # bf16 compute keeps float32 params and output (its numerics are checked on the U-Net above).
    mlp16 = ResidualMLPDenoiser(width=64, num_blocks=2, step_embed_dim=16, dtype=jnp.bfloat16)
    assert jax.eval_shape(mlp16.apply, {"params": params}, x, t, c).dtype == jnp.float32
    # Default MLP: 2.3M params for the Push-T shapes (H=16, A=2, cond 40).
    default = ResidualMLPDenoiser()
    shapes = jax.eval_shape(lambda: default.init(jax.random.key(0), x, t, c))["params"]
    assert 1_000_000 < _count(shapes) < 4_000_000


def test_make_denoiser():
    unet = make_denoiser(ml_collections.ConfigDict({"kind": "unet", **TINY_UNET, "dtype": "bfloat16"}))
    assert isinstance(unet, ConditionalUnet1D)
    assert unet.down_dims == (16, 32) and unet.dtype == jnp.bfloat16
    mlp = make_denoiser(ml_collections.ConfigDict({"kind": "mlp", "width": 128}))
    assert isinstance(mlp, ResidualMLPDenoiser) and mlp.width == 128 and mlp.dtype == jnp.float32
    assert make_denoiser(ml_collections.ConfigDict({"kind": "unet"})).down_dims == (256, 512, 1024)
    with pytest.raises(ValueError, match="unet, mlp"):
        make_denoiser(ml_collections.ConfigDict({"kind": "transformer"}))
    with pytest.raises(ValueError, match="unet, mlp"):
        make_denoiser(ml_collections.ConfigDict({}))
    with pytest.raises(ValueError, match="dtype"):
        make_denoiser(ml_collections.ConfigDict({"kind": "mlp", "dtype": "int8"}))


def test_precomputed_film_equals_per_step_film():
    from s2l_jax.models.unet import film_at, film_tables

    model = ConditionalUnet1D(**TINY_UNET)
    x, t, c = _inputs()
    params = _numpy_params(model, x, t, c)
    ref = _TINY_APPLY({"params": params}, x, t, c)
    tables = film_tables(params, c, 100)
    assert set(tables[0]) == {n for n in params if "cond_encoder_1" in params[n]}
    assert tables[0]["mid_modules_0"].shape == (100, 64) and tables[1]["mid_modules_0"].shape == (3, 64)
    out = jax.jit(lambda p, x: model.apply({"params": p}, x, t, c, film=film_at(tables, t)))(params, x)
    rel = float(jnp.max(jnp.abs(out - ref)) / jnp.max(jnp.abs(ref)))
    assert rel < 1e-5, rel
    # a different timestep must change the FiLM (the tables are indexed by t, not constant)
    other = film_at(tables, (t + 1) % 100)
    assert not np.allclose(other["mid_modules_0"], film_at(tables, t)["mid_modules_0"])
