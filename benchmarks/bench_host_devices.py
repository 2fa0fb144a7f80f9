"""The CPU main job's policy work on one CPU device vs split over the cores (`s2l_jax/parallel/host.py`).

    python benchmarks/bench_host_devices.py --out bench_host_devices.json [--iters 7]

In one process with one JAX CPU device per core, each case runs the same jitted program two ways: on a
1-device mesh (as JAX's default of one CPU device) and split over the cores the way the library splits it
without being asked (`host_mesh`): the `pusht_s2l.py:cpu` teacher deciding for 50 envs (the closed-loop
teacher's evaluation batch: 100 DDPM steps) and for 100 (its open-loop evaluation), the student deciding
for 100 envs (DDIM-3) and the teacher's collection decision for 50 envs (16 candidates, DDIM-10); and 50
teacher train steps at batch 256 on one device vs data-parallel over the cores (which the library does
not do by itself: it measured no faster). Random weights (timing does not depend on them). The two ways
alternate, call by call, and each reports its median; outputs of both ways are compared too.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from s2l_jax.parallel import host_mesh, make_mesh, usable_cores, use_cpu_cores

use_cpu_cores()  # before JAX starts

import jax  # noqa: E402
import numpy as np  # noqa: E402

from experiments.configs import pusht_s2l  # noqa: E402
from s2l_jax.data.normalizer import min_max  # noqa: E402
from s2l_jax.parallel import data_sharding, place_for_training  # noqa: E402
from s2l_jax.policies.decision import DecisionRule, Sampler, make_act_fn  # noqa: E402
from s2l_jax.policies.diffusion_policy import make_policy  # noqa: E402
from s2l_jax.train.state import init_train_state, make_optimizer, make_train_steps  # noqa: E402


def _alternate(fns: dict, iters: int) -> dict[str, float]:
    """Median ms per call of each function, calls alternating between them after one warm-up each."""
    for fn in fns.values():
        fn()
    times: dict[str, list[float]] = {name: [] for name in fns}
    for _ in range(iters):
        for name, fn in fns.items():
            t0 = time.perf_counter()
            fn()
            times[name].append(1000 * (time.perf_counter() - t0))
    return {name: statistics.median(t) for name, t in times.items()}


def _max_diff(a, b) -> float:
    return max(float(np.max(np.abs(np.asarray(x) - np.asarray(y)))) for x, y in zip(a, b, strict=True))


def decision_case(policy, params, rows: int, rule: DecisionRule, sampler: Sampler, iters: int) -> dict:
    rng = np.random.default_rng(0)
    obs = rng.uniform(0, 512, (rows, 2, 20)).astype(np.float32)
    c = policy.spec.context
    ctx, mask = rng.uniform(0, 512, (rows, c, 2)).astype(np.float32), np.ones((rows, c), bool)
    split = host_mesh(rows)
    fns = {
        "one_device": make_act_fn(policy, params, rule, sampler, mesh=make_mesh(1)),
        "cores": make_act_fn(policy, params, rule, sampler),
    }
    key = jax.random.key(1)
    calls = {name: (lambda f=f: f(obs, ctx, mask, key)) for name, f in fns.items()}
    ms = _alternate(calls, iters)
    a_one, a_cores = calls["one_device"]()[0], calls["cores"]()[0]
    return {
        "rows": rows,
        "devices": split.size if split else 1,
        "ms": ms,
        "speedup": ms["one_device"] / ms["cores"],
        "action_max_diff_px": _max_diff([a_one], [a_cores]),
    }


def train_case(cfg, policy, iters: int, steps: int = 50) -> dict:
    rng = np.random.default_rng(0)
    s = policy.spec
    data_np = {
        "obs": rng.uniform(-1, 1, (4096, s.n_obs_steps, s.obs_dim)).astype(np.float32),
        "action": rng.uniform(-1, 1, (4096, s.horizon, s.action_dim)).astype(np.float32),
    }
    tcfg = cfg.train
    tx = make_optimizer(tcfg, tcfg.num_steps)
    state0 = init_train_state(jax.jit(policy.init_params)(jax.random.key(0)), tx)
    key = jax.random.key(2)
    runs, losses = {}, {}
    split = host_mesh(tcfg.batch_size)
    for name, mesh in (("one_device", make_mesh(1)), ("cores", split or make_mesh(1))):
        state, data = place_for_training(state0, data_np, mesh, tcfg.batch_size)
        fn = make_train_steps(
            policy.loss, tx, data, tcfg.batch_size, steps, batch_sharding=data_sharding(mesh)
        )
        runs[name] = lambda fn=fn, state=state: jax.block_until_ready(fn(state, key))
        losses[name] = float(runs[name]()[1]["loss"])
    ms = _alternate(runs, iters)
    return {
        "batch_size": tcfg.batch_size,
        "steps_per_call": steps,
        "devices": split.size if split else 1,
        "ms_per_step": {k: v / steps for k, v in ms.items()},
        "speedup": ms["one_device"] / ms["cores"],
        "loss": losses,
    }


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--out", default="bench_host_devices.json")
    parser.add_argument("--iters", type=int, default=7)
    args = parser.parse_args()
    cfg = pusht_s2l.get_config("cpu")
    obs_norm = min_max(np.stack([np.zeros(20), np.full(20, 512.0)]))
    act_norm = min_max(np.stack([np.zeros(2), np.full(2, 512.0)]))
    teacher = make_policy(cfg.teacher, obs_norm, act_norm)
    student = make_policy(cfg.student, obs_norm, act_norm)
    tp, sp = teacher.init_params(jax.random.key(1)), student.init_params(jax.random.key(2))
    own = DecisionRule()
    collect_rule, collect_sampler = (
        DecisionRule.from_config(cfg.collect.rule),
        Sampler.from_config(cfg.collect.sampler),
    )
    student_sampler = Sampler(cfg.student.diffusion.sampler, cfg.student.diffusion.num_inference_steps)
    out = {
        "device": jax.devices()[0].device_kind,
        "cpu": platform.processor() or platform.machine(),
        "usable_cores": usable_cores(),
        "cpu_devices": jax.local_device_count(),
        "jax_version": jax.__version__,
        "iters": args.iters,
        "cases": {},
    }
    cases = {
        "teacher_closed_loop_50": lambda: decision_case(teacher, tp, 50, own, Sampler(), args.iters),
        "teacher_open_loop_100": lambda: decision_case(teacher, tp, 100, own, Sampler(), args.iters),
        "student_100": lambda: decision_case(student, sp, 100, own, student_sampler, args.iters),
        "teacher_collection_50": lambda: decision_case(
            teacher, tp, 50, collect_rule, collect_sampler, args.iters
        ),
        "teacher_train_step": lambda: train_case(cfg.teacher, teacher, args.iters),
    }
    for name, case in cases.items():
        out["cases"][name] = case()
        print(name, json.dumps(out["cases"][name]), flush=True)
    Path(args.out).write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
