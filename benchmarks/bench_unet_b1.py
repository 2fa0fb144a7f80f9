"""Batch-1, 100-step DDPM sampling of DP's U-Net (bf16, FiLM precomputed) across layouts, in one process.

Each variant is ``CONV:RESAMPLE@UNROLL``: the stride-1 conv impl (unet.Conv1d: matmul | shift | xla), the
stride-2 resampling impl (unet.Downsample1d / Upsample1d: xla | matmul) and the scan unroll of the
denoising loop. All variants share one param tree (the layouts only change how the same sums are
computed), sample from the same key and condition, and the JSON records each one's largest difference
from the first variant's sample, so a faster layout is seen to compute the same chunk. XLA flags apply to
the whole process: compare flag sets by running the script once per set on the same machine.

Usage (GPU; with --quick a tiny fp32 U-Net runs on CPU, to check the script):
  XLA_FLAGS="$CB" python benchmarks/bench_unet_b1.py \\
      --variants matmul:xla@25,matmul:matmul@25 --out bench_unet_b1.json   # @100 compiles for minutes
"""

import argparse
import json
import statistics

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
from bench_denoisers import (
    ACTION_DIM,
    COND_DIM,
    H100_BANDWIDTH,
    HORIZON,
    NUM_STEPS,
    _random_params,
    _timed,
    film_ddpm_sampler,
    run_header,
)

from s2l_jax.diffusion import make_schedule
from s2l_jax.models import make_denoiser
from s2l_jax.models.unet import CONV_IMPLS, RESAMPLE_IMPLS


def parse_variant(text: str) -> tuple[str, str, int]:
    """ "matmul:xla@25" -> ("matmul", "xla", 25), with the impls checked."""
    try:
        layout, unroll = text.split("@")
        conv, resample = layout.split(":")
        n = int(unroll)
    except ValueError:
        raise ValueError(f"variant {text!r} is not CONV:RESAMPLE@UNROLL (e.g. matmul:xla@25)") from None
    if conv not in CONV_IMPLS or resample not in RESAMPLE_IMPLS or not 1 <= n <= NUM_STEPS:
        raise ValueError(
            f"variant {text!r}: conv in {CONV_IMPLS}, resample in {RESAMPLE_IMPLS}, 1 <= unroll <= {NUM_STEPS}"
        )
    return conv, resample, n


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--variants", default="matmul:xla@25,matmul:matmul@25")
    parser.add_argument("--iters", type=int, default=10, help="timed samples per variant")
    parser.add_argument("--quick", action="store_true", help="tiny fp32 U-Net (CPU check)")
    parser.add_argument("--out", default="bench_unet_b1.json")
    args = parser.parse_args()
    variants = [parse_variant(v) for v in args.variants.split(",")]

    unet = {"down_dims": (16, 32, 64), "diffusion_step_embed_dim": 16} if args.quick else {}
    dtype = jnp.float32 if args.quick else jnp.bfloat16
    schedule = make_schedule(NUM_STEPS)
    rng = np.random.default_rng(0)
    cond = jnp.asarray(rng.standard_normal((1, COND_DIM)), jnp.float32)
    key = jax.random.key(2)
    shape = (1, HORIZON, ACTION_DIM)
    base = make_denoiser(ml_collections.ConfigDict({"kind": "unet", "dtype": dtype.__name__, **unet}))
    params = _random_params(base, jnp.zeros(shape), jnp.zeros((1,), jnp.int32), cond)
    infer = jax.tree.map(lambda p: p.astype(dtype), params)
    param_bytes = sum(p.size * p.dtype.itemsize for p in jax.tree.leaves(infer))
    floor_ms = param_bytes * NUM_STEPS / H100_BANDWIDTH * 1e3
    report: dict = {
        **run_header(args.quick),
        "dtype": dtype.__name__,
        "inference_param_bytes": param_bytes,
        "h100_bandwidth_floor_ms": floor_ms,
        "results": [],
    }
    reference = None
    for conv, resample, unroll in variants:
        model = make_denoiser(
            ml_collections.ConfigDict(
                {
                    "kind": "unet",
                    "dtype": dtype.__name__,
                    "conv_impl": conv,
                    "resample_impl": resample,
                    **unet,
                }
            )
        )
        fn = jax.jit(film_ddpm_sampler(model, shape, schedule, unroll))
        first_s, times = _timed(lambda fn=fn: fn(infer, cond, key), 2, args.iters)
        out = np.asarray(fn(infer, cond, key), np.float32)
        reference = out if reference is None else reference
        ms = statistics.median(times)
        row = {
            "variant": f"{conv}:{resample}@{unroll}",
            "conv_impl": conv,
            "resample_impl": resample,
            "unroll": unroll,
            "ms": ms,
            "ms_all": [round(ms_i, 3) for ms_i in times],
            "first_call_s": round(first_s, 2),
            "floor_ratio": ms / floor_ms,
            "max_abs_diff_from_first": float(np.max(np.abs(out - reference))),
        }
        report["results"].append(row)
        with open(args.out, "w") as f:
            json.dump(report, f, indent=2)
        print(
            f"{row['variant']:>20}: {ms:7.2f} ms ({row['floor_ratio']:.1f}x floor {floor_ms:.2f} ms; first call "
            f"{first_s:.1f} s; max |diff| {row['max_abs_diff_from_first']:.2e})",
            flush=True,
        )
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
