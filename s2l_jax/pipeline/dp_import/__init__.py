"""Imports a Diffusion Policy (DP) low-dim U-Net checkpoint (``epoch=XXXX.ckpt``) as an s2l_jax checkpoint.

`restricted_pickle` reads DP's torch/dill file without running code from it, `checkpoint_file` its cfg,
state dicts and training progress; `arithmetic` and `dp_config` resolve DP's hydra interpolations lazily;
`config_map` and `tasks` map DP's cfg onto our config and task registry, `weights` its state dict onto our
params and normalizers; `importer` writes the checkpoint folder.
"""

from s2l_jax.pipeline.dp_import.arithmetic import UnresolvableError, safe_arithmetic
from s2l_jax.pipeline.dp_import.checkpoint_file import cfg_to_plain, load_dp_checkpoint, training_progress
from s2l_jax.pipeline.dp_import.config_map import (
    DP_POLICY_DEFAULTS,
    DP_SCHEDULER_DEFAULTS,
    DP_UNET_DEFAULTS,
    SUPPORTED_POLICIES,
    config_from_dp_cfg,
)
from s2l_jax.pipeline.dp_import.dp_config import DPConfig
from s2l_jax.pipeline.dp_import.importer import DPImport, import_dp
from s2l_jax.pipeline.dp_import.restricted_pickle import BlockedGlobalWarning, RestrictedUnpickler
from s2l_jax.pipeline.dp_import.tasks import DP_ROBOMIMIC_OBS_KEYS, DPTask, dp_dims, dp_task
from s2l_jax.pipeline.dp_import.weights import (
    normalizer_from_state_dict,
    params_from_checked_state_dict,
    select_state_dict,
)

__all__ = [
    "DP_POLICY_DEFAULTS",
    "DP_ROBOMIMIC_OBS_KEYS",
    "DP_SCHEDULER_DEFAULTS",
    "DP_UNET_DEFAULTS",
    "SUPPORTED_POLICIES",
    "BlockedGlobalWarning",
    "DPConfig",
    "DPImport",
    "DPTask",
    "RestrictedUnpickler",
    "UnresolvableError",
    "cfg_to_plain",
    "config_from_dp_cfg",
    "dp_dims",
    "dp_task",
    "import_dp",
    "load_dp_checkpoint",
    "normalizer_from_state_dict",
    "params_from_checked_state_dict",
    "safe_arithmetic",
    "select_state_dict",
    "training_progress",
]
