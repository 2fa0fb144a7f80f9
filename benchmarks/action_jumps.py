"""How smooth a Push-T store's commanded actions are, and whether they jump at chunk boundaries.

    python benchmarks/action_jumps.py RUN/demos/demos.zarr RUN/rollouts/rollouts.zarr --chunk 8

For each store: the mean / median / p90 of |a_{t+1} − a_t| (pixels) over all steps, split into steps
where a new chunk starts (t + 1 a multiple of `--chunk`, the teacher's executed actions per decision)
and the rest, the mean distance from the commanded target to the agent, and the fraction of steps after which the
agent moves less than `--still-px` over the next `--chunk` steps (hovering). A chunk teacher's rollouts
jump where one open-loop chunk hands over to the next; a closed-loop expert's demos do not.
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from s2l_jax.data.replay_store import load_replay
from s2l_jax.data.sequences import still_steps


def action_jumps(path: str, chunk: int, still_px: float = 5.0) -> dict[str, float]:
    replay = load_replay(path, keys=("action", "state"))
    steps, boundary, inner, lag, still = [], [], [], [], []
    for i in range(replay.num_episodes):
        s = replay.episode_slice(i)
        a = np.asarray(replay.data["action"][s], np.float64)
        d = np.linalg.norm(np.diff(a, axis=0), axis=1)
        starts = np.arange(1, len(a)) % chunk == 0  # d[j] is the jump into step j + 1
        steps.append(d)
        boundary.append(d[starts])
        inner.append(d[~starts])
        agent = np.asarray(replay.data["state"][s], np.float64)[:, :2]
        lag.append(np.linalg.norm(a - agent, axis=1))
        # the steps with `chunk` steps ahead in the episode (the ones still_steps judges)
        still.append(still_steps(agent, np.array([len(agent)]), chunk, still_px)[: len(agent) - chunk])
    d, b, n = np.concatenate(steps), np.concatenate(boundary), np.concatenate(inner)
    return {
        "episodes": replay.num_episodes,
        "steps": replay.num_steps,
        "jump_mean_px": float(d.mean()),
        "jump_median_px": float(np.median(d)),
        "jump_p90_px": float(np.percentile(d, 90)),
        "jump_at_chunk_start_mean_px": float(b.mean()),
        "jump_within_chunk_mean_px": float(n.mean()),
        "target_to_agent_mean_px": float(np.concatenate(lag).mean()),
        "still_fraction": float(np.concatenate(still).mean()),
        "still_px": still_px,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("stores", nargs="+", help="replay stores (X.zarr) with `action` and `state`")
    ap.add_argument("--chunk", type=int, default=8, help="actions executed per teacher decision")
    ap.add_argument(
        "--still-px",
        type=float,
        default=5.0,
        help="agent motion over `--chunk` steps below which a step counts as still",
    )
    ap.add_argument("--out", default="", help="JSON path (optional)")
    args = ap.parse_args()
    res = {p: action_jumps(p, args.chunk, args.still_px) for p in args.stores}
    for p, r in res.items():
        print(
            f"{p}: {r['episodes']} episodes; |Δa| mean {r['jump_mean_px']:.2f} px (median "
            f"{r['jump_median_px']:.2f}, p90 {r['jump_p90_px']:.2f}); at chunk starts "
            f"{r['jump_at_chunk_start_mean_px']:.2f}, within chunks {r['jump_within_chunk_mean_px']:.2f}; "
            f"target to agent {r['target_to_agent_mean_px']:.1f} px; still {100 * r['still_fraction']:.1f}% of steps"
        )
    if args.out:
        with open(args.out, "w") as f:
            json.dump({"chunk": args.chunk, "stores": res}, f, indent=1)


if __name__ == "__main__":
    main()
