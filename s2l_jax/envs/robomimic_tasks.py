"""RoboMimic task constants (robosuite-free, so the registry can import them cheaply) and rot6d maths."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

MAX_STEPS = 400
CONTROL_HZ = 20
DELTA_ACTION_DIM = 7  # pos (3), axis-angle (3), gripper (1); the first 6 in [-1, 1] scale to 5 cm / 0.5 rad
ABS_ACTION_DIM = 10  # pos (3, world frame, m), rot6d (6: first two rows of the rotation matrix), gripper
DELTA_POS_SCALE = 0.05  # OSC_POSE output_max for position (m per unit action)
DELTA_ROT_SCALE = 0.5  # OSC_POSE output_max for rotation (rad per unit action)
ROBOT_KEYS = ("robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos")
ACTION_MODES = ("delta", "abs")
# Nominal workspace of the end effector (world frame, m): the action range of the absolute position, used to
# scale `gaussian` noise and to bound absolute targets
ABS_POS_LOW = np.array([-0.35, -0.45, 0.80])
ABS_POS_HIGH = np.array([0.35, 0.45, 1.30])


@dataclasses.dataclass(frozen=True)
class RobomimicTask:
    """One robosuite task as Diffusion Policy's low-dim RoboMimic benchmark uses it."""

    name: str
    env_name: str
    object_keys: tuple[str, ...]
    object_dim: int
    object_body: str  # the body whose pose the object observation and `push` noise refer to
    test_seed_start: int = 100_000

    @property
    def obs_dim(self) -> int:
        return self.object_dim + 9


TASKS: dict[str, RobomimicTask] = {
    "lift": RobomimicTask("lift", "Lift", ("cube_pos", "cube_quat", "gripper_to_cube_pos"), 10, "cube_main"),
    "can": RobomimicTask(
        "can",
        "PickPlaceCan",
        ("Can_pos", "Can_quat", "Can_to_robot0_eef_pos", "Can_to_robot0_eef_quat"),
        14,
        "Can_main",
    ),
    "square": RobomimicTask(
        "square",
        "NutAssemblySquare",
        ("SquareNut_pos", "SquareNut_quat", "SquareNut_to_robot0_eef_pos", "SquareNut_to_robot0_eef_quat"),
        14,
        "SquareNut_main",
    ),
}


def robomimic_task(name: str) -> RobomimicTask:
    if name not in TASKS:
        raise ValueError(f"unknown robomimic task {name!r}; known: {sorted(TASKS)}")
    return TASKS[name]


def action_dim(action_mode: str) -> int:
    if action_mode not in ACTION_MODES:
        raise ValueError(f"unknown action mode {action_mode!r}; expected one of {ACTION_MODES}")
    return DELTA_ACTION_DIM if action_mode == "delta" else ABS_ACTION_DIM


def action_bounds(action_mode: str) -> tuple[np.ndarray, np.ndarray]:
    """(low, high) of each action dimension: the delta box, or the workspace and unit rot6d/gripper."""
    if action_dim(action_mode) == DELTA_ACTION_DIM:
        return -np.ones(DELTA_ACTION_DIM), np.ones(DELTA_ACTION_DIM)
    return np.concatenate([ABS_POS_LOW, -np.ones(7)]), np.concatenate([ABS_POS_HIGH, np.ones(7)])


def make_env(task: str, action_mode: str = "delta", **kwargs: Any) -> Any:
    """Builds a `RobomimicEnv` (importing robosuite only now); picklable, so worker processes can call it."""
    from s2l_jax.envs.robomimic import RobomimicEnv

    return RobomimicEnv(task, action_mode, **kwargs)
