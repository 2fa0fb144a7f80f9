"""Decision latency: the context student (one env, c=8, h=1) at k DDIM steps vs the teacher's N=16 chunk.

    python benchmarks/bench_latency.py --out latency.json [--variant cpu|cpu_plus|gpu] [--device-note ...]

The teacher and student are those of a `pusht_s2l.py` variant (default: gpu on a GPU, cpu on a CPU).

Both policies use random weights (latency does not depend on them). Each timing is the median of
repeated jitted end-to-end calls (normalization, sampling, for the teacher also kNN selection) with
`block_until_ready`, after a warm-up call that compiles.
"""

from __future__ import annotations

import argparse
import json
import statistics

import jax
import jax.numpy as jnp
import numpy as np
from bench_denoisers import _timed  # same timing loop as the denoiser benchmark

from experiments.configs import pusht_s2l
from s2l_jax.data.normalizer import min_max
from s2l_jax.envs import task_spec
from s2l_jax.policies.decision import DecisionRule, Sampler, make_decide
from s2l_jax.policies.diffusion_policy import make_policy


def _median_ms(fn, iters: int) -> float:
    _, times = _timed(fn, 1, iters)  # one warm-up call compiles
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--out", default="bench_latency.json")
    parser.add_argument(
        "--variant", default="", help="pusht_s2l.py variant (default: gpu on a GPU, else cpu)"
    )
    parser.add_argument("--iters", type=int, default=10)
    parser.add_argument("--device-note", default="")
    args = parser.parse_args()
    on_gpu = jax.devices()[0].platform == "gpu"
    variant = args.variant or ("gpu" if on_gpu else "cpu")
    cfg = pusht_s2l.get_config(variant)
    obs_norm = min_max(np.stack([np.zeros(20), np.full(20, 512.0)]))
    act_norm = min_max(np.stack([np.zeros(2), np.full(2, 512.0)]))
    rng = np.random.default_rng(0)
    obs = jnp.asarray(rng.uniform(0, 512, (1, 2, 20)), jnp.float32)
    ctx = jnp.asarray(rng.uniform(0, 512, (1, 8, 2)), jnp.float32)
    mask = jnp.ones((1, 8), bool)
    key = jax.random.key(0)
    out = {
        "device_kind": jax.devices()[0].device_kind,
        "jax_version": jax.__version__,
        "note": args.device_note,
        "variant": variant,
    }

    student = make_policy(cfg.student, obs_norm, act_norm)
    sp = student.init_params(jax.random.key(1))
    out["student"] = {
        "model": dict(cfg.student.model),
        "context": student.spec.context,
        "predicted_horizon": student.spec.horizon,
        "executed": student.spec.n_action_steps,
        "ms": {},
    }
    for k in (1, 3, 100):
        fn = jax.jit(lambda o, c, m, kk, k=k: student.predict(sp, o, kk, c, m, num_steps=k, method="ddim"))
        out["student"]["ms"][str(k)] = _median_ms(lambda fn=fn: fn(obs, ctx, mask, key), args.iters)

    # the variant's own decision rule (config.student.eval.rule, .sampler): its sampler, and its pick among
    # draws (cpu_plus: the farthest of 4 draws), end to end from obs to the executed action
    rule = DecisionRule.from_config(cfg.student.eval.rule)
    sampler = Sampler.from_config(cfg.student.eval.sampler)
    decide = jax.jit(make_decide(student, sp, rule, sampler, task_spec(cfg.task).agent_obs_dims))
    out["student_rule"] = {
        "selection": rule.info(),
        "sampler": sampler.info(student),
        "ms": _median_ms(lambda: decide(obs, ctx, mask, key), args.iters),
    }

    # the teacher's collection decision: N=16 candidates of its own sampler, kNN densities and the pick
    teacher = make_policy(cfg.teacher, obs_norm, act_norm)
    tp = teacher.init_params(jax.random.key(2))
    propose = jax.jit(make_decide(teacher, tp, DecisionRule(num_candidates=16, mode_coef=0.5, n_modes=3)))
    no_ctx, no_mask = jnp.zeros((1, 0, 2), jnp.float32), jnp.zeros((1, 0), bool)
    own = Sampler().info(teacher)
    out["teacher"] = {
        "model": dict(cfg.teacher.model),
        "num_candidates": 16,
        "steps": own["num_steps"],
        "sampler": own["method"],
    }
    out["teacher"]["ms_per_chunk"] = _median_ms(
        lambda: propose(obs, no_ctx, no_mask, key), max(3, args.iters // 2)
    )
    out["teacher"]["ms_per_env_step"] = out["teacher"]["ms_per_chunk"] / teacher.spec.n_action_steps
    with open(args.out, "w") as f:
        json.dump(out, f, indent=2, default=str)
    print(f"device: {out['device_kind']}")
    for k, v in out["student"]["ms"].items():
        print(f"student (c=8, h=1) k={k:>3}: {v:8.2f} ms per decision (= per env step)")
    r = out["student_rule"]
    print(f"student, the variant's rule {r['selection']} {r['sampler']}: {r['ms']:8.2f} ms per decision")
    t = out["teacher"]
    print(
        f"teacher N=16 x {t['steps']} {t['sampler'].upper()}:  {t['ms_per_chunk']:8.2f} ms per chunk "
        f"({t['ms_per_env_step']:.2f} ms per env step)"
    )


if __name__ == "__main__":
    main()
