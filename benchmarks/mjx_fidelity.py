"""How far the MJX twin of Push-T is from the pymunk env: open-loop replay and closed-loop policy scores.

    python benchmarks/mjx_fidelity.py --out results/mjx_fidelity.json                 # open loop only
    python benchmarks/mjx_fidelity.py --checkpoint RUN/ckpt --episodes 100 --out F.json  # + closed loop
    python benchmarks/mjx_fidelity.py --checkpoint RUN/ckpt --episodes 500 --workers 16 --warm --out F.json
        # + episodes/s of both backends, compiling and compiled (GPU host: pymunk on its 16 cores)
    python benchmarks/mjx_fidelity.py --sweep --seeds 10 --out sweep.json             # contact-parameter grid
    python benchmarks/mjx_fidelity.py --walls T.npz --out walls.json                  # earlier vs current walls

Open loop: the scripted expert's episodes (s2l_jax/experts) are recorded on pymunk, and their command
sequences are replayed in both backends from the same start state; the block pose error over time is
written to the JSON and plotted next to it. Closed loop: the same policy, keys and seeds on both
backends (the pymunk env through `eval.run.evaluate_policy`, the twin through one jitted scan).
Walls (`--walls`): trajectories from `record_wall_trajectories.py` (random pushes into and across the
walls, and expert episodes) replayed on the earlier twin (half-space walls) and the current one (pymunk's
thin segments): one-step error over contact steps, wall-contact steps among them, and open-loop error.
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
import time
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from s2l_jax.envs import NoiseConfig, pusht
from s2l_jax.envs import mjx_pusht as mp
from s2l_jax.envs import pusht_geometry as geom
from s2l_jax.envs.mjx_pusht_model import parse_physics
from s2l_jax.experts.pusht_expert import run_expert_episode


def expert_commands(seeds: np.ndarray, steps: int, action_noise: float) -> np.ndarray:
    """(B, steps, 2) expert command sequences, padded by holding the last command."""
    out = np.zeros((len(seeds), steps, 2), np.float32)
    for i, s in enumerate(seeds):
        a = run_expert_episode(int(s), action_noise=action_noise)["action"][:steps]
        out[i, : len(a)] = a
        out[i, len(a) :] = a[-1]
    return out


def pre_step_state(b: pusht.PushTBodies) -> np.ndarray:
    """(10,) [agent_xy, agent_velocity, block pose, block origin velocity, ω]: what the twin needs to take
    one step from a pymunk state (`one_step_error`)."""
    # pymunk's body velocity is the centre of gravity's; the twin's slide joints move the origin.
    w = b.block.angular_velocity
    r = np.asarray(b.block.local_to_world(tuple(geom.T_CENTER_OF_GRAVITY))) - np.asarray(b.block.position)
    v_origin = np.asarray(b.block.velocity) + w * np.array([r[1], -r[0]])
    return np.array([*b.agent.position, *b.agent.velocity, *pusht.block_pose(b), *v_origin, w])


def pymunk_replay(seeds: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Block poses (B, T, 3) after each step of `actions` on the pymunk env (no early stop), and the
    state before each step (B, T, 10) (`pre_step_state`)."""
    poses = np.zeros((*actions.shape[:2], 3))
    before = np.zeros((*actions.shape[:2], 10))
    for i, s in enumerate(seeds):
        env = pusht.PushTEnv()
        env.reset(seed=int(s))
        b = env.bodies
        for t, a in enumerate(actions[i]):
            before[i, t] = pre_step_state(b)
            pusht.pd_substeps(b, a)
            poses[i, t] = pusht.block_pose(b)
    return poses, before


def _replay_fn():
    @jax.jit
    def replay(env, init_Bx5, actions_BxTx2):
        def body(data, a_Bx2):
            data = jax.vmap(mp.physics_step, in_axes=(None, 0, 0))(env, data, a_Bx2)
            return data, data.qpos[:, 2:5]

        data = mp.batch_reset(env, init_Bx5).data
        _, poses = jax.lax.scan(body, data, jnp.swapaxes(actions_BxTx2, 0, 1))
        return jnp.swapaxes(poses, 0, 1)

    return replay


def pose_errors(ref_BxTx3: np.ndarray, got_BxTx3: np.ndarray) -> dict[str, np.ndarray]:
    """Per-step position (px), angle (rad) and mean keypoint (px) errors and coverage differences."""
    pos = np.linalg.norm(got_BxTx3[..., :2] - ref_BxTx3[..., :2], axis=-1)
    ang = np.abs((got_BxTx3[..., 2] - ref_BxTx3[..., 2] + np.pi) % (2 * np.pi) - np.pi)
    kp = np.linalg.norm(geom.keypoints(got_BxTx3) - geom.keypoints(ref_BxTx3), axis=-1).mean(-1)
    cov = lambda p: np.array([geom.coverage(q) for q in p.reshape(-1, 3)]).reshape(p.shape[:2])
    return {
        "position": pos,
        "angle": ang,
        "keypoint": kp,
        "coverage": np.abs(cov(got_BxTx3) - cov(ref_BxTx3)),
    }


def _curve(x_BxT: np.ndarray) -> dict[str, list[float]]:
    return {
        "mean": x_BxT.mean(0).tolist(),
        "median": np.median(x_BxT, 0).tolist(),
        "p90": np.quantile(x_BxT, 0.9, 0).tolist(),
    }


def reference(seeds: np.ndarray, steps: int, action_noise: float) -> tuple[np.ndarray, np.ndarray]:
    """The expert's command sequences and the pymunk block poses (and pre-step states) they produce."""
    actions = expert_commands(seeds, steps, action_noise)
    return actions, pymunk_replay(seeds, actions)


def _one_step_fn():
    @jax.jit
    def one_step(env, before_Nx10, actions_Nx2):
        def single(b10, a2):
            data = mp.reset(env, jnp.concatenate([b10[:2], b10[4:7]])).data
            data = data.replace(qvel=jnp.concatenate([b10[2:4], b10[7:10]]))
            return mp.physics_step(env, data, a2).qpos[2:5]

        return jax.vmap(single)(before_Nx10, actions_Nx2)

    return one_step


def one_step_errors(
    env: mp.MJXPushT, actions: np.ndarray, ref, one_step=None
) -> tuple[np.ndarray, np.ndarray]:
    """Per step (B·T,): the twin's mean keypoint error after one control step from pymunk's state before
    it, and pymunk's own keypoint motion over that step (px)."""
    poses, before = ref
    one_step = one_step or _one_step_fn()
    n = actions.shape[0] * actions.shape[1]
    b10 = jnp.asarray(before.reshape(n, 10), jnp.float32)
    got = np.asarray(one_step(env, b10, jnp.asarray(actions.reshape(n, 2))), np.float64)
    want, start = poses.reshape(n, 3), before.reshape(n, 10)[:, 4:7]
    kp = lambda p: geom.keypoints(p)
    err = np.linalg.norm(kp(got) - kp(want), axis=-1).mean(-1)
    motion = np.linalg.norm(kp(want) - kp(start), axis=-1).mean(-1)
    return err, motion


def one_step_error(env: mp.MJXPushT, actions: np.ndarray, ref, one_step=None) -> dict[str, float]:
    """Teacher-forced error: from every pymunk state along the replays, one control step on the twin.

    Free of the chaotic growth of open-loop error, it measures the local model mismatch; reported over
    the steps where pymunk moved the block (contact steps) and as a ratio to pymunk's own motion.
    """
    err, motion = one_step_errors(env, actions, ref, one_step)
    moving = motion > 1e-3
    return {
        "contact_steps": int(moving.sum()),
        "keypoint_error_mean_px": float(err[moving].mean()),
        "keypoint_error_median_px": float(np.median(err[moving])),
        "keypoint_error_p90_px": float(np.quantile(err[moving], 0.9)),
        "pymunk_motion_mean_px": float(motion[moving].mean()),
        "relative_error": float(err[moving].sum() / motion[moving].sum()),
        "idle_step_error_max_px": float(err[~moving].max()) if (~moving).any() else 0.0,
    }


def open_loop(env: mp.MJXPushT, seeds: np.ndarray, actions: np.ndarray, ref, replay=None) -> dict[str, Any]:
    """Open-loop replay errors of the twin `env` against the pymunk poses `ref` for `actions`."""
    steps = actions.shape[1]
    ref = ref[0]
    replay = replay or _replay_fn()
    init = jnp.asarray(mp.initial_states(seeds), jnp.float32)
    t0 = time.time()
    got = np.asarray(jax.block_until_ready(replay(env, init, jnp.asarray(actions))), np.float64)
    err = pose_errors(ref, got)
    summary = {
        k: {f"mean_at_{t}": float(v[:, t - 1].mean()) for t in (10, 50, 100, 200, steps) if t <= steps}
        for k, v in err.items()
    }
    for k, v in err.items():
        summary[k]["mean_over_episode"] = float(v.mean())
    return {
        "seeds": [int(s) for s in seeds],
        "steps": steps,
        "replay_seconds": time.time() - t0,
        "summary": summary,
        "curves": {k: _curve(v) for k, v in err.items()},
    }


# The twins compared on the wall trajectories, as PhysicsParams overrides on top of --physics: the
# earlier default model (preset "earlier": half-space walls) and the current one.
WALL_VARIANTS = "old=earlier;new=default"
OPEN_LOOP_STEPS = (10, 50, 100)


def _quantiles(x: np.ndarray) -> dict[str, float]:
    if not x.size:
        return {"n": 0}
    return {
        "n": int(x.size),
        "median": float(np.median(x)),
        "p90": float(np.quantile(x, 0.9)),
        "mean": float(x.mean()),
        "max": float(x.max()),
    }


def wall_comparison(trajs: dict[str, dict[str, np.ndarray]], variants: dict[str, Any]) -> dict[str, Any]:
    """The twins `variants` ({name: PhysicsParams}) on recorded trajectories (`record_wall_trajectories.py`).

    Per trajectory kind: the one-step (teacher-forced) keypoint error over contact steps (pymunk moved
    the block), split into steps where the block touched a wall in pymunk and the others (and those of
    the former where a corner of the T lay beyond a wall's centre line, before or after), and the
    open-loop keypoint error at steps 10/50/100 replayed from the recorded start states. All kinds go
    through one jitted call per twin (they share the episode length).
    """
    kinds = list(trajs)
    cat = lambda key: np.concatenate([trajs[k][key] for k in kinds])
    actions, before, poses, wall, init = (
        cat(k) for k in ("actions", "before", "poses", "wall_contact", "init")
    )
    owner = np.concatenate([np.full(len(trajs[k]["actions"]), i) for i, k in enumerate(kinds)])
    from record_wall_trajectories import across_wall

    across = across_wall(before[..., 4:7]) | across_wall(poses)  # a corner beyond a wall's centre line
    replay, one_step = _replay_fn(), _one_step_fn()
    out: dict[str, Any] = {"variants": {}, "kinds": {}, "seconds": {}}
    for name, physics in variants.items():
        out["variants"][name] = dataclasses.asdict(physics)
        env = mp.make_env(physics)
        t0 = time.time()
        err, motion = one_step_errors(env, actions, (poses, before), one_step)
        err, motion = err.reshape(wall.shape), motion.reshape(wall.shape)
        got = np.asarray(
            jax.block_until_ready(replay(env, jnp.asarray(init, jnp.float32), jnp.asarray(actions))),
            np.float64,
        )
        out["seconds"][name] = time.time() - t0
        open_kp = pose_errors(poses, got)["keypoint"]
        for i, kind in enumerate(kinds):
            sel = owner == i
            e, moving, w, x = err[sel], motion[sel] > 1e-3, wall[sel], across[sel]
            row = out["kinds"].setdefault(kind, {"episodes": int(sel.sum()), "steps": int(wall.shape[1])})
            row[name] = {
                "one_step_keypoint_px": {
                    "contact": _quantiles(e[moving]),
                    "wall_contact": _quantiles(e[moving & w]),
                    "contact_no_wall": _quantiles(e[moving & ~w]),
                    "across_wall": _quantiles(e[moving & x]),
                    "idle_max": float(e[~moving].max()) if (~moving).any() else 0.0,
                },
                "open_loop_keypoint_px": {
                    f"at_{t}": {
                        "mean": float(open_kp[sel, t - 1].mean()),
                        "median": float(np.median(open_kp[sel, t - 1])),
                    }
                    for t in OPEN_LOOP_STEPS
                    if t <= wall.shape[1]
                },
            }
    return out


def print_wall_table(res: dict[str, Any]) -> None:
    names = list(res["variants"])
    print(
        f"{'one-step keypoint error (px)':<34} |"
        + "|".join(f" {w + ': median / p90 / max':>28} " for w in names)
    )
    for kind, row in res["kinds"].items():
        for subset in ("contact", "wall_contact", "across_wall", "contact_no_wall"):
            cells = []
            for w in names:
                q = row[w]["one_step_keypoint_px"][subset]
                cells.append(f"{q['median']:7.3f} / {q['p90']:6.2f} / {q['max']:6.1f}" if q["n"] else "-")
            n = row[names[0]]["one_step_keypoint_px"][subset]["n"]
            label = f"{kind} {subset} (n={n})"
            print(f"{label:<34} |" + "|".join(f" {c:>28} " for c in cells))
    steps = "/".join(map(str, OPEN_LOOP_STEPS))
    print(
        f"{'open-loop keypoint error, mean (px)':<34} |"
        + "|".join(f" {w + ' at ' + steps:>28} " for w in names)
    )
    for kind, row in res["kinds"].items():
        cells = [
            " / ".join(f"{v['mean']:6.2f}" for v in row[w]["open_loop_keypoint_px"].values()) for w in names
        ]
        label = f"{kind} ({row['episodes']} episodes)"
        print(f"{label:<34} |" + "|".join(f" {c:>28} " for c in cells))


def sweep(env: mp.MJXPushT, seeds: np.ndarray, actions: np.ndarray, ref) -> list[dict[str, Any]]:
    """One-step and open-loop errors over a grid of contact time constants, damping ratios, impedances.

    These are model arrays, not static settings, so one compiled replay serves the whole grid.
    """
    replay, one_step, rows = _replay_fn(), _one_step_fn(), []
    npair = env.model.npair
    for tc, dr, d in itertools.product((0.02, 0.03), (1.0, 2.0, 5.0), (0.8, 0.9, 0.99)):
        model = env.model.replace(
            pair_solref=jnp.tile(jnp.array([tc, dr], jnp.float32), (npair, 1)),
            pair_solimp=jnp.tile(jnp.array([d, d, 0.001, 0.5, 2.0], jnp.float32), (npair, 1)),
        )
        twin = env.replace(model=model)
        res = open_loop(twin, seeds, actions, ref, replay)
        one = one_step_error(twin, actions, ref, one_step)
        rows.append(
            {"solref": [tc, dr], "solimp_d": d, "one_step": one, "open_loop": res["summary"]["keypoint"]}
        )
        print(
            f"solref ({tc}, {dr}) d {d}: one-step keypoint error {one['keypoint_error_mean_px']:.4f} px "
            f"({100 * one['relative_error']:.2f}% of the motion), open loop "
            f"{res['summary']['keypoint']['mean_over_episode']:.2f} px"
        )
    return sorted(rows, key=lambda r: r["one_step"]["keypoint_error_mean_px"])


def closed_loop(
    checkpoint: str, episodes: int, seed: int, physics: str = "", workers: int = 0, warm: bool = False
) -> dict[str, Any]:
    """The policy's score on the same test seeds, key and decisions (its checkpoint's decision rule and
    sampler) on pymunk, its envs stepped in `workers` processes (0: this one), and on the twin with
    PhysicsParams overrides `physics`. Each backend's `seconds` include compiling; with `warm`, the same
    evaluation runs again and `seconds_warm` times it compiled."""
    from s2l_jax.eval.run import EvalSetup, evaluate_policy
    from s2l_jax.policies.decision import DecisionRule, Sampler
    from s2l_jax.train.checkpoint import load_policy

    policy, params, config = load_policy(checkpoint)
    rule = DecisionRule.from_config(config.eval.get("rule", {}))
    sampler = Sampler.from_config(config.eval.get("sampler", {}))
    out: dict[str, Any] = {"checkpoint": checkpoint, "context": policy.spec.context, "workers": workers}
    for name, setup in (
        ("pymunk", EvalSetup(config.task, episodes, seed=seed, workers=workers or None)),
        ("mjx", EvalSetup(config.task, episodes, seed=seed, backend="mjx", physics=physics)),
    ):
        for suffix in ("", "_warm") if warm else ("",):  # the first call compiles, a second does not
            t0 = time.time()
            res = evaluate_policy(policy, params, setup, NoiseConfig(), rule, sampler)
            seconds = time.time() - t0
            out[name] = {**out.get(name, {}), **res, f"seconds{suffix}": seconds}
            out[name][f"episodes_per_s{suffix}"] = episodes / seconds
    a, b = np.array(out["pymunk"]["scores"]), np.array(out["mjx"]["scores"])
    out["score_gap"] = float(b.mean() - a.mean())
    out["per_seed_score_correlation"] = float(np.corrcoef(a, b)[0, 1]) if a.std() and b.std() else None
    out["per_seed_abs_score_diff_mean"] = float(np.abs(a - b).mean())
    return out


def plot(res: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(12, 3.2))
    for ax, key, unit in zip(axes, ("position", "angle", "keypoint"), ("px", "rad", "px")):
        c = res["open_loop"]["curves"][key]
        t = np.arange(1, len(c["mean"]) + 1)
        for stat in ("mean", "median", "p90"):
            ax.plot(t, c[stat], label=stat)
        ax.set_xlabel("control step")
        ax.set_ylabel(f"{key} error ({unit})")
        ax.set_yscale("symlog", linthresh=0.1 if unit == "px" else 1e-3)
        ax.legend(fontsize=7)
    fig.suptitle(f"MJX twin vs pymunk, open-loop expert replay ({len(res['open_loop']['seeds'])} seeds)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def walls_main(npz: str, variants: dict[str, Any], out: Path) -> None:
    import record_wall_trajectories as rec

    path = Path(npz)
    if not path.exists():
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(path, **rec.record(16, 8, 120))
    with np.load(path) as z:
        flat = dict(z)
    res: dict[str, Any] = {"device": str(jax.devices()[0]), "trajectories": str(path)}
    res["recorded"] = rec.summary(flat)
    res.update(wall_comparison(rec.load(path), variants))
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(res, indent=1))
    print(
        f"device: {res['device']}; trajectories {path}: "
        + ", ".join(
            f"{k} {v['episodes']}x{v['steps']} ({v['wall_contact_steps']} wall-contact steps)"
            for k, v in res["recorded"].items()
        )
    )
    print(
        "; ".join(
            f"{k}: walls={p.walls}, eulerdamp={p.eulerdamp}, max_contacts={p.max_contacts}"
            for k, p in variants.items()
        )
    )
    print_wall_table(res)
    print(f"wrote {out}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", required=True, help="JSON path (a .png plot is written beside it)")
    ap.add_argument("--seeds", type=int, default=20, help="open-loop expert episodes (test seeds 100000+i)")
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--action-noise", type=float, default=0.0, help="px std on the expert's commands")
    ap.add_argument("--checkpoint", default=None, help="a policy checkpoint for the closed-loop check")
    ap.add_argument("--episodes", type=int, default=100, help="closed-loop episodes (test seeds)")
    ap.add_argument("--seed", type=int, default=0, help="policy sampling key")
    ap.add_argument("--workers", type=int, default=0, help="closed loop: pymunk env processes (0: this one)")
    ap.add_argument("--warm", action="store_true", help="closed loop: time a second, compiled evaluation too")
    ap.add_argument("--sweep", action="store_true", help="grid over contact parameters (open loop)")
    ap.add_argument(
        "--semi-implicit", action="store_true", help="PhysicsParams.pymunk_order=False (MuJoCo's order)"
    )
    ap.add_argument(
        "--solref", type=float, nargs=2, default=None, help="contact time constant, damping ratio"
    )
    ap.add_argument(
        "--physics", default="", help="PhysicsParams overrides, e.g. 'timestep=0.02,iterations=4'"
    )
    ap.add_argument(
        "--walls",
        default=None,
        metavar="NPZ",
        help="instead: the --wall-variants twins on the trajectories of record_wall_trajectories.py "
        "(recorded with its defaults if the file is missing); --out gets their comparison (name it other "
        "than mjx_fidelity*.json: the results table reads those as open-loop reports)",
    )
    ap.add_argument(
        "--wall-variants",
        default=WALL_VARIANTS,
        help="';'-separated NAME=OVERRIDES twins for --walls, each on top of --physics",
    )
    args = ap.parse_args()

    def physics_with(overrides: str = ""):
        p = parse_physics(",".join(o for o in (args.physics, overrides) if o not in ("", "default")))
        p = dataclasses.replace(p, pymunk_order=not args.semi_implicit)
        return dataclasses.replace(p, solref=tuple(args.solref)) if args.solref else p

    if args.walls:
        named = [v.partition("=") for v in args.wall_variants.split(";")]
        walls_main(args.walls, {n: physics_with(o) for n, _, o in named}, Path(args.out))
        return
    physics = physics_with()
    env = mp.make_env(physics)
    seeds = 100_000 + np.arange(args.seeds)
    res: dict[str, Any] = {"device": str(jax.devices()[0])}
    res["physics"] = {k: getattr(env.params, k) for k in env.params.__dataclass_fields__}
    t0 = time.time()
    actions, ref = reference(seeds, args.steps, args.action_noise)
    res["reference_seconds"] = time.time() - t0
    res["open_loop"] = open_loop(env, seeds, actions, ref)
    res["open_loop"]["action_noise"] = args.action_noise
    res["one_step"] = one_step_error(env, actions, ref)
    if args.sweep:
        res["sweep"] = sweep(env, seeds, actions, ref)
    if args.checkpoint:
        if args.semi_implicit or args.solref:
            raise SystemExit("error: the closed-loop check takes --physics overrides only")
        res["closed_loop"] = closed_loop(
            args.checkpoint, args.episodes, args.seed, args.physics, args.workers, args.warm
        )
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(res, indent=1))
    plot(res, out.with_suffix(".png"))
    s = res["open_loop"]["summary"]
    print(f"device: {res['device']}")
    print(f"{'open loop (mean over seeds)':<30} | " + " | ".join(f"{k:>10}" for k in s["keypoint"]))
    for k, v in s.items():
        print(f"{k:<30} | " + " | ".join(f"{x:10.3f}" for x in v.values()))
    o = res["one_step"]
    print(
        f"one-step (teacher-forced) keypoint error over {o['contact_steps']} contact steps: mean "
        f"{o['keypoint_error_mean_px']:.4f} px, p90 {o['keypoint_error_p90_px']:.4f} px, "
        f"{100 * o['relative_error']:.2f}% of pymunk's motion ({o['pymunk_motion_mean_px']:.2f} px/step)"
    )
    if args.checkpoint:
        c = res["closed_loop"]
        for name in ("pymunk", "mjx"):
            r = c[name]
            print(
                f"closed loop {name:<7}: score {r['mean_score']:.3f} ± {r['mean_score_ci95']:.3f}, "
                f"success {r['success_rate']:.2f}, n {r['n_episodes']}, {r['seconds']:.1f} s"
                + (f" ({r['seconds_warm']:.1f} s compiled)" if "seconds_warm" in r else "")
            )
        print(f"score gap (mjx − pymunk): {c['score_gap']:+.3f}")
    print(f"wrote {out} and {out.with_suffix('.png')}")


if __name__ == "__main__":
    main()
