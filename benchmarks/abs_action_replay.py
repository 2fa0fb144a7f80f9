"""How closely absolute OSC actions, converted from a delta demo, retrace it in robosuite Lift.

    python benchmarks/abs_action_replay.py --steps 20 100 --out results/cpu_2core/abs_action_replay.json

For each length: a random small-delta demo (Panda, OSC_POSE, 20 Hz) is recorded with its sim states,
converted by `delta_to_abs_actions`, and replayed open-loop in an env whose OSC takes absolute world-frame
goals, from the demo's first state. Reported: end-effector position/orientation error of that replay, the
same for a replay of the original delta actions (the floor: restoring a state does not restore the
solver's warm start or the controller's cached kinematics), and one-step errors from each recorded state.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from s2l_jax.data.robomimic_abs_actions import delta_to_abs_actions, make_robosuite_env
from s2l_jax.geometry.rotation6d import rot6d_action_to_axis_angle


def _pose(obs) -> tuple[np.ndarray, np.ndarray]:
    return np.asarray(obs["robot0_eef_pos"]), np.asarray(obs["robot0_eef_quat"])


def _angle(q1: np.ndarray, q2: np.ndarray) -> np.ndarray:
    return 2 * np.arccos(np.clip(np.abs(np.sum(q1 * q2, axis=-1)), 0, 1))


def _replay(env, start_state, actions):
    env.reset()
    env.sim.set_state_from_flattened(start_state)
    env.sim.forward()
    poses = [_pose(env.step(a)[0]) for a in actions]
    return np.array([p for p, _ in poses]), np.array([q for _, q in poses])


def _one_step(env, states, actions, target):
    errs = []
    for s, a, p in zip(states, actions, target, strict=True):
        env.sim.set_state_from_flattened(s)
        env.sim.forward()
        errs.append(np.linalg.norm(_pose(env.step(a)[0])[0] - p))
    return float(np.max(errs))


def measure(steps: int, seed: int, meta: dict) -> dict:
    delta_env = make_robosuite_env(meta)
    abs_env = make_robosuite_env(meta, {"input_type": "absolute", "input_ref_frame": "world"})
    np.random.seed(seed)  # noqa: NPY002 -- robosuite's placement and joint noise use the global generator
    delta_env.reset()
    rng = np.random.default_rng(seed)
    states, actions, pos, quat = [], [], [], []
    for t in range(steps):
        a = np.concatenate([rng.uniform(-0.3, 0.3, 6), [1.0 if t >= steps // 2 else -1.0]])
        states.append(delta_env.sim.get_state().flatten())
        actions.append(a)
        p, q = _pose(delta_env.step(a)[0])
        pos.append(p)
        quat.append(q)
    states, actions, pos, quat = map(np.array, (states, actions, pos, quat))
    t0 = time.perf_counter()
    abs7 = rot6d_action_to_axis_angle(delta_to_abs_actions(states, actions, meta, env=delta_env))
    convert_s = time.perf_counter() - t0
    abs_pos, abs_quat = _replay(abs_env, states[0], abs7)
    delta_pos, delta_quat = _replay(delta_env, states[0], actions)
    err = lambda p: float(np.linalg.norm(p - pos, axis=1).max())
    return {
        "steps": steps,
        "seed": seed,
        "eef_travel_m": float(np.linalg.norm(np.diff(pos, axis=0), axis=1).sum()),
        "abs_replay_max_pos_err_m": err(abs_pos),
        "abs_replay_max_ori_err_rad": float(_angle(abs_quat, quat).max()),
        "delta_replay_max_pos_err_m": err(delta_pos),
        "delta_replay_max_ori_err_rad": float(_angle(delta_quat, quat).max()),
        "abs_one_step_max_pos_err_m": _one_step(abs_env, states, abs7, pos),
        "delta_one_step_max_pos_err_m": _one_step(delta_env, states, actions, pos),
        "convert_seconds": convert_s,
    }


def main() -> None:
    from robosuite.controllers import load_composite_controller_config

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, nargs="+", default=[20, 100])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--out", default=None)
    args = parser.parse_args()
    controller = load_composite_controller_config(robot="Panda")
    meta = {"env_name": "Lift", "type": 1,
            "env_kwargs": {"robots": ["Panda"], "control_freq": 20, "controller_configs": controller}}  # fmt: skip
    rows = [measure(n, s, meta) for n in args.steps for s in args.seeds]
    for r in rows:
        print(json.dumps(r))
    if args.out:
        with open(args.out, "w") as f:
            json.dump({"task": "Lift", "robot": "Panda", "controller": "OSC_POSE", "runs": rows}, f, indent=1)


if __name__ == "__main__":
    main()
