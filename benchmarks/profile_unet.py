"""Where the DP-size U-Net's train step and batch-1 sampling spend their time, and what shortens them.

Times the parts of one bf16 train step at batch 256 (loss forward; forward + backward; the AdamW update)
and whole-step variants (per-leaf AdamW vs AdamW on one flattened vector; one step per call vs several
fused in a `lax.scan`), then records a profiler trace of a few train steps and batch-1 100-step samples
and sums the device time per kernel. "busy" is the summed kernel time over the traced span: near 1 the
kernels themselves are slow, well below 1 the GPU waits on launches.

Usage (GPU; on CPU it runs, slowly, with --quick):
  python benchmarks/profile_unet.py --out profile_unet.json
  XLA_FLAGS=--xla_gpu_enable_triton_gemm=false python benchmarks/profile_unet.py --only step,sample \\
      --out profile_unet_notriton.json
  python benchmarks/profile_unet.py --only sample --unroll 25 --out profile_unet_b1.json   # batch-1 sample
"""

import argparse
import collections
import functools
import glob
import json
import os
import statistics
import tempfile

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
import optax
from bench_denoisers import (
    ACTION_DIM,
    COND_DIM,
    HORIZON,
    NUM_STEPS,
    TRAIN_BATCH,
    _random_params,
    _timed,
    dp_adamw,
    film_ddpm_sampler,
    run_header,
)

from s2l_jax.diffusion import diffusion_loss, make_schedule
from s2l_jax.models import make_denoiser

PARTS = ("fwd", "grad", "opt", "opt_flat", "step", "step_flat", "scan", "scan_flat", "sample", "trace")


def _adamw(flat: bool) -> optax.GradientTransformation:
    tx = dp_adamw()
    return optax.flatten(tx) if flat else tx


def _kernel_kind(name: str) -> str:
    """A kernel's kind from its name: XLA's fusion kinds (gemm, reduce, concatenate, convert, other loop
    fusions), cuBLAS/cuDNN matmuls and convs, copies and memsets."""
    low = name.lower()
    if low.startswith("memcpy") or low.startswith("memset"):
        return "copy"
    if (
        "gemm" in low
        or low.startswith(("nvjet", "cutlass", "sm80_", "sm90_", "void cutlass"))
        or "xmma" in low
    ):
        return "matmul"
    for kind in ("reduce", "concatenate", "convert", "transpose", "scatter", "gather"):
        if kind in low:
            return kind
    return "elementwise" if "fusion" in low else "other"


def _device_time_by_kernel(trace_dir: str, top: int) -> dict:
    """Per trace line of the GPU planes: event count, summed duration, span and the top kernels."""
    from jax.profiler import ProfileData

    paths = sorted(glob.glob(os.path.join(trace_dir, "**", "*.xplane.pb"), recursive=True))
    if not paths:
        return {"error": f"no .xplane.pb under {trace_dir}"}
    data = ProfileData.from_file(paths[-1])
    out = {}
    for plane in data.planes:
        if not plane.name.startswith("/device:"):
            continue
        for line in plane.lines:
            events = list(line.events)
            if not events:
                continue
            by_name = collections.defaultdict(lambda: [0, 0.0])
            for e in events:
                by_name[e.name][0] += 1
                by_name[e.name][1] += e.duration_ns
            total = sum(v[1] for v in by_name.values())
            span = max(e.end_ns for e in events) - min(e.start_ns for e in events)
            ranked = sorted(by_name.items(), key=lambda kv: -kv[1][1])[:top]
            kinds = collections.defaultdict(lambda: [0, 0.0])
            for name, (count, ns) in by_name.items():
                kinds[_kernel_kind(name)][0] += count
                kinds[_kernel_kind(name)][1] += ns
            out[f"{plane.name} | {line.name}"] = {
                "events": len(events),
                "sum_ms": total / 1e6,
                "span_ms": span / 1e6,
                "busy": total / span if span else None,
                "kinds": {
                    k: {"count": c, "ms": d / 1e6}
                    for k, (c, d) in sorted(kinds.items(), key=lambda kv: -kv[1][1])
                },
                "top": [{"name": n[:160], "count": c, "ms": d / 1e6} for n, (c, d) in ranked],
            }
    if not out:
        out["error"] = f"no device plane; planes: {[p.name for p in data.planes]}"
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="profile_unet.json")
    parser.add_argument("--only", default=",".join(PARTS), help=f"comma-separated subset of {PARTS}")
    parser.add_argument("--iters", type=int, default=20)
    parser.add_argument("--scan", type=int, default=4, help="train steps fused per call in the scan variants")
    parser.add_argument("--top", type=int, default=25, help="kernels listed per trace line")
    parser.add_argument("--quick", action="store_true", help="tiny U-Net and 3 iterations (CPU check)")
    parser.add_argument("--conv-impl", default="matmul", help="unet.Conv1d impl: matmul | shift | xla")
    parser.add_argument(
        "--resample-impl", default="xla", help="unet.Downsample1d/Upsample1d impl: xla | matmul"
    )
    parser.add_argument("--unroll", type=int, default=1, help="denoising steps per loop iteration (sample)")
    args = parser.parse_args()
    parts = args.only.split(",")
    unknown = sorted(set(parts) - set(PARTS))
    if unknown:
        parser.error(f"unknown parts {unknown}; valid: {PARTS}")

    # --quick: a tiny fp32 U-Net at batch 8 (XLA:CPU emulates bf16 slowly); only checks the script runs
    unet = {"down_dims": (16, 32, 64), "diffusion_step_embed_dim": 16} if args.quick else {}
    iters, batch = (3, 8) if args.quick else (args.iters, TRAIN_BATCH)
    dtype = "float32" if args.quick else "bfloat16"
    model = make_denoiser(
        ml_collections.ConfigDict(
            {
                "kind": "unet",
                "dtype": dtype,
                "conv_impl": args.conv_impl,
                "resample_impl": args.resample_impl,
                **unet,
            }
        )
    )
    schedule = make_schedule(NUM_STEPS)
    rng = np.random.default_rng(0)
    x0 = jnp.asarray(rng.uniform(-1, 1, (batch, HORIZON, ACTION_DIM)), jnp.float32)
    cond = jnp.asarray(rng.standard_normal((batch, COND_DIM)), jnp.float32)
    params = _random_params(model, x0, jnp.zeros((batch,), jnp.int32), cond)
    report: dict = {
        **run_header(args.quick),
        "train_batch": batch,
        "dtype": dtype,
        "conv_impl": args.conv_impl,
        "resample_impl": args.resample_impl,
        "sample_unroll": args.unroll,
        "ms": {},
    }

    def write():
        with open(args.out, "w") as f:
            json.dump(report, f, indent=2)

    def loss_fn(p, key):
        return diffusion_loss(model.apply, {"params": p}, x0, cond, key, schedule)[0]

    def record(name, fn, per_call=1):
        first_s, times = _timed(fn, 3, iters)
        ms = statistics.median(times) / per_call
        report["ms"][name] = {"median": ms, "first_call_s": round(first_s, 2)}
        print(f"{name:>10}: {ms:8.3f} ms  (first call {first_s:.1f} s)", flush=True)
        write()

    key = jax.random.key(1)
    if "fwd" in parts:
        fwd = jax.jit(loss_fn)
        record("fwd", lambda: fwd(params, key))
    if "grad" in parts:
        grad = jax.jit(jax.value_and_grad(loss_fn))
        record("grad", lambda: grad(params, key)[1])
    grads = jax.tree.map(lambda p: 1e-3 * p, params)
    for flat in (False, True):
        name = "opt_flat" if flat else "opt"
        if name not in parts:
            continue
        tx = _adamw(flat)

        @functools.partial(jax.jit, donate_argnums=(0, 1))
        def opt_step(p, s, g, tx=tx):
            updates, s = tx.update(g, s, p)
            return optax.apply_updates(p, updates), s

        st = {"p": jax.tree.map(jnp.copy, params), "s": tx.init(params)}

        def run_opt(st=st, opt_step=opt_step):
            st["p"], st["s"] = opt_step(st["p"], st["s"], grads)
            return jax.tree.leaves(st["p"])[0]

        record(name, run_opt)

    def make_step(tx, n_fused):
        def one(carry, key):
            p, s = carry
            loss, g = jax.value_and_grad(loss_fn)(p, key)
            updates, s = tx.update(g, s, p)
            return (optax.apply_updates(p, updates), s), loss

        @functools.partial(jax.jit, donate_argnums=(0, 1))
        def step(p, s, key):
            if n_fused == 1:
                (p, s), loss = one((p, s), key)
            else:
                (p, s), losses = jax.lax.scan(one, (p, s), jax.random.split(key, n_fused))
                loss = losses[-1]
            return p, s, loss

        return step

    state = {}
    for name, flat, n_fused in (
        ("step", False, 1),
        ("step_flat", True, 1),
        ("scan", False, args.scan),
        ("scan_flat", True, args.scan),
    ):
        if name not in parts and not (name == "step" and "trace" in parts):
            continue
        tx = _adamw(flat)
        step = make_step(tx, n_fused)
        st = {"p": jax.tree.map(jnp.copy, params), "s": tx.init(params), "k": jax.random.key(2)}

        def run_step(st=st, step=step):
            st["k"], k = jax.random.split(st["k"])
            st["p"], st["s"], loss = step(st["p"], st["s"], k)
            return loss

        if name in parts:
            record(name if n_fused == 1 else f"{name}{n_fused}", run_step, per_call=n_fused)
        if name == "step":
            state["run_step"] = run_step

    infer = jax.tree.map(lambda p: p.astype(jnp.bfloat16), params)

    sample_fn = jax.jit(film_ddpm_sampler(model, (1, HORIZON, ACTION_DIM), schedule, args.unroll))
    c1 = cond[:1]
    if "sample" in parts or "trace" in parts:
        record("sample_b1", lambda: sample_fn(infer, c1, key))
    if "trace" in parts:
        run_step = state["run_step"]
        trace_dir = tempfile.mkdtemp(prefix="unet_trace_")
        for what, fn, n in (("train_step", run_step, 5), ("sample_b1", lambda: sample_fn(infer, c1, key), 3)):
            d = os.path.join(trace_dir, what)
            jax.block_until_ready(fn())
            try:
                with jax.profiler.trace(d):
                    for _ in range(n):
                        jax.block_until_ready(fn())
                lines = _device_time_by_kernel(d, args.top)
            except Exception as e:  # e.g. no CUPTI in this install: keep the timings, say why
                lines = {"error": f"{type(e).__name__}: {e}"}
            report.setdefault("trace", {})[what] = {"calls": n, "lines": lines}
            write()
            for line, s in lines.items():
                if isinstance(s, dict) and "top" in s:
                    print(
                        f"{what} {line}: {s['events']} events, {s['sum_ms']:.2f} ms summed over "
                        f"{s['span_ms']:.2f} ms (busy {s['busy'] or 0:.2f})",
                        flush=True,
                    )
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
