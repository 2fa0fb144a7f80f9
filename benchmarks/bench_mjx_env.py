"""Push-T env throughput, MJX twin vs pymunk, and the wall time of a full student evaluation on each.

    python benchmarks/bench_mjx_env.py --out results/bench_mjx_env.json             # GPU: B up to 4096
    python benchmarks/bench_mjx_env.py --quick --out /tmp/bench_mjx_env.json        # CPU: small B

Bare env: env steps per second of a jitted `lax.scan` over control steps for B envs (random targets
drawn inside the scan), compile time reported apart; pymunk: `make_batched_env` stepped on one core,
and one such batch per worker process on all cores. Evaluation: 100 episodes × 300 steps of a student
policy (the `--checkpoint`, or untrained students of the `--students` configs of `pusht_s2l`, e.g.
`smoke` (small MLP) and `gpu` (DP U-Net): the timing does not depend on the weights) through
`eval.run.evaluate_policy` on each env backend (`EvalSetup.backend` "pymunk" and "mjx").
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp_proc
import os
import platform
import time
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from s2l_jax.envs import make_batched_env
from s2l_jax.envs import mjx_pusht as mp
from s2l_jax.envs.mjx_pusht_model import PhysicsParams, parse_physics


def bench_mjx(batch: int, steps: int, reps: int, physics: PhysicsParams | None = None) -> dict[str, float]:
    """Steps/s of the twin at batch `batch`: one jitted scan of `steps` control steps."""
    env = mp.make_env(physics or PhysicsParams())
    init = jnp.asarray(mp.initial_states(100_000 + np.arange(min(batch, 64))), jnp.float32)
    init = jnp.tile(init, (-(-batch // init.shape[0]), 1))[:batch]

    @jax.jit
    def run(env, init, key):
        state = mp.batch_reset(env, init)

        def body(state, k):
            # Targets near the agent, so the envs keep pushing (and colliding) rather than idling.
            target = mp.agent_position(state) + 40.0 * jax.random.normal(k, (batch, 2))
            return mp.batch_step(env, state.replace(done=jnp.zeros_like(state.done)), target), None

        state, _ = jax.lax.scan(body, state, jax.random.split(key, steps))
        return state.obs

    t0 = time.perf_counter()
    jax.block_until_ready(run(env, init, jax.random.key(0)))
    compile_s = time.perf_counter() - t0
    times = []
    for r in range(reps):
        t0 = time.perf_counter()
        obs = jax.block_until_ready(run(env, init, jax.random.key(r + 1)))
        times.append(time.perf_counter() - t0)
    assert np.isfinite(np.asarray(obs)).all()
    best = min(times)
    return {
        "batch": batch,
        "steps": steps,
        "compile_s": compile_s,
        "run_s": best,
        "steps_per_s": batch * steps / best,
    }


def _pymunk_worker(args: tuple[int, int, int]) -> float:
    batch, steps, offset = args
    env = make_batched_env("pusht", batch)
    env.reset(100_000 + offset + np.arange(batch))
    rng = np.random.default_rng(offset)
    t0 = time.perf_counter()
    for _ in range(steps):
        pos = np.stack([e.bodies.agent.position for e in env.envs])
        env.step(pos + 40.0 * rng.standard_normal((batch, 2)))
        env.done[:] = False  # keep every env running for the whole measurement
    return time.perf_counter() - t0


def bench_pymunk(batch: int, steps: int, workers: int) -> dict[str, float]:
    """Steps/s of `workers` processes, each stepping a batched pymunk env of `batch` envs."""
    if workers == 1:
        per = [_pymunk_worker((batch, steps, 0))]
    else:
        with mp_proc.get_context("spawn").Pool(workers) as pool:
            # Each worker times its own loop, so process start-up and imports are not counted.
            per = pool.map(_pymunk_worker, [(batch, steps, 1000 * i) for i in range(workers)], chunksize=1)
    wall = max(per)
    return {
        "batch_per_worker": batch,
        "workers": workers,
        "steps": steps,
        "wall_s": wall,
        "steps_per_s": workers * batch * steps / wall,
        "steps_per_s_per_worker": float(np.mean([batch * steps / p for p in per])),
    }


def _student(checkpoint: str | None, variant: str = "smoke"):
    from s2l_jax.train.checkpoint import load_policy

    if checkpoint:
        policy, params, _ = load_policy(checkpoint)
        return policy, params, checkpoint
    from experiments.configs import pusht_s2l
    from s2l_jax.data.normalizer import min_max
    from s2l_jax.policies.diffusion_policy import make_policy

    cfg = pusht_s2l.get_config(variant).student
    obs_norm = min_max(np.stack([np.zeros(20), np.full(20, 512.0)]))
    act_norm = min_max(np.stack([np.zeros(2), np.full(2, 512.0)]))
    policy = make_policy(cfg, obs_norm, act_norm)
    name = f"untrained {variant} student ({cfg.model.kind}, {cfg.diffusion.sampler} {cfg.diffusion.num_inference_steps})"
    return policy, policy.init_params(jax.random.key(0)), name


def bench_eval(
    checkpoint: str | None,
    episodes: int,
    variant: str = "smoke",
    physics: str = "",
    sampler: str = "",
    workers: int = 0,
) -> list[dict[str, Any]]:
    """Wall time of evaluating a student on `episodes` test seeds × 300 steps in each backend.

    `physics`: ";"-separated PhysicsParams overrides of the twin, one entry each ("" = the default
    twin); pymunk is timed once for all. `sampler`: "METHOD:STEPS" (e.g. "ddim:1") instead of the
    policy's own sampler, in both backends. `workers` > 0: pymunk's envs are stepped in that many processes
    (`EvalSetup.workers`), as the `:gpu` pipeline does on the GPU host's cores.
    """
    from s2l_jax.eval.run import EvalSetup, evaluate_policy
    from s2l_jax.policies.decision import Sampler, make_act_fn

    policy, params, name = _student(checkpoint, variant)
    method, _, k = sampler.partition(":")
    sampling = Sampler(method, int(k)) if sampler else Sampler()
    base: dict[str, Any] = {
        "policy": name,
        "episodes": episodes,
        "context": policy.spec.context,
        "sampler": sampler or "policy's own",
        "pymunk_workers": workers,
    }
    # pymunk too is timed twice with one decision function, so that neither backend's number includes
    # compilation (the first pymunk call compiles the policy for the batch of envs)
    act_fn = make_act_fn(policy, params, sampler=sampling)
    for run in ("first_call", "second_call"):
        t0 = time.perf_counter()
        res = evaluate_policy(policy, params, EvalSetup("pusht", episodes, workers=workers), act_fn=act_fn)
        base[f"pymunk_{run}"] = {"wall_s": time.perf_counter() - t0, "mean_score": res["mean_score"]}
    outs = []
    for phys in physics.split(";"):
        out = {**base, "mjx_physics": phys or "default"}
        setup = EvalSetup("pusht", episodes, backend="mjx", physics=phys)
        for run in ("first_call", "second_call"):  # the first call includes compilation, the second not
            t0 = time.perf_counter()
            res = evaluate_policy(policy, params, setup, sampler=sampling)
            out[f"mjx_{run}"] = {"wall_s": time.perf_counter() - t0, "mean_score": res["mean_score"]}
        out["speedup_second_call"] = out["pymunk_second_call"]["wall_s"] / out["mjx_second_call"]["wall_s"]
        outs.append(out)
    return outs


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", required=True, help="JSON path")
    ap.add_argument("--quick", action="store_true", help="small batches and few steps (CPU)")
    ap.add_argument("--batches", default=None, help="comma-separated MJX batch sizes")
    ap.add_argument("--steps", type=int, default=None, help="control steps per timed scan")
    ap.add_argument("--checkpoint", default=None, help="student checkpoint for the evaluation timing")
    ap.add_argument("--episodes", type=int, default=None, help="evaluation episodes (default 100)")
    ap.add_argument(
        "--students",
        default="smoke",
        help="comma-separated pusht_s2l variants timed untrained (no --checkpoint)",
    )
    ap.add_argument("--skip-eval", action="store_true")
    ap.add_argument("--eval-workers", type=int, default=0, help="pymunk worker processes in the evaluation")
    ap.add_argument(
        "--eval-physics",
        default="",
        help='PhysicsParams overrides of the twin in the evaluation, ";"-separated to time several',
    )
    ap.add_argument(
        "--eval-samplers",
        default="",
        help="comma-separated METHOD:STEPS samplers timed per student (e.g. 'ddim:1,ddim:8'; default: its own)",
    )
    ap.add_argument(
        "--physics",
        default="",
        help="PhysicsParams overrides for the bare-env timing, e.g. 'iterations=4,timestep=0.02' (speed vs fidelity)",
    )
    ap.add_argument(
        "--physics-variants",
        default="",
        help="';'-separated override sets timed side by side with the defaults, e.g. 'iterations=4;timestep=0.02'",
    )
    args = ap.parse_args()
    batches = [int(b) for b in (args.batches or ("1,16,64" if args.quick else "1,64,1024,4096")).split(",")]
    steps = args.steps or (20 if args.quick else 100)
    episodes = args.episodes or (10 if args.quick else 100)
    cores = os.cpu_count() or 1

    res: dict[str, Any] = {
        "device": str(jax.devices()[0]),
        "device_kind": jax.devices()[0].device_kind,
        "cpu": platform.processor() or platform.machine(),
        "cpu_count": cores,
        "jax": jax.__version__,
        "quick": args.quick,
    }
    reps = 2 if args.quick else 3
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)

    def timed(physics: str) -> list[dict[str, float]]:
        # each row printed and saved as it comes: a run cut short keeps what it measured
        rows = []
        for b in batches:
            rows.append(bench_mjx(b, steps, reps, physics=parse_physics(physics)))
            r = rows[-1]
            print(
                f"mjx {physics or 'default'}: B={b} {r['steps_per_s']:,.0f} steps/s (compile {r['compile_s']:.1f} s)",
                flush=True,
            )
            out.write_text(json.dumps({**res, "partial": {physics or "default": rows}}, indent=1))
        return rows

    res["physics_overrides"] = args.physics
    res["mjx"] = timed(args.physics)
    if args.physics_variants:
        # the same batches with other physics, in this process: speed against the default model's
        res["mjx_physics_variants"] = {args.physics or "default": res["mjx"]}
        for v in args.physics_variants.split(";"):
            res["mjx_physics_variants"][v] = timed(v)
    pb = 16 if args.quick else 64
    res["pymunk"] = {
        "one_core": bench_pymunk(pb, steps, 1),
        "all_cores": bench_pymunk(pb, steps, cores),
    }
    if not args.skip_eval:
        variants = [None] if args.checkpoint else args.students.split(",")
        res["eval"] = []
        samplers = args.eval_samplers.split(",") if args.eval_samplers else [""]
        for v in variants:
            for sm in samplers:
                res["eval"] += bench_eval(
                    args.checkpoint, episodes, v or "smoke", args.eval_physics, sm, args.eval_workers
                )
                out.write_text(json.dumps(res, indent=1))  # after each one: a run cut short keeps its numbers
    out.write_text(json.dumps(res, indent=1))

    print(f"device: {res['device']} ({res['device_kind']}), {cores} CPU cores")
    print(f"{'env':<24} | {'B':>6} | {'steps/s':>12} | {'compile s':>9}")
    for r in res["mjx"]:
        print(
            f"{'mjx (jitted scan)':<24} | {r['batch']:>6} | {r['steps_per_s']:>12,.0f} | {r['compile_s']:>9.1f}"
        )
    for v, rows in res.get("mjx_physics_variants", {}).items():
        for r in rows:
            print(f"{'mjx ' + v:<24} | {r['batch']:>6} | {r['steps_per_s']:>12,.0f} | {r['compile_s']:>9.1f}")
    for k, r in res["pymunk"].items():
        label = f"pymunk ({r['workers']} proc)"
        print(
            f"{label:<24} | {r['batch_per_worker'] * r['workers']:>6} | {r['steps_per_s']:>12,.0f} | {'-':>9} ({k})"
        )
    for e in res.get("eval", []):
        print(
            f"evaluation, {e['episodes']} episodes x 300 steps ({e['policy']}, sampler {e['sampler']}, "
            f"MJX physics {e['mjx_physics']}):"
        )
        for k in ("pymunk_first_call", "pymunk_second_call", "mjx_first_call", "mjx_second_call"):
            print(f"  {k:<18} {e[k]['wall_s']:8.1f} s   mean score {e[k]['mean_score']:.3f}")
        print(f"  MJX speed-up (second calls): {e['speedup_second_call']:.1f}x")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
