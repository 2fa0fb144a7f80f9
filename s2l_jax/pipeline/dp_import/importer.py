"""`import_dp`: a DP checkpoint read, mapped and written as an s2l_jax checkpoint folder.

`import_dp` maps the EMA weights onto our `ConditionalUnet1D`, reads the normalizers, maps DP's task onto
the task registry, keeps DP's ``global_step`` as the train state's step, and writes a folder that
`load_policy` restores unchanged.
"""

from __future__ import annotations

import dataclasses
import logging
from pathlib import Path

import jax
import jax.numpy as jnp
import ml_collections

from s2l_jax.pipeline.dp_import.checkpoint_file import load_dp_checkpoint
from s2l_jax.pipeline.dp_import.config_map import config_from_dp_cfg
from s2l_jax.pipeline.dp_import.dp_config import DPConfig
from s2l_jax.pipeline.dp_import.tasks import dp_dims
from s2l_jax.pipeline.dp_import.weights import (
    normalizer_from_state_dict,
    params_from_checked_state_dict,
    select_state_dict,
)
from s2l_jax.policies.diffusion_policy import make_policy
from s2l_jax.train.checkpoint import CheckpointStore, save_policy_recipe
from s2l_jax.train.state import TrainState, make_optimizer

log = logging.getLogger(__name__)


def _or_not_recorded(count: int | None) -> str:
    return "not recorded" if count is None else str(count)


@dataclasses.dataclass(frozen=True)
class DPImport:
    """What `import_dp` wrote and read. Formats (``str``, ``os.fspath``) as the checkpoint folder."""

    out_dir: Path  # the checkpoint folder, absolute: load_policy(out_dir), `eval --checkpoint out_dir`
    task: str  # our registry's task
    abs_action: bool
    global_step: int | None  # DP's global_step (the saved train state's step; 0 there when None)
    epoch: int | None  # DP's epoch
    weights: str  # the state dict the params came from: "ema_model", or "model" if the file had no EMA
    dp_task_name: str

    def __fspath__(self) -> str:
        return str(self.out_dir)

    def __str__(self) -> str:
        return str(self.out_dir)

    def summary(self) -> str:
        actions = "absolute" if self.abs_action else "delta" if self.task != "pusht" else "absolute (Push-T)"
        return (
            f"DP checkpoint: task {self.dp_task_name!r} → {self.task!r} ({actions} actions), global_step "
            f"{_or_not_recorded(self.global_step)}, epoch {_or_not_recorded(self.epoch)}, weights from "
            f"state_dicts.{self.weights}; wrote {self.out_dir}"
        )


def import_dp(path: str | Path, out_dir: str | Path, base_config: ml_collections.ConfigDict) -> DPImport:
    """Converts DP checkpoint `path` into an s2l_jax checkpoint folder `out_dir`.

    The folder holds ``policy.json`` and ``latest/<DP's global_step>`` with a full TrainState whose params
    and ema_params are DP's EMA weights (``model`` if the file has no ``ema_model``), so `load_policy`,
    ``python -m experiments eval --checkpoint DIR`` and the pipeline's collection stage take it as is.
    `base_config` (required: library code picks no experiment config) supplies the train/eval fields.
    Returns a `DPImport` (the folder, DP's task, global_step and epoch); its ``summary()`` says what was read.
    """
    if base_config is None:
        raise ValueError(
            "import_dp needs base_config, the config whose train/eval fields the imported checkpoint keeps "
            "(e.g. experiments/configs/pusht_teacher.py:gpu's)"
        )
    ckpt = load_dp_checkpoint(path)
    cfg = DPConfig(ckpt["cfg_unresolved"])
    config = config_from_dp_cfg(cfg, base_config)
    obs_dim, action_dim = dp_dims(cfg)
    weights, sd = select_state_dict(ckpt["state_dicts"])
    obs_norm = normalizer_from_state_dict(sd, "obs", obs_dim)
    action_norm = normalizer_from_state_dict(sd, "action", action_dim)
    policy = make_policy(config, obs_norm, action_norm)
    expected = jax.eval_shape(policy.init_params, jax.random.key(0))
    params = params_from_checked_state_dict(sd, expected)

    step, epoch = ckpt["global_step"], ckpt["epoch"]
    config.dp_source.global_step = -1 if step is None else step
    config.dp_source.epoch = -1 if epoch is None else epoch
    config.dp_source.weights = weights
    tx = make_optimizer(config.train, config.train.num_steps)
    state = TrainState(
        step=jnp.array(step or 0, jnp.int32),
        params=params,
        ema_params=params,
        opt_state=tx.init(params),
    )
    out_dir = Path(out_dir).absolute()
    out_dir.mkdir(parents=True, exist_ok=True)
    save_policy_recipe(out_dir, config, policy)
    CheckpointStore(out_dir).save_latest(state)
    result = DPImport(
        out_dir,
        config.task,
        bool(config.data.abs_action),
        step,
        epoch,
        weights,
        str(config.dp_source.task_name),
    )
    log.info(result.summary())
    return result
