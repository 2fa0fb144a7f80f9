"""GPU checks (`pytest -m gpu`; skipped where JAX sees no GPU): the GPU computes what the CPU computes.

The default suite runs every code path on whatever device JAX picks; these pin one computation to the GPU
and to the CPU in the same process and compare them.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from s2l_jax.envs import mjx_pusht as mp
from s2l_jax.models import ConditionalUnet1D


def _first_gpu() -> jax.Device | None:
    try:
        return jax.devices("gpu")[0]
    except RuntimeError:
        return None


GPU = _first_gpu()
pytestmark = [pytest.mark.gpu, pytest.mark.skipif(GPU is None, reason="no GPU visible to JAX")]
UNET = dict(down_dims=(16, 32), kernel_size=3, diffusion_step_embed_dim=32)


def _on(device: jax.Device, fn, *args):
    """`fn(*args)` jitted, with its inputs committed to `device` (so it runs there), back on the host."""
    return jax.device_get(jax.jit(fn)(*jax.device_put(args, device)))


def _unet_inputs(model: ConditionalUnet1D):
    rng = np.random.RandomState(0)
    x = rng.randn(8, 16, 2).astype(np.float32)
    t = rng.randint(0, 100, 8).astype(np.int32)
    c = rng.randn(8, 6).astype(np.float32)
    shapes = jax.eval_shape(lambda: model.init(jax.random.key(0), x, t, c))["params"]
    params = jax.tree.map(lambda s: (0.2 * rng.randn(*s.shape)).astype(np.float32), shapes)
    return params, x, t, c


def test_unet_forward_on_gpu_matches_cpu():
    model = ConditionalUnet1D(**UNET)
    params, x, t, c = _unet_inputs(model)

    def apply(p, x, t, c):
        return model.apply({"params": p}, x, t, c)

    with jax.default_matmul_precision("highest"):  # fp32 on both, no TF32 on the GPU
        cpu = _on(jax.devices("cpu")[0], apply, params, x, t, c)
        gpu = _on(GPU, apply, params, x, t, c)
    scale = float(np.abs(cpu).max())
    np.testing.assert_allclose(gpu, cpu, rtol=1e-4, atol=1e-5 * scale)
    # bf16 compute (the GPU configs' dtype) stays within the bound the CPU bf16 test uses
    bf16 = ConditionalUnet1D(**UNET, dtype=jnp.bfloat16)
    out16 = _on(GPU, lambda p, x, t, c: bf16.apply({"params": p}, x, t, c), params, x, t, c)
    assert out16.dtype == np.float32
    assert float(np.abs(out16 - cpu).max()) < 0.1 * scale + 0.05


def test_mjx_twin_on_gpu_matches_cpu():
    env = mp.make_env(max_steps=12)
    init = mp.initial_states(np.arange(100000, 100008)).astype(np.float32)
    t = np.arange(12)[:, None]
    i = np.arange(8)[None]
    acts = np.stack([256 + 90 * np.cos(t / 4 + i), 256 + 90 * np.sin(t / 4 + i)], -1).astype(np.float32)

    def run(init, acts):
        return mp.open_loop(env, init, acts)

    # fp32 matmuls on both: at the default precision XLA runs them in TF32 on the GPU, and the pushed
    # block drifts 0.18 px from the CPU's in 12 steps (H100; benchmarks/mjx_gpu_vs_cpu.py)
    with jax.default_matmul_precision("highest"):
        cpu_obs, cpu_rew = _on(jax.devices("cpu")[0], run, init, acts)
        gpu_obs, gpu_rew = _on(GPU, run, init, acts)
    assert not np.isnan(gpu_obs).any()
    # the agent's PD law is kinematic: the same to float precision; the block, pushed, to a hundredth of a px
    np.testing.assert_allclose(gpu_obs[..., 18:], cpu_obs[..., 18:], atol=1e-3)
    np.testing.assert_allclose(gpu_obs, cpu_obs, atol=1e-2)
    np.testing.assert_allclose(gpu_rew, cpu_rew, atol=1e-3)
