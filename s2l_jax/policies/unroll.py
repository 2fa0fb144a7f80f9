"""The closed loop on host envs: one unroll for evaluation and collection, with pluggable recorders.

A batched env (`envs.batched.BatchedEnv`, optionally wrapped by env noise) is driven by a jitted decision
function (`decision.make_act_fn`): one call per decision for all envs, its executed actions stepped one by
one. What to keep is passed in as recorders (trajectories, hovering, frames), not branched inside the loop.
The pieces the MJX scan shares (`shift_in`, `StallRule`) are pure array functions.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Sequence
from typing import Any, Protocol

import jax
import jax.numpy as jnp
import numpy as np
from tqdm.auto import tqdm

from s2l_jax.data.sequences import still_steps
from s2l_jax.policies.decision import ActFn
from s2l_jax.policies.diffusion_policy import PolicySpec

CONTEXT_SOURCES = ("commanded", "executed")


def shift_in(buf_BxCx: Any, new_Bx: Any) -> Any:
    """Drops the oldest slot of a (B, C, ...) history and appends `new` (B, ...) as the newest (NumPy in,
    NumPy out; jax arrays in, jax arrays out)."""
    xp = jnp if isinstance(buf_BxCx, jax.Array) else np
    return xp.concatenate([buf_BxCx[:, 1:], xp.asarray(new_Bx).astype(buf_BxCx.dtype)[:, None]], axis=1)


@dataclasses.dataclass(frozen=True)
class StallRule:
    """Early stopping of teacher collection (SPEC §4): an episode whose progress has not risen by more than
    `min_improvement` (task progress units) for `patience` decisions is stopped and flagged; 0 = off."""

    patience: int = 0
    min_improvement: float = 1e-6

    def init(self, batch: int, xp: Any = np) -> tuple[Any, Any, Any]:
        """(best progress, decisions since it, stalled) at reset (NumPy, or `xp=jnp` inside a scan)."""
        return xp.full(batch, -xp.inf), xp.zeros(batch, xp.int32), xp.zeros(batch, bool)

    def update(self, carry: tuple[Any, Any, Any], progress_B: Any, was_active_B: Any, done_B: Any):
        """After a decision's steps: the new carry and the envs that stall now (to be stopped)."""
        xp = jnp if isinstance(progress_B, jax.Array) else np
        best, since, stalled = carry
        improved = progress_B > best + self.min_improvement
        best = xp.where(improved, progress_B, best)
        since = xp.where(improved, 0, since + 1)
        if not self.patience:
            return (best, since, stalled), xp.zeros_like(stalled)
        newly = was_active_B & ~done_B & (since >= self.patience)
        return (best, since, stalled | newly), newly


class Recorder(Protocol):
    """What an unroll keeps besides the episode bookkeeping; `result` is merged into the unroll's output."""

    def on_decision(self, active_B: np.ndarray, aux: dict[str, np.ndarray]) -> None: ...

    def on_step(
        self, env: Any, active_B: np.ndarray, obs_BxO: np.ndarray, commanded_BxA: np.ndarray
    ) -> None: ...

    def result(self, env: Any) -> dict[str, Any]: ...


class TrajectoryRecorder:
    """Per env: obs, DP state and commanded action at every step it takes; the chosen chunk and the
    candidates' densities (and, with `candidates`, the candidates) at every decision it makes."""

    def __init__(self, batch: int, candidates: bool = False):
        self.steps = [{"obs": [], "action": [], "state": []} for _ in range(batch)]
        self.decisions = [{"chunk": [], "z": [], "chosen_z": [], "candidates": []} for _ in range(batch)]
        self.candidates = candidates

    def on_decision(self, active_B, aux):
        for i in np.flatnonzero(active_B):
            d = self.decisions[i]
            d["chunk"].append(aux["window"][i])
            d["z"].append(aux["z"][i])
            d["chosen_z"].append(aux["chosen_z"][i])
            if self.candidates:
                d["candidates"].append(aux["candidates"][i])

    def on_step(self, env, active_B, obs_BxO, commanded_BxA):
        for i in np.flatnonzero(active_B):
            s = self.steps[i]
            s["obs"].append(obs_BxO[i].copy())
            s["state"].append(env.envs[i].get_state())
            s["action"].append(commanded_BxA[i])

    def result(self, env):
        return {"trajectories": self.steps, "decisions": self.decisions}


class HoverRecorder:
    """Hovering: per episode, the steps after which the agent (obs dims `agent_dims`) moves less than
    `motion` env units over the next `window` steps (`sequences.still_steps`)."""

    def __init__(self, agent_dims: tuple[int, ...], window: int = 8, motion: float = 5.0):
        self.dims, self.window, self.motion = list(agent_dims), window, motion
        self.positions: list[np.ndarray] = []

    def on_decision(self, active_B, aux):
        pass

    def on_step(self, env, active_B, obs_BxO, commanded_BxA):
        self.positions.append(np.asarray(obs_BxO[:, self.dims], np.float64))

    def result(self, env):
        if not self.positions:
            return {}
        return {"still_steps": still_counts(self.positions, env.length, self.window, self.motion)}


class FrameRecorder:
    """Frames of the first `num_envs` envs, drawn by `render(single_env, commanded_action)` before each step."""

    def __init__(self, render: Callable[[Any, np.ndarray], np.ndarray], num_envs: int):
        self.render, self.frames = render, [[] for _ in range(num_envs)]

    def on_decision(self, active_B, aux):
        pass

    def on_step(self, env, active_B, obs_BxO, commanded_BxA):
        for e, frames in enumerate(self.frames):
            frames.append(self.render(env.envs[e], commanded_BxA[e]))

    def result(self, env):
        return {"frames": self.frames}


def still_counts(positions: list[np.ndarray], lengths: np.ndarray, steps: int, motion: float) -> np.ndarray:
    """Per episode, the steps after which the agent moves less than `motion` over the next `steps` steps
    (`sequences.still_steps`), from `positions`, one (B, D) array per env step (the agent before each
    action), over each episode's first `lengths` steps."""
    traj = np.stack(positions, axis=1)  # (B, T, D)
    lengths = np.asarray(lengths, np.int64)
    if lengths.shape != (traj.shape[0],) or np.any(lengths > traj.shape[1]) or np.any(lengths < 0):
        raise ValueError(
            f"lengths {lengths.tolist()} do not fit the {traj.shape[0]} envs × {traj.shape[1]} recorded steps"
        )
    valid = np.arange(traj.shape[1])[None, :] < lengths[:, None]  # (B, T): each episode's own steps
    flags = still_steps(traj[valid], np.cumsum(lengths)[lengths > 0], steps, motion)
    return np.bincount(
        np.repeat(np.arange(len(lengths)), lengths), weights=flags, minlength=len(lengths)
    ).astype(np.int64)


def env_progress(info: dict[str, np.ndarray]) -> np.ndarray:
    """Task progress used by the stall rule (higher is better): the env's own `progress` if it reports one
    (robomimic: −(eef-to-object + object-to-goal distance) in m), else Push-T coverage, else the score."""
    for key in ("progress", "coverage", "score"):
        if key in info:
            return np.asarray(info[key], np.float64)
    raise KeyError(f"no progress measure among the env's info keys {sorted(info)}")


def split_key(key: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(the next key, this decision's key) of one key; of a (K,) array of keys, each model's pair, as
    `jax.random.split` gives it for that model's key alone."""
    raw = not jax.dtypes.issubdtype(key.dtype, jax.dtypes.prng_key)  # a uint32 (2,) key per model
    if key.ndim == (1 if raw else 0):
        nxt, sub = jax.random.split(key)
        return nxt, sub
    both = jax.vmap(jax.random.split)(key)
    return both[:, 0], both[:, 1]


def unroll(
    env: Any,
    act_fn: ActFn,
    spec: PolicySpec,
    seeds: np.ndarray,
    key: jax.Array,
    context_source: str = "commanded",
    max_steps: int = 0,
    stall: StallRule = StallRule(),
    recorders: Sequence[Recorder] = (),
    progress: bool = False,
) -> dict[str, Any]:
    """Runs one episode per seed in the batched `env` with a policy of shape `spec`; returns per-episode arrays (`scores`, `successes`,
    `lengths`, `seeds`, `stalled`), the wall seconds spent deciding (`policy_seconds`, the device's work
    included) and stepping the envs (`env_seconds`), plus what the recorders keep.

    The observation history is padded at reset by repeating the first observation (DP's convention);
    the context holds the policy's own last `context` commanded actions (`context_source="commanded"`)
    or the actions after the env's noise (`"executed"`), masked until the episode has produced them.
    Before a decision's steps the env sees the policy's predicted window (`begin_decision`), which
    BID's noise reads. `max_steps` 0 = the env's own limit. `key` is one key, or for an act function of
    K models (`decision.make_act_fn_many`) a (K,) array of keys, split model by model (`split_key`).
    """
    if context_source not in CONTEXT_SOURCES:
        raise ValueError(f"context_source must be one of {CONTEXT_SOURCES}, got {context_source!r}")
    obs = env.reset(seeds)
    b, context = len(seeds), spec.context
    hist = np.repeat(obs[:, None], spec.n_obs_steps, axis=1)
    ctx = np.zeros((b, context, spec.action_dim), np.float32)
    mask = np.zeros((b, context), bool)
    max_steps = min(max_steps or env.max_steps, env.max_steps)
    stall_carry = stall.init(b)
    t = 0
    seconds = {"policy": 0.0, "env": 0.0}  # wall time deciding (device sync included) and stepping
    bar = tqdm(total=max_steps, desc="rollout", leave=False, disable=not progress)
    while t < max_steps and not np.all(env.done):
        t0 = time.perf_counter()
        key, sub = split_key(key)
        actions, aux = act_fn(hist, ctx, mask, sub)
        seconds["policy"] += time.perf_counter() - t0
        was_active = ~env.done
        for r in recorders:
            r.on_decision(was_active, aux)
        env.begin_decision(np.asarray(aux["window"]))
        for j in range(actions.shape[1]):
            if t >= max_steps or np.all(env.done):
                break
            for r in recorders:
                r.on_step(env, ~env.done, obs, actions[:, j])
            t0 = time.perf_counter()
            obs, _, _, info = env.step(actions[:, j])
            seconds["env"] += time.perf_counter() - t0
            hist = shift_in(hist, obs)
            if context:
                # an env without a noise wrapper executes what it is commanded (and reports nothing)
                executed = info.get("executed_action", actions[:, j])
                used = executed if context_source == "executed" else actions[:, j]
                ctx = shift_in(ctx, used)
                mask = shift_in(mask, np.ones(b, bool))
            t += 1
            bar.update(1)
        if stall.patience:
            stall_carry, newly = stall.update(
                stall_carry, env_progress(env.info_arrays()), was_active, env.done
            )
            env.done[newly] = True  # early stop: a stalled episode ends here and is flagged
    bar.close()
    out = {
        "seeds": np.asarray(seeds),
        "scores": env.score.copy(),
        "successes": env.success.copy(),
        "lengths": env.length.copy(),
        "stalled": np.asarray(stall_carry[2]),
        "policy_seconds": seconds["policy"],
        "env_seconds": seconds["env"],
    }
    for r in recorders:
        out.update(r.result(env))
    return out
