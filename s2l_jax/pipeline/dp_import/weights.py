"""DP's state dict mapped onto our `ConditionalUnet1D` params (checked key by key) and normalizers."""

from __future__ import annotations

import re
from collections.abc import Mapping
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from s2l_jax.data.normalizer import Normalizer
from s2l_jax.models.unet import dp_key_to_param_path, params_from_dp_state_dict

_UNET_PREFIXES = ("diffusion_step_encoder", "down_modules", "up_modules", "mid_modules", "final_conv")


def _np(value: Any) -> np.ndarray:
    if hasattr(value, "detach"):
        value = value.detach().cpu().float().numpy()
    return np.asarray(value, dtype=np.float32)


def _dp_key(path: tuple[str, ...]) -> str:
    """Inverse of `dp_key_to_param_path` (for error messages)."""
    *mods, leaf = path
    return (
        "model."
        + ".".join(re.sub(r"_(\d+)", r".\1", m) for m in mods)
        + "."
        + ("weight" if leaf in ("kernel", "scale") else leaf)
    )


def _torch_shape(path: tuple[str, ...], shape: tuple[int, ...]) -> tuple[int, ...]:
    return tuple(reversed(shape)) if path[-1] == "kernel" else tuple(shape)


def _leaves_by_path(tree: Any) -> dict[tuple[str, ...], Any]:
    return {tuple(p.key for p in kp): leaf for kp, leaf in jax.tree_util.tree_flatten_with_path(tree)[0]}


def select_state_dict(state_dicts: Mapping[str, Any]) -> tuple[str, dict]:
    """(name, state dict) of DP's EMA weights, else of its raw ``model`` weights."""
    for name in ("ema_model", "model"):
        if name in state_dicts and state_dicts[name] is not None:
            return name, dict(state_dicts[name])
    raise ValueError(
        f"DP checkpoint has neither state_dicts.ema_model nor state_dicts.model (has: {sorted(state_dicts)})"
    )


def params_from_checked_state_dict(state_dict: Mapping[str, Any], expected: Any) -> dict:
    """`params_from_dp_state_dict`, checked key by key against the shapes of `expected` (a params tree)."""
    unet = {
        k: _np(v)
        for k, v in state_dict.items()
        if k.startswith("model.") and k.removeprefix("model.").startswith(_UNET_PREFIXES)
    }
    params = params_from_dp_state_dict(unet)
    flat_exp = _leaves_by_path(expected)
    flat_got = _leaves_by_path(params)
    by_path = {dp_key_to_param_path(k): k for k in unet}
    for path, leaf in flat_exp.items():
        want = _torch_shape(path, leaf.shape)
        if path not in flat_got:
            raise ValueError(f"DP state dict is missing `{_dp_key(path)}` (expected torch shape {want})")
        got = _torch_shape(path, flat_got[path].shape)
        if got != want:
            raise ValueError(
                f"DP weight `{by_path.get(path, _dp_key(path))}` has shape {got}, but the U-Net built from "
                f"the checkpoint's cfg expects {want}"
            )
    extra = sorted(by_path[p] for p in flat_got if p not in flat_exp)
    if extra:
        raise ValueError(f"DP state dict has U-Net weights the cfg's U-Net lacks: {extra[:5]}")
    return jax.tree.map(jnp.asarray, params)


def normalizer_from_state_dict(state_dict: Mapping[str, Any], field: str, dim: int) -> Normalizer:
    """DP's ``normalizer.params_dict.<field>`` (scale, offset and input stats) as a `dim`-wide Normalizer."""
    prefix = f"normalizer.params_dict.{field}."
    d: dict[str, Any] = {"input_stats": {}}
    for k in ("scale", "offset"):
        if prefix + k not in state_dict:
            raise ValueError(f"DP state dict is missing `{prefix + k}`")
        d[k] = _np(state_dict[prefix + k]).reshape(-1)
        if d[k].shape == (1,) and dim > 1:  # a scalar (global) scale broadcasts over all dims
            d[k] = np.full(dim, d[k][0], np.float32)
        if d[k].shape != (dim,):
            raise ValueError(f"DP `{prefix + k}` has shape {d[k].shape}, expected ({dim},) from the cfg")
    for k in ("min", "max", "mean", "std"):
        key = f"{prefix}input_stats.{k}"
        if key in state_dict:
            d["input_stats"][k] = np.broadcast_to(_np(state_dict[key]).reshape(-1), (dim,))
    return Normalizer.from_dict(d)
