"""Records Push-T trajectories on the pymunk env whose pushes reach the walls (for the MJX twin's wall checks).

    python benchmarks/record_wall_trajectories.py --out /tmp/mjx_walls/trajectories.npz
    python benchmarks/record_wall_trajectories.py --random 32 --expert 16 --steps 150 --out T.npz

Two kinds of target sequences, both run on `s2l_jax/envs/pusht.py` (DP's env) from `reset(seed)`:
- `random` (seeds 200000+i): strokes that carry the block towards a random point of a random wall and
  keep pushing past it to the edge of the action range [0, 512]², then hold there, so that the kinematic
  agent squeezes the T into the wall and partly across it; mixed with random jumps of the target. The
  strokes are aimed from the current block pose, so every sequence is fixed once recorded (a replay needs
  no feedback).
- `expert` (test seeds 100000+i): the scripted expert's commands (`run_expert_episode`), padded by holding
  the last command and replayed without early stopping, as `mjx_fidelity.py` replays them.

Saved per kind K, with B episodes of T steps: K_seeds (B,), K_init (B, 5) the start state [agent_xy,
block_xy, angle] after `reset`, K_actions (B, T, 2) the targets, K_before (B, T, 10) the state before each
step (`mjx_fidelity.pre_step_state`), K_poses (B, T, 3) the block pose after each step, and
K_wall_contact (B, T) whether the block touched a wall in any substep of the step.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np
import pymunk
from mjx_fidelity import expert_commands, pre_step_state

from s2l_jax.envs import pusht
from s2l_jax.envs import pusht_geometry as geom

ACTION_LO, ACTION_HI = 0.0, 512.0
WALL_LO, WALL_HI = 5.0, 506.0  # the segments' centre lines (radius 2)


def _touches_wall(block: pymunk.Body) -> bool:
    hit = []
    block.each_arbiter(lambda arb: hit.append(any(isinstance(s, pymunk.Segment) for s in arb.shapes)))
    return any(hit)


def step_recorded(bodies: pusht.PushTBodies, action: np.ndarray) -> bool:
    """One control step towards `action` (exactly `pusht.pd_substeps`, one substep at a time); True if
    the block touched a wall after any substep."""
    wall = False
    for _ in range(pusht.SIM_HZ // pusht.CONTROL_HZ):
        pusht.pd_substeps(bodies, action, n_substeps=1)
        wall = wall or _touches_wall(bodies.block)
    return wall


def _new_episode(seed: int) -> pusht.PushTBodies:
    bodies = pusht.make_space()
    pusht.set_bodies_state(bodies, pusht.initial_state(seed))  # = PushTEnv.reset(seed)
    return bodies


def _wall_point(rng: np.random.Generator) -> np.ndarray:
    side, u = rng.integers(4), rng.uniform(40.0, 470.0)
    return np.array([(WALL_LO, u), (WALL_HI, u), (u, WALL_LO), (u, WALL_HI)][side])


def wall_stroke_targets(bodies: pusht.PushTBodies, rng: np.random.Generator):
    """Yields the targets of one random move from the current state: a jump (1–3 steps at a uniform
    point) with probability 0.2, else a wall stroke: approach a point 85–115 px behind the block's centre
    on the line to a wall point (± 35 px sideways), settle, push along the line at 8–60 px per step until
    the target leaves the action range, clip it there and hold 3–14 steps."""
    if rng.random() < 0.2:
        target = rng.uniform(ACTION_LO, ACTION_HI, 2)
        for _ in range(rng.integers(1, 4)):
            yield target
        return
    centre = np.asarray(bodies.block.local_to_world(tuple(geom.T_CENTER_OF_GRAVITY)))
    d = _wall_point(rng) - centre
    d /= max(np.linalg.norm(d), 1e-6)
    side = np.array([-d[1], d[0]])
    start = centre - d * rng.uniform(85.0, 115.0) + side * rng.uniform(-35.0, 35.0)
    start = np.clip(start, ACTION_LO, ACTION_HI)
    for _ in range(rng.integers(6, 10)):  # the PD agent settles in ~6 steps
        yield start
    speed, k = rng.uniform(8.0, 60.0), 1
    while True:
        target = start + d * speed * k
        if ((target < ACTION_LO) | (target > ACTION_HI)).any():
            break
        yield target
        k += 1
    for _ in range(rng.integers(3, 15)):
        yield np.clip(target, ACTION_LO, ACTION_HI)


def record_random(seeds: np.ndarray, steps: int) -> dict[str, np.ndarray]:
    """`random` trajectories (see the module doc), one generator per seed."""
    out = _empty(len(seeds), steps)
    for i, seed in enumerate(seeds):
        bodies, rng = _new_episode(int(seed)), np.random.default_rng([int(seed), 4241])
        out["init"][i] = [*bodies.agent.position, *pusht.block_pose(bodies)]
        t = 0
        while t < steps:
            for target in wall_stroke_targets(bodies, rng):
                if t == steps:
                    break
                _record_step(out, i, t, bodies, np.asarray(target, np.float32))
                t += 1
    return out


def record_expert(seeds: np.ndarray, steps: int) -> dict[str, np.ndarray]:
    """`expert` trajectories: the expert's commands replayed on a fresh env, without early stopping."""
    actions = expert_commands(seeds, steps, 0.0)
    out = _empty(len(seeds), steps)
    for i, seed in enumerate(seeds):
        bodies = _new_episode(int(seed))
        out["init"][i] = [*bodies.agent.position, *pusht.block_pose(bodies)]
        for t in range(steps):
            _record_step(out, i, t, bodies, actions[i, t])
    return out


def _empty(b: int, steps: int) -> dict[str, np.ndarray]:
    return {
        "init": np.zeros((b, 5)),
        "actions": np.zeros((b, steps, 2), np.float32),
        "before": np.zeros((b, steps, 10)),
        "poses": np.zeros((b, steps, 3)),
        "wall_contact": np.zeros((b, steps), bool),
    }


def _record_step(out: dict[str, np.ndarray], i: int, t: int, bodies, action: np.ndarray) -> None:
    out["actions"][i, t] = action
    out["before"][i, t] = pre_step_state(bodies)
    # the replayed action is the float32 one (what the twin receives)
    out["wall_contact"][i, t] = step_recorded(bodies, action.astype(np.float64))
    out["poses"][i, t] = pusht.block_pose(bodies)


def record(n_random: int, n_expert: int, steps: int) -> dict[str, np.ndarray]:
    """Both kinds, as the flat dict that is saved (keys `random_*`, `expert_*`)."""
    flat: dict[str, np.ndarray] = {}
    for kind, n, base, fn in (
        ("random", n_random, 200_000, record_random),
        ("expert", n_expert, 100_000, record_expert),
    ):
        if n <= 0:
            continue
        seeds = base + np.arange(n)
        flat[f"{kind}_seeds"] = seeds
        flat.update({f"{kind}_{k}": v for k, v in fn(seeds, steps).items()})
    return flat


def load(path: str | Path) -> dict[str, dict[str, np.ndarray]]:
    """{kind: {seeds, init, actions, before, poses, wall_contact}} from a saved file."""
    with np.load(path) as z:
        kinds = sorted({k.split("_", 1)[0] for k in z.files})
        return {
            kind: {k.split("_", 1)[1]: z[k] for k in z.files if k.startswith(kind + "_")} for kind in kinds
        }


def across_wall(poses: np.ndarray) -> np.ndarray:
    """(...) True where a corner of the T at block pose (..., 3) lies beyond a wall's centre line."""
    corners = np.concatenate([geom.local_to_world(v, poses) for v in geom.T_POLYGONS], -2)
    return ((corners < WALL_LO) | (corners > WALL_HI)).any((-1, -2))


def summary(flat: dict[str, np.ndarray]) -> dict[str, Any]:
    """Per kind: episodes, steps, and the share of steps with wall contact and with block motion."""
    out = {}
    for kind in ("random", "expert"):
        if f"{kind}_seeds" not in flat:
            continue
        before, poses = flat[f"{kind}_before"], flat[f"{kind}_poses"]
        motion = np.linalg.norm(geom.keypoints(poses) - geom.keypoints(before[..., 4:7]), axis=-1).mean(-1)
        wall = flat[f"{kind}_wall_contact"]
        out[kind] = {
            "episodes": int(wall.shape[0]),
            "steps": int(wall.shape[1]),
            "wall_contact_steps": int(wall.sum()),
            "episodes_with_wall_contact": int(wall.any(1).sum()),
            "moving_steps": int((motion > 1e-3).sum()),
            "block_across_wall_steps": int(across_wall(poses).sum()),
        }
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", required=True, help=".npz path (a .json summary is written beside it)")
    ap.add_argument("--random", type=int, default=16, help="random wall-stroke episodes")
    ap.add_argument("--expert", type=int, default=8, help="expert episodes")
    ap.add_argument("--steps", type=int, default=120, help="control steps per episode")
    args = ap.parse_args()
    flat = record(args.random, args.expert, args.steps)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(out, **flat)
    s = summary(flat)
    out.with_suffix(".json").write_text(json.dumps(s, indent=1))
    for kind, v in s.items():
        print(
            f"{kind:<7} {v['episodes']} episodes x {v['steps']} steps: wall contact on {v['wall_contact_steps']} "
            f"steps ({v['episodes_with_wall_contact']} episodes), block moving on {v['moving_steps']}"
        )
    print(f"wrote {out} ({out.stat().st_size / 1024:.0f} KiB)")


if __name__ == "__main__":
    main()
