"""Data-parallel scaling: teacher train step and batched N=16 sampling vs number of devices on the mesh.

    python benchmarks/bench_scaling.py --out results/scaling.json            # all devices: 1, 2, 4, 8
    python benchmarks/bench_scaling.py --quick --cpu-devices 4 --out /tmp/scaling_cpu.json

Weak scaling: each device keeps the same work (`--batch-per-device` 256 train windows, DP's batch, and
`--envs-per-device` 16 envs × 16 candidates), so the global batch grows with the device count; pass
`--global-batch` / `--global-envs` for strong scaling (fixed global work) instead. Speed-up is throughput
(windows/s, chunks/s) on n devices over throughput on 1; efficiency = speed-up / n (1.0 is ideal).
The train step is the teacher config's (`pusht_teacher.py:gpu`, DP's U-Net in bf16) with the batch split
over the mesh's `data` axis; sampling is the teacher's collection decision (`policies.decision.make_decide`
with N=16 candidates: 100 DDPM steps, kNN selection) with envs split the same way (`shard_decide`). `--quick` uses a tiny U-Net, small batches and 2 denoising steps, so it runs in
a few minutes on a 2-core CPU; its numbers only show that the script runs. `--cpu-devices` fakes that many CPU
devices (XLA's host platform device count) and must be given before JAX starts, so it is read first.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys


def _parse() -> argparse.Namespace:
    p = argparse.ArgumentParser()
    p.add_argument("--out", default="bench_scaling.json")
    p.add_argument("--quick", action="store_true")
    p.add_argument("--cpu-devices", type=int, default=0, help="fake this many CPU devices (0: real devices)")
    p.add_argument(
        "--devices", default="1,2,4,8", help="device counts to try; those above the total are skipped"
    )
    p.add_argument("--batch-per-device", type=int, default=256)
    p.add_argument("--global-batch", type=int, default=0, help="fixed global train batch (strong scaling)")
    p.add_argument("--envs-per-device", type=int, default=16)
    p.add_argument("--global-envs", type=int, default=0, help="fixed number of envs (strong scaling)")
    p.add_argument("--steps-per-call", type=int, default=10)
    p.add_argument("--iters", type=int, default=10)
    p.add_argument("--device-note", default="")
    return p.parse_args()


def _throughput_rows(rows: list[dict], work_key: str, ms_key: str, rate_key: str) -> list[dict]:
    """Adds `rate_key` (work items per second), speed-up over the 1-device row and efficiency."""
    for r in rows:
        r[rate_key] = r[work_key] / (r[ms_key] / 1e3)
    base = rows[0][rate_key] if rows and rows[0]["devices"] == 1 else None
    for r in rows:
        r["speedup"] = None if base is None else r[rate_key] / base
        r["efficiency"] = None if base is None else r["speedup"] / r["devices"]
    return rows


def main() -> None:
    args = _parse()
    if args.cpu_devices:
        os.environ["XLA_FLAGS"] = (
            os.environ.get("XLA_FLAGS", "") + f" --xla_force_host_platform_device_count={args.cpu_devices}"
        )
        os.environ["JAX_PLATFORMS"] = "cpu"
    here = os.path.dirname(os.path.abspath(__file__))
    sys.path[:0] = [here, os.path.dirname(here)]  # bench_denoisers, and this checkout's s2l_jax
    import jax
    import jax.numpy as jnp
    import numpy as np
    from bench_denoisers import _random_params, _timed  # same timing loop and random weights

    from experiments.configs import pusht_teacher
    from s2l_jax.data.normalizer import min_max
    from s2l_jax.parallel import data_sharding, make_mesh, place_for_training, replicate, shard_decide
    from s2l_jax.policies.decision import DecisionRule, Sampler, make_decide
    from s2l_jax.policies.diffusion_policy import make_policy
    from s2l_jax.train.state import init_train_state, make_optimizer, make_train_steps

    cfg = pusht_teacher.get_config("gpu")
    num_steps, per_dev_batch, per_dev_envs, k, iters = (
        cfg.diffusion.num_inference_steps,
        args.batch_per_device,
        args.envs_per_device,
        args.steps_per_call,
        args.iters,
    )
    if args.quick:
        cfg.model.down_dims, cfg.model.dtype = (16, 32, 64), "float32"
        num_steps, per_dev_batch, per_dev_envs, k, iters = 2, 4, 2, 2, 3
    policy = make_policy(
        cfg,
        min_max(np.stack([np.zeros(20), np.full(20, 512.0)])),
        min_max(np.stack([np.zeros(2), np.full(2, 512.0)])),
    )
    s = policy.spec
    x, t, c = (
        jnp.zeros((1, s.sample_horizon, s.action_dim)),
        jnp.zeros((1,), jnp.int32),
        jnp.zeros((1, s.cond_dim)),
    )
    params = _random_params(policy.model, x, t, c)
    tx = make_optimizer(cfg.train, cfg.train.num_steps)
    state0 = init_train_state(params, tx)
    rng = np.random.default_rng(0)
    counts = [n for n in map(int, args.devices.split(",")) if n <= jax.device_count()]

    train_rows, sample_rows = [], []
    key = jax.random.key(0)
    for n in counts:
        mesh = make_mesh(n)
        batch = args.global_batch or per_dev_batch * n
        num_rows = max(4 * batch, 1024)
        data_np = {
            "obs": rng.uniform(-1, 1, (num_rows, s.n_obs_steps, s.obs_dim)).astype(np.float32),
            "action": rng.uniform(-1, 1, (num_rows, s.horizon, s.action_dim)).astype(np.float32),
        }
        state, data = place_for_training(state0, data_np, mesh, batch)
        steps = make_train_steps(policy.loss, tx, data, batch, k, batch_sharding=data_sharding(mesh))
        first_s, times = _timed(lambda steps=steps, state=state: steps(state, key)[1]["loss"], 1, iters)
        train_rows.append(
            {
                "devices": n,
                "global_batch": batch,
                "compile_s": first_s,
                "ms_per_step": statistics.median(times) / k,
            }
        )
        print(
            f"train  {n} device(s): batch {batch:5d}  {train_rows[-1]['ms_per_step']:9.2f} ms/step",
            flush=True,
        )

        envs = args.global_envs or per_dev_envs * n
        obs = jnp.asarray(rng.uniform(0, 512, (envs, s.n_obs_steps, s.obs_dim)), jnp.float32)
        ctx = jnp.zeros((envs, 0, s.action_dim), jnp.float32)  # the teacher has no action context
        mask = jnp.zeros((envs, 0), bool)
        decide = make_decide(
            policy,
            replicate(state0.ema_params, mesh),
            DecisionRule(num_candidates=16, mode_coef=0.5, n_modes=3),
            Sampler("ddpm", num_steps),
        )
        sharded = shard_decide(decide, mesh, envs)
        first_s, times = _timed(
            lambda sharded=sharded, obs=obs, ctx=ctx, mask=mask: sharded(obs, ctx, mask, key)[0],
            1,
            max(3, iters // 2),
        )
        sample_rows.append(
            {
                "devices": n,
                "num_envs": envs,
                "chunks": envs * 16,
                "compile_s": first_s,
                "ms_per_call": statistics.median(times),
            }
        )
        print(
            f"sample {n} device(s): envs {envs:5d}  {sample_rows[-1]['ms_per_call']:9.2f} ms/call", flush=True
        )

    out = {
        "devices": [str(d) for d in jax.devices()],
        "device_kind": jax.devices()[0].device_kind,
        "platform": jax.devices()[0].platform,
        "fake_cpu_devices": args.cpu_devices,
        "jax_version": jax.__version__,
        "quick": args.quick,
        "note": args.device_note,
        "scaling": "strong" if (args.global_batch or args.global_envs) else "weak",
        "model": cfg.model.to_dict(),
        "steps_per_call": k,
        "sampling": {"num_candidates": 16, "n_modes": 3, "num_steps": num_steps, "method": "ddpm"},
        "train": _throughput_rows(train_rows, "global_batch", "ms_per_step", "windows_per_s"),
        "sample": _throughput_rows(sample_rows, "chunks", "ms_per_call", "chunks_per_s"),
    }
    with open(args.out, "w") as f:
        json.dump(out, f, indent=2, default=str)
    for name in ("train", "sample"):
        eff = ", ".join(
            f"{r['devices']}: {r['efficiency']:.2f}" for r in out[name] if r["efficiency"] is not None
        )
        print(f"{name} efficiency (speed-up / devices) — {eff}")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
