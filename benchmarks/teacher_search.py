"""Which CPU teacher config learns Push-T fastest per CPU-second? Trains variants of `pusht_teacher.py:cpu_mlp`.

    # on a fast device: validation score vs training step for every variant (one process per variant)
    python benchmarks/teacher_search.py train --variant base_20k --demos runs/pusht_demos_default/demos.zarr \\
        --workdir runs/teacher_search
    python benchmarks/teacher_search.py merge --workdir runs/teacher_search --out teacher_search.json
    # on the 2-core CPU: seconds per training step of each variant (no validation)
    python benchmarks/teacher_search.py cost --out teacher_search_cpu_cost.json

A variant is a set of config overrides (VARIANTS). The score-vs-step curve does not depend on the device
(same seed, same data), the cost per step does: the two together say which variant reaches the highest
validation score within the CPU's time budget. Selection uses the validation seeds (200000..), never the
test seeds.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from experiments.configs import pusht_teacher
from s2l_jax.io import write_json_atomic
from s2l_jax.pipeline.sweep import apply_sweep_value

# name -> (config overrides, demo set); demo sets: "default" (200 per-seed-style demos), "style0" (200
# demos of one expert style), "large" (1000 demos), "noise10" (200 demos, `demos.action_noise` = 10)
REL = {"policy.action_origin": (18, 19)}  # actions relative to the agent's position (obs dims 18, 19)
PIPE_10K = {"train.num_steps": 10_000, "train.eval_every": 2500}  # pusht_s2l.py:cpu's former teacher stage
VARIANTS: dict[str, tuple[dict[str, Any], str]] = {
    "base_20k": ({}, "default"),
    "base_60k": ({"train.num_steps": 60_000, "train.eval_every": 10_000}, "default"),
    "w256_60k": ({"model.width": 256, "train.num_steps": 60_000, "train.eval_every": 10_000}, "default"),
    "bs64_60k": ({"train.batch_size": 64, "train.num_steps": 60_000, "train.eval_every": 10_000}, "default"),
    "lr1e-3_20k": ({"train.lr": 1e-3}, "default"),
    "w1024_20k": ({"model.width": 1024}, "default"),
    "blocks2_40k": (
        {"model.num_blocks": 2, "train.num_steps": 40_000, "train.eval_every": 10_000},
        "default",
    ),
    "style0_20k": ({}, "style0"),
    "large_20k": ({}, "large"),
    "large_60k": ({"train.num_steps": 60_000, "train.eval_every": 10_000}, "large"),
    "rel_20k": (REL, "default"),
    "rel_60k": ({**REL, "train.num_steps": 60_000, "train.eval_every": 10_000}, "default"),
    "rel_w256_60k": (
        {**REL, "model.width": 256, "train.num_steps": 60_000, "train.eval_every": 10_000},
        "default",
    ),
    # the main job's former teacher stage, absolute vs relative
    "pipe_10k": (PIPE_10K, "default"),
    "rel_pipe_10k": ({**REL, **PIPE_10K}, "default"),
    # the same teacher stage on other demo sets: one expert style; noise-injected demos (std 10 px on the
    # executed target, the expert's own command recorded)
    "pipe_10k_style0": (PIPE_10K, "style0"),
    "pipe_10k_noise10": (PIPE_10K, "noise10"),
    "rel_lr1e-3_20k": ({**REL, "train.lr": 1e-3}, "default"),
    "rel_style0_20k": (REL, "style0"),
    "rel_large_60k": ({**REL, "train.num_steps": 60_000, "train.eval_every": 10_000}, "large"),
}


def variant_config(name: str, demos: str = "") -> Any:
    if name not in VARIANTS:
        raise ValueError(f"unknown variant {name!r}; valid: {tuple(VARIANTS)}")
    overrides, _ = VARIANTS[name]
    c = pusht_teacher.get_config("cpu_mlp")
    for field, value in overrides.items():
        apply_sweep_value(c, field, value)
    c.eval.val_episodes = 50
    if demos:
        c.data.path = demos
    return c


def _val_curve(metrics_path: Path) -> list[dict[str, float]]:
    rows = [json.loads(line) for line in metrics_path.read_text().splitlines() if line.strip()]
    keys = ("step", "time", "val_score", "val_success")
    return [{k: r[k] for k in keys} for r in rows if "val_score" in r]


def cmd_train(args: argparse.Namespace) -> None:
    from s2l_jax.train.loop import train_and_evaluate

    cfg = variant_config(args.variant, args.demos)
    if args.steps:  # a short check of the whole path
        cfg.train.num_steps = cfg.train.eval_every = cfg.train.ckpt_every = args.steps
        cfg.train.steps_per_call = math.gcd(args.steps, cfg.train.steps_per_call)
        cfg.eval.val_episodes = 2
    work = Path(args.workdir) / args.variant
    t0 = time.time()
    summary = train_and_evaluate(cfg, work)
    write_json_atomic(
        work / "search.json",
        {
            "variant": args.variant,
            "overrides": VARIANTS[args.variant][0],
            "demo_set": VARIANTS[args.variant][1],
            "demos": cfg.data.path,
            "wall_s": time.time() - t0,
            "device": jax.devices()[0].device_kind,
            "summary": summary,
            "curve": _val_curve(work / "metrics.jsonl"),
        },
    )


def cmd_merge(args: argparse.Namespace) -> None:
    """One JSON of every variant's validation curve; a variant cut short keeps the part it logged."""
    runs = {}
    for work in sorted(p for p in Path(args.workdir).iterdir() if (p / "metrics.jsonl").exists()):
        if (work / "search.json").exists():
            r = json.loads((work / "search.json").read_text())
            r["finished"] = True
        else:
            curve = _val_curve(work / "metrics.jsonl")
            r = {
                "variant": work.name,
                "overrides": VARIANTS.get(work.name, ({}, ""))[0],
                "demo_set": VARIANTS.get(work.name, ({}, ""))[1],
                "wall_s": curve[-1]["time"] if curve else 0.0,
                "finished": False,
                "curve": curve,
            }
        runs[r["variant"]] = r
    write_json_atomic(Path(args.out), {"runs": runs})
    for name, r in runs.items():
        curve = " ".join(f"{c['step'] // 1000}k:{c['val_score']:.3f}" for c in r["curve"])
        print(f"{name:14s} {r['wall_s']:7.1f}s {'' if r['finished'] else '(cut) '} {curve}")


def cmd_cost(args: argparse.Namespace) -> None:
    """Seconds per training step of each variant's model and batch on this device (random data)."""
    from s2l_jax.data.normalizer import min_max
    from s2l_jax.policies.diffusion_policy import make_policy
    from s2l_jax.train.state import init_train_state, make_optimizer, make_train_steps

    obs_norm = min_max(np.stack([np.zeros(20), np.full(20, 512.0)]))
    act_norm = min_max(np.stack([np.zeros(2), np.full(2, 512.0)]))
    rng = np.random.default_rng(0)
    out: dict[str, Any] = {"device": jax.devices()[0].device_kind, "variants": {}}
    seen: dict[tuple, float] = {}
    for name in args.variants.split(",") if args.variants else VARIANTS:
        cfg = variant_config(name)
        shape_key = (cfg.model.width, cfg.model.num_blocks, cfg.train.batch_size)
        if shape_key not in seen:
            policy = make_policy(cfg, obs_norm, act_norm)
            s = policy.spec
            m = 4096
            data = {
                "obs": jnp.asarray(rng.uniform(-1, 1, (m, s.n_obs_steps, s.obs_dim)), jnp.float32),
                "action": jnp.asarray(rng.uniform(-1, 1, (m, s.horizon, s.action_dim)), jnp.float32),
            }
            tx = make_optimizer(cfg.train, cfg.train.num_steps)
            state = init_train_state(policy.init_params(jax.random.key(0)), tx)
            steps = make_train_steps(policy.loss, tx, data, cfg.train.batch_size, args.steps_per_call)
            state, _ = steps(state, jax.random.key(1))  # compile
            jax.block_until_ready(state.params)
            t0 = time.perf_counter()
            for _ in range(args.calls):
                state, _ = steps(state, jax.random.key(1))
            jax.block_until_ready(state.params)
            seen[shape_key] = (time.perf_counter() - t0) / (args.calls * args.steps_per_call)
        per_step = seen[shape_key]
        out["variants"][name] = {
            "seconds_per_step": per_step,
            "num_steps": cfg.train.num_steps,
            "train_seconds": per_step * cfg.train.num_steps,
        }
        print(f"{name:14s} {1e3 * per_step:7.2f} ms/step  {per_step * cfg.train.num_steps:7.0f} s")
    write_json_atomic(Path(args.out), out)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="cmd", required=True)
    t = sub.add_parser("train")
    t.add_argument("--variant", required=True, choices=tuple(VARIANTS))
    t.add_argument("--demos", default="", help="demos.zarr of the variant's demo set")
    t.add_argument("--workdir", default="runs/teacher_search")
    t.add_argument("--steps", type=int, default=0, help="override the training steps (a quick check)")
    m = sub.add_parser("merge")
    m.add_argument("--workdir", default="runs/teacher_search")
    m.add_argument("--out", default="teacher_search.json")
    c = sub.add_parser("cost")
    c.add_argument("--variants", default="")
    c.add_argument("--steps-per-call", type=int, default=20)
    c.add_argument("--calls", type=int, default=3)
    c.add_argument("--out", default="teacher_search_cpu_cost.json")
    args = p.parse_args()
    {"train": cmd_train, "merge": cmd_merge, "cost": cmd_cost}[args.cmd](args)


if __name__ == "__main__":
    main()
