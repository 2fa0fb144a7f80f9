"""Waypoint plans of the Lift, Can and Square experts, with per-seed style draws."""

from __future__ import annotations

from typing import Any

import numpy as np

from s2l_jax.experts.robomimic_expert import CLOSED, OPEN, Phase, Scene, WaypointExpert, wrap_angle

TABLE_Z = {"lift": 0.8, "square": 0.82}  # table-top heights (m) of the robosuite arenas
PEG_TOP_Z = 0.95  # top of the square peg (m)


def _z(v: np.ndarray, z: float) -> np.ndarray:
    return np.array([v[0], v[1], z])


def _up(v: np.ndarray, dz: float) -> np.ndarray:
    return np.array([v[0], v[1], v[2] + dz])


def lift_plan(seed: int, scene: Scene, style: dict[str, Any] | None = None) -> WaypointExpert:
    """Above the cube → down → close → lift. Style: which pair of faces, heights, speed, grasp depth."""
    rng = np.random.default_rng([seed, 11])
    s = {
        "face": int(rng.integers(2)),
        "approach": float(rng.uniform(0.05, 0.12)),
        "depth": float(rng.uniform(-0.008, 0.002)),
        "speed": float(rng.uniform(0.03, 0.045)),
        "lift": float(rng.uniform(0.10, 0.16)),
        "close_steps": int(rng.integers(6, 11)),
        **(style or {}),
    }
    # the cube looks the same every 90°: grasp across one pair of faces, chosen by the style
    yaw = wrap_angle(scene.obj_yaw, np.pi / 2) + s["face"] * np.pi / 2
    yaw = wrap_angle(yaw, np.pi)
    s["name"] = f"face{s['face']}"
    top = TABLE_Z["lift"] + s["lift"]
    phases = [
        Phase("above", lambda sc, m: (_up(sc.obj_pos, s["approach"]), yaw), OPEN, s["speed"], 0.015),
        Phase("descend", lambda sc, m: (_up(sc.obj_pos, s["depth"]), yaw), OPEN, 0.5 * s["speed"], 0.006),
        Phase("close", lambda sc, m: (_up(sc.obj_pos, s["depth"]), yaw), CLOSED, min_steps=s["close_steps"], hold=True),
        Phase("lift", lambda sc, m: (_z(sc.eef_pos, top), yaw), CLOSED, s["speed"], 0.01, max_steps=400),
    ]  # fmt: skip
    return WaypointExpert(phases, s)


def can_plan(seed: int, scene: Scene, style: dict[str, Any] | None = None) -> WaypointExpert:
    """Above the can → down → close → up → over the target bin → down → open → away."""
    rng = np.random.default_rng([seed, 12])
    s = {
        "yaw": float(rng.uniform(-np.pi / 3, np.pi / 3)),
        "approach": float(rng.uniform(0.08, 0.14)),
        "depth": float(rng.uniform(0.0, 0.015)),
        "speed": float(rng.uniform(0.035, 0.05)),
        "carry_z": float(rng.uniform(1.03, 1.08)),
        "drop_z": float(rng.uniform(0.95, 0.99)),
        "goal_margin": rng.uniform(0.05, 0.075, 2),  # clear of the quadrant dividers (1 cm half-thick)
        "close_steps": int(rng.integers(6, 11)),
        **(style or {}),
    }
    s["name"] = "left" if s["yaw"] < 0 else "right"
    yaw = s["yaw"]
    # drop near the goal quadrant's corner closest to the robot: the far corner is at the edge of its reach
    goal = lambda sc: sc.extra["bin_low"] + s["goal_margin"]
    phases = [
        Phase("above", lambda sc, m: (_up(sc.obj_pos, s["approach"]), yaw), OPEN, s["speed"], 0.015),
        Phase("descend", lambda sc, m: (_up(sc.obj_pos, s["depth"]), yaw), OPEN, 0.5 * s["speed"], 0.008),
        Phase("close", lambda sc, m: (_up(sc.obj_pos, s["depth"]), yaw), CLOSED, min_steps=s["close_steps"], hold=True),
        Phase("up", lambda sc, m: (_z(sc.eef_pos, s["carry_z"]), yaw), CLOSED, s["speed"], 0.02),
        Phase("carry", lambda sc, m: (np.array([*goal(sc), s["carry_z"]]), yaw), CLOSED, s["speed"], 0.02, max_steps=120),
        Phase("lower", lambda sc, m: (np.array([*goal(sc), s["drop_z"]]), yaw), CLOSED, 0.6 * s["speed"], 0.01),
        Phase("open", lambda sc, m: (np.array([*goal(sc), s["drop_z"]]), yaw), OPEN, min_steps=6, hold=True),
        Phase("away", lambda sc, m: (np.array([*goal(sc), s["carry_z"]]), yaw), OPEN, s["speed"], 0.01, max_steps=400),
    ]  # fmt: skip
    return WaypointExpert(phases, s)


def square_plan(seed: int, scene: Scene, style: dict[str, Any] | None = None) -> WaypointExpert:
    """Grasp the handle → lift → turn the nut square to the peg → centre it over the peg → lower → open."""
    rng = np.random.default_rng([seed, 13])
    s = {
        "approach": float(rng.uniform(0.05, 0.10)),
        "depth": float(rng.uniform(0.0, 0.006)),  # lower and the fingertips drag on the table
        "along": float(rng.uniform(0.002, 0.012)),  # grasp point along the handle, away from the ring
        "speed": float(rng.uniform(0.03, 0.042)),
        "carry_z": float(rng.uniform(1.0, 1.05)),
        "turn": int(rng.integers(2)),  # which of the two nearest square orientations to turn the nut to
        "close_steps": int(rng.integers(7, 11)),
        "insert_speed": float(rng.uniform(0.008, 0.014)),
        **(style or {}),
    }
    theta = scene.obj_yaw
    # the fingers close across the handle (the nut's local y): gripper yaw ≡ nut yaw (mod π)
    yaw0 = wrap_angle(theta, np.pi)
    # after the grasp the nut turns with the gripper; end at a nut yaw that is a multiple of π/2, but not 0:
    # with the handle pointing away from the robot the eef would have to reach past the peg
    candidates = [k * np.pi / 2 + np.round(theta / (2 * np.pi)) * 2 * np.pi for k in range(-3, 4)]
    candidates = [c for c in candidates if abs(wrap_angle(c)) > 0.1]
    candidates = sorted(candidates, key=lambda c: abs(yaw0 + c - theta))[:2]
    target_theta = candidates[s["turn"]] if abs(yaw0 + candidates[s["turn"]] - theta) < 2.6 else candidates[0]
    yaw1 = yaw0 + (target_theta - theta)
    s["name"] = f"turn{'+' if yaw1 >= yaw0 else '-'}"
    axis = np.array([np.cos(theta), np.sin(theta), 0.0])
    grasp = lambda sc: sc.extra["handle"] + s["along"] * axis

    def over_peg(sc: Scene, z: float) -> np.ndarray:
        # keep the eef where it puts the nut's centre over the peg, using the live eef–nut offset
        offset = sc.eef_pos - sc.obj_pos
        return np.array([sc.extra["peg"][0] + offset[0], sc.extra["peg"][1] + offset[1], z])

    low_z = TABLE_Z["square"] + 0.025
    hang = lambda sc: float(sc.eef_pos[2] - sc.obj_pos[2])  # eef height above the nut's centre
    phases = [
        Phase("above", lambda sc, m: (_up(grasp(sc), s["approach"]), yaw0), OPEN, s["speed"], 0.012),
        Phase("pregrasp", lambda sc, m: (_up(grasp(sc), 0.025), yaw0), OPEN, 0.5 * s["speed"], 0.004),
        Phase("descend", lambda sc, m: (_up(grasp(sc), s["depth"]), yaw0), OPEN, 0.5 * s["speed"], 0.005),
        Phase("close", lambda sc, m: (_up(grasp(sc), s["depth"]), yaw0), CLOSED, min_steps=s["close_steps"], hold=True),
        Phase("up", lambda sc, m: (_z(sc.eef_pos, s["carry_z"]), yaw1), CLOSED, s["speed"], 0.015, min_steps=10),
        Phase("carry", lambda sc, m: (over_peg(sc, s["carry_z"]), yaw1), CLOSED, s["speed"], 0.004, min_steps=10, max_steps=150),
        Phase("align", lambda sc, m: (over_peg(sc, PEG_TOP_Z + 0.025 + hang(sc)), yaw1), CLOSED, 0.02, 0.004, min_steps=4),
        Phase("insert", lambda sc, m: (over_peg(sc, low_z + hang(sc)), yaw1), CLOSED, s["insert_speed"], 0.008),
        Phase("open", lambda sc, m: (sc.eef_pos, yaw1), OPEN, min_steps=6, hold=True),
        Phase("away", lambda sc, m: (_z(sc.eef_pos, s["carry_z"]), yaw1), OPEN, s["speed"], 0.01, max_steps=400),
    ]  # fmt: skip
    return WaypointExpert(phases, s)


PLANS = {"lift": lift_plan, "can": can_plan, "square": square_plan}


def make_expert(task: str, seed: int, scene: Scene, style: dict[str, Any] | None = None) -> WaypointExpert:
    """The scripted expert of `task` for one episode (style drawn from `seed` unless given)."""
    base = task.removesuffix("_abs")
    if base not in PLANS:
        raise ValueError(f"no scripted expert for task {task!r}; known: {sorted(PLANS)}")
    return PLANS[base](seed, scene, style)
