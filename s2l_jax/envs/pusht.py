"""Push-T on pymunk with Diffusion Policy's exact semantics: PD agent, quasi-static T, legacy reset."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import pymunk

from s2l_jax.envs import pusht_geometry as geom

SIM_HZ = 100
CONTROL_HZ = 10
K_P, K_V = 100.0, 20.0
MAX_STEPS = 300
OBS_DIM = 20
ACTION_DIM = 2


@dataclasses.dataclass
class PushTBodies:
    """A pymunk space holding the walls, the kinematic agent and the T block."""

    space: pymunk.Space
    agent: pymunk.Body
    block: pymunk.Body


def make_space() -> PushTBodies:
    """Builds DP's Push-T space (no collision handler, so `Space.copy()` keeps working)."""
    space = pymunk.Space()
    space.gravity = 0, 0
    space.damping = 0
    space.iterations = 10
    for a, b in [((5, 506), (5, 5)), ((5, 5), (506, 5)), ((506, 5), (506, 506)), ((5, 506), (506, 506))]:
        space.add(pymunk.Segment(space.static_body, a, b, 2))
    agent = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
    agent.position = (256, 400)
    space.add(agent, pymunk.Circle(agent, geom.AGENT_RADIUS))
    # DP computes the moment from the bar's vertices twice (1500 + 1500 = 3000); kept for fidelity.
    bar = [tuple(v) for v in geom.BAR_VERTICES]
    stem = [tuple(v) for v in geom.STEM_VERTICES]
    moment = 2 * pymunk.moment_for_poly(1.0, vertices=bar)
    block = pymunk.Body(1.0, moment)
    shapes = [pymunk.Poly(block, bar), pymunk.Poly(block, stem)]
    block.center_of_gravity = tuple(geom.T_CENTER_OF_GRAVITY)
    block.position = (256, 300)
    block.angle = 0.0
    space.add(block, *shapes)
    return PushTBodies(space, agent, block)


def set_bodies_state(bodies: PushTBodies, state: np.ndarray, legacy: bool = True) -> None:
    """Sets [agent_x, agent_y, block_x, block_y, block_angle] and runs one 0.01 s step, as DP does."""
    state = [float(v) for v in np.asarray(state).reshape(5)]
    bodies.agent.position = state[:2]
    # Setting the angle rotates about the centre of gravity, which moves the body origin; DP's legacy
    # datasets and test seeds set the position first and then the angle.
    if legacy:
        bodies.block.position = state[2:4]
        bodies.block.angle = state[4]
    else:
        bodies.block.angle = state[4]
        bodies.block.position = state[2:4]
    bodies.space.step(1.0 / SIM_HZ)


def pd_substeps(bodies: PushTBodies, action: np.ndarray, n_substeps: int = SIM_HZ // CONTROL_HZ) -> None:
    """Drives the kinematic agent towards the target `action` with DP's PD law for one control step."""
    dt = 1.0 / SIM_HZ
    target = pymunk.Vec2d(float(action[0]), float(action[1]))
    for _ in range(n_substeps):
        acc = K_P * (target - bodies.agent.position) + K_V * (pymunk.Vec2d(0, 0) - bodies.agent.velocity)
        bodies.agent.velocity += acc * dt
        bodies.space.step(dt)


def initial_state(seed: int) -> np.ndarray:
    """DP's reset distribution: agent, block position and angle from `np.random.RandomState(seed)`."""
    rs = np.random.RandomState(seed=seed)
    return np.array(
        [
            rs.randint(50, 450),
            rs.randint(50, 450),
            rs.randint(100, 400),
            rs.randint(100, 400),
            rs.randn() * 2 * np.pi - np.pi,
        ],
        dtype=np.float64,
    )


def block_pose(bodies: PushTBodies) -> np.ndarray:
    """(x, y, angle) of the block's body origin, the angle unwrapped."""
    return np.array([*bodies.block.position, bodies.block.angle])


def keypoint_obs(bodies: PushTBodies) -> np.ndarray:
    """DP's 20-D low-dim observation: 9 block keypoints (x, y) then the agent (x, y)."""
    kp = geom.keypoints(block_pose(bodies)).reshape(-1)
    return np.concatenate([kp, np.asarray(bodies.agent.position)]).astype(np.float32)


class PushTEnv:
    """One Push-T episode on pymunk; `reset(seed)` then `step(target_xy)` at 10 Hz for 300 steps."""

    def __init__(self, legacy: bool = True, max_steps: int = MAX_STEPS):
        self.legacy = legacy
        self.max_steps = max_steps
        self.bodies: PushTBodies | None = None
        self._n_contacts = 0
        self.steps = 0
        self.seed: int | None = None
        self.latest_action: np.ndarray | None = None

    def _on_contact(self, arbiter: pymunk.Arbiter, space: pymunk.Space, data: Any) -> None:
        self._n_contacts += len(arbiter.contact_point_set.points)

    def reset(self, seed: int | None = None, state: np.ndarray | None = None) -> np.ndarray:
        """Starts an episode from DP's seeded distribution, or from an explicit 5-D `state`."""
        if state is None:
            if seed is None:
                raise ValueError("PushTEnv.reset needs a seed or a state")
            state = initial_state(seed)
        self.seed = seed
        self.bodies = make_space()
        handler = self.bodies.space.add_collision_handler(0, 0)
        handler.post_solve = self._on_contact
        self._n_contacts = 0
        set_bodies_state(self.bodies, state, legacy=self.legacy)
        self.steps = 0
        self.latest_action = None
        return keypoint_obs(self.bodies)

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, dict[str, Any]]:
        """One 10 Hz control step towards the pixel target `action` (2,)."""
        if self.bodies is None:
            raise RuntimeError("call reset() before step()")
        action = np.asarray(action, dtype=np.float64).reshape(ACTION_DIM)
        if not np.all(np.isfinite(action)):
            raise ValueError(f"non-finite Push-T action {action}")
        self._n_contacts = 0
        self.latest_action = action
        pd_substeps(self.bodies, action)
        self.steps += 1
        cov = geom.coverage(block_pose(self.bodies))
        reward = geom.reward_from_coverage(cov)
        success = cov > geom.SUCCESS_THRESHOLD
        done = success or self.steps >= self.max_steps
        info = self.info(cov, success)
        return keypoint_obs(self.bodies), reward, done, info

    def info(self, cov: float | None = None, success: bool | None = None) -> dict[str, Any]:
        """DP's info dict plus coverage and success."""
        assert self.bodies is not None
        if cov is None:
            cov = geom.coverage(block_pose(self.bodies))
        n_sub = SIM_HZ // CONTROL_HZ
        return {
            "pos_agent": np.array(self.bodies.agent.position),
            "vel_agent": np.array(self.bodies.agent.velocity),
            "block_pose": block_pose(self.bodies),
            "goal_pose": geom.GOAL_POSE.copy(),
            "n_contacts": int(np.ceil(self._n_contacts / n_sub)),
            "coverage": cov,
            "success": bool(cov > geom.SUCCESS_THRESHOLD) if success is None else success,
        }

    def get_state(self) -> np.ndarray:
        """DP's 5-D state: agent (x, y), block (x, y), block angle mod 2π."""
        assert self.bodies is not None
        b = self.bodies
        return np.array([*b.agent.position, *b.block.position, b.block.angle % (2 * np.pi)])

    def observation(self) -> np.ndarray:
        """The current 20-D keypoint observation."""
        assert self.bodies is not None
        return keypoint_obs(self.bodies)

    def displace_object(self, dx: float, dy: float, dtheta: float = 0.0) -> None:
        """Teleports the block by (dx, dy, dθ) and zeroes its velocity (used by the `push` noise)."""
        assert self.bodies is not None
        block = self.bodies.block
        block.angle = block.angle + dtheta
        block.position = (block.position[0] + dx, block.position[1] + dy)
        block.velocity = (0, 0)
        block.angular_velocity = 0
        self.bodies.space.reindex_shapes_for_body(block)
