"""Turns a demonstration store into normalized, device-ready training arrays for a policy spec."""

from __future__ import annotations

import numpy as np

from s2l_jax.data.normalizer import Normalizer
from s2l_jax.data.normalizer_rules import fit_family_normalizers
from s2l_jax.data.replay_store import Replay
from s2l_jax.data.sequences import context_windows, gather_windows, make_window_indices


def pusht_obs(replay: Replay) -> np.ndarray:
    """DP's Push-T low-dim observation (N, 20): the 9 keypoints flattened, then the agent position."""
    data = replay.data
    if "obs" in data:
        return np.asarray(data["obs"], np.float32)
    kp = np.asarray(data["keypoint"], np.float32).reshape(len(data["keypoint"]), -1)
    return np.concatenate([kp, np.asarray(data["state"], np.float32)[:, :2]], axis=1)


def fit_normalizers(
    obs: np.ndarray, actions: np.ndarray, family: str = "pusht", abs_action: bool = False
) -> tuple[Normalizer, Normalizer]:
    """DP's rule of task `family` (see `normalizer_rules`); Push-T's is per-dimension min-max to [−1, 1]."""
    return fit_family_normalizers(obs, actions, family, abs_action)


def chunk_training_set(
    obs: np.ndarray,
    actions: np.ndarray,
    episode_ends: np.ndarray,
    n_obs_steps: int,
    horizon: int,
    n_action_steps: int,
) -> dict[str, np.ndarray]:
    """DP sequence windows: obs (M, To, O) = the window's first To frames, action (M, H, A) = the window."""
    idx = make_window_indices(episode_ends, horizon, pad_before=n_obs_steps - 1, pad_after=n_action_steps - 1)
    obs_w = gather_windows(obs, idx, horizon)[:, :n_obs_steps]
    act_w = gather_windows(actions, idx, horizon)
    return {"obs": obs_w.astype(np.float32), "action": act_w.astype(np.float32)}


def context_training_set(
    obs: np.ndarray,
    actions: np.ndarray,
    episode_ends: np.ndarray,
    n_obs_steps: int,
    horizon: int,
    context: int,
    action_offset: int = 0,
) -> dict[str, np.ndarray]:
    """Student windows: one per step t with obs (t−To+1..t), context (t−c..t−1) and label
    (t−o..t−o+h−1), o = `action_offset`, so the slot the policy executes first holds a_t."""
    idx = make_window_indices(episode_ends, n_obs_steps, pad_before=n_obs_steps - 1, pad_after=0)
    obs_w = gather_windows(obs, idx, n_obs_steps)
    ctx, mask, label = context_windows(actions, episode_ends, context, horizon, action_offset)
    if len(obs_w) != len(label):
        raise AssertionError(f"{len(obs_w)} obs windows vs {len(label)} labels")
    return {
        "obs": obs_w.astype(np.float32),
        "action": label.astype(np.float32),
        "context": ctx.astype(np.float32),
        "context_mask": mask,
    }


def relative_to_origin(windows: dict[str, np.ndarray], origin: tuple[int, ...]) -> np.ndarray:
    """Chunk actions (M, H, A) minus the newest obs frame's `origin` dims (PolicySpec.action_origin)."""
    if not origin:
        return windows["action"]
    return windows["action"] - windows["obs"][:, -1:, list(origin)]


def build_training_set(
    obs: np.ndarray,
    actions: np.ndarray,
    episode_ends: np.ndarray,
    spec,
    obs_norm: Normalizer,
    action_norm: Normalizer,
) -> dict[str, np.ndarray]:
    """Normalized training arrays for `spec` (a PolicySpec): DP chunk windows for a teacher, per-step
    windows (obs history, c-action context, a label whose slot `action_offset` is the current step's action)
    when c > 0 or action_offset = 0."""
    if spec.context or spec.action_offset == 0:
        # One window per step (a student, with or without context), a_t at the executed slot.
        data = context_training_set(
            obs, actions, episode_ends, spec.n_obs_steps, spec.horizon, spec.context, spec.action_offset
        )
        data["context"] = np.asarray(action_norm.normalize(data["context"]), np.float32)
    else:
        # DP's windows: obs at slots 0..To-1, executed actions from slot To-1 (oa_step_convention).
        if spec.action_offset != spec.n_obs_steps - 1 or spec.horizon < spec.n_obs_steps:
            raise ValueError(
                f"chunk windows need action_offset == n_obs_steps - 1 ({spec.n_obs_steps - 1}) and horizon >= "
                f"n_obs_steps, got action_offset={spec.action_offset}, horizon={spec.horizon}"
            )
        data = chunk_training_set(
            obs, actions, episode_ends, spec.n_obs_steps, spec.horizon, spec.n_action_steps
        )
        data["action"] = relative_to_origin(data, spec.action_origin)
    data["obs"] = np.asarray(obs_norm.normalize(data["obs"]), np.float32)
    data["action"] = np.asarray(action_norm.normalize(data["action"]), np.float32)
    return data
