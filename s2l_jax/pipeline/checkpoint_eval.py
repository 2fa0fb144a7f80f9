"""The `eval` and `render` commands: restore a checkpoint, evaluate it at each noise level, draw an episode."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import ml_collections
import numpy as np

from s2l_jax.envs import NoiseConfig
from s2l_jax.envs.render import render_pusht, save_gif
from s2l_jax.eval.metrics import format_mean_ci
from s2l_jax.eval.plots import plot_noise_curve
from s2l_jax.eval.run import EvalSetup, evaluate_policy
from s2l_jax.io import write_json_atomic
from s2l_jax.io.writers import open_writers
from s2l_jax.pipeline.validate import raise_problems, validate_eval_config
from s2l_jax.policies.decision import DecisionRule, Sampler
from s2l_jax.policies.diffusion_policy import make_policy
from s2l_jax.train.checkpoint import load_policy, restore_policy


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


def validate_eval(
    ev: ml_collections.ConfigDict, config: ml_collections.ConfigDict, out_dir: str | Path, env: dict[str, Any]
) -> list[str]:
    """Every problem of the eval settings `ev` for the checkpoint trained with `config` (its chunk, task and
    env backend), and of the output folder `out_dir`."""
    problems = validate_eval_config(ev, config, out_dir)
    try:
        eval_setup(config, ev, **env)
    except (TypeError, ValueError) as e:
        if str(e) not in " ".join(problems):
            problems.append(str(e))
    return problems


def write_eval_metrics(
    config: ml_collections.ConfigDict,
    folder: str | Path,
    results: list[dict[str, Any]],
    step: int,
    prefix: str,
    run_name: str = "",
) -> None:
    """Sends evaluation results (one per noise level and context source) to the metric writers that
    `config.train.writers` names beyond the JSONL file (the results have their own JSON files), tagged
    `<prefix><noise kind><level>[_<context source>]/<metric>` at training step `step`."""
    train = config.get("train", None) if hasattr(config, "get") else None
    names = [w for w in (train.get("writers", ()) if train is not None else ()) if w != "jsonl"]
    if not names or not results:
        return
    with open_writers(names, folder, run_name=run_name, jsonl=False) as writers:
        for r in results:
            tag = f"{r['noise']['kind']}{r['noise']['level']:g}"
            if "context_source" in r:
                tag += f"_{r['context_source']}"
            metrics = {k: r[k] for k in ("mean_score", "success_rate", "still_fraction") if k in r}
            writers.write(metrics, int(step), prefix=f"{prefix}{tag}/")


def eval_setup(config: ml_collections.ConfigDict, ev: ml_collections.ConfigDict, **env: Any) -> EvalSetup:
    """The episodes of an eval config `ev` for `config.task`, on the env backend of `config.env` (or
    `env`'s overrides)."""
    env_cfg = {**config.get("env", {}), **{k: v for k, v in env.items() if v}}
    return EvalSetup(
        task=config.task,
        num_episodes=int(ev.num_episodes),
        seed_start=int(ev.get("seed_start", 0) or 0),
        backend=env_cfg.get("backend", "pymunk") or "pymunk",
        physics=env_cfg.get("physics", "") or "",
        max_envs=int(ev.get("max_envs", 0) or 0),
        max_steps=int(ev.get("max_steps", 0) or 0),
        workers=env_workers(config),
    )


def env_workers(config: ml_collections.ConfigDict) -> int | None:
    """The host envs' worker processes of `config.env.workers` (0 or absent = the task's way: None)."""
    return int(config.get("env", {}).get("workers", 0) or 0) or None


def noise_table(results: list[dict[str, Any]]) -> str:
    """One row per noise level: mean score with its 95% CI, success rate, episodes."""
    rows = [f"{'noise':>14} | {'mean score':>16} | {'success':>8} | n"]
    for r in results:
        rows.append(
            f"{r['noise']['kind'] + ' ' + format(r['noise']['level'], 'g'):>14} | "
            f"{format_mean_ci(r['mean_score'], r['mean_score_ci95']):>16} | "
            f"{r['success_rate']:8.2f} | {r['n_episodes']}"
        )
    return "\n".join(rows)


def evaluate_checkpoint(
    checkpoint: str | Path, out_dir: str | Path, overrides: dict[str, Any]
) -> dict[str, Any]:
    """Restores `checkpoint`, evaluates it at each configured noise level, writes eval.json and a plot.

    `overrides["eval"]` replaces fields of the checkpoint's eval config: `sampler` (`method`, `num_steps`)
    samples with another sampler than the policy's own (e.g. a k-step DDIM student); `rule`
    (`num_candidates` > 1, `mode_coef`, `pick`) decides by mode seeking; `n_action_steps` (> 0) executes
    that many actions of each chunk (1 = the closed-loop teacher); `init_noise_scale` (> 0) starts the
    sampler from that multiple of its noise; `seed_start` (> 0) evaluates the seeds from there instead of
    the task's test seeds; `which` ("best", the default, or "latest") picks the checkpoint.
    """
    ev_over = dict(overrides.get("eval", {}))
    which = ev_over.get("which") or "best"
    policy, params, config, restored = restore_policy(checkpoint, which=which)
    ev = ml_collections.ConfigDict(config.eval.to_dict())
    for k, v in ev_over.items():
        if isinstance(v, dict) and k in ev:
            ev[k].update(v)
        else:
            ev[k] = v
    # every setting is checked, and the output folder, before the first episode: a typo or an unwritable
    # folder would otherwise surface after the whole evaluation, whose results would then be lost
    raise_problems(validate_eval(ev, config, out_dir, overrides.get("env", {})), "the eval settings")
    policy = with_policy_fields(
        policy,
        config,
        n_action_steps=int(ev.get("n_action_steps", 0) or 0),
        init_noise_scale=float(ev.get("init_noise_scale", 0.0) or 0.0),
    )
    sampler, rule = Sampler.from_config(ev.get("sampler", {})), DecisionRule.from_config(ev.get("rule", {}))
    setup = eval_setup(config, ev, **overrides.get("env", {}))
    out_dir = Path(out_dir)
    noises = [
        NoiseConfig(kind=ev.noise_kind if level else "none", level=float(level)) for level in ev.noise_levels
    ]
    results = []
    for noise in noises:
        gifs = int(ev.get("gif_episodes", 0) or 0)
        results.append(
            evaluate_policy(policy, params, setup, noise, rule, sampler, gifs=gifs, gif_dir=out_dir)
        )
    report = {
        "checkpoint": str(checkpoint),
        "which": which,
        "restored": restored,  # the train state evaluated: best or latest, its step
        "task": config.task,
        "backend": setup.backend,
        "physics": setup.physics or "default",
        "sampler": sampler.info(policy),
        "n_action_steps": policy.spec.n_action_steps,
        "init_noise_scale": policy.spec.init_noise_scale,
        "selection": rule.info(),
        "max_steps": setup.max_steps,  # 0: the task's episode limit
        "results": results,
        "table": noise_table(results),
    }
    write_json_atomic(out_dir / "eval.json", report)
    write_eval_metrics(config, out_dir, results, restored["step"], "eval/", run_name=f"eval {checkpoint}")
    plot_noise_curve({"policy": results}, out_dir / "eval.png", title=f"{config.task}: {checkpoint}")
    return report


def render_episode(config: ml_collections.ConfigDict | None, checkpoint: str | None, out: str | None) -> Path:
    """A GIF of one episode: the policy at `checkpoint`, or the scripted expert when none is given."""
    seed = int(config.get("seed", 100000)) if config is not None else 100000
    if config is not None and config.get("task", "pusht") != "pusht" and not checkpoint:
        raise ValueError(f"render draws Push-T only; the config's task is {config.task!r}")
    if checkpoint:
        policy, params, cfg = load_policy(checkpoint)  # (evaluate_policy refuses GIFs of other tasks)
        res = evaluate_policy(
            policy, params, EvalSetup(cfg.task, num_episodes=1), gifs=1,
            gif_dir=Path(out or Path(checkpoint).parent / "gifs"),
        )  # fmt: skip
        return Path(res["gifs"][0])
    from s2l_jax.experts.pusht_expert import run_expert_episode

    ep = run_expert_episode(seed)
    frames = []
    for st, a in zip(ep["state"], ep["action"]):
        pose = np.array([st[2], st[3], st[4]])
        frames.append(render_pusht(pose, st[:2], a, size=256))
    return save_gif(frames, Path(out or "runs/render") / f"expert_seed{seed}.gif")
