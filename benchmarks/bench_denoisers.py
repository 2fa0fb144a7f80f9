"""Times a jitted train step and 100-step DDPM sampling for the DP U-Net (fp32/bf16) and the residual MLP.

Usage:
  python benchmarks/bench_denoisers.py --device-note "H100 80GB" --out results.json
  python benchmarks/bench_denoisers.py --quick --out /tmp/bench_cpu.json   # CPU: a few minutes
"""

import argparse
import functools
import json
import os
import statistics
import time
from collections.abc import Callable

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
import optax

from s2l_jax.diffusion import ddpm_sample, diffusion_loss, make_schedule
from s2l_jax.models import make_denoiser
from s2l_jax.models.unet import film_at, film_tables

HORIZON, ACTION_DIM, COND_DIM, TRAIN_BATCH = 16, 2, 40, 256
H100_BANDWIDTH = 3.35e12  # bytes/s, H100 SXM HBM3
NUM_STEPS = 100

VARIANTS = {
    "unet_fp32": {"kind": "unet", "dtype": "float32"},
    "unet_bf16": {"kind": "unet", "dtype": "bfloat16"},
    # lax.conv instead of the shifted-matmul convs; far too slow to include on CPU (see unet.Conv1d).
    "unet_fp32_xla": {"kind": "unet", "dtype": "float32", "conv_impl": "xla"},
    "unet_bf16_xla": {"kind": "unet", "dtype": "bfloat16", "conv_impl": "xla"},
    "mlp_fp32": {"kind": "mlp", "dtype": "float32"},
    # sampling with every block's FiLM precomputed once per sample (models.unet.film_tables)
    "unet_bf16_film": {"kind": "unet", "dtype": "bfloat16", "film": True},
    "unet_fp32_film": {"kind": "unet", "dtype": "float32", "film": True},
    # one matmul per conv and a fused shift-add instead of k shifted input copies (unet.Conv1d)
    "unet_bf16_film_shift": {"kind": "unet", "dtype": "bfloat16", "film": True, "conv_impl": "shift"},
    # the stride-2 down/up-sampling convs as matmuls too (unet.Downsample1d / Upsample1d)
    "unet_bf16_film_mm": {"kind": "unet", "dtype": "bfloat16", "film": True, "resample_impl": "matmul"},
    # the CPU configs' U-Net (pusht_teacher.py:cpu, 1/8 of DP's widths), with either resampling
    "unet_cpu": {
        "kind": "unet",
        "dtype": "float32",
        "down_dims": (32, 64, 128),
        "diffusion_step_embed_dim": 128,
    },
    "unet_cpu_mm": {
        "kind": "unet",
        "dtype": "float32",
        "down_dims": (32, 64, 128),
        "diffusion_step_embed_dim": 128,
        "resample_impl": "matmul",
    },
}
CPU_VARIANTS = ("unet_fp32", "unet_bf16", "mlp_fp32")


def dp_adamw() -> optax.GradientTransformation:
    """DP's optimizer: AdamW lr 1e-4, betas (0.95, 0.999), wd 1e-6 (constant lr: timing only)."""
    return optax.adamw(1e-4, b1=0.95, b2=0.999, weight_decay=1e-6)


def _timed(fn: Callable[[], jax.Array], warmup: int, iters: int) -> tuple[float, list[float]]:
    """Seconds of the first call (compile + run) and per-iteration ms after warm-up."""
    t0 = time.perf_counter()
    jax.block_until_ready(fn())
    first_s = time.perf_counter() - t0
    for _ in range(warmup - 1):
        jax.block_until_ready(fn())
    times = []
    for _ in range(iters):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        times.append((time.perf_counter() - t0) * 1e3)
    return first_s, times


def _random_params(model, x, t, c, seed: int = 0):
    """Params of the right shapes from NumPy: model.init's per-leaf threefry compiles slowly, and the
    values do not affect timings."""
    shapes = jax.eval_shape(lambda: model.init(jax.random.key(0), x, t, c))["params"]
    rng = np.random.default_rng(seed)
    return jax.tree.map(lambda s: jnp.asarray(0.02 * rng.standard_normal(s.shape, np.float32)), shapes)


def run_header(quick: bool) -> dict:
    """The device, jax version, XLA flags and --quick of a benchmark run, first keys of its JSON."""
    return {
        "device_kind": jax.devices()[0].device_kind,
        "jax_version": jax.__version__,
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "quick": quick,
    }


def film_ddpm_sampler(model, shape: tuple[int, ...], schedule, unroll: int = 1) -> Callable:
    """(params, cond, key) -> a 100-step DDPM sample of `shape`, every block's FiLM precomputed once per
    sample (models.unet.film_tables); unjitted."""

    def sample(p, c, key):
        tables = film_tables(p, c, NUM_STEPS)
        denoise = lambda x, t, cc: model.apply({"params": p}, x, t, cc, film=film_at(tables, t))
        return ddpm_sample(denoise, c, key, shape, schedule, unroll=unroll)

    return sample


def bench_variant(
    name: str,
    spec: dict,
    batches: list[int],
    warmup: int,
    iters: int,
    sample_iters: int,
    unrolls: tuple[int, ...] = (1,),
) -> dict:
    film = spec.get("film", False)
    model = make_denoiser(ml_collections.ConfigDict({k: v for k, v in spec.items() if k != "film"}))
    schedule = make_schedule(NUM_STEPS)
    rng = np.random.default_rng(0)
    x0 = jnp.asarray(rng.uniform(-1, 1, (TRAIN_BATCH, HORIZON, ACTION_DIM)), jnp.float32)
    cond = jnp.asarray(rng.standard_normal((TRAIN_BATCH, COND_DIM)), jnp.float32)
    params = _random_params(model, x0, jnp.zeros((TRAIN_BATCH,), jnp.int32), cond)
    n_params = sum(int(np.prod(p.shape)) for p in jax.tree.leaves(params))
    result: dict = {"variant": name, **spec, "params": n_params}

    tx = dp_adamw()

    # Donating params and optimizer state lets XLA update them in place, as a real training loop would.
    @functools.partial(jax.jit, donate_argnums=(0, 1))
    def train_step(params, opt_state, key):
        def loss_fn(p):
            return diffusion_loss(model.apply, {"params": p}, x0, cond, key, schedule)

        (loss, _), grads = jax.value_and_grad(loss_fn, has_aux=True)(params)
        updates, opt_state = tx.update(grads, opt_state, params)
        return optax.apply_updates(params, updates), opt_state, loss

    state = {"params": params, "opt": tx.init(params), "key": jax.random.key(1)}

    def run_train():
        state["key"], key = jax.random.split(state["key"])
        state["params"], state["opt"], loss = train_step(state["params"], state["opt"], key)
        return loss

    first_s, times = _timed(run_train, warmup, iters)
    result["train_compile_s"] = round(first_s, 3)
    result["train_step_ms"] = statistics.median(times)
    result["train_step_ms_all"] = [round(t, 3) for t in times]
    print(f"  {name}: train step {result['train_step_ms']:.2f} ms (first call {first_s:.1f} s)", flush=True)

    # Inference reads the weights once per denoising step; casting them to the compute dtype once,
    # outside the scan, halves those reads for bf16.
    compute_dtype = jnp.bfloat16 if spec["dtype"] == "bfloat16" else jnp.float32
    infer_params = jax.tree.map(lambda p: p.astype(compute_dtype), state["params"])  # params were donated
    param_bytes = sum(p.size * p.dtype.itemsize for p in jax.tree.leaves(infer_params))
    result["sample_ms"], result["sample_compile_s"] = {}, {}
    result["sample_ms_by_unroll"] = {}
    for unroll in unrolls:
        for batch in batches if unroll == 1 else batches[:1]:  # unrolling matters where launches dominate
            shape = (batch, HORIZON, ACTION_DIM)

            def plain_sample(p, c, key, shape=shape, unroll=unroll):
                denoise = lambda x, t, cc: model.apply({"params": p}, x, t, cc)
                return ddpm_sample(denoise, c, key, shape, schedule, unroll=unroll)

            sample = film_ddpm_sampler(model, shape, schedule, unroll) if film else plain_sample
            sample_fn = jax.jit(sample)
            c = jnp.asarray(rng.standard_normal((batch, COND_DIM)), jnp.float32)
            key = jax.random.key(2)
            first_s, times = _timed(functools.partial(sample_fn, infer_params, c, key), 1, sample_iters)
            ms = statistics.median(times)
            result["sample_ms_by_unroll"].setdefault(str(unroll), {})[str(batch)] = ms
            if unroll == 1:
                result["sample_ms"][str(batch)] = ms
                result["sample_compile_s"][str(batch)] = round(first_s, 3)
            print(
                f"  {name}: sample b={batch} unroll={unroll}: {ms:.1f} ms (first {first_s:.1f} s)", flush=True
            )

    floor_ms = param_bytes * NUM_STEPS / H100_BANDWIDTH * 1e3
    result["inference_param_bytes"] = param_bytes
    result["h100_bandwidth_floor_ms_b1"] = floor_ms
    if "1" in result["sample_ms"]:
        result["floor_ratio_b1"] = result["sample_ms"]["1"] / floor_ms
    return result


def _write_report(path: str, device, args, iters: dict, results: list[dict]) -> None:
    report = {
        **run_header(args.quick),
        "platform": device.platform,
        "device_note": args.device_note,
        "iters": iters,
        "config": {
            "horizon": HORIZON,
            "action_dim": ACTION_DIM,
            "cond_dim": COND_DIM,
            "train_batch": TRAIN_BATCH,
        },
        "results": results,
    }
    with open(path, "w") as f:
        json.dump(report, f, indent=2)


def _print_table(results: list[dict]) -> None:
    header = (
        f"{'variant':<14} {'params':>11} {'train ms':>9} {'b=1 ms':>9} {'b=16 ms':>9} {'b=1600 ms':>10} "
        f"{'floor ms':>9} {'b1/floor':>9}"
    )
    print(header)
    print("-" * len(header))
    for r in results:
        cells = [f"{r['sample_ms'][b]:.1f}" if b in r["sample_ms"] else "-" for b in ("1", "16", "1600")]
        ratio = r.get("floor_ratio_b1", float("nan"))
        print(
            f"{r['variant']:<14} {r['params']:>11,} {r['train_step_ms']:>9.1f} {cells[0]:>9} {cells[1]:>9} "
            f"{cells[2]:>10} {r['h100_bandwidth_floor_ms_b1']:>9.2f} {ratio:>9.1f}"
        )
    print(
        "floor = inference param bytes × 100 steps / 3.35 TB/s (H100 HBM3); b1/floor = batch-1 latency / floor"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device-note", default="", help="free text stored with the results")
    parser.add_argument("--out", default="bench_denoisers.json")
    parser.add_argument("--quick", action="store_true", help="few iterations; on CPU skip U-Net batch 1600")
    parser.add_argument(
        "--variants", default="", help="comma-separated subset (default: all; on CPU no *_xla)"
    )
    parser.add_argument("--iters", type=int, default=0, help="timed train steps (default 20, quick 3)")
    parser.add_argument(
        "--unroll", default="1", help="comma-separated scan unroll factors tried at the smallest batch"
    )
    parser.add_argument("--sample-iters", type=int, default=0, help="timed samples (default 10, quick 2)")
    parser.add_argument(
        "--batches",
        default="",
        help="comma-separated sampling batch sizes (default 1,16,1600; CPU U-Net 1,16)",
    )
    args = parser.parse_args()

    device = jax.devices()[0]
    on_cpu = device.platform == "cpu"
    warmup, iters, sample_iters = (1, 3, 2) if args.quick else (3, 20, 10)
    iters, sample_iters = args.iters or iters, args.sample_iters or sample_iters
    names = args.variants.split(",") if args.variants else list(CPU_VARIANTS if on_cpu else VARIANTS)
    results = []
    for name in names:
        spec = VARIANTS[name]
        batches = [1, 16, 1600]
        if on_cpu and spec["kind"] == "unet":
            batches = [1, 16]  # a 65M-param U-Net at batch 1600 × 100 steps takes many minutes on CPU
        if args.batches:
            batches = [int(b) for b in args.batches.split(",")]
        print(f"{name} ...", flush=True)
        unrolls = tuple(int(u) for u in args.unroll.split(","))
        results.append(bench_variant(name, spec, batches, warmup, iters, sample_iters, unrolls))
        # Written after every variant so that a run cut short still leaves its numbers.
        _write_report(
            args.out, device, args, {"warmup": warmup, "train": iters, "sample": sample_iters}, results
        )

    print(f"\ndevice: {device.device_kind} ({device.platform}), jax {jax.__version__} {args.device_note}")
    _print_table(results)
    print(f"\nwrote {args.out}")


if __name__ == "__main__":
    main()
