"""The MJX twin as a closed-loop env with its noise as a wrapper: pure batched reset / decide / step.

`TwinLoop` is what the jitted unroll (`policies.unroll_scan`) drives, the counterpart of a host
`BatchedEnv` wrapped by `envs.noise.NoisyEnv`: the same start states and pre-drawn noise
(`noise_jax.host_draws`) give the same episodes as the pymunk env.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from s2l_jax.envs import mjx_pusht as mp
from s2l_jax.envs import noise_jax as nj
from s2l_jax.envs.mjx_pusht_model import PhysicsParams, parse_physics
from s2l_jax.envs.noise import NoiseConfig
from s2l_jax.envs.pusht import ACTION_DIM

PUSHT_ACTION_RANGE = (512.0, 512.0)  # px: the pymunk env's action box, [0, 512]²


@struct.dataclass
class LoopState:
    """The batched twin's state, its noise recursions' state and the episodes' pre-drawn noise."""

    env: mp.State
    noise: nj.NoiseState
    draws: nj.NoiseDraws

    @property
    def obs(self) -> jax.Array:
        return self.env.obs

    @property
    def done(self) -> jax.Array:
        return self.env.done

    @property
    def progress(self) -> jax.Array:
        """What the stall rule watches: Push-T coverage."""
        return self.env.coverage


@struct.dataclass
class TwinLoop:
    """The twin `env` under env noise `noise` (action range in env units per action dim). The noise's
    level is read from the draws (`NoiseDraws.level`), not from `noise`."""

    env: mp.MJXPushT
    noise: NoiseConfig = struct.field(pytree_node=False, default=NoiseConfig())
    action_range: tuple[float, ...] = struct.field(pytree_node=False, default=(512.0, 512.0))

    @property
    def max_steps(self) -> int:
        return self.env.max_steps

    def reset(self, init_Bx5: jax.Array, draws: nj.NoiseDraws, window: int) -> LoopState:
        """Fresh episodes from `init_Bx5` with pre-drawn noise; `window` is the length of the policy's
        predicted window (what `bid` noise reads at every decision)."""
        b, a = init_Bx5.shape[0], len(self.action_range)
        noise = jax.vmap(lambda _: nj.init_state(a, window if self.noise.kind == "bid" else 0))(jnp.arange(b))
        return LoopState(mp.batch_reset(self.env, init_Bx5), noise, draws)

    def begin_decision(self, s: LoopState, window_BxTxA: jax.Array) -> LoopState:
        """Shows the noise the policy's predicted window (env units) before a decision's steps."""
        if self.noise.kind != "bid":
            return s
        noise = jax.vmap(nj.begin_decision, in_axes=(None, 0, 0, 0))(
            self.noise, s.draws, s.noise, window_BxTxA
        )
        return s.replace(noise=noise)

    def step(self, s: LoopState, action_BxA: jax.Array) -> tuple[LoopState, dict[str, jax.Array]]:
        """One control step of every env; returns the new state and the step's trace (obs and DP state
        before the step, the commanded and executed actions, reward and block pose after it, and whether
        the env was running)."""
        rng = jnp.asarray(self.action_range, jnp.float32)
        t = s.noise.t
        executed, noise = jax.vmap(nj.apply_action_noise, in_axes=(None, 0, 0, 0, None))(
            self.noise, s.draws, s.noise, action_BxA, rng
        )
        before = {"obs": s.env.obs, "state": dp_state(s.env), "active": ~s.env.done}
        env = mp.batch_step(self.env, s.env, executed)
        hit, delta = jax.vmap(nj.push_displacement, in_axes=(None, 0, 0))(self.noise, s.draws, t)
        if self.noise.kind == "push":
            env = mp.reset_where(hit & ~env.done, env, jax.vmap(mp.displace_block)(env, delta))
        trace = {
            **before,
            "action": action_BxA,
            "executed": executed,
            "reward": env.reward,
            "block_pose": mp.block_pose(env),
        }
        return s.replace(env=env, noise=noise), trace

    def stop(self, s: LoopState, stop_B: jax.Array) -> LoopState:
        """Ends the episodes of `stop_B` here (the stall rule's early stop)."""
        return s.replace(env=s.env.replace(done=s.env.done | stop_B))


def dp_state(state: mp.State) -> jax.Array:
    """(B, 5) agent (x, y), block (x, y), block angle mod 2π: the pymunk env's `get_state`."""
    q = state.data.qpos[..., :5]
    return jnp.concatenate([q[..., :4], jnp.mod(q[..., 4:5], 2 * jnp.pi)], axis=-1)


def episode_summary(s: LoopState) -> dict[str, Any]:
    """Per-episode score, success and length of a finished unroll."""
    return {"scores": s.env.score, "successes": s.env.success, "lengths": s.env.steps}


@functools.cache
def default_twin(params: PhysicsParams | None = None) -> mp.MJXPushT:
    """The twin with the given (default: tuned) physics, built once per process."""
    return mp.make_env(params)


def twin(physics: str = "") -> mp.MJXPushT:
    """The twin for a config's `env.physics`: PhysicsParams overrides such as "iterations=1" ("" = tuned)."""
    return default_twin(parse_physics(physics) if physics else None)


def with_episode_limit(env: mp.MJXPushT, max_steps: int) -> mp.MJXPushT:
    """`env` whose episodes end after at most `max_steps` steps (0: its own limit)."""
    return env.replace(max_steps=min(int(max_steps), env.max_steps)) if max_steps else env


def twin_episodes(
    seeds: np.ndarray, noise: NoiseConfig, env: mp.MJXPushT | None = None
) -> tuple[TwinLoop, jax.Array, nj.NoiseDraws]:
    """(loop env, start states, noise draws) of the Push-T episodes on `seeds`, identical to the pymunk
    env's; `env` defaults to the tuned twin."""
    env = env or default_twin()
    init = jnp.asarray(mp.initial_states(seeds), jnp.float32)
    # The chunked scan may take up to n_action_steps − 1 steps past the limit; draw a margin of 16.
    draws = nj.host_draws(noise, seeds, env.max_steps + 16, ACTION_DIM)
    return TwinLoop(env, static_noise(noise), PUSHT_ACTION_RANGE), init, draws


def static_noise(noise: NoiseConfig) -> NoiseConfig:
    """`noise` as a compiled program sees it: its level lives in the draws, so it is set to a fixed value
    here (0 for "none", 1 otherwise) and every level of a kind shares one compilation."""
    return dataclasses.replace(noise, level=0.0 if noise.kind == "none" else 1.0)
