"""Train steps of K context-student U-Nets as one vmapped state vs K separate single-model steps, one process.

The student is Push-T's (2 obs frames of 20 dims, c=8 actions of context, horizon 4, batch 256) on DP's
U-Net in bf16 with matmul resampling (`experiments/configs/common.py` `unet`). Each of the K models has
its own data (random windows: values do not change timings), key and context-noise σ (through
`train.multi.with_context_noise`); the separate baseline calls one compiled single-model step K times per
round, as K runs sharing a device would. The JSON records the device, each K's ms per call of
`--steps-per-call` updates for both ways, and the speed-up.

`--trace` also records a profiler trace of a few vmapped calls per K and sums the device time per kernel
(`profile_unet._device_time_by_kernel`): "busy" near 1 means the kernels themselves take the time, well
below 1 that the device waits on launches, which is what more models per step can fill.

Usage (GPU; --tiny runs a small fp32 U-Net for a few iterations, to check the script on a CPU):
  python benchmarks/bench_multi_model.py --out bench_multi_model.json
  python benchmarks/bench_multi_model.py --ks 1,4 --trace --out bench_multi_model_trace.json
  python benchmarks/bench_multi_model.py --tiny --out /tmp/bench_multi_model_tiny.json
"""

import argparse
import json
import statistics
import tempfile

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
from bench_denoisers import _timed, run_header
from profile_unet import _device_time_by_kernel

from experiments.configs.common import unet
from s2l_jax.data.normalizer import identity
from s2l_jax.policies.diffusion_policy import DiffusionPolicy, make_policy
from s2l_jax.train.multi import make_multi_train_steps, stack_states, with_context_noise
from s2l_jax.train.state import TrainState, init_train_state, make_optimizer, make_train_steps

OBS_DIM, ACTION_DIM, N_OBS_STEPS, CONTEXT, HORIZON = 20, 2, 2, 8, 4


def student_config(tiny: bool, batch_size: int, steps_per_call: int) -> ml_collections.ConfigDict:
    model = (
        unet((8, 16, 32), 16, "float32", "matmul") if tiny else unet(dtype="bfloat16", resample_impl="matmul")
    )
    return ml_collections.ConfigDict(
        {
            "policy": {"n_obs_steps": N_OBS_STEPS, "horizon": HORIZON, "n_action_steps": 1, "action_offset": 0,
                       "context": CONTEXT, "context_noise": 0.2},
            "diffusion": {"num_train_steps": 100},
            "model": model,
            "train": {"lr": 1e-4, "betas": (0.95, 0.999), "weight_decay": 1e-6, "warmup_steps": 500,
                      "batch_size": batch_size, "steps_per_call": steps_per_call},
        }
    )  # fmt: skip


def random_windows(rng: np.random.Generator, num: int) -> dict[str, jax.Array]:
    """`num` normalized student windows of random values."""
    return {
        "obs": jnp.asarray(rng.standard_normal((num, N_OBS_STEPS, OBS_DIM), np.float32)),
        "action": jnp.asarray(rng.standard_normal((num, HORIZON, ACTION_DIM), np.float32)),
        "context": jnp.asarray(rng.standard_normal((num, CONTEXT, ACTION_DIM), np.float32)),
        "context_mask": jnp.asarray(rng.random((num, CONTEXT)) < 0.9),
    }


def random_state(policy: DiffusionPolicy, tx, rng: np.random.Generator) -> TrainState:
    """A train state of NumPy-drawn params: the init's threefry compiles slowly and values do not matter."""
    shapes = jax.eval_shape(policy.init_params, jax.random.key(0))
    params = jax.tree.map(lambda s: jnp.asarray(0.02 * rng.standard_normal(s.shape), s.dtype), shapes)
    return init_train_state(params, tx)


def trace_calls(call, n: int, top: int) -> dict:
    """The device time per kernel of `n` calls of `call` (compiled already), from a profiler trace."""
    with tempfile.TemporaryDirectory() as folder:
        with jax.profiler.trace(folder):
            for _ in range(n):
                jax.block_until_ready(call())
        return {"calls": n, "lines": _device_time_by_kernel(folder, top)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ks", default="", help="model counts K to time (default 1,2,4,8; 1,2 with --tiny)")
    parser.add_argument("--batch-size", type=int, default=0, help="0: 256 (32 with --tiny)")
    parser.add_argument("--steps-per-call", type=int, default=0, help="0: 100 (2 with --tiny)")
    parser.add_argument(
        "--windows", type=int, default=0, help="training windows per model (0: 20000; 512 tiny)"
    )
    parser.add_argument("--iters", type=int, default=0, help="timed calls per way (0: 10; 2 with --tiny)")
    parser.add_argument("--tiny", action="store_true", help="small fp32 U-Net, few iterations (CPU check)")
    parser.add_argument(
        "--trace", action="store_true", help="device time per kernel of each K's vmapped call"
    )
    parser.add_argument("--top", type=int, default=10, help="kernels listed per trace line (--trace)")
    parser.add_argument("--out", default="bench_multi_model.json")
    args = parser.parse_args()
    ks = [int(k) for k in (args.ks or ("1,2" if args.tiny else "1,2,4,8")).split(",")]
    batch = args.batch_size or (32 if args.tiny else 256)
    steps = args.steps_per_call or (2 if args.tiny else 100)
    windows = args.windows or (512 if args.tiny else 20_000)
    iters = args.iters or (2 if args.tiny else 10)

    config = student_config(args.tiny, batch, steps)
    policy = make_policy(config, identity(OBS_DIM), identity(ACTION_DIM))
    tx = make_optimizer(config.train, 10 * steps)
    rng = np.random.default_rng(0)
    data = [random_windows(rng, windows) for _ in range(max(ks))]
    states = [random_state(policy, tx, rng) for _ in range(max(ks))]
    keys = jax.random.split(jax.random.key(0), max(ks))
    num_params = sum(int(np.prod(x.shape)) for x in jax.tree.leaves(states[0].params))
    report: dict = {
        **run_header(args.tiny),
        "device": str(jax.devices()[0]),
        "model": config.model.to_dict(),
        "num_params": num_params,
        "batch_size": batch,
        "steps_per_call": steps,
        "windows_per_model": windows,
        "iters": iters,
        "results": [],
    }

    single = make_train_steps(policy.loss, tx, data[0], batch, steps)

    def separate(k: int):
        return [single(states[i], keys[i]) for i in range(k)]

    for k in ks:
        data_K = jax.tree.map(lambda *x: jnp.stack(x), *data[:k])
        sigma_K = jnp.linspace(0.1, 0.3, k, dtype=jnp.float32)
        multi = make_multi_train_steps(
            with_context_noise(policy),
            tx,
            data_K,
            batch,
            steps,
            per_model={"context_noise": sigma_K},
        )
        state_K = stack_states(states[:k])
        multi_first_s, multi_ms = _timed(lambda f=multi, s=state_K, k=k: f(s, keys[:k]), 2, iters)
        sep_first_s, sep_ms = _timed(lambda k=k: separate(k), 2, iters)
        loss_K = np.asarray(multi(state_K, keys[:k])[1]["loss"], np.float32)
        m, s = statistics.median(multi_ms), statistics.median(sep_ms)
        row = {
            "K": k,
            "multi_ms_per_call": m,
            "separate_ms_per_call": s,
            "speedup": s / m,
            "multi_model_steps_per_s": k * steps / m * 1e3,
            "separate_model_steps_per_s": k * steps / s * 1e3,
            "multi_first_call_s": round(multi_first_s, 2),
            "separate_first_call_s": round(sep_first_s, 2),
            "multi_ms_all": [round(t, 3) for t in multi_ms],
            "separate_ms_all": [round(t, 3) for t in sep_ms],
            "losses_finite": bool(np.isfinite(loss_K).all()),
        }
        if args.trace:
            row["trace"] = trace_calls(lambda f=multi, s=state_K, k=k: f(s, keys[:k]), 3, args.top)
        report["results"].append(row)
        with open(args.out, "w") as f:
            json.dump(report, f, indent=2)

    print(f"{report['device_kind']}: {num_params / 1e6:.1f}M params, batch {batch}, {steps} steps per call")
    print(f"{'K':>3} {'vmapped ms':>11} {'separate ms':>12} {'speed-up':>9} {'model-steps/s (vmap/sep)':>26}")
    for r in report["results"]:
        rates = f"{r['multi_model_steps_per_s']:.0f} / {r['separate_model_steps_per_s']:.0f}"
        print(
            f"{r['K']:>3} {r['multi_ms_per_call']:>11.1f} {r['separate_ms_per_call']:>12.1f} "
            f"{r['speedup']:>8.2f}x {rates:>26}"
        )
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
