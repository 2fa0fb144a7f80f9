"""How much cheaper physics settings of the MJX twin change one control step, teacher-forced.

From the same states (a rollout with the default physics), one 0.1 s control step with each variant and
with the default; the block pose difference is counted per step. Two command streams: the scripted
expert's episodes (quasi-static pushing, like a trained policy) and random 40 px jumps of the target
(violent contacts). Where a variant matches the default on both, its speed-up costs no fidelity.

    python benchmarks/mjx_physics_variants.py --variants "iterations=1;iterations=2;iterations=4" \\
        --out results/mjx_cpu/physics_variants.json
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from mjx_fidelity import expert_commands

from s2l_jax.envs import mjx_pusht as mp
from s2l_jax.envs.mjx_pusht_model import parse_physics

THRESHOLDS_PX = (0.01, 0.1, 1.0, 10.0)


def step_differences(
    variant: str, init: jax.Array, commands_fn, steps: int, key: jax.Array, reference: str = ""
) -> dict:
    """Per-step block pose |variant − reference| from the reference's states; `commands_fn(state, t, key)`.

    `reference`: PhysicsParams overrides of the reference model ("" = the default PhysicsParams).
    """
    ref, var = mp.make_env(parse_physics(reference)), mp.make_env(parse_physics(variant))

    @jax.jit
    def run(init, key):
        def body(state, xs):
            t, k = xs
            action = commands_fn(state, t, k)
            on_var = jax.vmap(mp.rebase, in_axes=(None, 0))(var, state)
            a_ref, a_var = mp.batch_step(ref, state, action), mp.batch_step(var, on_var, action)
            diff = jnp.abs(mp.block_pose(a_var) - mp.block_pose(a_ref))
            motion = jnp.abs(mp.block_pose(a_ref) - mp.block_pose(state))
            return a_ref.replace(done=jnp.zeros_like(a_ref.done)), (diff, motion)

        xs = (jnp.arange(steps), jax.random.split(key, steps))
        return jax.lax.scan(body, mp.batch_reset(ref, init), xs)[1]

    diff, motion = map(np.asarray, run(init, key))
    diff_px = diff[..., :2].max(-1)
    return {
        "steps": int(diff_px.size),
        "steps_block_moved_0.1px": int((motion[..., :2].max(-1) > 0.1).sum()),
        "steps_differing_px": {str(t): int((diff_px > t).sum()) for t in THRESHOLDS_PX},
        "max_diff_px": float(diff_px.max()),
        "max_diff_rad": float(diff[..., 2].max()),
        "mean_diff_px": float(diff_px.mean()),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--variants", default="iterations=1;iterations=2;iterations=4", help="';'-separated")
    ap.add_argument("--seeds", type=int, default=8, help="expert episodes (test seeds 100000+i)")
    ap.add_argument("--random-envs", type=int, default=64)
    ap.add_argument("--random-steps", type=int, default=100)
    ap.add_argument("--reference", default="", help="PhysicsParams overrides of the reference ('' = default)")
    ap.add_argument("--out", required=True)
    args = ap.parse_args()

    seeds = 100_000 + np.arange(args.seeds)
    expert = jnp.asarray(expert_commands(seeds, 300, 0.0))  # (B, 300, 2)
    init_expert = jnp.asarray(mp.initial_states(seeds), jnp.float32)
    n = args.random_envs
    init_random = jnp.asarray(mp.initial_states(100_000 + np.arange(n)), jnp.float32)
    streams = {
        "expert": (init_expert, lambda s, t, k: expert[:, t], 300),
        "random_40px": (
            init_random,
            lambda s, t, k: mp.agent_position(s) + 40.0 * jax.random.normal(k, (n, 2)),
            args.random_steps,
        ),
    }
    out = {
        "device": str(jax.devices()[0]),
        "reference": args.reference or "default PhysicsParams",
        "variants": {},
    }
    for v in args.variants.split(";"):
        out["variants"][v] = {
            name: step_differences(v, init, fn, steps, jax.random.key(0), args.reference)
            for name, (init, fn, steps) in streams.items()
        }
        for name, r in out["variants"][v].items():
            print(
                f"{v:<16} {name:<11} steps differing by > {'/'.join(map(str, THRESHOLDS_PX))} px: "
                f"{'/'.join(str(c) for c in r['steps_differing_px'].values())} of {r['steps']} "
                f"({r['steps_block_moved_0.1px']} with block motion); max {r['max_diff_px']:.3g} px",
                flush=True,
            )
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=1))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
