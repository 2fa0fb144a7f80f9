"""Environments: Push-T (pymunk), RoboMimic (robosuite), batched and worker-process APIs, noise, rendering."""

from s2l_jax.envs.batched import BatchedEnv
from s2l_jax.envs.noise import NoiseConfig, NoisyEnv
from s2l_jax.envs.registry import TaskSpec, eval_seeds, make_batched_env, register, task_spec

__all__ = [
    "BatchedEnv",
    "NoiseConfig",
    "NoisyEnv",
    "TaskSpec",
    "eval_seeds",
    "make_batched_env",
    "register",
    "task_spec",
]
