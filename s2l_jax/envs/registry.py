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
    make_kwargs: dict[str, Any] = dataclasses.field(default_factory=dict)  # fixed constructor arguments
    noise_dims: tuple[int, ...] | None = (
        None  # action dims that bid_step/gaussian noise perturbs (None: all; bid takes all, as BID's runner)
    )
    push_unit: float = 1.0  # env units per unit of NoiseConfig.push_distance
    in_workers: bool = False  # slow sims: step the B envs in worker processes
    agent_obs_dims: tuple[int, ...] = ()  # obs dims of the agent's position (rollouts measure hovering)
    # hovering: the agent moves less than still_motion env units over the next still_steps steps
    still_steps: int = 8
    still_motion: float = 5.0  # Push-T: px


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
        agent_obs_dims=(18, 19),
    ),
}


def _robomimic_specs() -> list[TaskSpec]:
    """lift / can / square with 7-D delta actions, and `<task>_abs` with 10-D absolute actions."""
    from s2l_jax.envs import robomimic_tasks as rt

    specs = []
    for task in rt.TASKS.values():
        for mode, suffix in (("delta", ""), ("abs", "_abs")):
            low, high = rt.action_bounds(mode)
            specs.append(
                TaskSpec(
                    name=task.name + suffix,
                    obs_dim=task.obs_dim,
                    action_dim=rt.action_dim(mode),
                    action_low=low,
                    action_high=high,
                    max_steps=rt.MAX_STEPS,
                    test_seed_start=task.test_seed_start,
                    make=rt.make_env,
                    make_kwargs={"task": task.name, "action_mode": mode},
                    noise_dims=(0, 1, 2),
                    push_unit=1e-3,  # push_distance in mm
                    in_workers=True,
                )
            )
    return specs


_TASKS.update({spec.name: spec for spec in _robomimic_specs()})


def register(spec: TaskSpec) -> None:
    """Adds a task (used by optional task families such as robomimic)."""
    _TASKS[spec.name] = spec


def episode_cut(name: str, max_steps: int) -> int:
    """`max_steps` where it ends task `name`'s episodes before the task's own limit, else 0 (no cut)."""
    return int(max_steps) if 0 < int(max_steps) < task_spec(name).max_steps else 0


def task_spec(name: str) -> TaskSpec:
    """The spec of task `name`; unknown names raise with the list of known tasks."""
    if name not in _TASKS:
        raise ValueError(f"unknown task {name!r}; known tasks: {sorted(_TASKS)}")
    return _TASKS[name]


def make_batched_env(
    name: str,
    batch_size: int,
    noise: NoiseConfig | None = None,
    num_workers: int | None = None,
    **env_kwargs: Any,
):
    """A batched env of `batch_size` copies of task `name`, wrapped in its stochastic noise if given.

    `num_workers`: None = the task's way (tasks marked `in_workers`, robosuite, in one process per core, at
    most B; the others here), 0 = every env in this process, n > 0 = n worker processes for any task (the
    same episodes, stepped in parallel). Close the env (`env.close()`) to stop the workers.
    """
    spec = task_spec(name)
    kwargs = {**spec.make_kwargs, **env_kwargs}
    if num_workers is None and not spec.in_workers:
        num_workers = 0
    if num_workers != 0:
        from s2l_jax.envs.worker_pool import ProcessBatchedEnv

        env: BatchedEnv = ProcessBatchedEnv(
            spec.make, batch_size, kwargs, num_workers, action_dim=spec.action_dim, max_steps=spec.max_steps
        )
    else:
        env = BatchedEnv(lambda: spec.make(**kwargs), batch_size)
    return wrap(
        env, noise or NoiseConfig(), spec.action_low, spec.action_high, spec.noise_dims, spec.push_unit
    )


def eval_seeds(name: str, n: int, start: int = 0) -> np.ndarray:
    """Evaluation seeds `start + i` for i < n; `start` 0 = the task's standard test seeds (test_seed_start)."""
    if start < 0:
        raise ValueError(f"seed start must be >= 0 (0 = the task's test seeds), got {start}")
    return (start or task_spec(name).test_seed_start) + np.arange(n)
