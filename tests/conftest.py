"""Shared fixtures: a tiny Push-T demo store written the same way the collectors write theirs."""

import numpy as np
import pytest

from s2l_jax.data.replay_store import ReplayWriter
from s2l_jax.envs.pusht import PushTEnv


def write_circle_demos(path, num_episodes: int = 3, length: int = 30) -> str:
    """Episodes of an agent circling the goal; deterministic, so tests can assert exact numbers."""
    with ReplayWriter(path) as writer:
        for seed in range(num_episodes):
            env = PushTEnv()
            env.reset(seed=seed)
            acts, states, kps = [], [], []
            for t in range(length):
                a = np.array([256 + 100 * np.cos(t / 5 + seed), 256 + 100 * np.sin(t / 5)])
                states.append(env.get_state())
                kps.append(env.observation()[:18].reshape(9, 2))
                acts.append(a)
                env.step(a)
            episode = {
                "action": np.array(acts, np.float32),
                "state": np.array(states, np.float32),
                "keypoint": np.array(kps, np.float32),
                "n_contacts": np.zeros((length, 1), np.float32),
            }
            writer.append(episode, {"seed": seed, "success": False, "score": 0.0, "source": "test"})
    return str(path)


@pytest.fixture
def circle_demos(tmp_path):
    return write_circle_demos(tmp_path / "demos.zarr")
