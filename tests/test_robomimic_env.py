"""RoboMimic envs on robosuite: dims, both action modes, seeded resets, worker batching, noise, errors."""

import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip("robosuite")

from s2l_jax.envs import NoiseConfig, make_batched_env, task_spec
from s2l_jax.envs import robomimic_tasks as rt
from s2l_jax.envs.worker_pool import ProcessBatchedEnv
from s2l_jax.geometry.rotation6d import matrix_to_rot6d, rot6d_to_matrix

OBS_DIMS = {"lift": 19, "can": 23, "square": 23}


def _wiggle(t: int) -> np.ndarray:
    return np.array([0.4 * np.sin(t / 3), 0.3 * np.cos(t / 4), -0.2, 0.0, 0.05, -0.1, 1.0 if t > 4 else -1.0])


@pytest.mark.parametrize("task", ["lift", "can", "square"])
def test_obs_dims_and_both_action_modes(task):
    delta, absolute = rt.make_env(task, "delta"), rt.make_env(task, "abs")
    obs_d, obs_a = delta.reset(seed=1), absolute.reset(seed=1)
    assert obs_d.shape == obs_a.shape == (OBS_DIMS[task],)
    np.testing.assert_array_equal(obs_d, obs_a)
    # the observation is object | eef pos | eef quat | gripper qpos, in that order
    np.testing.assert_allclose(obs_d[-9:-6], delta.eef_pose()[0], atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(obs_d[-6:-2]), 1.0, atol=1e-6)
    np.testing.assert_allclose(obs_d[:3], delta.object_pose()[0], atol=1e-9)
    assert task_spec(task).action_dim == 7 and task_spec(f"{task}_abs").action_dim == 10
    start = delta.eef_pose()[0]
    for _ in range(6):
        obs_d, reward, done, info = delta.step(np.array([1.0, 0, 0, 0, 0, 0, -1.0]))
    assert reward == 0.0 and not done and info["abs_action"].shape == (10,)
    moved = delta.eef_pose()[0] - start
    assert moved[0] > 0.05 and abs(moved[1]) < 0.01  # +x delta moves the eef along +x
    # an absolute target 5 cm above the start is reached within a few cm in 20 steps
    goal = absolute.controller_target()
    goal[2] += 0.05
    for _ in range(20):
        obs_a, _, _, _ = absolute.step(goal)
    np.testing.assert_allclose(absolute.eef_pose()[0], goal[:3], atol=0.01)


def test_rot6d_round_trip_and_gram_schmidt():
    rng = np.random.default_rng(0)
    q, _ = np.linalg.qr(rng.normal(size=(5, 3, 3)))
    q *= np.sign(np.linalg.det(q))[:, None, None]  # proper rotations
    r6 = matrix_to_rot6d(q)
    assert r6.shape == (5, 6)
    np.testing.assert_allclose(r6[:, :3], q[:, 0, :])
    np.testing.assert_allclose(rot6d_to_matrix(r6), q, atol=1e-12)
    np.testing.assert_allclose(rot6d_to_matrix(2.0 * r6), q, atol=1e-12)  # scale-free
    np.testing.assert_allclose(rot6d_to_matrix([1, 0, 0, 1, 1, 0]), np.eye(3), atol=1e-12)


def test_reset_is_deterministic_per_seed():
    a, b = rt.make_env("lift"), rt.make_env("lift")
    first = a.reset(seed=7)
    for t in range(10):
        a.step(_wiggle(t))
    np.testing.assert_array_equal(a.reset(seed=7), first)  # after an episode
    np.testing.assert_array_equal(b.reset(seed=7), first)  # in another instance
    other = a.reset(seed=8)
    assert np.abs(other[:3] - first[:3]).max() > 1e-3  # another seed places the cube elsewhere
    state = np.random.get_state()[1].copy()  # noqa: NPY002 (the caller's global RNG is left alone)
    a.reset(seed=9)
    np.testing.assert_array_equal(np.random.get_state()[1], state)  # noqa: NPY002


def test_errors_unknown_task_and_wrong_action_shape():
    with pytest.raises(ValueError, match="unknown task 'cube'"):
        make_batched_env("cube", 2)
    with pytest.raises(ValueError, match="unknown action mode"):
        rt.make_env("lift", "velocity")
    env = rt.make_env("lift")
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"expects an action of shape \(7,\)"):
        env.step(np.zeros(10))


def _check_workers_equal_serial(parallel: ProcessBatchedEnv) -> None:
    seeds = [3, 11]
    serial = make_batched_env("can", 2, num_workers=0)
    with parallel:
        assert isinstance(parallel, ProcessBatchedEnv) and parallel.num_workers == 2
        np.testing.assert_array_equal(serial.reset(seeds), parallel.reset(seeds))
        for t in range(12):
            actions = np.stack([_wiggle(t), -_wiggle(t)])
            out_s, out_p = serial.step(actions), parallel.step(actions)
            np.testing.assert_array_equal(out_s[0], out_p[0])
            np.testing.assert_array_equal(out_s[3]["abs_action"], out_p[3]["abs_action"])
        assert parallel.length.tolist() == [12, 12]
        np.testing.assert_array_equal(parallel.envs[1].observation(), serial.envs[1].observation())
        with pytest.raises(ValueError, match=r"actions must be \(B=2, A=7\)"):
            parallel.step(np.zeros((2, 10)))
        procs = list(parallel._procs)
    assert procs and not any(p.is_alive() for p in procs)
    with pytest.raises(ValueError, match="closed"):
        parallel.step(np.zeros((2, 7)))


def test_forkserver_workers_equal_serial_envs_and_shut_down():
    env = ProcessBatchedEnv(
        rt.make_env, 2, {"task": "can"}, num_workers=2, action_dim=7, start_method="forkserver"
    )
    assert env.max_steps == 400  # read from the worker's env
    _check_workers_equal_serial(env)


@pytest.mark.slow
def test_spawned_workers_equal_serial_envs_and_shut_down():
    # each spawned worker imports everything afresh: ~10 s idle, a minute or more on a loaded 2-core machine
    _check_workers_equal_serial(
        ProcessBatchedEnv(rt.make_env, 2, {"task": "can"}, num_workers=2, action_dim=7, start_method="spawn")
    )


def test_noise_perturbs_only_the_position_and_push_moves_the_object():
    plain = make_batched_env("lift", 1, num_workers=0)
    noisy = make_batched_env("lift", 1, NoiseConfig(kind="gaussian", level=0.1, seed=1), num_workers=0)
    plain.reset([4])
    noisy.reset([4])
    action = _wiggle(0)[None]
    _, _, _, info = noisy.step(action)
    diff = info["executed_action"] - action
    assert np.abs(diff[0, :3]).min() > 1e-4 and np.abs(diff[0, 3:]).max() == 0.0
    pushed = make_batched_env(
        "lift", 1, NoiseConfig(kind="push", level=1.0, push_distance=20.0), num_workers=0
    )
    pushed.reset([4])
    after, _, _, _ = pushed.step(np.zeros((1, 7)))
    reference, _, _, _ = plain.step(np.zeros((1, 7)))
    moved = np.linalg.norm(after[0, :2] - reference[0, :2])
    assert 0.015 < moved < 0.025  # push_distance is in mm for robomimic: 20 mm
    assert abs(after[0, 2] - reference[0, 2]) < 0.003  # in the table plane


def test_robosuite_imports_without_its_start_up_warnings():
    # robosuite warns while it imports (no private macro file, optional robots and IK missing); a fresh
    # process building an env shows none of it, and robosuite's errors still get through
    code = (
        "import logging\n"
        "from s2l_jax.envs.robomimic import RobomimicEnv\n"
        "RobomimicEnv('lift').reset(0)\n"
        "logging.getLogger('robosuite_logs').error('an error shows')\n"
    )
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    assert "WARNING" not in run.stdout + run.stderr
    assert "an error shows" in run.stdout + run.stderr
