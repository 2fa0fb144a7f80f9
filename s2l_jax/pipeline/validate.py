"""Range checks of a whole config at load time, before any work: each command runs one pass and refuses
with every problem at once, in the config's field names.

    problems = validate_pipeline_config(config)      # [] when it can run
    raise_problems(problems)                          # one ValueError listing them all

The checks cover what a stage would otherwise find late, or not at all: episode counts <= 0, decision
rules (|d| > 1), samplers, noise kinds and levels, negative σ (context noise), executed actions that do
not fit the chunk, a context longer than any episode, and an output folder that cannot be written.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from s2l_jax.envs import NoiseConfig, task_spec
from s2l_jax.eval.run import check_env_backend
from s2l_jax.io.writers import check_writers
from s2l_jax.policies.decision import DecisionRule, Sampler
from s2l_jax.policies.diffusion_policy import PolicySpec

TRAINABLE = ("all", "new")  # as train.loop.TRAINABLE
WHICH = ("best", "latest")


def raise_problems(problems: list[str], what: str = "the config") -> None:
    """Raises one ValueError naming every problem (on one line), or returns when there is none."""
    if not problems:
        return
    if len(problems) == 1:
        raise ValueError(problems[0])
    listed = "; ".join(f"({i}) {p}" for i, p in enumerate(problems, 1))
    raise ValueError(f"{len(problems)} problems in {what}: {listed}")


def unwritable(path: str | os.PathLike) -> str | None:
    """Why folder `path` could not be created or written (None when it can): a file in its place or
    above it, or an existing ancestor this process may not write to."""
    path = Path(path).absolute()
    for p in (path, *path.parents):
        if p.exists():
            if not p.is_dir():
                return "is a file" if p == path else f"lies under {p}, which is a file"
            if not os.access(p, os.W_OK | os.X_OK):
                return "is not writable" if p == path else f"cannot be created: {p} is not writable"
            return None
    return None


class _Checker:
    """Collects problems; each check names its field with the checker's prefix."""

    def __init__(self, prefix: str = ""):
        self.prefix = prefix
        self.problems: list[str] = []

    def add(self, msg: str) -> None:
        self.problems.append(msg)

    def name(self, field: str) -> str:
        return f"{self.prefix}{field}"

    def number(
        self,
        node: Mapping[str, Any] | None,
        field: str,
        minimum: float | None = None,
        integer: bool = False,
        above: bool = False,
        missing_ok: bool = True,
    ) -> float | None:
        """The number at `node[field]` (its last dotted part), once it is a number within range; else
        records the problem and returns None."""
        if node is None or field.split(".")[-1] not in node:
            if not missing_ok:
                self.add(f"{self.name(field)} is missing")
            return None
        value = node[field.split(".")[-1]]
        if isinstance(value, bool) or not isinstance(value, int | float):
            self.add(f"{self.name(field)}={value!r} is not a number")
            return None
        if integer and not float(value).is_integer():
            self.add(f"{self.name(field)}={value!r} is not a whole number")
            return None
        if not math.isfinite(value):
            self.add(f"{self.name(field)}={value!r} is not finite")
            return None
        if minimum is not None and (value <= minimum if above else value < minimum):
            self.add(f"{self.name(field)} must be {'>' if above else '>='} {minimum:g}, got {value!r}")
            return None
        return value

    def decision(self, node: Mapping[str, Any] | None, where: str) -> None:
        """The decision rule and sampler of config block `where` (node["rule"], node["sampler"])."""
        if node is None:
            return
        rule, sampler = node.get("rule"), node.get("sampler")
        n = (rule or {}).get("num_candidates", 1)
        try:
            if isinstance(n, int | float) and not isinstance(n, bool) and n < 0:
                raise ValueError(f"num_candidates must be >= 1 (0 or 1 = one draw), got {n}")
            if rule is not None:
                DecisionRule.from_config(rule)
            if sampler is not None:
                Sampler.from_config(sampler)
        except (TypeError, ValueError) as e:
            self.add(f"{self.name(where)}.rule / sampler: {e}")

    def noise(self, kind: Any, levels: Any, field: str) -> None:
        """A noise kind and its levels (`field` names them as one, e.g. eval.noise_kind / noise_levels)."""
        if isinstance(levels, str):
            self.add(f"{self.name(field)}: {levels!r} is not a list of numbers")
            return
        if not isinstance(levels, list | tuple):
            levels = (levels,)
        for level in levels:
            if isinstance(level, bool) or not isinstance(level, int | float):
                self.add(f"{self.name(field)}: noise level {level!r} is not a number")
                return
        try:
            for level in levels:
                NoiseConfig(kind=str(kind), level=float(level))
            if not levels:
                NoiseConfig(kind=str(kind))
        except ValueError as e:
            self.add(f"{self.name(field)}: {e}")

    def folder(self, path: Any, field: str) -> None:
        if not path:
            return
        why = unwritable(path)
        if why:
            self.add(f"{self.name(field)} {path} {why}")


def _longest_episode(task: str, max_steps: Any = 0) -> int | None:
    try:
        limit = task_spec(task).max_steps
    except ValueError:
        return None
    if isinstance(max_steps, int) and max_steps > 0:
        limit = min(limit, max_steps) if limit else max_steps
    return limit or None


def _store_longest_episode(data: Mapping[str, Any]) -> int | None:
    """The longest episode of a `data.format` "replay" store at `data.path` (None for other formats or a
    store that cannot be read: loading it reports that)."""
    if (data.get("format", "") or "replay") != "replay" or not data.get("path"):
        return None
    from s2l_jax.data.replay_store import load_replay

    try:
        replay = load_replay(data["path"], keys=[])
    except (FileNotFoundError, ValueError):
        return None
    return int(replay.episode_lengths.max()) if replay.num_episodes else None


def _check_policy(c: _Checker, config: Mapping[str, Any], task: str, longest: int | None) -> None:
    policy, diffusion = config.get("policy"), config.get("diffusion")
    if policy is None:
        c.add(f"{c.name('policy')} is missing")
        return
    ints = [
        c.number(policy, "policy.n_obs_steps", 1, integer=True),
        c.number(policy, "policy.horizon", 1, integer=True),
        c.number(policy, "policy.n_action_steps", 1, integer=True),
        c.number(policy, "policy.action_offset", 0, integer=True),
        c.number(policy, "policy.context", 0, integer=True),
    ]
    c.number(policy, "policy.context_noise", 0)
    if diffusion is not None:
        c.number(diffusion, "diffusion.num_train_steps", 1, integer=True)
        c.number(diffusion, "diffusion.num_inference_steps", 1, integer=True)
        c.number(diffusion, "diffusion.init_noise_scale", 0, above=True)
    if None in ints:
        return
    try:
        spec = task_spec(task)
        dims = (spec.obs_dim, spec.action_dim)
    except ValueError:
        return  # the task's own problem is reported
    fields = {**dict(policy), **dict(diffusion or {})}
    try:
        PolicySpec.from_config(fields, obs_dim=dims[0], action_dim=dims[1])
    except (TypeError, ValueError) as e:
        c.add(f"{c.name('policy')}: {e}")
    context = int(policy.get("context", 0))
    if longest and context > longest:
        c.add(
            f"{c.name('policy.context')}={context} is longer than any episode (at most {longest} steps): "
            "no decision would see a full context"
        )


def _check_eval(
    c: _Checker, ev: Mapping[str, Any] | None, horizon_room: tuple[int, int] | None, pipeline: bool
) -> None:
    if ev is None:
        return
    c.number(ev, "eval.num_episodes", 1, integer=True)
    c.number(ev, "eval.val_episodes", 0, integer=True)
    c.number(ev, "eval.seed_start", 0, integer=True)
    c.number(ev, "eval.max_envs", 0, integer=True)
    c.number(ev, "eval.max_steps", 0, integer=True)
    c.number(ev, "eval.gif_episodes", 0, integer=True)
    c.number(ev, "eval.init_noise_scale", 0)
    n_act = c.number(ev, "eval.n_action_steps", 0, integer=True)
    if n_act and horizon_room is not None and n_act > horizon_room[1] - horizon_room[0]:
        offset, horizon = horizon_room
        c.add(
            f"{c.name('eval.n_action_steps')}={n_act} does not fit the chunk: action_offset {offset} + "
            f"n_action_steps {n_act} exceeds horizon {horizon}"
        )
    if "which" in ev and ev["which"] not in WHICH:
        c.add(f"{c.name('eval.which')}={ev['which']!r}; valid: {WHICH}")
    c.decision(ev, "eval")
    if "noise_levels" in ev or "noise_kind" in ev:
        c.noise(ev.get("noise_kind", "none"), ev.get("noise_levels", ()), "eval.noise_kind / noise_level(s)")
    if pipeline:
        c.number(ev, "eval.teacher_closed_episodes", 0, integer=True)
        for pair in ev.get("extra_noise", ()) or ():
            if not isinstance(pair, list | tuple) or len(pair) != 2:
                c.add(f"{c.name('eval.extra_noise')}: {pair!r} is not a (kind, level) pair")
            else:
                c.noise(pair[0], (pair[1],), "eval.extra_noise")
        for k in ev.get("student_ddim_steps", ()) or ():
            if isinstance(k, bool) or not isinstance(k, int) or k < 1:
                c.add(f"{c.name('eval.student_ddim_steps')}: {k!r} is not a step count >= 1")


def _horizon_room(config: Mapping[str, Any]) -> tuple[int, int] | None:
    """(action_offset, horizon) of a training config's policy, None where they are not numbers."""
    policy = config.get("policy") or {}
    try:
        return int(policy.get("action_offset", 0)), int(policy["horizon"])
    except (KeyError, TypeError, ValueError):
        return None


def _train_problems(
    config: Mapping[str, Any], prefix: str, task: str, longest: int | None, warm_start: bool = False
) -> list[str]:
    c = _Checker(prefix)
    t = config.get("train")
    if t is None:
        c.add(f"{c.name('train')} is missing")
    else:
        c.number(t, "train.batch_size", 1, integer=True)
        steps = c.number(t, "train.num_steps", 0, integer=True)
        epochs = c.number(t, "train.num_epochs", 0)
        if steps == 0 and epochs == 0:
            c.add(f"{c.name('train.num_steps')} (or train.num_epochs) must be positive")
        c.number(t, "train.steps_per_call", 1, integer=True)
        c.number(t, "train.lr", 0, above=True)
        c.number(t, "train.weight_decay", 0)
        c.number(t, "train.warmup_steps", 0, integer=True)
        c.number(t, "train.grad_clip", 0)
        c.number(t, "train.eval_every", 0, integer=True)
        c.number(t, "train.ckpt_every", 0, integer=True)
        if "patience" in t:
            c.number(t, "train.patience", 0, integer=True)
        trainable = t.get("trainable", "all")
        if trainable not in TRAINABLE:
            c.add(f"{c.name('train.trainable')}={trainable!r}; valid: {TRAINABLE}")
        elif trainable == "new" and not (config.get("init_from") or warm_start):
            c.add(
                f"{c.name('train.trainable')}='new' trains only what a warm start adds; set init_from as well"
            )
        writers = t.get("writers", ("jsonl",))
        names = list(writers) if isinstance(writers, list | tuple) else [writers]
        for problem in check_writers(names):
            c.add(f"{c.name('train.writers')}: {problem}")
    data = config.get("data")
    if data is not None:
        c.number(data, "data.max_episodes", 0, integer=True)
        c.number(data, "data.stall_tail_steps", 0, integer=True)
        c.number(data, "data.min_episode_steps", 0, integer=True)
        if c.number(data, "data.drop_still_px", 0):
            c.number(data, "data.still_steps", 1, integer=True)
    _check_policy(c, config, task, longest)
    _check_eval(c, config.get("eval"), _horizon_room(config), pipeline=False)
    return c.problems


def _task_problems(c: _Checker, config: Mapping[str, Any]) -> str | None:
    """The task and env backend; returns the task when it is known."""
    task = config.get("task", "")
    try:
        task_spec(task)
    except ValueError as e:
        c.add(str(e))
        return None
    env = config.get("env") or {}
    try:
        check_env_backend(task, env.get("backend", "pymunk"), env.get("physics", ""))
    except ValueError as e:
        c.add(str(e))
    c.number(env, "env.workers", 0, integer=True)
    return task


def validate_train_config(config: Mapping[str, Any], out: str | os.PathLike | None = None) -> list[str]:
    """Every problem of a `train` config (and of its output folder `out`, default `run_dir`)."""
    c = _Checker()
    task = _task_problems(c, config)
    data = config.get("data") or {}
    if (
        data.get("path")
        and (data.get("format", "") or "replay") == "replay"
        and not Path(data["path"]).exists()
    ):
        c.add(
            f"data.path {data['path']} does not exist (make it with collect_demos, or pass --config.data.path)"
        )
    longest = _store_longest_episode(data)
    problems = c.problems + (_train_problems(config, "", task, longest) if task else [])
    folder = _Checker()
    folder.folder(out or config.get("run_dir"), "--out" if out else "run_dir")
    return problems + folder.problems


def validate_eval_config(
    ev: Mapping[str, Any], config: Mapping[str, Any], out: str | os.PathLike | None = None
) -> list[str]:
    """Every problem of eval settings `ev` for a checkpoint trained with `config` (whose chunk bounds
    `eval.n_action_steps`), and of the output folder `out`."""
    c = _Checker()
    _check_eval(c, ev, _horizon_room(config), pipeline=False)
    c.folder(out, "--out")
    return c.problems


def validate_demos_config(
    d: Mapping[str, Any], out: str | os.PathLike | None = None, where: str = "demos"
) -> list[str]:
    """Every problem of a `demos` block (and of its output folder `out`)."""
    c = _Checker(f"{where}.")
    c.number(d, "num_episodes", 1, integer=True)
    c.number(d, "seed_start", 0, integer=True)
    c.number(d, "workers", 1, integer=True)
    c.number(d, "action_noise", 0)
    problems = c.problems
    folder = _Checker()
    folder.folder(out, "--out")
    return problems + folder.problems


def validate_pipeline_config(config: Mapping[str, Any]) -> list[str]:
    """Every problem of a pipeline config, over all its stages, before any stage runs."""
    c = _Checker()
    task = _task_problems(c, config)
    problems = c.problems
    problems += validate_demos_config(config.get("demos") or {})
    col = config.get("collect") or {}
    cc = _Checker("collect.")
    cc.number(col, "num_episodes", 1, integer=True)
    cc.number(col, "num_envs", 1, integer=True)
    cc.number(col, "seed_start", 0, integer=True)
    cc.number(col, "stall_patience", 0, integer=True)
    cc.number(col, "stall_min_improvement", 0)
    max_steps = cc.number(col, "max_steps", 0, integer=True)
    pc = _Checker()
    pc.decision(col, "collect")
    pc.noise(
        col.get("noise_kind", "none"), (col.get("noise_level", 0.0),), "collect.noise_kind / noise_level(s)"
    )
    problems += cc.problems + pc.problems
    ec = _Checker()
    _check_eval(ec, config.get("eval"), None, pipeline=True)
    problems += ec.problems
    teacher, student = config.get("teacher") or {}, config.get("student") or {}
    if task:
        longest = _longest_episode(task, int(max_steps or 0))
        if teacher.get("checkpoint"):
            from s2l_jax.train.checkpoint import POLICY_FILE

            if not (Path(teacher["checkpoint"]) / POLICY_FILE).exists():
                problems.append(f"teacher.checkpoint {teacher['checkpoint']} holds no {POLICY_FILE}")
        else:
            problems += _train_problems(teacher, "teacher.", task, longest)
        problems += _train_problems(
            student, "student.", task, longest, warm_start=bool(student.get("init_from_teacher"))
        )
        room = _horizon_room(teacher) if not teacher.get("checkpoint") else None
        n_act = (config.get("eval") or {}).get("n_action_steps", 0)
        if isinstance(n_act, int) and room is not None and n_act > room[1] - room[0]:
            problems.append(
                f"eval.n_action_steps={n_act} does not fit the teacher's chunk: action_offset {room[0]} + "
                f"n_action_steps {n_act} exceeds horizon {room[1]}"
            )
    folder = _Checker()
    folder.folder(config.get("run_dir"), "run_dir (--out)")
    return problems + folder.problems
