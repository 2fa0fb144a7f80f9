"""Delta → absolute OSC actions: replaying the absolute goals retraces the delta demo (robosuite Lift)."""

import numpy as np
import pytest

pytest.importorskip("robosuite")

from robosuite.controllers import load_composite_controller_config

from s2l_jax.data.dataset_formats import load_training_replay
from s2l_jax.data.robomimic_abs_actions import _arm_configs, delta_to_abs_actions, make_robosuite_env
from s2l_jax.data.robomimic_hdf5 import write_robomimic_hdf5
from s2l_jax.geometry.rotation6d import rot6d_action_to_axis_angle, rot6d_to_matrix

STEPS = 20
# Measured on these 20 random steps (12 cm of eef travel): 0.47 mm (benchmarks/abs_action_replay.py,
# results/cpu_2core/abs_action_replay.json). Restoring a MuJoCo state does not restore the solver's warm
# start, so any replay from a restored state drifts; one step from each recorded state errs by 1.6e-5 m
# with the absolute goals and 3.6e-5 m with the original delta actions.
REPLAY_TOL_M = 2e-3
PER_STEP_TOL_M = 1e-4


def _meta():
    controller = load_composite_controller_config(robot="Panda")  # OSC_POSE arm, delta input
    return {"env_name": "Lift", "type": 1,
            "env_kwargs": {"robots": ["Panda"], "control_freq": 20, "controller_configs": controller}}  # fmt: skip


def _eef(obs):
    return np.asarray(obs["robot0_eef_pos"])


def _restored_eef(env, states):
    out = []
    for state in states:
        env.sim.set_state_from_flattened(state)
        env.sim.forward()
        out.append(_eef(env._get_observations(force_update=True)))
    return np.array(out)


def test_absolute_replay_matches_delta_demo(tmp_path):
    meta = _meta()
    env = make_robosuite_env(meta)
    legacy_rng = np.random.get_state()  # noqa: NPY002
    np.random.seed(0)  # noqa: NPY002 -- robosuite draws the cube placement and joint noise from numpy's global generator
    env.reset()
    np.random.set_state(legacy_rng)  # noqa: NPY002
    rng = np.random.default_rng(0)
    states, actions, eef = [], [], []
    for t in range(STEPS):
        a = np.concatenate([rng.uniform(-0.3, 0.3, 6), [1.0 if t >= STEPS // 2 else -1.0]])
        states.append(env.sim.get_state().flatten())
        actions.append(a)
        eef.append(_eef(env.step(a)[0]))
    states, actions, eef = np.array(states), np.array(actions), np.array(eef)

    abs10 = delta_to_abs_actions(states, actions, meta, env=env)
    with pytest.raises(ValueError, match="different robosuite model"):
        delta_to_abs_actions(states[:, :-1], actions, meta, env=env)
    assert abs10.shape == (STEPS, 10)
    np.testing.assert_array_equal(abs10[:, 9], actions[:, 6])  # gripper passes through
    mats = rot6d_to_matrix(abs10[:, 3:9])
    np.testing.assert_allclose(
        mats @ np.swapaxes(mats, 1, 2), np.broadcast_to(np.eye(3), mats.shape), atol=1e-9
    )
    # goal = eef position when the action was given + 5 cm per unit of delta (OSC_POSE output_max)
    np.testing.assert_allclose(abs10[:, :3], _restored_eef(env, states) + 0.05 * actions[:, :3], atol=1e-9)

    absolute = make_robosuite_env(meta, {"input_type": "absolute", "input_ref_frame": "world"})
    absolute.reset()
    absolute.sim.set_state_from_flattened(states[0])
    absolute.sim.forward()
    replayed = np.array([_eef(absolute.step(a)[0]) for a in rot6d_action_to_axis_angle(abs10)])
    err = np.linalg.norm(replayed - eef, axis=1)
    travel = np.linalg.norm(np.diff(eef, axis=0), axis=1).sum()
    assert travel > 0.05 and err.max() < REPLAY_TOL_M, (err.max(), travel)

    per_step = []
    for t in range(STEPS - 1):
        absolute.sim.set_state_from_flattened(states[t])
        absolute.sim.forward()
        step_eef = _eef(absolute.step(rot6d_action_to_axis_angle(abs10[t]))[0])
        per_step.append(np.linalg.norm(step_eef - eef[t]))
    assert max(per_step) < PER_STEP_TOL_M, max(per_step)

    # the same conversion through the training loader (states and env_args read from the hdf5)
    obs = {"object": np.zeros((STEPS, 10)), "robot0_eef_pos": eef, "robot0_eef_quat": np.zeros((STEPS, 4)),
           "robot0_gripper_qpos": np.zeros((STEPS, 2))}  # fmt: skip
    path = write_robomimic_hdf5(
        tmp_path / "lift.hdf5", [{"obs": obs, "actions": actions, "states": states}], meta
    )
    replay = load_training_replay({"path": path, "format": "robomimic_hdf5", "abs_action": True})
    np.testing.assert_allclose(replay.data["action"], abs10.astype(np.float32), atol=1e-6)


def test_robosuite_1_2_controller_config_is_upgraded():
    old = {
        "type": "OSC_POSE",
        "control_delta": True,
        "damping": 2,
        "kp": 150,
        "output_max": [0.05] * 3 + [0.5] * 3,
    }
    config = _arm_configs(old, "Panda", ("right",))
    right = config["body_parts"]["right"]
    assert config["type"] == "BASIC" and right["type"] == "OSC_POSE" and right["gripper"] == {"type": "GRIP"}
    assert right["input_type"] == "delta" and right["damping_ratio"] == 2 and "control_delta" not in right
