"""A point that must reach a goal: a toy env for fast tests that a policy learns (seconds on a CPU).

The agent moves half way towards the commanded position each step; the goal is drawn per seed. The
expert commands the goal itself, so a policy that reads the goal off its observation solves every
episode, and one that does not (an untrained one) almost never does.
"""

from __future__ import annotations

from typing import Any

import numpy as np

OBS_DIM, ACTION_DIM, MAX_STEPS = 4, 2, 12
SUCCESS_RADIUS = 0.05


class ReachEnv:
    """obs = (agent x, y, goal x, y) in [0, 1]²; action = target position; score = 1 − distance / √2."""

    max_steps = MAX_STEPS
    action_dim = ACTION_DIM

    def reset(self, seed: int | None = None) -> np.ndarray:
        rng = np.random.default_rng(seed)
        self.agent, self.goal = rng.uniform(0, 1, 2), rng.uniform(0, 1, 2)
        return self.observation()

    def observation(self) -> np.ndarray:
        return np.concatenate([self.agent, self.goal]).astype(np.float32)

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, dict[str, Any]]:
        self.agent = self.agent + 0.5 * (np.clip(np.asarray(action, np.float64), 0, 1) - self.agent)
        dist = float(np.linalg.norm(self.agent - self.goal))
        success = dist < SUCCESS_RADIUS
        return self.observation(), 1.0 - dist / np.sqrt(2), success, {"success": success}

    def get_state(self) -> np.ndarray:
        return np.concatenate([self.agent, self.goal])


def expert_demos(seeds: range) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(obs (N, 4), actions (N, 2), episode_ends) of the expert, which commands the goal every step."""
    obs, actions, ends = [], [], []
    for seed in seeds:
        env = ReachEnv()
        o = env.reset(seed)
        for _ in range(MAX_STEPS):
            obs.append(o)
            actions.append(env.goal.astype(np.float32))
            o, _, done, _ = env.step(env.goal)
            if done:
                break
        ends.append(len(obs))
    return np.stack(obs), np.stack(actions), np.asarray(ends)
