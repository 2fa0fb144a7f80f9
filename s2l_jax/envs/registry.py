"""Task registry: maps a task name to its env constructor, dimensions and test seeds."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import numpy as np

from s2l_jax.envs import pusht
from s2l_jax.envs.batched import BatchedEnv, HostEnv
from s2l_jax.envs.noise import NoiseConfig, wrap


@dataclasses.dataclass(frozen=True)
class TaskSpec:
    """What policies and evaluators need to know about a task."""

    name: str
    obs_dim: int
    action_dim: int
    action_low: np.ndarray
    action_high: np.ndarray
    max_steps: int
    test_seed_start: int
    make: Callable[..., HostEnv]


_TASKS: dict[str, TaskSpec] = {
    "pusht": TaskSpec(
        name="pusht",
        obs_dim=pusht.OBS_DIM,
        action_dim=pusht.ACTION_DIM,
        action_low=np.zeros(2),
        action_high=np.full(2, 512.0),
        max_steps=pusht.MAX_STEPS,
        test_seed_start=100_000,
        make=pusht.PushTEnv,
    ),
}


def register(spec: TaskSpec) -> None:
    """Adds a task (used by optional task families such as robomimic)."""
    _TASKS[spec.name] = spec


def task_spec(name: str) -> TaskSpec:
    """The spec of task `name`; unknown names raise with the list of known tasks."""
    if name not in _TASKS:
        raise ValueError(f"unknown task {name!r}; known tasks: {sorted(_TASKS)}")
    return _TASKS[name]


def make_batched_env(name: str, batch_size: int, noise: NoiseConfig | None = None, **env_kwargs: Any):
    """A batched env of `batch_size` copies of task `name`, wrapped in its stochastic noise if given."""
    spec = task_spec(name)
    env = BatchedEnv(lambda: spec.make(**env_kwargs), batch_size)
    return wrap(env, noise or NoiseConfig(), spec.action_low, spec.action_high)


def eval_seeds(name: str, n: int) -> np.ndarray:
    """The standard test seeds of a task: test_seed_start + i for i < n."""
    return task_spec(name).test_seed_start + np.arange(n)
