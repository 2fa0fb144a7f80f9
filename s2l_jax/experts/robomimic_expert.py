"""Scripted RoboMimic experts: per-task waypoint phases tracked by a proportional OSC pose controller.

Each episode draws a style from its seed (grasp yaw choice, approach height, speeds, offsets), so demos
are multimodal but deterministic given (seed, state). The expert reads the object's pose from the sim and
emits 7-D delta actions; the absolute action stored with each step is the OSC goal that delta produced.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from s2l_jax.envs import robomimic_tasks as rt

# Down-pointing gripper at yaw 0: eef x → world y (the fingers close along it), y → world x, z → −z
R_DOWN = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
OPEN, CLOSED = -1.0, 1.0


def yaw_of(quat_wxyz: np.ndarray) -> float:
    """Heading of the body's x axis in the world xy plane (rad)."""
    rot = Rotation.from_quat(np.roll(np.asarray(quat_wxyz, np.float64), -1)).as_matrix()
    return float(np.arctan2(rot[1, 0], rot[0, 0]))


def wrap_angle(a: float, period: float = 2 * np.pi) -> float:
    """`a` wrapped into [−period/2, period/2)."""
    return float((a + period / 2) % period - period / 2)


def gripper_rotation(yaw: float) -> np.ndarray:
    """Down-pointing gripper turned by `yaw` about world z: its fingers close along (−sin yaw, cos yaw)."""
    return Rotation.from_rotvec([0.0, 0.0, yaw]).as_matrix() @ R_DOWN


def delta_action(
    eef_pos: np.ndarray, eef_rot: np.ndarray, pos: np.ndarray, rot: np.ndarray, grip: float,
    max_step: float, max_turn: float = 0.25,
) -> np.ndarray:  # fmt: skip
    """7-D OSC delta that moves the eef toward (pos, rot) by at most `max_step` m and `max_turn` rad."""
    d = np.asarray(pos) - eef_pos
    n = np.linalg.norm(d)
    if n > max_step:
        d = d * (max_step / n)
    w = Rotation.from_matrix(rot @ eef_rot.T).as_rotvec()
    m = np.linalg.norm(w)
    if m > max_turn:
        w = w * (max_turn / m)
    out = np.concatenate([d / rt.DELTA_POS_SCALE, w / rt.DELTA_ROT_SCALE, [grip]])
    return np.clip(out, -1.0, 1.0)


@dataclasses.dataclass
class Scene:
    """What the expert reads from the sim at one step."""

    eef_pos: np.ndarray
    eef_rot: np.ndarray
    obj_pos: np.ndarray
    obj_yaw: float
    gripper_qpos: np.ndarray
    extra: dict[str, np.ndarray]


@dataclasses.dataclass(frozen=True)
class Phase:
    """One waypoint: a target eef pose (a function of the scene and the episode memory) and a gripper command.

    The phase ends when the position error is below `tol` and the heading error below `rot_tol` (after at
    least `min_steps`), when the position error has
    stopped shrinking for `patience` steps (contact or the arm's reach), or after `max_steps`; `hold`
    phases (gripper actuation) simply run `min_steps`.
    """

    name: str
    target: Callable[[Scene, dict[str, Any]], tuple[np.ndarray, float]]
    grip: float
    speed: float = 0.02
    tol: float = 0.01
    min_steps: int = 0
    max_steps: int = 80
    hold: bool = False
    patience: int = 10
    rot_tol: float = 0.08


def read_scene(env: Any) -> Scene:
    """Eef and object poses from a `RobomimicEnv`, plus task-specific points (handle, peg, bin)."""
    eef_pos, eef_rot = env.eef_pose()
    obj_pos, obj_quat = env.object_pose()
    raw = env.env
    extra: dict[str, np.ndarray] = {}
    name = env.task.name
    if name == "square":
        extra["handle"] = np.array(
            raw.sim.data.site_xpos[raw.sim.model.site_name2id("SquareNut_handle_site")]
        )
        extra["peg"] = np.array(raw.sim.data.body_xpos[raw.peg1_body_id])
    elif name == "can":
        # corner of the can's quadrant of the goal bin nearest the robot (robosuite's `not_in_bin` bounds)
        i, (sx, sy) = raw.object_id, raw.bin_size[:2]
        extra["bin_low"] = np.array(raw.bin2_pos[:2]) - [
            sx / 2 if i in (0, 2) else 0.0,
            sy / 2 if i < 2 else 0.0,
        ]
    return Scene(
        eef_pos, eef_rot, obj_pos, yaw_of(obj_quat), np.array(env._obs["robot0_gripper_qpos"]), extra
    )


class WaypointExpert:
    """Runs a list of phases in order; `act(scene)` returns the next 7-D delta action."""

    def __init__(self, phases: list[Phase], style: dict[str, Any]):
        self.phases = phases
        self.style = style
        self.memory: dict[str, Any] = {}
        self.index = 0
        self.steps_in_phase = 0
        self._best, self._since_best = np.inf, 0

    @property
    def phase(self) -> Phase:
        return self.phases[min(self.index, len(self.phases) - 1)]

    def act(self, scene: Scene) -> np.ndarray:
        phase = self.phase
        pos, yaw = phase.target(scene, self.memory)
        rot = gripper_rotation(yaw)
        self.steps_in_phase += 1
        err = float(np.linalg.norm(pos - scene.eef_pos))
        rot_err = float(np.linalg.norm(Rotation.from_matrix(rot @ scene.eef_rot.T).as_rotvec()))
        if err < self._best - 1e-3:
            self._best, self._since_best = err, 0
        else:
            self._since_best += 1
        enough = self.steps_in_phase >= phase.min_steps
        if phase.hold:
            finished = enough
        else:
            aligned = rot_err < phase.rot_tol
            finished = enough and aligned and (err < phase.tol or self._since_best >= phase.patience)
        if (finished or self.steps_in_phase >= phase.max_steps) and self.index < len(self.phases) - 1:
            self.index += 1
            self.steps_in_phase = 0
            self._best, self._since_best = np.inf, 0
        return delta_action(scene.eef_pos, scene.eef_rot, pos, rot, phase.grip, phase.speed)


def run_expert_episode(
    task: str, seed: int, env: Any = None, style: dict[str, Any] | None = None
) -> dict[str, Any]:
    """One expert episode on `seed`: obs (T, O), delta actions (T, 7), absolute actions (T, 10) + metadata."""
    from s2l_jax.experts.robomimic_plans import make_expert

    if env is None:
        env = rt.make_env(task)
    start = time.perf_counter()
    obs = env.reset(seed=seed)
    expert = make_expert(task, seed, read_scene(env), style)
    observations, actions, abs_actions, phases = [], [], [], []
    done, success = False, False
    while not done:
        action = expert.act(read_scene(env))
        observations.append(obs)
        actions.append(action)
        phases.append(expert.index)
        obs, _, done, info = env.step(action)
        abs_actions.append(info["abs_action"])
        success = info["success"]
    return {
        "seed": int(seed),
        "task": task,
        "obs": np.asarray(observations, np.float32),
        "action": np.asarray(actions, np.float32),
        "abs_action": np.asarray(abs_actions, np.float32),
        "phase": np.asarray(phases, np.int64),
        "success": bool(success),
        "score": float(success),
        "length": len(actions),
        "style": expert.style.get("name", ""),
        "last_phase": expert.phase.name,
        "seconds": time.perf_counter() - start,
    }
