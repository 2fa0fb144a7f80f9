"""The decision rule as a value: how a policy turns one observation into the actions it executes.

`DecisionRule` (one draw, or N candidates picked by mode seeking) and `Sampler` (which diffusion sampler and
how many steps) are small frozen types with one config name each; `make_decide` turns them into one pure,
jit- and vmap-able function `(obs, ctx, mask, key) -> (actions, aux)` shared by the host loop and the MJX
scan, and `make_act_fn` jits it for host rollouts (`make_act_fn_many`: K policies of one structure at
once, each on its own envs).
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable, Mapping
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh

from s2l_jax.diffusion.sampling import METHODS
from s2l_jax.parallel import DATA_AXIS, host_mesh, pad_rows, replicate, shard_rows
from s2l_jax.policies.diffusion_policy import DiffusionPolicy
from s2l_jax.policies.mode_seeking import farthest_kept, propose_and_pick

# how a mode-seeking decision picks among its candidates: "density" draws by kNN density with d (as the
# teacher collects); "farthest" executes, of the candidates that d keeps, the one whose first executed action
# lies farthest from the agent (needs the task's agent obs dims)
PICKS = ("density", "farthest")

# (obs_hist (B, To, O), context (B, c, A), context_mask (B, c), key) -> (actions to execute (B, n, A), aux)
# aux: "window" (B, H, A), the chosen chunk in env units (what BID's noise reads); with candidates also "z"
# (B, N), the candidates' densities, and "chosen_z" (B,), the chosen one's.
DecideFn = Callable[[jax.Array, jax.Array, jax.Array, jax.Array], tuple[jax.Array, dict[str, jax.Array]]]
# the same on NumPy arrays, jitted, for host rollouts
ActFn = Callable[[np.ndarray, np.ndarray, np.ndarray, jax.Array], tuple[np.ndarray, dict[str, np.ndarray]]]


@dataclasses.dataclass(frozen=True)
class Sampler:
    """Which diffusion sampler a decision runs: `method` "" and `num_steps` 0 mean the policy's own."""

    method: str = ""
    num_steps: int = 0

    def __post_init__(self):
        if self.method and self.method not in METHODS:
            raise ValueError(f"unknown sampler method {self.method!r}; valid: {METHODS}")
        if self.num_steps < 0:
            raise ValueError(f"sampler num_steps must be >= 0 (0 = the policy's own), got {self.num_steps}")

    @classmethod
    def from_config(cls, cfg: Mapping[str, Any]) -> Sampler:
        return cls(method=str(cfg.get("method", "") or ""), num_steps=int(cfg.get("num_steps", 0) or 0))

    def info(self, policy: DiffusionPolicy) -> dict[str, Any]:
        """The sampler a policy actually runs under these settings (as evaluation reports record it)."""
        s = policy.spec
        return {"method": self.method or s.sampler, "num_steps": int(self.num_steps or s.num_inference_steps)}


@dataclasses.dataclass(frozen=True)
class DecisionRule:
    """One draw per decision (`num_candidates` 1), or N candidate chunks picked by mode seeking with
    coefficient `mode_coef` = d over `n_modes` modes (SPEC §2); `pick="farthest"` executes instead, of the
    candidates that d keeps, the one whose first executed action lies farthest from the agent."""

    num_candidates: int = 1
    mode_coef: float = 0.5
    pick: str = "density"
    n_modes: int = 3

    def __post_init__(self):
        if self.pick not in PICKS:
            raise ValueError(f"unknown pick {self.pick!r}; valid: {PICKS}")
        if self.num_candidates < 1:
            raise ValueError(f"num_candidates must be >= 1 (1 = one draw), got {self.num_candidates}")
        if not -1.0 <= self.mode_coef <= 1.0:
            raise ValueError(f"mode_coef d must lie in [-1, 1], got {self.mode_coef}")
        if self.n_modes < 1:
            raise ValueError(f"n_modes must be >= 1, got {self.n_modes}")
        if self.pick != "density" and self.num_candidates == 1:
            raise ValueError(f"pick {self.pick!r} chooses among candidates: it needs num_candidates > 1")

    @classmethod
    def from_config(cls, cfg: Mapping[str, Any]) -> DecisionRule:
        return cls(
            num_candidates=max(1, int(cfg.get("num_candidates", 1) or 1)),
            mode_coef=float(cfg.get("mode_coef", 0.5)),
            pick=str(cfg.get("pick", "density") or "density"),
            n_modes=int(cfg.get("n_modes", 3)),
        )

    @property
    def seeks_modes(self) -> bool:
        return self.num_candidates > 1

    def info(self) -> dict[str, Any] | None:
        """How decisions are picked, as reports record it: None for one draw, else N, d and, unless they
        are the defaults, the pick and the number of modes."""
        if not self.seeks_modes:
            return None
        out: dict[str, Any] = {"num_candidates": self.num_candidates, "mode_coef": self.mode_coef}
        if self.pick != "density":
            out["pick"] = self.pick
        if self.n_modes != 3:
            out["n_modes"] = self.n_modes
        return out

    def check(self, action_dim: int, agent_dims: tuple[int, ...]) -> None:
        """Raises ValueError for a "farthest" pick without one agent obs dim per action dim."""
        if self.pick == "farthest" and len(agent_dims) != action_dim:
            raise ValueError(
                f"pick 'farthest' measures each candidate's action from the agent: it needs one agent obs dim "
                f"per action dim ({action_dim}), got {tuple(agent_dims)} (a task without "
                "TaskSpec.agent_obs_dims cannot use it)"
            )


def make_decide(
    policy: DiffusionPolicy,
    params: Any,
    rule: DecisionRule = DecisionRule(),
    sampler: Sampler = Sampler(),
    agent_dims: tuple[int, ...] = (),
) -> DecideFn:
    """One closed-loop decision of `policy` (pure, unjitted), decided as `rule` says with `sampler`.

    A policy with an action context (a student) conditions every draw on it. With mode seeking, the pick
    is the one teacher collection makes (`mode_seeking.propose_and_pick`); "farthest" measures each
    candidate's first executed action from the agent, the obs dims `agent_dims` of the newest frame.
    """
    use_ctx = policy.spec.context > 0
    steps, method = sampler.num_steps or None, sampler.method or None
    if not rule.seeks_modes:

        def decide_once(obs, ctx, mask, key):
            chunk = policy.predict(
                params, obs, key, ctx if use_ctx else None, mask if use_ctx else None,
                num_steps=steps, method=method,
            )  # fmt: skip
            return policy.executed(chunk), {"window": chunk}

        return decide_once

    rule.check(policy.spec.action_dim, agent_dims)
    dims = jnp.asarray(agent_dims, jnp.int32)
    first = policy.spec.action_offset

    def decide(obs, ctx, mask, key):
        chosen, idx, z, cands = propose_and_pick(
            policy, params, obs, key, rule.num_candidates, rule.mode_coef, rule.n_modes, steps, method,
            ctx if use_ctx else None, mask if use_ctx else None,
        )  # fmt: skip
        if rule.pick == "farthest":
            moves = jnp.linalg.norm(cands[:, :, first] - obs[:, -1, dims][:, None], axis=-1)  # (B, N)
            idx = farthest_kept(moves, z, rule.mode_coef)
            chosen = jnp.take_along_axis(cands, idx[:, None, None, None], axis=1)[:, 0]
        chosen_z = jnp.take_along_axis(z, idx[:, None], axis=1)[:, 0]
        aux = {"window": chosen, "z": z, "chosen_z": chosen_z, "candidates": cands}
        return policy.executed(chosen), aux

    return decide


def make_act_fn(
    policy: DiffusionPolicy,
    params: Any,
    rule: DecisionRule = DecisionRule(),
    sampler: Sampler = Sampler(),
    agent_dims: tuple[int, ...] = (),
    mesh: Mesh | None = None,
) -> ActFn:
    """`make_decide`, jitted, on NumPy arrays: one call per decision for all host envs. The policy and its
    params are arguments of the compiled program, not constants in it, so every act function of one
    policy structure and settings (each validation during training, say) reuses one compilation.

    The envs' rows are split over `mesh`'s `data` axis, padded (repeating the last row) up to a multiple
    of its devices and cut back after (one process only): a padded batch draws the random numbers of B + pad envs, so its
    envs see other draws than one device gives them. Without a mesh, on the CPU, they are split over
    `parallel.host_mesh(B)`, the cores, only ever evenly: the one-device draws, up to float rounding.
    """
    rule.check(policy.spec.action_dim, agent_dims)
    if mesh is not None and jax.process_count() > 1:
        raise ValueError("sharded candidate sampling is single-process only (docs/multi_gpu.md, Limits)")
    settings = {"rule": rule, "sampler": sampler, "agent_dims": tuple(agent_dims)}
    placed: dict[Mesh, tuple[DiffusionPolicy, Any]] = {}  # policy and params replicated, per mesh

    def act(obs, ctx, mask, key):
        split = mesh or host_mesh(len(obs))
        if split is None:
            return jax.device_get(_decide(policy, params, obs, ctx, mask, key, **settings))
        if split not in placed:
            placed[split] = replicate((policy, params), split)
        rows = len(obs)
        padded = [pad_rows(np.asarray(x), split.shape[DATA_AXIS]) for x in (obs, ctx, mask)]
        out = _decide(*placed[split], *shard_rows(padded, split), replicate(key, split), **settings)
        return jax.tree.map(lambda x: np.asarray(x)[:rows], jax.device_get(out))

    return act


@functools.partial(jax.jit, static_argnames=("rule", "sampler", "agent_dims"))
def _decide(
    policy: DiffusionPolicy,
    params: Any,
    obs: jax.Array,
    ctx: jax.Array,
    mask: jax.Array,
    key: jax.Array,
    rule: DecisionRule,
    sampler: Sampler,
    agent_dims: tuple[int, ...],
) -> tuple[jax.Array, dict[str, jax.Array]]:
    return make_decide(policy, params, rule, sampler, agent_dims)(obs, ctx, mask, key)


def make_act_fn_many(
    policy_K: DiffusionPolicy,
    params_K: Any,
    rule: DecisionRule = DecisionRule(),
    sampler: Sampler = Sampler(),
    agent_dims: tuple[int, ...] = (),
) -> ActFn:
    """`make_act_fn` for K policies of one structure at once (`policy_K`, `params_K`: stacked pytrees,
    leading axis K), as one vmapped program: each call takes the obs, context and mask of K·E host envs
    (model k's at rows k·E to (k+1)·E) and K keys, and model k decides for its E envs with key k, as it
    would alone (`unroll` splits a (K,) key array model by model)."""
    rule.check(policy_K.spec.action_dim, agent_dims)
    settings = {"rule": rule, "sampler": sampler, "agent_dims": tuple(agent_dims)}
    return lambda obs, ctx, mask, keys_K: jax.device_get(
        _decide_many(policy_K, params_K, obs, ctx, mask, keys_K, **settings)
    )


@functools.partial(jax.jit, static_argnames=("rule", "sampler", "agent_dims"))
def _decide_many(
    policy_K: DiffusionPolicy,
    params_K: Any,
    obs: jax.Array,
    ctx: jax.Array,
    mask: jax.Array,
    keys_K: jax.Array,
    rule: DecisionRule,
    sampler: Sampler,
    agent_dims: tuple[int, ...],
) -> tuple[jax.Array, dict[str, jax.Array]]:
    k = keys_K.shape[0]
    per_model = lambda x: x.reshape(k, x.shape[0] // k, *x.shape[1:])
    decide = lambda p, w, o, c, m, key: make_decide(p, w, rule, sampler, agent_dims)(o, c, m, key)
    out = jax.vmap(decide)(policy_K, params_K, per_model(obs), per_model(ctx), per_model(mask), keys_K)
    return jax.tree.map(lambda x: x.reshape(-1, *x.shape[2:]), out)
