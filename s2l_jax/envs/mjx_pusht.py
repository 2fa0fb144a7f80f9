"""Push-T on MJX as pure functions: `reset(env, init) -> State`, `step(env, State, action) -> State`.

The pymunk env's semantics are kept: the agent follows DP's PD law kinematically (10 substeps of 0.01 s
per 0.1 s control step), the block is quasi-static (pymunk's `space.damping = 0` multiplies every
velocity by 0^dt = 0 before each solve, so the block moves only while it is pushed: its velocity is
zeroed before every solve here too; see `PhysicsParams.pymunk_order` for when it moves), contacts are
frictionless, and the 20-D keypoint observation, the
coverage reward, success (coverage > 0.95) and the 300-step limit are the same. Episode bookkeeping
follows `BatchedEnv`: a finished env is frozen and keeps its last values. Single-env functions; batch
them with `jax.vmap` (see `batch_reset` / `batch_step`).
"""

from __future__ import annotations

from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from mujoco import mjx

from s2l_jax.envs import pusht
from s2l_jax.envs import pusht_geometry as geom
from s2l_jax.envs import pusht_geometry_jax as gj
from s2l_jax.envs.mjx_pusht_model import WALL_RADIUS, PhysicsParams, make_mj_model, wall_planes

_WALL_PLANES = wall_planes()


@struct.dataclass
class MJXPushT:
    """The device model and static settings of the twin (a pytree: closes over jit as an argument)."""

    model: mjx.Model
    params: PhysicsParams = struct.field(pytree_node=False)
    max_steps: int = struct.field(pytree_node=False, default=pusht.MAX_STEPS)


@struct.dataclass
class State:
    """One env's state; every field gains a leading batch axis under `jax.vmap`."""

    data: mjx.Data
    obs: jax.Array  # (20,) keypoints then agent, float32
    reward: jax.Array  # last step's reward
    coverage: jax.Array
    done: jax.Array  # bool: success or time limit reached; the env is frozen from then on
    success: jax.Array  # bool: coverage > 0.95 at some step
    score: jax.Array  # max reward so far (DP's episode score)
    steps: jax.Array  # int32: control steps taken


def make_env(params: PhysicsParams | None = None, max_steps: int = pusht.MAX_STEPS) -> MJXPushT:
    """Builds the twin with the JAX implementation of MJX (contacts: sphere–box, box–box)."""
    params = params or PhysicsParams()
    return MJXPushT(mjx.put_model(make_mj_model(params), impl="jax"), params, max_steps)


def initial_states(seeds: Sequence[int] | np.ndarray, legacy: bool = True) -> np.ndarray:
    """(B, 5) [agent_xy, block_xy, block_angle] right after the pymunk env's `reset(seed)`.

    Host-side: DP's reset draws from `np.random.RandomState(seed)`, sets the block's position before its
    angle (pivoting about the centre of gravity) and runs one 0.01 s step; replaying exactly that on
    pymunk gives the same start states as the CPU env, bit for bit.
    """
    out = []
    for s in np.asarray(seeds).reshape(-1):
        env = pusht.PushTEnv(legacy=legacy)
        env.reset(seed=int(s))
        assert env.bodies is not None
        out.append([*env.bodies.agent.position, *pusht.block_pose(env.bodies)])
    return np.asarray(out, np.float64)


def _observe(qpos: jax.Array) -> jax.Array:
    kp = gj.keypoints(qpos[2:5].astype(jnp.float32))
    return jnp.concatenate([kp.reshape(-1), qpos[:2].astype(jnp.float32)])


def reset(env: MJXPushT, init_5: jax.Array) -> State:
    """A fresh episode from a start state [agent_xy, block_xy, block_angle] (see `initial_states`)."""
    data = mjx.make_data(env.model, impl="jax")
    qpos = jnp.asarray(init_5, data.qpos.dtype)
    # No forward pass here: the observation reads qpos directly and `mjx.step` recomputes the rest.
    data = data.replace(qpos=qpos)
    cov = gj.coverage(qpos[2:5])
    zero = jnp.zeros((), jnp.float32)
    return State(
        data=data,
        obs=_observe(qpos),
        reward=zero,
        coverage=cov.astype(jnp.float32),
        done=jnp.zeros((), bool),
        success=jnp.zeros((), bool),
        score=zero,
        steps=jnp.zeros((), jnp.int32),
    )


def contact_model(env: MJXPushT, block_pose_3: jax.Array) -> mjx.Model:
    """The model that a substep solves with the block at `block_pose_3`.

    With `walls="segments"`, each (block box, wall) plane is put on the side of pymunk's thin wall that
    the box leaves by the shorter way: the inner face facing in, or the outer face facing out once the
    box lies mostly beyond the wall (see `mjx_pusht_model.WallPlanes`). Other wall models are static.
    """
    if env.params.walls != "segments":
        return env.model
    t, m = _WALL_PLANES, env.model
    dtype = m.geom_pos.dtype
    corners = gj.to_world(jnp.asarray(gj.T_RECTS[t.box], dtype), block_pose_3.astype(dtype))  # (8, 4, 2)
    depth = (
        jnp.einsum("pkd,pd->pk", corners, jnp.asarray(t.normal, dtype))
        - jnp.asarray(t.offset, dtype)[:, None]
    )
    outwards = (depth.max(-1) + 2 * WALL_RADIUS <= -depth.min(-1))[:, None]
    n = len(t.box)
    pos = jnp.where(outwards, jnp.asarray(t.pos_out, dtype), jnp.asarray(t.pos_in, dtype))
    quat = jnp.where(outwards, jnp.asarray(t.quat_out, dtype), jnp.asarray(t.quat_in, dtype))
    return m.replace(geom_pos=m.geom_pos.at[:n].set(pos), geom_quat=m.geom_quat.at[:n].set(quat))


def _substep(env: MJXPushT, data: mjx.Data, target_2: jax.Array) -> mjx.Data:
    dt = env.params.timestep
    pos, vel = data.qpos[:2], data.qvel[:2]
    vel = vel + dt * (pusht.K_P * (target_2 - pos) + pusht.K_V * (0.0 - vel))
    if env.params.pymunk_order:
        # Move first (agent with its new velocity, block with the one solved last substep), then solve
        # at the new positions; MuJoCo's own position update is discarded and its velocity kept.
        moved = jnp.concatenate([pos + dt * vel, data.qpos[2:5] + dt * data.qvel[2:5]])
        data = data.replace(qpos=moved, qvel=jnp.concatenate([vel, jnp.zeros(3, data.qvel.dtype)]))
        solved = mjx.step(contact_model(env, moved[2:5]), data)
        return data.replace(qvel=solved.qvel.at[:2].set(vel))
    # The block starts every substep at rest (pymunk's damping 0); the agent gets its PD velocity.
    data = data.replace(qvel=jnp.concatenate([vel, jnp.zeros(3, data.qvel.dtype)]))
    data = mjx.step(contact_model(env, data.qpos[2:5]), data)
    # Kinematic agent: whatever the contact did to it is overwritten by the commanded motion.
    qpos = data.qpos.at[:2].set(pos + dt * vel)
    return data.replace(qpos=qpos, qvel=data.qvel.at[:2].set(vel))


def physics_step(env: MJXPushT, data: mjx.Data, target_2: jax.Array) -> mjx.Data:
    """One 0.1 s control step of the physics towards the pixel target (no bookkeeping)."""
    target_2 = jnp.asarray(target_2, data.qpos.dtype)
    data, _ = jax.lax.scan(lambda d, _: (_substep(env, d, target_2), None), data, None, env.params.substeps)
    return data


def step(env: MJXPushT, state: State, action_2: jax.Array) -> State:
    """One control step towards the target `action_2`; a done env is returned unchanged."""
    data = physics_step(env, state.data, action_2)
    cov = gj.coverage(data.qpos[2:5]).astype(jnp.float32)
    reward = gj.reward_from_coverage(cov)
    success = cov > geom.SUCCESS_THRESHOLD
    steps = state.steps + 1
    new = State(
        data=data,
        obs=_observe(data.qpos),
        reward=reward,
        coverage=cov,
        done=success | (steps >= env.max_steps),
        success=state.success | success,
        score=jnp.maximum(state.score, reward),
        steps=steps,
    )
    return jax.tree.map(lambda old, upd: jnp.where(state.done, old, upd), state, new)


def reset_where(done_B: jax.Array, state: State, fresh: State) -> State:
    """Batched auto-reset: env i takes `fresh`'s values where `done_B[i]`, else keeps `state`'s."""

    def pick(old, new):
        mask = done_B.reshape(done_B.shape + (1,) * (old.ndim - done_B.ndim))
        return jnp.where(mask, new, old)

    return jax.tree.map(pick, state, fresh)


def batch_reset(env: MJXPushT, init_Bx5: jax.Array) -> State:
    """`reset` vmapped over B start states."""
    return jax.vmap(reset, in_axes=(None, 0))(env, init_Bx5)


def batch_step(env: MJXPushT, state: State, action_Bx2: jax.Array) -> State:
    """`step` vmapped over B envs."""
    return jax.vmap(step, in_axes=(None, 0, 0))(env, state, action_Bx2)


def open_loop(env: MJXPushT, init_Bx5: jax.Array, actions_TxBx2: jax.Array) -> tuple[jax.Array, jax.Array]:
    """B envs reset to `init_Bx5` and driven by T given actions: (obs (T, B, O), reward (T, B)) after each
    step (pure; jit it, e.g. on a chosen device)."""
    state = batch_reset(env, init_Bx5)
    _, states = jax.lax.scan(lambda s, a: (batch_step(env, s, a),) * 2, state, actions_TxBx2)
    return states.obs, states.reward


batch_reset_jit = jax.jit(batch_reset)
batch_step_jit = jax.jit(batch_step)


def rebase(env: MJXPushT, state: State) -> State:
    """One env's `state` on `env`'s data layout, for comparing physics variants whose contact counts
    differ: positions, velocities and the solver's warm start carry over, the rest is recomputed."""
    d = state.data
    data = mjx.make_data(env.model, impl="jax").replace(
        qpos=d.qpos, qvel=d.qvel, qacc_warmstart=d.qacc_warmstart, time=d.time
    )
    return state.replace(data=data)


def block_pose(state: State) -> jax.Array:
    """(..., 3) block pose (x, y, angle) of the body origin, the angle unwrapped."""
    return state.data.qpos[..., 2:5]


def agent_position(state: State) -> jax.Array:
    """(..., 2) agent position."""
    return state.data.qpos[..., :2]


def displace_block(state: State, delta_3: jax.Array) -> State:
    """Teleports the block by (dx, dy, dθ) like `PushTEnv.displace_object` (used by `push` noise).

    pymunk turns a body about its centre of gravity when its angle is set, so the origin moves with the
    turn; the shift is applied after it.
    """
    qpos = state.data.qpos
    x, y, th = qpos[2], qpos[3], qpos[4]
    cog = jnp.asarray(geom.T_CENTER_OF_GRAVITY, qpos.dtype)
    centre = jnp.stack([x, y]) + gj.rotate(th, cog)
    th_new = th + delta_3[2]
    origin = centre - gj.rotate(th_new, cog) + delta_3[:2]
    qpos = qpos.at[2:5].set(jnp.concatenate([origin, th_new[None]]))
    data = state.data.replace(qpos=qpos, qvel=jnp.zeros_like(state.data.qvel).at[:2].set(state.data.qvel[:2]))
    return state.replace(data=data, obs=_observe(qpos))
