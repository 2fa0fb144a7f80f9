"""Closed-loop evaluation of a policy on a task's test seeds, on the host envs or the MJX twin."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import jax
import numpy as np

from s2l_jax.envs import NoiseConfig, episode_cut, eval_seeds, make_batched_env, task_spec
from s2l_jax.envs.pusht import PushTEnv, block_pose
from s2l_jax.envs.render import render_pusht, save_gif
from s2l_jax.eval.metrics import still_summary, summarize
from s2l_jax.policies.decision import ActFn, DecisionRule, Sampler, make_act_fn
from s2l_jax.policies.diffusion_policy import DiffusionPolicy
from s2l_jax.policies.unroll import FrameRecorder, HoverRecorder, unroll

ENV_BACKENDS = ("pymunk", "mjx")


@dataclasses.dataclass(frozen=True)
class EvalSetup:
    """Which episodes an evaluation runs, and where: the first `num_episodes` test seeds of `task` (from
    `seed_start` instead when > 0, e.g. the validation seeds), the policy's key `seed`, the env `backend`
    ("mjx": the twin, Push-T only, with PhysicsParams overrides `physics`), and at most `max_envs` host
    envs at once (0 = all; each batch of seeds gets its own key), which bounds memory. `workers` > 0 steps
    the host envs in that many processes (`envs.make_batched_env`; None = the task's way). `max_steps`
    > 0 ends each episode after that many steps, if the task's limit has not (quick checks: such scores
    are not the task's); one at or beyond the task's limit is no cut and becomes 0."""

    task: str
    num_episodes: int = 100
    seed_start: int = 0
    seed: int = 0
    backend: str = "pymunk"
    physics: str = ""
    max_envs: int = 0
    workers: int | None = None
    max_steps: int = 0

    def __post_init__(self):
        check_env_backend(self.task, self.backend, self.physics)
        if self.num_episodes < 1:
            raise ValueError(f"eval.num_episodes must be >= 1, got {self.num_episodes}")
        if self.max_envs < 0:
            raise ValueError(f"max_envs must be >= 0 (0 = all episodes at once), got {self.max_envs}")
        if self.workers is not None and self.workers < 0:
            raise ValueError(f"env.workers must be >= 0 (0 = the task's way), got {self.workers}")
        if self.max_steps < 0:
            raise ValueError(f"eval.max_steps must be >= 0 (0 = the task's limit), got {self.max_steps}")
        object.__setattr__(self, "max_steps", episode_cut(self.task, self.max_steps))  # 0: no cut
        if self.seed_start < 0:
            raise ValueError(f"seed_start must be >= 0 (0 = the task's test seeds), got {self.seed_start}")


def check_env_backend(task: str, backend: str, physics: str = "") -> None:
    """Raises a ValueError, in the config's field names, for an env backend that cannot run `task`:
    an unknown backend, MJX for anything but Push-T, or MJX physics overrides on a host backend."""
    if backend not in ENV_BACKENDS:
        raise ValueError(f"unknown env.backend {backend!r}; expected one of {ENV_BACKENDS}")
    if backend == "mjx" and task != "pusht":
        raise ValueError(f"env.backend='mjx' has only Push-T, not task {task!r}")
    if physics and backend != "mjx":
        raise ValueError(f"env.physics={physics!r} only applies to env.backend='mjx', not {backend!r}")


def render_pusht_env(env: PushTEnv, action: np.ndarray | None) -> np.ndarray:
    assert env.bodies is not None
    return render_pusht(block_pose(env.bodies), np.asarray(env.bodies.agent.position), action, size=256)


def evaluate_policy(
    policy: DiffusionPolicy,
    params: Any,
    setup: EvalSetup,
    noise: NoiseConfig = NoiseConfig(),
    rule: DecisionRule = DecisionRule(),
    sampler: Sampler = Sampler(),
    context_source: str = "commanded",
    act_fn: ActFn | None = None,
    gifs: int = 0,
    gif_dir: Path | None = None,
) -> dict[str, Any]:
    """Mean score / success (with CIs) of `policy` deciding by `rule` with `sampler` on `setup`'s episodes
    under env `noise`; a student's context is its `context_source` actions ("commanded" or "executed").

    `act_fn` (host backends) replaces the jitted decision function `make_act_fn(policy, params, rule,
    sampler, ...)`: pass one to reuse its compilation across evaluations. `gifs` draws that many of the
    first episodes into `gif_dir` (Push-T, host backend).
    """
    spec = task_spec(setup.task)
    if setup.backend == "mjx":
        if act_fn is not None or gifs:
            raise ValueError(
                "act_fn and GIFs apply to the host backends only: the mjx backend jits the policy"
            )
        from s2l_jax.eval.mjx_eval import evaluate_on_twin

        raw = evaluate_on_twin(
            policy, params, setup.num_episodes, noise, rule, sampler, context_source,
            setup.seed, setup.seed_start, setup.physics, setup.max_steps,
        )  # fmt: skip
    else:
        if gifs and setup.task != "pusht":
            raise ValueError(f"GIFs (gif_episodes) are drawn for Push-T only, not task {setup.task!r}")
        act_fn = act_fn or make_act_fn(policy, params, rule, sampler, spec.agent_obs_dims)
        raw = _evaluate_on_host(policy, setup, noise, act_fn, context_source, gifs)
    out = summarize(raw["scores"], raw["successes"], raw["lengths"], raw["seeds"])
    if "still_steps" in raw:  # hovering steps (tasks with TaskSpec.agent_obs_dims)
        out.update(still_summary(raw["still_steps"], raw["lengths"]))
    if raw.get("frames") and gif_dir is not None:
        out["gifs"] = [
            str(save_gif(f, Path(gif_dir) / f"seed{raw['seeds'][i]}_{noise.kind}{noise.level:g}.gif"))
            for i, f in enumerate(raw["frames"])
        ]
    out["noise"] = {"kind": noise.kind, "level": noise.level}
    out["context_source"] = context_source
    if "seconds_split" in raw:  # host envs: where the episodes' wall time went
        out["seconds_split"] = raw["seconds_split"]
    if setup.backend == "mjx":
        out["backend"] = "mjx"
    if setup.max_steps:  # the episodes were cut at this many steps: not the task's score
        out["max_steps"] = setup.max_steps
    if rule.info():
        out["selection"] = rule.info()
    return out


def _evaluate_on_host(
    policy: DiffusionPolicy,
    setup: EvalSetup,
    noise: NoiseConfig,
    act_fn: ActFn,
    context_source: str,
    gifs: int,
) -> dict[str, Any]:
    """The host unroll over `setup`'s seeds in batches of at most `setup.max_envs` envs."""
    spec = task_spec(setup.task)
    seeds = eval_seeds(setup.task, setup.num_episodes, setup.seed_start)
    batch = setup.num_episodes if setup.max_envs == 0 else min(setup.max_envs, setup.num_episodes)
    parts = []
    for i, start in enumerate(range(0, setup.num_episodes, batch)):
        part_seeds = seeds[start : start + batch]
        recorders: list[Any] = []
        if spec.agent_obs_dims:
            recorders.append(HoverRecorder(spec.agent_obs_dims, spec.still_steps, spec.still_motion))
        if i == 0 and gifs:  # GIFs of the first seeds only
            recorders.append(FrameRecorder(render_pusht_env, min(gifs, len(part_seeds))))
        key = jax.random.key(setup.seed) if i == 0 else jax.random.fold_in(jax.random.key(setup.seed), i)
        workers = 0 if i == 0 and gifs else setup.workers  # frames are drawn from envs in this process
        with make_batched_env(setup.task, len(part_seeds), noise, workers) as env:
            part = unroll(
                env, act_fn, policy.spec, part_seeds, key, context_source,
                max_steps=setup.max_steps, recorders=recorders,
            )  # fmt: skip
            parts.append(part)
    out = {k: np.concatenate([p[k] for p in parts]) for k in ("seeds", "scores", "successes", "lengths")}
    out["seconds_split"] = {k: sum(p[f"{k}_seconds"] for p in parts) for k in ("policy", "env")}
    if all("still_steps" in p for p in parts):
        out["still_steps"] = np.concatenate([p["still_steps"] for p in parts])
    out["frames"] = parts[0].get("frames", [])
    return out
