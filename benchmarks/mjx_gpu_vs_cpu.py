"""How far the MJX twin's GPU trajectories drift from its CPU ones, at each matmul precision.

The same 8 test-seed resets and 12-step scripted pushes as tests/test_gpu.py, run on the CPU and on the
first GPU; prints the largest |GPU − CPU| of the agent's obs dims, the block's and the reward, per
`jax.default_matmul_precision` ("default" lets XLA use TF32 on the GPU).

    python benchmarks/mjx_gpu_vs_cpu.py --out mjx_gpu_vs_cpu.json
"""

import argparse
import json

import jax
import numpy as np

from s2l_jax.envs import mjx_pusht as mp


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=12)
    ap.add_argument("--out", default="mjx_gpu_vs_cpu.json")
    args = ap.parse_args()
    gpu = jax.devices("gpu")[0]
    env = mp.make_env(max_steps=args.steps)
    init = mp.initial_states(np.arange(100000, 100008)).astype(np.float32)
    t, i = np.arange(args.steps)[:, None], np.arange(8)[None]
    acts = np.stack([256 + 90 * np.cos(t / 4 + i), 256 + 90 * np.sin(t / 4 + i)], -1).astype(np.float32)

    def on(device, precision):
        with jax.default_matmul_precision(precision):
            run = jax.jit(lambda init, acts: mp.open_loop(env, init, acts))
            return jax.device_get(run(*jax.device_put((init, acts), device)))

    out = {"device": gpu.device_kind, "steps": args.steps, "jax": jax.__version__, "max_abs_diff": {}}
    for precision in ("default", "highest"):
        (c_obs, c_rew), (g_obs, g_rew) = on(jax.devices("cpu")[0], precision), on(gpu, precision)
        d = np.abs(g_obs - c_obs)
        out["max_abs_diff"][precision] = {
            "agent_px": float(d[..., 18:].max()),
            "block_px": float(d[..., :18].max()),
            "reward": float(np.abs(g_rew - c_rew).max()),
            "nan": bool(np.isnan(g_obs).any()),
        }
        print(precision, out["max_abs_diff"][precision])
    with open(args.out, "w") as f:
        json.dump(out, f, indent=2)


if __name__ == "__main__":
    main()
