"""A deterministic feedback expert for Push-T: pick a face, push it with the lever that fits the pose error."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import shapely.geometry as sg

from s2l_jax.envs import pusht_geometry as geom
from s2l_jax.envs.pusht import PushTEnv
from s2l_jax.experts import pusht_faces as faces

GOAL_COG = geom.local_to_world(faces.COG[None], geom.GOAL_POSE)[0]
_WALL_LO, _WALL_HI = 8.0, 504.0  # the walls' inner faces (segments at 5 and 506, radius 2), less 1 px


@dataclasses.dataclass(frozen=True)
class Style:
    """One of the expert's discrete strategies (see STYLES)."""

    name: str
    rho: float  # px per radian in the error metric: large = rotate first, small = translate first
    face_bias: tuple[float, ...] = (0.0,) * len(faces.SEGMENTS)  # added to a face's fit when choosing
    orbit_dir: int = 0  # preferred travel around the block when both ways are similar (+1 = ccw)


_IS_VERTEX = np.array([seg.is_vertex for seg in faces.SEGMENTS])
# Four strategies: how much rotation error weighs against translation error (which decides whether
# the first strokes turn the T or carry it), and whether diagonal corner pushes are favoured or
# avoided (face-by-face pushing gives axis-aligned strokes). Near-tied orbit sides go ccw or cw.
STYLES: tuple[Style, ...] = (
    Style("balanced", 85.0),
    Style("rotate_first", 140.0, orbit_dir=1),
    Style("translate_first", 50.0, orbit_dir=-1),
    Style("faces_only", 85.0, face_bias=tuple(np.where(_IS_VERTEX, -1.0, 0.0))),
)


@dataclasses.dataclass(frozen=True)
class ExpertParams:
    """Controller gains and margins (pixels, pixels per step)."""

    gap: float = 4.0  # approach stand-off from the face before pushing
    push_gain: float = 1.0  # target depth beyond the contact per px of least-squares push
    max_depth: float = 18.0  # caps push speed (steady agent speed ≈ depth / 2 px per step)
    min_depth: float = 1.5
    lateral_tol: float = 10.0  # lateral error at which the push is fully withheld
    orbit_radius: float = 102.0  # around the CoG: clears the T (max radius 76.5) plus the agent
    orbit_step: float = 0.35  # radians of orbit the target leads the agent by
    direct_step: float = 35.0  # max target lead on a straight approach
    stick: float = 0.0  # bonus for the face chosen last step (0: memoryless, a function of the state)
    min_push: float = 1.0  # a face whose least-squares push is below this (px) has nothing to offer
    nav_cost: float = 0.15  # fit penalty per 100 px of approach distance
    angle_hysteresis: float = 0.0  # keep the goal-angle branch until |dθ| exceeds π by this (rad)
    orbit_hysteresis: float = 0.0  # keep the orbit side while the other way is shorter by < this (rad)


def _rot(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s], [s, c]])


class PushTExpert:
    """Deterministic given (state, style); with the default params a pure function of the two.

    `act(block_pose, agent_pos)` (or `act_env(env)`) returns the pixel target for the next 10 Hz step:
    1. the CoG pose error in the block frame, the angle error wrapped to (−π, π];
    2. every face and corner segment is scored by how well a push there matches the error
       (`faces.best_lever`), less a cost per px of approach from where the agent is; the agent's
       position thus supplies the hysteresis (a face being pushed costs nothing to reach), and
       `params.stick` / `*_hysteresis` > 0 would add internal memory instead;
    3. if the agent stands in front of the chosen contact it commands a point `depth` inside it (depth
       ∝ the least-squares push, capped: long strokes far away, slow small ones near the goal);
       otherwise it orbits the block on a circle about the CoG, the shorter way round (ties by style),
       until a straight collision-free approach to the stand-off point is open.
    Faces against a wall are skipped (the agent cannot get behind them).
    """

    def __init__(self, style: int | Style = 0, params: ExpertParams | None = None):
        self.params = params or ExpertParams()
        self.reset(style)

    def reset(self, style: int | Style = 0) -> None:
        self.style = style if isinstance(style, Style) else STYLES[style % len(STYLES)]
        self.face: int | None = None
        self.orbit_dir = 0
        self.goal_angle: float | None = None
        self.first_face: str | None = None

    # -- errors and face choice ------------------------------------------------------------------
    def _error(self, pose: np.ndarray) -> np.ndarray:
        """Body-frame (dx, dy, dθ) from the block's CoG pose to the goal's."""
        theta = float(pose[2])
        if self.goal_angle is None or abs(self.goal_angle - theta) > np.pi + self.params.angle_hysteresis:
            # The nearest branch of the goal angle, kept while |dθ| crosses π so the turn doesn't flip.
            self.goal_angle = theta + (float(geom.GOAL_POSE[2]) - theta + np.pi) % (2 * np.pi) - np.pi
        cog = pose[:2] + _rot(theta) @ faces.COG
        t = _rot(-theta) @ (GOAL_COG - cog)
        return np.array([t[0], t[1], self.goal_angle - theta])

    def _choose_face(self, err: np.ndarray, q_body: np.ndarray, pose: np.ndarray) -> tuple[int, float, float]:
        """Best face net of its approach distance; the agent's own position supplies the hysteresis.

        A face the agent is already pushing costs nothing to reach, so it wins until its fit fades,
        without any internal memory: the choice is a function of the observed state.
        """
        p, st = self.params, self.style
        best, best_val, best_u, best_push = 0, -np.inf, 0.0, 0.0
        for i, seg in enumerate(faces.SEGMENTS):
            u, fit, push = faces.best_lever(seg, err, st.rho)
            if push < p.min_push:
                fit = 0.0
            approach = seg.point(u) - seg.normal(u) * (faces.R_AGENT + p.gap)
            world = _rot(float(pose[2])) @ approach + pose[:2]
            if np.any(world < _WALL_LO) or np.any(world > _WALL_HI):
                fit = 0.0  # the face is against a wall: the agent cannot get behind it
            dist = float(np.linalg.norm(approach - q_body))
            val = fit + st.face_bias[i] - p.nav_cost * dist / 100.0 + (p.stick if i == self.face else 0.0)
            if val > best_val:
                best, best_val, best_u, best_push = i, val, u, push
        self.face = best
        return best, best_u, best_push

    # -- motion ----------------------------------------------------------------------------------
    def _push_target(
        self, seg: faces.Segment, u: float, push: float, q_body: np.ndarray
    ) -> np.ndarray | None:
        """Body-frame target while the agent is in front of `seg`, else None."""
        p = self.params
        c, n = seg.point(u), seg.normal(u)
        reach = faces.R_AGENT + p.gap + 12.0
        if seg.is_vertex:
            rel = c - q_body
            dist = float(np.linalg.norm(rel))
            ang = float(np.arctan2(rel[1], rel[0]))
            lo_n, hi_n = seg.normal(0.0), seg.normal(1.0)
            a_lo, a_hi = np.arctan2(lo_n[1], lo_n[0]), np.arctan2(hi_n[1], hi_n[0])
            mid = np.arctan2(lo_n[1] + hi_n[1], lo_n[0] + hi_n[0])
            half = abs((a_hi - a_lo + np.pi) % (2 * np.pi) - np.pi) / 2 + 0.25
            if not (
                faces.R_AGENT - 4.0 < dist < reach and abs((ang - mid + np.pi) % (2 * np.pi) - np.pi) < half
            ):
                return None
            a_n = np.arctan2(n[1], n[0])
            lateral = faces.R_AGENT * abs((ang - a_n + np.pi) % (2 * np.pi) - np.pi)
        else:
            height, tang = faces.face_coords(seg, q_body)
            lo, hi = seg.span
            if not (-4.0 < height < reach and lo - 6.0 < tang < hi + 6.0):
                return None
            lateral = abs(tang - faces.face_coords(seg, c)[1])
        # Withhold the push until the agent is laterally at the contact, so it strikes with the chosen lever.
        w = float(np.clip(1.0 - lateral / p.lateral_tol, 0.0, 1.0))
        depth = float(np.clip(p.push_gain * push, p.min_depth, p.max_depth))
        standoff = -(faces.R_AGENT + p.gap) * (1.0 - w) + (depth - faces.R_AGENT) * w
        return c + n * standoff

    def _clear(self, a_body: np.ndarray, b_body: np.ndarray) -> bool:
        """Whether the agent can travel a→b without touching the block (start excused: it may be in contact)."""
        d = b_body - a_body
        length = float(np.linalg.norm(d))
        if length < 1e-6:
            return True
        start = a_body + d * min(1.0, 6.0 / length)
        # An end point in a concave corner may itself sit closer than the margin; judge the path by it.
        need = min(faces.R_AGENT + 2.0, faces.BODY_T.distance(sg.Point(b_body)) - 1.0)
        return faces.BODY_T.distance(sg.LineString([start, b_body])) >= need

    def _navigate(self, approach: np.ndarray, q_body: np.ndarray) -> np.ndarray:
        """Body-frame target moving the agent towards `approach` around the block."""
        p = self.params
        if self._clear(q_body, approach):
            d = approach - q_body
            n = float(np.linalg.norm(d))
            return approach if n <= p.direct_step else q_body + d * (p.direct_step / n)
        rel_a, rel_b = q_body - faces.COG, approach - faces.COG
        phi_a = float(np.arctan2(rel_a[1], rel_a[0]))
        delta = (float(np.arctan2(rel_b[1], rel_b[0])) - phi_a + np.pi) % (2 * np.pi) - np.pi
        if self.orbit_dir == 0 or abs(delta) < np.pi - p.orbit_hysteresis:
            # Take the shorter way round; the style's side breaks near-ties.
            tie = abs(delta) > np.pi - 0.3 and self.style.orbit_dir != 0
            self.orbit_dir = self.style.orbit_dir if tie else (1 if delta >= 0 else -1)
        phi = phi_a + self.orbit_dir * min(abs(delta), p.orbit_step)
        target = faces.COG + p.orbit_radius * np.array([np.cos(phi), np.sin(phi)])
        if not self._clear(q_body, target):
            target = faces.COG + p.orbit_radius * rel_a / (np.linalg.norm(rel_a) + 1e-9)
        return target

    def act(self, block_pose: np.ndarray, agent_pos: np.ndarray) -> np.ndarray:
        """The world-frame pixel target (2,) for the next step."""
        pose = np.asarray(block_pose, dtype=np.float64)
        rot = _rot(float(pose[2]))
        q_body = rot.T @ (np.asarray(agent_pos, dtype=np.float64) - pose[:2])
        err = self._error(pose)
        i, u, push = self._choose_face(err, q_body, pose)
        seg = faces.SEGMENTS[i]
        target = self._push_target(seg, u, push, q_body)
        if target is None:
            approach = seg.point(u) - seg.normal(u) * (faces.R_AGENT + self.params.gap)
            target = self._navigate(approach, q_body)
        elif self.first_face is None:
            self.first_face = seg.name
        world = rot @ target + pose[:2]
        return np.clip(world, 0.0, float(geom.WINDOW_SIZE))

    def act_env(self, env: PushTEnv) -> np.ndarray:
        """`act` on a live env's block pose and agent position."""
        assert env.bodies is not None
        return self.act(
            np.array([*env.bodies.block.position, env.bodies.block.angle]), env.bodies.agent.position
        )


def run_expert_episode(
    seed: int, style: int | None = None, legacy: bool = True, action_noise: float = 0.0
) -> dict[str, Any]:
    """One expert episode from the test/train seed; per-step arrays are recorded before each action.

    `action_noise` > 0 (pixels, std) perturbs the *executed* target with Gaussian noise while the recorded
    action stays the expert's own command (noise-injected demonstrations): the demos then visit states
    beside the expert's path, labelled with the expert's corrections, which is what an imitator needs.
    """
    env = PushTEnv(legacy=legacy)
    noise_rng = np.random.default_rng([seed, 7919])
    obs = env.reset(seed)
    style_id = seed % len(STYLES) if style is None else style
    expert = PushTExpert(style_id)
    rec: dict[str, list[np.ndarray]] = {k: [] for k in ("obs", "action", "state", "keypoint", "n_contacts")}
    n_contacts, score, success = 0, 0.0, False
    for _ in range(env.max_steps):
        action = expert.act_env(env)
        rec["obs"].append(obs)
        rec["action"].append(action.astype(np.float32))
        rec["state"].append(env.get_state())
        rec["keypoint"].append(obs[:18].reshape(9, 2))
        rec["n_contacts"].append(np.array([n_contacts], dtype=np.float32))
        executed = action + action_noise * noise_rng.standard_normal(2) if action_noise > 0 else action
        obs, reward, done, info = env.step(executed)
        n_contacts, score = info["n_contacts"], max(score, reward)
        success = success or info["success"]
        if done:
            break
    out: dict[str, Any] = {k: np.stack(v).astype(np.float32) for k, v in rec.items()}
    out.update(seed=seed, style=style_id, style_name=expert.style.name, success=success, score=score)
    out.update(length=len(rec["action"]), first_face=expert.first_face)
    return out
