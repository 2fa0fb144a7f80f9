"""DP's low-dim U-Net cfg mapped onto our teacher config, with DP's class defaults for fields it omits."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import ml_collections
import numpy as np

from s2l_jax.pipeline.dp_import.dp_config import MISSING, DPConfig, as_bool, as_int, as_reader
from s2l_jax.pipeline.dp_import.tasks import DPTask, dp_dims, dp_task

SUPPORTED_POLICIES = ("diffusion_policy.policy.diffusion_unet_lowdim_policy.DiffusionUnetLowdimPolicy",)
_SCHEDULERS = {"DDPMScheduler": "ddpm", "DDIMScheduler": "ddim"}

# Constructor defaults of DP's classes, used for fields a cfg leaves out (DP's shipped yaml files set most
# of them to other values: kernel_size 5, cond_predict_scale True, oa_step_convention True).
DP_UNET_DEFAULTS = {  # ConditionalUnet1D
    "local_cond_dim": None,
    "diffusion_step_embed_dim": 256,
    "down_dims": (256, 512, 1024),
    "kernel_size": 3,
    "n_groups": 8,
    "cond_predict_scale": False,
}
DP_POLICY_DEFAULTS = {  # DiffusionUnetLowdimPolicy
    "num_inference_steps": None,  # = the scheduler's num_train_timesteps
    "obs_as_local_cond": False,
    "obs_as_global_cond": False,
    "pred_action_steps_only": False,
    "oa_step_convention": False,
}
DP_SCHEDULER_DEFAULTS = {  # diffusers' DDPMScheduler / DDIMScheduler
    "num_train_timesteps": 1000,
    "beta_start": 1e-4,
    "beta_end": 0.02,
    "beta_schedule": "linear",
    "variance_type": "fixed_small",
    "clip_sample": True,
    "prediction_type": "epsilon",
}


def config_from_dp_cfg(
    cfg: Mapping | DPConfig, base_config: ml_collections.ConfigDict
) -> ml_collections.ConfigDict:
    """Our teacher config for a DP low-dim U-Net cfg (a mapping, its interpolations resolved or not).

    `base_config` supplies the train/eval fields; the policy, diffusion, model and task fields, and
    ``data.abs_action``, come from DP's cfg, where a field DP's cfg leaves out takes the default of DP's
    class (`DP_POLICY_DEFAULTS`, `DP_UNET_DEFAULTS`, `DP_SCHEDULER_DEFAULTS`).
    """
    if base_config is None:
        raise ValueError("config_from_dp_cfg needs a base config (its train/eval fields are kept)")
    cfg = as_reader(cfg)
    _check_policy_target(cfg)
    horizon, n_obs, n_act = (as_int(_policy(cfg, k), k) for k in ("horizon", "n_obs_steps", "n_action_steps"))
    flags = {
        k: as_bool(_policy(cfg, k, DP_POLICY_DEFAULTS[k]), k)
        for k in DP_POLICY_DEFAULTS
        if k != "num_inference_steps"
    }
    _check_conditioning(cfg, flags)
    _check_scheduler(cfg)
    num_train = as_int(_scheduler(cfg, "num_train_timesteps"), "num_train_timesteps")
    num_inf = _policy(cfg, "num_inference_steps", None)
    num_inf = num_train if num_inf is None else as_int(num_inf, "num_inference_steps")
    # DP executes action_pred[:, start : start + n_action_steps], start = To − 1 with oa_step_convention
    offset = n_obs - 1 if flags["oa_step_convention"] else n_obs
    _require(
        offset + n_act <= horizon,
        f"DP cfg executes actions {offset}..{offset + n_act - 1} of a {horizon}-step horizon",
    )
    task = dp_task(cfg, *dp_dims(cfg))

    c = ml_collections.ConfigDict(base_config.to_dict())
    _set_task(c, task)
    c.policy = ml_collections.ConfigDict(
        {
            "n_obs_steps": n_obs,
            "horizon": horizon,
            "n_action_steps": n_act,
            "action_offset": offset,
            "context": 0,
            "context_mode": "film",
            "context_noise": 0.0,
        }
    )
    c.diffusion = _diffusion_section(cfg, num_train, num_inf)
    c.model = _model_section(cfg)
    c.dp_source = ml_collections.ConfigDict(
        {
            "policy_target": str(cfg.get("policy._target_")),
            "task_name": task.dp_name,
            "task_named_by": task.named_by,
            "abs_action_from": task.abs_from,
            "dataset_path": task.dataset_path,
        }
    )
    return c


def _policy(cfg: DPConfig, key: str, default: Any = MISSING) -> Any:
    """The policy's field `key`, else the top level's."""
    return cfg.first((f"policy.{key}", key), default)


def _model(cfg: DPConfig, key: str) -> Any:
    return cfg.get(f"policy.model.{key}", DP_UNET_DEFAULTS[key])


def _scheduler(cfg: DPConfig, key: str) -> Any:
    return cfg.get(f"policy.noise_scheduler.{key}", DP_SCHEDULER_DEFAULTS[key])


def _scheduler_class(cfg: DPConfig) -> str:
    return str(cfg.get("policy.noise_scheduler._target_", "DDPMScheduler")).rsplit(".", 1)[-1]


def _require(cond: bool, msg: str) -> None:
    if not cond:
        raise ValueError(msg)


def _check_policy_target(cfg: DPConfig) -> None:
    target = str(cfg.get("policy._target_"))
    if target in SUPPORTED_POLICIES:
        return
    low = target.lower()
    if "transformer" in low:
        why = "transformer policies are not supported (we only have DP's ConditionalUnet1D)"
    elif "image" in low:
        why = "image policies are not supported (no vision encoder; low-dim observations only)"
    else:
        why = "unsupported policy class"
    raise ValueError(f"DP policy._target_ {target!r}: {why}; supported: {', '.join(SUPPORTED_POLICIES)}")


def _check_conditioning(cfg: DPConfig, flags: Mapping[str, bool]) -> None:
    """Only global FiLM (scale + bias) observation conditioning, over the whole horizon, is supported."""
    _require(
        flags["obs_as_global_cond"],
        "DP cfg has obs_as_global_cond=False (DP's default when the cfg leaves it out); only global "
        "(FiLM) observation conditioning is supported (obs_as_global_cond must be true)",
    )
    _require(not flags["obs_as_local_cond"], "DP cfg has obs_as_local_cond=True; not supported")
    _require(not flags["pred_action_steps_only"], "DP cfg has pred_action_steps_only=True; not supported")
    _require(
        as_int(cfg.get("n_latency_steps", 0) or 0, "n_latency_steps") == 0,
        "DP cfg has n_latency_steps != 0; not supported",
    )
    _require(
        as_bool(_model(cfg, "cond_predict_scale"), "policy.model.cond_predict_scale"),
        "DP U-Net has cond_predict_scale=False (DP's default when the cfg leaves it out): FiLM with a bias "
        "only; only FiLM scale+bias conditioning (cond_predict_scale=True) is supported",
    )
    _require(_model(cfg, "local_cond_dim") in (None, 0), "DP U-Net has a local_cond_dim; not supported")


def _check_scheduler(cfg: DPConfig) -> None:
    """Only epsilon prediction, fixed_small variance, DDPM / DDIM and the schedules we have."""
    pred = _scheduler(cfg, "prediction_type")
    _require(
        pred == "epsilon", f"DP noise_scheduler.prediction_type is {pred!r}; only 'epsilon' is supported"
    )
    var = _scheduler(cfg, "variance_type")
    _require(
        var == "fixed_small", f"DP noise_scheduler.variance_type is {var!r}; only 'fixed_small' is supported"
    )
    sched_cls = _scheduler_class(cfg)
    _require(sched_cls in _SCHEDULERS, f"DP noise_scheduler {sched_cls!r}; supported: {sorted(_SCHEDULERS)}")
    beta_schedule = _scheduler(cfg, "beta_schedule")
    if beta_schedule == "linear":
        _require(
            np.isclose(float(_scheduler(cfg, "beta_start")), 1e-4)
            and np.isclose(float(_scheduler(cfg, "beta_end")), 0.02),
            "DP linear beta schedule with non-default beta_start/beta_end is not supported",
        )
    else:
        _require(
            beta_schedule == "squaredcos_cap_v2",
            f"DP beta_schedule {beta_schedule!r} is not supported; supported: squaredcos_cap_v2, linear",
        )


def _set_task(c: ml_collections.ConfigDict, task: DPTask) -> None:
    """Our task and ``data.abs_action``; DP's dataset when the base config's demos are another task's."""
    base_task = c.get("task", None)
    c.task = task.name
    if "data" not in c:
        c.data = ml_collections.ConfigDict()
    c.data.abs_action = task.abs_action
    if base_task != task.name and task.name.removesuffix("_abs") != str(base_task).removesuffix("_abs"):
        c.data.format = "dp_zarr" if task.name == "pusht" else "robomimic_hdf5"
        c.data.path = task.dataset_path


def _diffusion_section(cfg: DPConfig, num_train: int, num_inf: int) -> ml_collections.ConfigDict:
    return ml_collections.ConfigDict(
        {
            "num_train_steps": num_train,
            "beta_schedule": _scheduler(cfg, "beta_schedule"),
            "sampler": _SCHEDULERS[_scheduler_class(cfg)],
            "num_inference_steps": num_inf,
            "clip_sample": as_bool(_scheduler(cfg, "clip_sample"), "clip_sample"),
            # diffusers counts inference timesteps up from 0; "leading" reproduces DP when k < T
            "timestep_spacing": "leading",
        }
    )


def _model_section(cfg: DPConfig) -> ml_collections.ConfigDict:
    return ml_collections.ConfigDict(
        {
            "kind": "unet",
            "down_dims": tuple(as_int(d, "down_dims") for d in _model(cfg, "down_dims")),
            "kernel_size": as_int(_model(cfg, "kernel_size"), "kernel_size"),
            "n_groups": as_int(_model(cfg, "n_groups"), "n_groups"),
            "diffusion_step_embed_dim": as_int(
                _model(cfg, "diffusion_step_embed_dim"), "diffusion_step_embed_dim"
            ),
            "dtype": "float32",
        }
    )
