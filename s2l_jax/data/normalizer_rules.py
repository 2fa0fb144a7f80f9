"""Which normalizers each task family fits, as DP does: Push-T per-dim min-max, robomimic DP's rule."""

from __future__ import annotations

import numpy as np

from s2l_jax.data.normalizer import Normalizer, concat, global_abs_max, identity, min_max

FAMILIES = ("pusht", "robomimic")
ABS_ARM_DIM = 10  # pos 3, rot6d 6, gripper 1 per arm


def pusht_normalizers(obs: np.ndarray, actions: np.ndarray) -> tuple[Normalizer, Normalizer]:
    """Per-dimension min-max to [−1, 1] for both observations and actions."""
    return min_max(obs), min_max(actions)


def robomimic_normalizers(
    obs: np.ndarray, actions: np.ndarray, abs_action: bool = False
) -> tuple[Normalizer, Normalizer]:
    """Observations: one global scale 1/max|x|, no offset. Actions: identity when delta (already in
    [−1, 1]); when absolute (10 dims per arm), position min-max to [−1, 1], rot6d and gripper as they are."""
    obs_norm = global_abs_max(obs)
    if not abs_action:
        return obs_norm, identity(data=actions)
    a = np.asarray(actions)
    if a.shape[-1] % ABS_ARM_DIM:
        raise ValueError(f"absolute robomimic actions have {ABS_ARM_DIM} dims per arm, got {a.shape[-1]}")
    parts = []
    for start in range(0, a.shape[-1], ABS_ARM_DIM):
        parts += [min_max(a[..., start : start + 3]), identity(data=a[..., start + 3 : start + ABS_ARM_DIM])]
    return obs_norm, concat(parts)


def fit_family_normalizers(
    obs: np.ndarray, actions: np.ndarray, family: str = "pusht", abs_action: bool = False
) -> tuple[Normalizer, Normalizer]:
    """(obs, action) normalizers fitted on the demos by the rule of task `family`."""
    if family == "pusht":
        if abs_action:
            raise ValueError("Push-T actions are absolute positions already; abs_action applies to robomimic")
        return pusht_normalizers(obs, actions)
    if family == "robomimic":
        return robomimic_normalizers(obs, actions, abs_action)
    raise ValueError(f"unknown normalizer family {family!r}; valid: {FAMILIES}")
