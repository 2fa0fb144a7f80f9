"""Environments: Push-T (pymunk), RoboMimic (robosuite), batched and worker-process APIs, noise, rendering."""

from s2l_jax.envs.batched import BatchedEnv
from s2l_jax.envs.noise import NoiseConfig, NoisyEnv
from s2l_jax.envs.registry import TaskSpec, episode_cut, eval_seeds, make_batched_env, register, task_spec

__all__ = [
    "BatchedEnv",
    "NoiseConfig",
    "NoisyEnv",
    "TaskSpec",
    "episode_cut",
    "eval_seeds",
    "make_batched_env",
    "register",
    "task_spec",
]
