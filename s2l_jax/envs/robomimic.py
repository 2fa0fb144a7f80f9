"""RoboMimic tasks (Lift, Can, Square) on robosuite: Panda, OSC_POSE at 20 Hz, headless, low-dim obs."""

from __future__ import annotations

import contextlib
import copy
import random
from collections.abc import Iterator
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from s2l_jax.envs import robomimic_tasks as rt
from s2l_jax.geometry.rotation6d import matrix_to_rot6d, rot6d_to_matrix
from s2l_jax.io.quiet import import_robosuite


def controller_config(action_mode: str) -> dict[str, Any]:
    """robosuite 1.5's BASIC composite config with an OSC_POSE arm: delta in the base frame (robosuite's
    default), or absolute world-frame targets (`input_type: absolute`, `input_ref_frame: world`)."""
    from robosuite.controllers import load_composite_controller_config

    rt.action_dim(action_mode)  # validates the mode
    config = copy.deepcopy(load_composite_controller_config(controller="BASIC", robot="Panda"))
    arm = config["body_parts"]["right"]
    assert arm["type"] == "OSC_POSE", arm["type"]
    if action_mode == "abs":
        arm["input_type"] = "absolute"
        arm["input_ref_frame"] = "world"
    return config


@contextlib.contextmanager
def _global_seed(seed: int) -> Iterator[None]:
    """Seeds the global `np.random` and `random` (which robosuite's samplers use), then restores them."""
    np_state, py_state = np.random.get_state(), random.getstate()  # noqa: NPY002 (robosuite's RNG)
    np.random.seed(seed)  # noqa: NPY002
    random.seed(seed)
    try:
        yield
    finally:
        np.random.set_state(np_state)  # noqa: NPY002
        random.setstate(py_state)


class RobomimicEnv:
    """One robosuite task with seeded resets; `step` returns (obs, reward, done, info) like `PushTEnv`.

    reward = 1 on success (the task's own `_check_success()`), else 0; done on success or after
    `max_steps`. Actions are 7-D deltas or 10-D absolute targets (`action_mode`).
    """

    def __init__(self, task: str, action_mode: str = "delta", max_steps: int = rt.MAX_STEPS):
        robosuite = import_robosuite()
        self.task = rt.robomimic_task(task)
        self.action_mode = action_mode
        self.action_dim = rt.action_dim(action_mode)
        self.obs_dim = self.task.obs_dim
        self.max_steps = max_steps
        # robosuite draws model randomness (Lift's cube size) from np.random when it builds the model: a fixed
        # seed makes every instance the same task, whatever the caller's RNG state
        with _global_seed(0):
            self.env = robosuite.make(
                self.task.env_name,
                robots="Panda",
                controller_configs=controller_config(action_mode),
                has_renderer=False,
                has_offscreen_renderer=False,
                use_camera_obs=False,
                use_object_obs=True,
                control_freq=rt.CONTROL_HZ,
                horizon=max_steps,
                ignore_done=True,  # this class owns the episode length
                reward_shaping=False,
                hard_reset=False,  # keep the model: resets then differ only in the seeded placement draws
            )
        self.sim = self.env.sim
        joint = self.sim.model.body_jntadr[self.sim.model.body_name2id(self.task.object_body)]
        self._object_qpos = int(self.sim.model.jnt_qposadr[joint])  # a free joint: pos (3) + quat wxyz (4)
        self._object_dof = int(self.sim.model.jnt_dofadr[joint])
        self.steps = 0
        self.success = False
        self._grip = -1.0

    # -- episode

    def reset(self, seed: int | None = None) -> np.ndarray:
        """Resets to the placement and robot-noise draw of `seed` (robosuite draws both from np.random)."""
        if seed is None:
            self._obs = self.env.reset()
        else:
            self.env.rng = np.random.default_rng(seed)
            with _global_seed(seed):
                self._obs = self.env.reset()
        self.steps = 0
        self.success = False
        self._grip = -1.0
        return self.observation()

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, dict[str, Any]]:
        action = np.asarray(action, np.float64)
        if action.shape != (self.action_dim,):
            raise ValueError(
                f"{self.task.name} ({self.action_mode} actions) expects an action of shape ({self.action_dim},), "
                f"got {action.shape}"
            )
        self._obs, _, _, _ = self.env.step(self.to_robosuite_action(action))
        self._grip = float(action[-1])  # the gripper command (robosuite keeps only its own ramped state)
        self.steps += 1
        self.success = bool(self.env._check_success())
        done = self.success or self.steps >= self.max_steps
        return self.observation(), float(self.success), done, self.info()

    def to_robosuite_action(self, action: np.ndarray) -> np.ndarray:
        """7-D actions pass through; 10-D ones become (pos, rotation vector, gripper) for the OSC input."""
        if self.action_mode == "delta":
            return action
        rotvec = Rotation.from_matrix(rot6d_to_matrix(action[3:9])).as_rotvec()
        return np.concatenate([action[:3], rotvec, action[9:10]])

    def info(self) -> dict[str, Any]:
        return {"success": self.success, "abs_action": self.controller_target(), "progress": self.progress()}

    def progress(self) -> float:
        """Task progress for early stopping, higher is better, 0 at the goal: −(reach + place) in m.

        reach = distance from the eef to the grasp point (the object's centre; Square: the nut's handle);
        place = Lift: how far the cube is below the success height (table + 4 cm), Can: horizontal distance
        of the can to its target spot in the goal bin, Square: horizontal distance of the nut to the peg.
        """
        raw = self.env
        obj_pos, _ = self.object_pose()
        data, model = self.sim.data, self.sim.model
        grasp = obj_pos
        if self.task.name == "lift":
            place = max(0.0, float(raw.model.mujoco_arena.table_offset[2]) + 0.04 - obj_pos[2])
        elif self.task.name == "can":
            place = float(np.linalg.norm(obj_pos[:2] - raw.target_bin_placements[raw.object_id][:2]))
        else:
            grasp = np.array(data.site_xpos[model.site_name2id("SquareNut_handle_site")])
            place = float(np.linalg.norm(obj_pos[:2] - np.array(data.body_xpos[raw.peg1_body_id])[:2]))
        reach = float(np.linalg.norm(self.eef_pose()[0] - grasp))
        return -(reach + place)

    # -- state

    def observation(self) -> np.ndarray:
        """object (10 Lift / 14 Can, Square) + eef pos (3) + eef quat xyzw (4) + gripper qpos (2)."""
        obs = self._obs
        parts = [obs[k] for k in self.task.object_keys] + [obs[k] for k in rt.ROBOT_KEYS]
        return np.concatenate(parts).astype(np.float64)

    def get_state(self) -> np.ndarray:
        """The flattened MuJoCo state (time, qpos, qvel), as robomimic's hdf5 `states` store it."""
        return np.asarray(self.sim.get_state().flatten(), np.float64)

    def refresh_observation(self) -> np.ndarray:
        """Recomputes the observation from the sim (after the state was changed outside `step`)."""
        self.sim.forward()
        self._obs = self.env._get_observations(force_update=True)
        return self.observation()

    @property
    def arm_controller(self) -> Any:
        return self.env.robots[0].part_controllers["right"]

    def eef_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """World position (3,) and rotation matrix (3, 3) of the end effector (the OSC's reference)."""
        c = self.arm_controller
        return np.array(c.ref_pos), np.array(c.ref_ori_mat)

    def controller_target(self) -> np.ndarray:
        """The OSC's current goal as a 10-D absolute action (world pos, rot6d, gripper command).

        After a delta step this is the absolute action that reproduces the same goal, so demos can store
        both action types from one rollout.
        """
        c = self.arm_controller
        if c.goal_pos is None or self.steps == 0:  # after a reset robosuite's goal is in world coordinates
            pos, rot = self.eef_pose()
        elif c.input_ref_frame == "world":
            pos, rot = np.array(c.goal_pos), np.array(c.goal_ori)
        else:
            origin_ori = np.array(c.origin_ori)
            pos = np.array(c.origin_pos) + origin_ori @ np.array(c.goal_pos)
            rot = origin_ori @ np.array(c.goal_ori)
        return np.concatenate([pos, matrix_to_rot6d(rot), [self._grip]])

    def object_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """World position (3,) and quaternion (w, x, y, z) of the task's object body (MuJoCo order)."""
        qpos = self.sim.data.qpos[self._object_qpos : self._object_qpos + 7]
        return np.array(qpos[:3]), np.array(qpos[3:7])

    def displace_object(self, dx: float, dy: float, dtheta: float = 0.0) -> None:
        """Moves the object by (dx, dy) m and turns it by dtheta rad about the world z axis (`push` noise)."""
        pos, quat_wxyz = self.object_pose()
        turn = Rotation.from_rotvec([0.0, 0.0, dtheta])
        rot = turn * Rotation.from_quat(np.roll(quat_wxyz, -1))
        new_quat = np.roll(rot.as_quat(), 1)
        adr, dof = self._object_qpos, self._object_dof
        self.sim.data.qpos[adr : adr + 7] = np.concatenate([pos + np.array([dx, dy, 0.0]), new_quat])
        self.sim.data.qvel[dof : dof + 6] = 0.0
        self.refresh_observation()

    def close(self) -> None:
        self.env.close()
