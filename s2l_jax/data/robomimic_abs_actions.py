"""Delta OSC actions → DP's 10-D absolute actions, by replaying recorded sim states through robosuite.

For every step the recorded MuJoCo state is restored, the delta action is handed to each arm's OSC
controller as a new goal, and the controller's goal pose is read back: position (world frame), the goal
orientation as rot6d (first two rows of its matrix), and the unchanged gripper command. Stepping an env
whose OSC takes ``input_type="absolute"`` in the world frame with these goals (rot6d turned back into
axis-angle) reproduces the delta commands. robosuite is imported only when a function here is called.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping
from typing import Any

import numpy as np

from s2l_jax.geometry.rotation6d import matrix_to_rot6d
from s2l_jax.io.quiet import import_robosuite

ARM_ACTION_DIM = 7  # pos 3, axis-angle 3, gripper 1
_NO_RENDER = {"has_renderer": False, "has_offscreen_renderer": False, "use_camera_obs": False}


def _arm_configs(controller_configs: Mapping[str, Any], robot: str, arms: tuple[str, ...]) -> dict[str, Any]:
    """Composite (robosuite >= 1.5) controller config; older per-arm configs are wrapped into one."""
    from robosuite.controllers.composite.composite_controller_factory import (
        refactor_composite_controller_config,
    )

    config = copy.deepcopy(dict(controller_configs))
    if "body_parts" not in config:
        if "control_delta" in config:  # robosuite <= 1.4 spellings
            config["input_type"] = "delta" if config.pop("control_delta") else "absolute"
        for old, new in (("damping", "damping_ratio"), ("damping_limits", "damping_ratio_limits")):
            if old in config:
                config.setdefault(new, config.pop(old))
        config = refactor_composite_controller_config(config, robot, list(arms))
    return config


def make_robosuite_env(
    env_meta: Mapping[str, Any], arm_overrides: Mapping[str, Any] | None = None, **env_overrides: Any
):
    """A robosuite env from robomimic's env metadata (``env_name``, ``env_kwargs``), without rendering.

    ``arm_overrides`` update every arm's OSC config (e.g. ``{"input_type": "absolute"}``).
    """
    robosuite = import_robosuite()
    kwargs = copy.deepcopy(dict(env_meta["env_kwargs"]))
    kwargs.pop("env_name", None)
    robots = kwargs.get("robots", "Panda")
    robot = robots if isinstance(robots, str) else robots[0]
    if "controller_configs" in kwargs:
        kwargs["controller_configs"] = _arm_configs(kwargs["controller_configs"], robot, ("right",))
    else:
        from robosuite.controllers import load_composite_controller_config

        kwargs["controller_configs"] = load_composite_controller_config(robot=robot)
    for name, part in kwargs["controller_configs"]["body_parts"].items():
        if name in ("right", "left"):
            part.update(arm_overrides or {})
    kwargs.update({**_NO_RENDER, "ignore_done": True, **env_overrides})
    return robosuite.make(env_meta["env_name"], **kwargs)


def _goal_in_world(controller) -> tuple[np.ndarray, np.ndarray]:
    pos, ori = np.asarray(controller.goal_pos, np.float64), np.asarray(controller.goal_ori, np.float64)
    if controller.input_ref_frame == "base":  # goals live in the robot base frame; report world ones
        pos = controller.origin_pos + controller.origin_ori @ pos
        ori = controller.origin_ori @ ori
    return pos, ori


def delta_to_abs_actions(
    states: np.ndarray, actions: np.ndarray, env_meta: Mapping[str, Any], env: Any = None
) -> np.ndarray:
    """(T, S) flattened sim states and (T, 7·robots) delta actions → (T, 10·robots) absolute actions.

    Args:
      states: ``sim.get_state().flatten()`` before each action (robomimic's ``states``).
      actions: delta actions [pos 3, axis-angle 3, gripper 1] per single-arm robot, in [−1, 1].
      env_meta: robomimic's ``env_args`` (env_name, env_kwargs with the delta controller config).
      env: an env made by ``make_robosuite_env(env_meta)`` to reuse across demos (made here if None).
    """
    states, actions = np.asarray(states, np.float64), np.asarray(actions, np.float64)
    if len(states) != len(actions):
        raise ValueError(f"{len(states)} states but {len(actions)} actions")
    env = env if env is not None else make_robosuite_env(env_meta)
    robots = env.robots
    if actions.shape[-1] != ARM_ACTION_DIM * len(robots) or any(len(r.arms) != 1 for r in robots):
        raise ValueError(f"expected {ARM_ACTION_DIM} action dims per single-arm robot, got {actions.shape}")
    env.reset()  # sets every controller's goal-update mode; the state is overwritten below
    size = env.sim.get_state().flatten().size
    if states.ndim != 2 or states.shape[1] != size:
        raise ValueError(
            f"each state has {states.shape[1:]} values but {env_meta['env_name']} in this robosuite has "
            f"{size}: the demos were recorded with a different robosuite model of the task"
        )
    out = np.zeros((len(actions), 10 * len(robots)))
    for t, (state, action) in enumerate(zip(states, actions, strict=True)):
        env.sim.set_state_from_flattened(state)
        env.sim.forward()
        for r, robot in enumerate(robots):
            a = action[ARM_ACTION_DIM * r : ARM_ACTION_DIM * (r + 1)]
            controller = robot.part_controllers[robot.arms[0]]
            robot.composite_controller.update_state()  # the controller's origin (robot base pose)
            controller.update(force=True)  # read the restored state, not the one cached before it
            robot.composite_controller.set_goal(a)
            pos, ori = _goal_in_world(controller)
            out[t, 10 * r : 10 * (r + 1)] = np.concatenate([pos, matrix_to_rot6d(ori), a[6:7]])
    return out
