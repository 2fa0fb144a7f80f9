"""ProcessBatchedEnv with toy envs: bookkeeping like BatchedEnv, worker errors surface, clean shutdown."""

import numpy as np
import pytest

from s2l_jax.envs.batched import BatchedEnv
from s2l_jax.envs.worker_pool import ProcessBatchedEnv, WorkerError


class CounterEnv:
    """obs = [seed, t]; done after `seed % 3 + 2` steps; an action of 99 raises."""

    max_steps = 10

    def reset(self, seed=None):
        self.seed, self.t = int(seed), 0
        return np.array([self.seed, 0.0])

    def step(self, action):
        if action[0] == 99:
            raise RuntimeError("boom in the env")
        self.t += 1
        done = self.t >= self.seed % 3 + 2
        return np.array([self.seed, self.t + action[0]]), float(done), done, {"success": done}

    def observation(self):
        return np.array([self.seed, float(self.t)])


def _pool(batch=5, workers=2):
    return ProcessBatchedEnv(CounterEnv, batch, num_workers=workers, action_dim=1, start_method="forkserver")


def test_pool_matches_in_process_batched_env():
    seeds = [0, 1, 2, 3, 4]
    serial = BatchedEnv(CounterEnv, 5)
    with _pool() as pool:
        assert pool.num_workers == 2 and pool.max_steps == 10
        np.testing.assert_array_equal(pool.reset(seeds), serial.reset(seeds))
        for t in range(5):
            a = np.full((5, 1), 0.5 * t)
            for x, y in zip(pool.step(a), serial.step(a)):
                if isinstance(x, dict):
                    assert x.keys() == y.keys() and all(np.array_equal(x[k], y[k]) for k in x)
                else:
                    np.testing.assert_array_equal(x, y)
        assert pool.length.tolist() == [2, 3, 4, 2, 3]  # each env froze when it was done
        np.testing.assert_array_equal(pool.envs[2].observation(), [2.0, 4.0])


def test_worker_errors_surface_and_the_pool_stays_usable():
    with _pool(batch=4, workers=2) as pool:
        pool.reset([0, 1, 2, 3])
        actions = np.zeros((4, 1))
        actions[3] = 99
        with pytest.raises(WorkerError, match="boom in the env"):
            pool.step(actions)
        np.testing.assert_array_equal(pool.reset([5, 6, 7, 8])[:, 0], [5, 6, 7, 8])
        with pytest.raises(ValueError, match=r"actions must be \(B=4, A=1\)"):
            pool.step(np.zeros((4, 2)))
        procs = list(pool._procs)
    assert not any(p.is_alive() for p in procs)
    pool.close()  # idempotent


def broken_env():
    raise ValueError("cannot build this env")


def test_a_failing_constructor_is_reported():
    with pytest.raises(WorkerError, match="cannot build this env"):
        ProcessBatchedEnv(broken_env, 2, num_workers=2, start_method="forkserver")


def test_a_killed_worker_is_named_with_the_likely_cause():
    import os
    import signal

    with _pool(batch=4, workers=2) as pool:
        pool.reset([0, 1, 2, 3])
        os.kill(pool._procs[1].pid, signal.SIGKILL)  # what the out-of-memory killer does
        with pytest.raises(
            WorkerError, match=r"env worker 1 died \(exit code -9\): killed by SIGKILL.*held 2 envs"
        ):
            pool.step(np.zeros((4, 1)))


def test_pusht_in_worker_processes_steps_as_in_this_process():
    """`make_batched_env(..., num_workers=2)` runs Push-T (in this process by default) in two workers, under
    BID's noise, with the same observations, rewards and ends as the default, and recorders that read
    env state (`get_state`) still work through the workers."""
    from s2l_jax.envs import NoiseConfig, make_batched_env

    seeds, noise = [100000, 100001, 100002], NoiseConfig(kind="bid", level=1.0)
    rng = np.random.default_rng(0)
    windows = rng.uniform(100, 400, size=(6, 3, 8, 2))  # 6 decisions' predicted windows of 8 actions
    runs = []
    for workers in (None, 2):
        with make_batched_env("pusht", 3, noise, workers) as env:
            assert type(env.env).__name__ == ("ProcessBatchedEnv" if workers else "BatchedEnv")
            obs, steps = [env.reset(seeds)], []
            for window in windows:
                env.begin_decision(window)
                for a in window.transpose(1, 0, 2)[:7]:  # a window of 8 executes at most 7
                    steps.append(env.step(a)[:3])
            runs.append((obs, steps, [env.env.envs[i].get_state() for i in range(3)]))
    (obs0, steps0, state0), (obs1, steps1, state1) = runs
    np.testing.assert_array_equal(obs0[0], obs1[0])
    for a, b in zip(steps0, steps1):
        for x, y in zip(a, b):
            np.testing.assert_array_equal(x, y)
    np.testing.assert_array_equal(np.asarray(state0), np.asarray(state1))
    assert max(r.max() for _, r, _ in steps0) > 0  # the pushes reached the block
