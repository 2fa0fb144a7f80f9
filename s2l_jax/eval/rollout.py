"""Batched closed-loop rollouts of a policy on host envs: one jitted policy call per decision for all envs."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from tqdm.auto import tqdm

from s2l_jax.data.sequences import still_steps
from s2l_jax.distill.mode_seeking import farthest_kept, propose_and_pick
from s2l_jax.eval.metrics import still_summary, summarize
from s2l_jax.policies.diffusion_policy import DiffusionPolicy

# how a mode-seeking decision picks among its candidates: "density" draws by kNN density with d (as the
# teacher collects); "farthest" executes, of the candidates that d keeps, the one whose first executed action
# lies farthest from the agent (needs the task's agent obs dims)
PICKS = ("density", "farthest")

# (obs_hist (B, To, O), context (B, c, A), context_mask (B, c), key) -> actions to execute (B, n, A)
ActFn = Callable[[np.ndarray, np.ndarray, np.ndarray, jax.Array], np.ndarray]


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


def decision_fn(
    policy: DiffusionPolicy, params: Any, num_steps: int | None = None, method: str | None = None
) -> Callable[[jax.Array, jax.Array, jax.Array, jax.Array], jax.Array]:
    """One closed-loop decision (pure, unjitted): sample a chunk, conditioned on the context if the
    policy has one, and return its executed part (B, n, A)."""

    def decide(obs, ctx, mask, key):
        use_ctx = policy.spec.context > 0
        chunk = policy.predict(
            params,
            obs,
            key,
            ctx if use_ctx else None,
            mask if use_ctx else None,
            num_steps=num_steps,
            method=method,
        )
        return policy.executed(chunk)

    return decide


def mode_seeking_decision_fn(
    policy: DiffusionPolicy,
    params: Any,
    num_candidates: int,
    mode_coef: float,
    n_modes: int = 3,
    num_steps: int | None = None,
    method: str | None = None,
    with_aux: bool = False,
    pick: str = "density",
    agent_dims: tuple[int, ...] = (),
) -> Callable:
    """A decision with mode seeking (pure, unjitted): N candidate chunks, kNN densities in normalized
    units, one pick by the mode coefficient d, and its executed part (B, n, A).

    `pick="farthest"` executes instead, of the candidates that d keeps (all at d = 0), the one whose first
    executed action lies farthest (env units) from the agent: the obs dims `agent_dims` of the newest
    frame (`TaskSpec.agent_obs_dims`), one per action dim, for actions that are agent positions (Push-T).

    With the default pick, the same pick as teacher collection (`distill.mode_seeking.propose_and_pick`). A policy with an
    action context (a student) conditions every candidate on it. `with_aux` also returns the chosen chunk
    (B, H, A), the densities z (B, N) and the chosen one's (B,), as teacher collection stores.
    """
    use_ctx = policy.spec.context > 0
    check_pick(pick, agent_dims, policy.spec.action_dim)
    dims = jnp.asarray(agent_dims, jnp.int32)
    first = policy.spec.action_offset

    def decide(obs, ctx, mask, key):
        chosen, idx, z, cands = propose_and_pick(
            policy, params, obs, key, num_candidates, mode_coef, n_modes, num_steps, method,
            ctx if use_ctx else None, mask if use_ctx else None,
        )  # fmt: skip
        if pick == "farthest":
            moves = jnp.linalg.norm(cands[:, :, first] - obs[:, -1, dims][:, None], axis=-1)  # (B, N)
            idx = farthest_kept(moves, z, mode_coef)
            chosen = jnp.take_along_axis(cands, idx[:, None, None, None], axis=1)[:, 0]
        if not with_aux:
            return policy.executed(chosen)
        chosen_z = jnp.take_along_axis(z, idx[:, None], axis=1)[:, 0]
        return policy.executed(chosen), {"chunk": chosen, "z": z, "chosen_z": chosen_z}

    return decide


def _check_known_pick(pick: str) -> None:
    if pick not in PICKS:
        raise ValueError(f"unknown pick {pick!r}; valid: {PICKS}")


def check_pick(pick: str, agent_dims: tuple[int, ...], action_dim: int) -> None:
    """Raises ValueError for an unknown pick, or a "farthest" pick without one agent obs dim per action dim."""
    _check_known_pick(pick)
    if pick == "farthest" and len(agent_dims) != action_dim:
        raise ValueError(
            f"pick 'farthest' measures each candidate's action from the agent: it needs one agent obs dim "
            f"per action dim ({action_dim}), got {tuple(agent_dims)} (a task without TaskSpec.agent_obs_dims "
            "cannot use it)"
        )


def selection_info(
    num_candidates: int | None, mode_coef: float, pick: str = "density"
) -> dict[str, Any] | None:
    """How decisions are picked, as `make_act_fn`'s keywords: None for one sample, else N candidates, d
    and, unless it is the default "density", the pick."""
    _check_known_pick(pick)
    if not num_candidates or num_candidates <= 1:
        if pick != "density":
            raise ValueError(f"pick {pick!r} chooses among candidates: it needs num_candidates > 1")
        return None
    info = {"num_candidates": int(num_candidates), "mode_coef": float(mode_coef)}
    if pick != "density":
        info["pick"] = pick
    return info


def rule_keywords(rule: dict[str, Any] | None, agent_dims: tuple[int, ...]) -> dict[str, Any]:
    """`make_act_fn`'s keywords for a `selection_info` rule: the rule, plus the task's agent obs dims when
    its pick needs them ({} for one draw per decision)."""
    if not rule:
        return {}
    return (
        {**rule, "agent_dims": tuple(agent_dims)} if rule.get("pick", "density") != "density" else dict(rule)
    )


def make_act_fn(
    policy: DiffusionPolicy,
    params: Any,
    num_steps: int | None = None,
    method: str | None = None,
    num_candidates: int | None = None,
    mode_coef: float = 0.5,
    pick: str = "density",
    agent_dims: tuple[int, ...] = (),
) -> ActFn:
    """The jitted decision function of `policy` for host rollouts (NumPy in and out); `num_candidates`
    (> 1) decides by mode seeking over that many candidates with coefficient `mode_coef`, picked as `pick`
    says (`mode_seeking_decision_fn`; "farthest" needs the task's `agent_dims`)."""
    rule = selection_info(num_candidates, mode_coef, pick)
    if rule is not None:
        decide = mode_seeking_decision_fn(
            policy, params, **rule, num_steps=num_steps, method=method, agent_dims=agent_dims
        )
    else:
        decide = decision_fn(policy, params, num_steps, method)
    act = jax.jit(decide)
    return lambda obs, ctx, mask, key: np.asarray(act(obs, ctx, mask, key))


def rollout(
    env: Any,
    act_fn: ActFn,
    seeds: np.ndarray,
    key: jax.Array,
    n_obs_steps: int,
    action_dim: int,
    context: int = 0,
    context_source: str = "commanded",
    max_steps: int | None = None,
    render_fn: Callable[[Any, int], np.ndarray] | None = None,
    render_envs: int = 0,
    progress: bool = False,
    agent_dims: tuple[int, ...] = (),
    still_rule: tuple[int, float] = (8, 5.0),
) -> dict[str, Any]:
    """Runs one episode per seed in the batched `env` and returns the summary plus optional frames.

    With `agent_dims` (the obs dims of the agent's position, `TaskSpec.agent_obs_dims`) the summary also
    counts each episode's hovering steps (`still_steps`) and their share of all steps (`still_fraction`):
    the steps after which the agent moves less than `still_rule[1]` env units over the next
    `still_rule[0]` steps (the task's `TaskSpec.still_steps`, `still_motion`).

    The observation history is padded at reset by repeating the first observation (DP's convention);
    the context holds the policy's own last `context` commanded actions (`context_source="commanded"`)
    or the actions after the env's noise (`"executed"`), masked until the episode has produced them.
    """
    if context_source not in ("commanded", "executed"):
        raise ValueError(f"context_source must be 'commanded' or 'executed', got {context_source!r}")
    obs = env.reset(seeds)
    b = len(seeds)
    hist = np.repeat(obs[:, None], n_obs_steps, axis=1)
    ctx = np.zeros((b, context, action_dim), np.float32)
    mask = np.zeros((b, context), bool)
    max_steps = max_steps or env.max_steps
    frames: list[list[np.ndarray]] = [[] for _ in range(render_envs)]
    t = 0
    positions: list[np.ndarray] = []
    bar = tqdm(total=max_steps, desc="rollout", leave=False, disable=not progress)
    while t < max_steps and not np.all(env.done):
        key, sub = jax.random.split(key)
        actions = act_fn(hist, ctx, mask, sub)
        for j in range(actions.shape[1]):
            if t >= max_steps or np.all(env.done):
                break
            for e in range(render_envs):
                frames[e].append(render_fn(env.envs[e], actions[e, j]))
            if agent_dims:
                positions.append(np.asarray(obs[:, list(agent_dims)], np.float64))
            obs, _, _, info = env.step(actions[:, j])
            hist = np.concatenate([hist[:, 1:], obs[:, None]], axis=1)
            if context:
                used = actions[:, j]
                if context_source == "executed" and "executed_action" in info:
                    used = info["executed_action"]
                ctx = np.concatenate([ctx[:, 1:], np.asarray(used, np.float32)[:, None]], axis=1)
                mask = np.concatenate([mask[:, 1:], np.ones((b, 1), bool)], axis=1)
            t += 1
            bar.update(1)
    bar.close()
    out = summarize(env.score, env.success, env.length, seeds)
    if agent_dims and positions:
        out.update(still_summary(still_counts(positions, env.length, *still_rule), env.length))
    if render_envs:
        out["frames"] = frames
    return out
