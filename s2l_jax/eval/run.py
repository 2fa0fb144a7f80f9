"""Evaluation and rendering of saved checkpoints: restore, roll out on test seeds, write JSON + plots."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import ml_collections
import numpy as np

from s2l_jax.envs import NoiseConfig, eval_seeds, make_batched_env, task_spec
from s2l_jax.envs.pusht import PushTEnv, block_pose
from s2l_jax.envs.render import render_pusht, save_gif
from s2l_jax.eval.metrics import format_mean_ci, still_summary, summarize
from s2l_jax.eval.rollout import ActFn, make_act_fn, rollout, rule_keywords, selection_info
from s2l_jax.policies.diffusion_policy import make_policy
from s2l_jax.train.checkpoint import load_policy, restore_policy, write_json_atomic


def render_pusht_env(env: PushTEnv, action: np.ndarray | None) -> np.ndarray:
    assert env.bodies is not None
    return render_pusht(block_pose(env.bodies), np.asarray(env.bodies.agent.position), action, size=256)


ENV_BACKENDS = ("pymunk", "mjx")


def check_env_backend(task: str, backend: str, physics: str = "") -> None:
    """Raises a ValueError, in the config's field names, for an env backend that cannot run `task`:
    an unknown backend, MJX for anything but Push-T, or MJX physics overrides on a host backend."""
    if backend not in ENV_BACKENDS:
        raise ValueError(f"unknown env.backend {backend!r}; expected one of {ENV_BACKENDS}")
    if backend == "mjx" and task != "pusht":
        raise ValueError(f"env.backend='mjx' has only Push-T, not task {task!r}")
    if physics and backend != "mjx":
        raise ValueError(f"env.physics={physics!r} only applies to env.backend='mjx', not {backend!r}")


def evaluate_policy(
    policy,
    params,
    task: str,
    num_episodes: int,
    noise: NoiseConfig,
    seed: int = 0,
    context_source: str = "commanded",
    num_steps: int | None = None,
    method: str | None = None,
    gif_episodes: int = 0,
    gif_dir: Path | None = None,
    backend: str = "pymunk",
    max_envs: int = 0,
    physics: str = "",
    act_fn: ActFn | None = None,
    seed_start: int = 0,
    num_candidates: int | None = None,
    mode_coef: float = 0.5,
    pick: str = "density",
) -> dict[str, Any]:
    """Mean score / success (with CIs) of `policy` over the task's first `num_episodes` test seeds
    (`seed_start` > 0: the seeds from there instead, e.g. the validation seeds, to choose settings on).
    `num_candidates` (> 1) decides by mode seeking: that many candidate chunks per decision, one picked by
    their kNN density with coefficient `mode_coef` (as the teacher collects; a student conditions every
    candidate on its context); `pick="farthest"` executes the candidate whose action lies farthest from
    the agent instead (`eval.rollout.mode_seeking_decision_fn`).

    `backend="mjx"` runs the episodes on the MJX twin as one jitted scan (no GIFs). `max_envs` > 0 caps
    how many host envs exist at once: the seeds run in consecutive batches of at most that many (each
    with its own policy key), which bounds memory (a robosuite env holds ~120 MB). `physics` overrides the
    twin's PhysicsParams ("iterations=1", say; mjx only). `act_fn` (host backends) replaces the policy's
    jitted decision function, `make_act_fn(policy, params, num_steps, method)`: pass one to reuse its
    compilation across evaluations, or to decide differently (benchmarks/teacher_inference.py).
    """
    check_env_backend(task, backend, physics)
    rule = selection_info(num_candidates, mode_coef, pick)  # None = one draw per decision
    if backend == "mjx":
        from s2l_jax.eval.mjx_eval import evaluate_policy_mjx, twin

        if act_fn is not None:
            raise ValueError(
                "act_fn applies to the host backends only: the mjx backend jits the policy into its scan"
            )

        out = evaluate_policy_mjx(
            policy,
            params,
            task,
            num_episodes,
            noise,
            seed,
            context_source,
            num_steps,
            method,
            num_candidates=rule and rule["num_candidates"],
            mode_coef=mode_coef,
            env=twin(physics),
            seed_start=seed_start,
            pick=pick,
        )
        return {**out, "selection": rule} if rule else out
    if gif_episodes and task != "pusht":
        raise ValueError(f"GIFs (gif_episodes) are drawn for Push-T only, not task {task!r}")
    if max_envs < 0:
        raise ValueError(f"max_envs must be >= 0 (0 = all episodes at once), got {max_envs}")
    seeds = eval_seeds(task, num_episodes, seed_start)
    batch = num_episodes if max_envs == 0 else min(max_envs, num_episodes)
    s, spec = policy.spec, task_spec(task)
    if act_fn is None:
        act_fn = make_act_fn(
            policy, params, num_steps=num_steps, method=method, **rule_keywords(rule, spec.agent_obs_dims)
        )
    parts, frames = [], []
    for i, start in enumerate(range(0, num_episodes, batch)):
        part_seeds = seeds[start : start + batch]
        renders = min(gif_episodes, len(part_seeds)) if i == 0 else 0  # GIFs of the first seeds only
        with make_batched_env(task, len(part_seeds), noise) as env:
            part = rollout(
                env,
                act_fn,
                part_seeds,
                jax.random.key(seed) if i == 0 else jax.random.fold_in(jax.random.key(seed), i),
                s.n_obs_steps,
                s.action_dim,
                context=s.context,
                context_source=context_source,
                render_fn=render_pusht_env if renders else None,
                render_envs=renders,
                agent_dims=spec.agent_obs_dims,
                still_rule=(spec.still_steps, spec.still_motion),
            )
        frames += part.pop("frames", [])
        parts.append(part)
    cat = lambda k: np.concatenate([np.asarray(p[k]) for p in parts])
    out = summarize(cat("scores"), cat("successes"), cat("lengths"), cat("seeds"))
    if all("still_steps" in p for p in parts):  # hovering steps (tasks with TaskSpec.agent_obs_dims)
        out.update(still_summary(cat("still_steps"), cat("lengths")))
    if frames and gif_dir is not None:
        out["gifs"] = [
            str(save_gif(f, gif_dir / f"seed{seeds[i]}_{noise.kind}{noise.level:g}.gif"))
            for i, f in enumerate(frames)
        ]
    out["noise"] = {"kind": noise.kind, "level": noise.level}
    out["context_source"] = context_source
    if rule:
        out["selection"] = rule
    return out


def sampler_info(policy, method: str | None, num_steps: int | None) -> dict[str, Any]:
    """The sampler an evaluation used: the override, else the policy's own."""
    return {
        "method": method or policy.spec.sampler,
        "num_steps": num_steps or policy.spec.num_inference_steps,
    }


def with_policy_fields(policy, config: ml_collections.ConfigDict, **fields: Any):
    """`policy` with other values of PolicySpec fields that leave its parameters as they are (the actions
    executed per chunk, `n_action_steps`; the sampler's `init_noise_scale`); a value of 0 or None keeps the
    policy's own. PolicySpec checks the values (executed actions that fit the chunk, say)."""
    fields = {k: v for k, v in fields.items() if v and v != getattr(policy.spec, k)}
    if not fields:
        return policy
    config = ml_collections.ConfigDict(config.to_dict())
    for k, v in fields.items():  # a field sits in config.diffusion (which make_policy reads last) or policy
        node = config.diffusion if k in config.get("diffusion", {}) else config.policy
        with node.unlocked():
            node[k] = v
    return make_policy(config, policy.obs_norm, policy.action_norm)


def evaluate_checkpoint(
    checkpoint: str | Path, out_dir: str | Path, overrides: dict[str, Any]
) -> dict[str, Any]:
    """Restores `checkpoint`, evaluates it at each configured noise level, writes eval.json and a plot.

    `overrides["eval"]` replaces fields of the checkpoint's eval config; `method` ("ddpm" | "ddim") and
    `num_steps` (> 0) sample with another sampler than the policy's own (e.g. a k-step DDIM student);
    `n_action_steps` (> 0) executes that many actions of each predicted chunk instead of the policy's own;
    `init_noise_scale` (> 0) starts the sampler from that multiple of its noise; `seed_start` (> 0)
    evaluates the seeds from there instead of the task's test seeds; `which` ("best", the default, or
    "latest") picks the checkpoint; `num_candidates` (> 1), `mode_coef` and `pick` decide by mode seeking.
    """
    which = overrides.get("eval", {}).get("which") or "best"
    policy, params, config, restored = restore_policy(checkpoint, which=which)
    ev = ml_collections.ConfigDict(config.eval.to_dict())
    ev.update(overrides.get("eval", {}))
    policy = with_policy_fields(
        policy,
        config,
        n_action_steps=int(ev.get("n_action_steps", 0) or 0),
        init_noise_scale=float(ev.get("init_noise_scale", 0.0) or 0.0),
    )
    method, num_steps = ev.get("method", "") or None, int(ev.get("num_steps", 0) or 0) or None
    num_candidates, mode_coef = int(ev.get("num_candidates", 0) or 0), float(ev.get("mode_coef", 0.5))
    pick = ev.get("pick", "density") or "density"
    backend = overrides.get("env", {}).get("backend") or config.get("env", {}).get("backend", "pymunk")
    physics = overrides.get("env", {}).get("physics") or config.get("env", {}).get("physics", "")
    out_dir = Path(out_dir)
    results = []
    for level in ev.noise_levels:
        noise = NoiseConfig(kind=ev.noise_kind if level else "none", level=float(level))
        res = evaluate_policy(
            policy,
            params,
            config.task,
            ev.num_episodes,
            noise,
            gif_episodes=ev.get("gif_episodes", 0),
            gif_dir=out_dir,
            backend=backend,
            max_envs=ev.get("max_envs", 0),
            method=method,
            num_steps=num_steps,
            physics=physics,
            seed_start=int(ev.get("seed_start", 0) or 0),
            num_candidates=num_candidates,
            mode_coef=mode_coef,
            pick=pick,
        )
        results.append(res)
    rows = [f"{'noise':>14} | {'mean score':>16} | {'success':>8} | n"]
    for r in results:
        rows.append(
            f"{r['noise']['kind'] + ' ' + format(r['noise']['level'], 'g'):>14} | "
            f"{format_mean_ci(r['mean_score'], r['mean_score_ci95']):>16} | "
            f"{r['success_rate']:8.2f} | {r['n_episodes']}"
        )
    report = {
        "checkpoint": str(checkpoint),
        "which": which,
        "restored": restored,  # the train state evaluated: best or latest, its step
        "task": config.task,
        "backend": backend,
        "physics": physics or "default",
        "sampler": sampler_info(policy, method, num_steps),
        "n_action_steps": policy.spec.n_action_steps,
        "init_noise_scale": policy.spec.init_noise_scale,
        "selection": selection_info(num_candidates, mode_coef, pick),
        "results": results,
        "table": "\n".join(rows),
    }
    write_json_atomic(out_dir / "eval.json", report)
    plot_noise_curve({"policy": results}, out_dir / "eval.png", title=f"{config.task}: {checkpoint}")
    return report


def plot_noise_curve(curves: dict[str, list[dict[str, Any]]], path: Path, title: str = "") -> Path:
    """Mean score (± 95% CI) against env-noise level, one line per policy."""
    return plot_score_curves(curves, path, title, "env noise level", lambda r: r["noise"]["level"])


def error_bar(point: dict[str, Any]) -> tuple[float, float]:
    """(below, above) the point's mean score: the seed range of a seed mean, else its 95% CI."""
    mean, seeds = point["mean_score"], point.get("seed_scores")
    if seeds:
        return mean - min(seeds), max(seeds) - mean
    half = point.get("mean_score_ci95", 0.0)
    return half, half


def plot_score_curves(
    curves: dict[str, list[dict[str, Any]]],
    path: Path,
    title: str,
    xlabel: str,
    x_of: Callable[[dict[str, Any]], float],
) -> Path:
    """Mean score against `x_of(point)`, one line per entry of `curves`, with bars for its
    `mean_score_ci95` where a point has one, or the range of its `seed_scores` (a mean over training
    seeds, whose few values make a normal CI misleading)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3.5))
    for name, results in curves.items():
        ax.errorbar(
            [x_of(r) for r in results],
            [r["mean_score"] for r in results],
            yerr=np.array([error_bar(r) for r in results]).T,
            marker="o",
            capsize=3,
            label=name,
        )
    ax.set_xlabel(xlabel)
    ax.set_ylabel("mean score")
    ax.set_ylim(0, 1.02)
    ax.set_title(title, fontsize=8)
    ax.legend(fontsize=7)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def render_episode(config: ml_collections.ConfigDict | None, checkpoint: str | None, out: str | None) -> Path:
    """A GIF of one episode: the policy at `checkpoint`, or the scripted expert when none is given."""
    seed = int(config.get("seed", 100000)) if config is not None else 100000
    if config is not None and config.get("task", "pusht") != "pusht" and not checkpoint:
        raise ValueError(f"render draws Push-T only; the config's task is {config.task!r}")
    if checkpoint:
        policy, params, cfg = load_policy(checkpoint)  # (evaluate_policy refuses GIFs of other tasks)
        res = evaluate_policy(
            policy,
            params,
            cfg.task,
            1,
            NoiseConfig(),
            gif_episodes=1,
            gif_dir=Path(out or Path(checkpoint).parent / "gifs"),
        )
        return Path(res["gifs"][0])
    from s2l_jax.experts.pusht_expert import run_expert_episode

    ep = run_expert_episode(seed)
    frames = []
    for st, a in zip(ep["state"], ep["action"]):
        pose = np.array([st[2], st[3], st[4]])
        frames.append(render_pusht(pose, st[:2], a, size=256))
    return save_gif(frames, Path(out or "runs/render") / f"expert_seed{seed}.gif")
