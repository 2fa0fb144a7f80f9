"""Reading a DP ``epoch=XXXX.ckpt`` without running code from it: its cfg, state dicts and progress."""

from __future__ import annotations

import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from s2l_jax.pipeline.dp_import.dp_config import DPConfig
from s2l_jax.pipeline.dp_import.restricted_pickle import Stub, restricted_pickle_module


def load_dp_checkpoint(path: str | Path) -> dict:
    """Reads a DP ``.ckpt`` into ``{'cfg', 'cfg_unresolved', 'state_dicts', 'pickles', 'global_step',
    'epoch'}`` without running code from it.

    ``cfg_unresolved`` is DP's cfg as plain dicts and lists, its interpolations as written; ``cfg`` is the
    same with every interpolation that `DPConfig` can resolve resolved (the others, e.g. hydra's
    ``${now:...}``, stay as written). An omegaconf DictConfig is read with omegaconf when it is installed,
    and from its pickled state otherwise. ``global_step`` and ``epoch`` are DP's (None if not recorded).
    """
    import torch

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no DP checkpoint at {path}")
    try:
        ckpt = torch.load(
            path, map_location="cpu", weights_only=False, pickle_module=restricted_pickle_module()
        )
    except Exception as e:  # not a torch file at all: pickle, zip and format errors of several types
        raise ValueError(f"{path} is not a DP checkpoint: torch.load failed ({type(e).__name__}: {e})") from e
    if not isinstance(ckpt, Mapping) or "state_dicts" not in ckpt:
        raise ValueError(f"{path} is not a DP checkpoint: expected a dict with 'cfg' and 'state_dicts'")
    ckpt = dict(ckpt)
    raw = cfg_to_plain(ckpt.get("cfg"), path)
    ckpt["cfg_unresolved"] = raw
    ckpt["cfg"] = DPConfig(raw).resolved()
    ckpt["global_step"], ckpt["epoch"] = training_progress(ckpt.get("pickles"), path)
    return ckpt


def cfg_to_plain(cfg: Any, path: str | Path = "cfg") -> dict:
    """DP's cfg (an omegaconf DictConfig, the stub of one, or a mapping) as plain dicts and lists, with
    its interpolations left unresolved."""
    if isinstance(cfg, Stub):
        if cfg._name != "DictConfig":
            raise ValueError(f"{path}: 'cfg' is a {cfg._module}.{cfg._name}, not an omegaconf DictConfig")
        plain = _plain_from_omegaconf_state(cfg)
        if not isinstance(plain, dict):
            raise ValueError(f"{path}: its cfg DictConfig holds no mapping ({plain!r})")
        return plain
    try:
        from omegaconf import DictConfig, ListConfig, OmegaConf

        if isinstance(cfg, DictConfig | ListConfig):
            return OmegaConf.to_container(cfg, resolve=False)
    except ImportError:
        pass
    if isinstance(cfg, Mapping):
        return _plain_from_omegaconf_state(dict(cfg))
    raise ValueError(f"{path}: 'cfg' must be an omegaconf DictConfig or a dict, got {type(cfg).__name__}")


def _plain_from_omegaconf_state(node: Any) -> Any:
    """Plain containers from omegaconf objects unpickled as stubs (omegaconf absent): a DictConfig or
    ListConfig keeps its items in ``_content``, a value node its value in ``_val``. Other stubs stay."""
    if isinstance(node, Stub) and node._module.startswith("omegaconf."):
        state = node.__dict__.get("_state")
        if not isinstance(state, Mapping):
            raise ValueError(
                f"cannot read the pickled {node._module}.{node._name} (state {type(state).__name__})"
            )
        if node._name in ("DictConfig", "ListConfig"):
            return _plain_from_omegaconf_state(state.get("_content"))
        if "_val" in state:
            return _plain_from_omegaconf_state(state["_val"])
        raise ValueError(f"cannot read the pickled {node._module}.{node._name}: no _content or _val")
    if isinstance(node, Mapping):
        return {k: _plain_from_omegaconf_state(v) for k, v in node.items()}
    if isinstance(node, list | tuple):
        return [_plain_from_omegaconf_state(v) for v in node]
    return node


def training_progress(pickles: Any, where: str | Path = "DP checkpoint") -> tuple[int | None, int | None]:
    """(global_step, epoch) from DP's ``pickles`` (each a ``dill.dumps`` of an int), read through the
    restricted unpickler; None for one that is not recorded, and a warning for one that is unreadable."""
    out: list[int | None] = []
    for key in ("global_step", "epoch"):
        raw = pickles.get(key) if isinstance(pickles, Mapping) else None
        if raw is None:
            out.append(None)
            continue
        try:
            value = (
                restricted_pickle_module().loads(bytes(raw)) if isinstance(raw, bytes | bytearray) else raw
            )
        except Exception as e:  # truncated or foreign bytes: pickle raises errors of several types
            warnings.warn(
                f"{where}: cannot read pickles[{key!r}] ({type(e).__name__}: {e}); ignored", stacklevel=2
            )
            out.append(None)
            continue
        if isinstance(value, int | np.integer) and not isinstance(value, bool) and int(value) >= 0:
            out.append(int(value))
        else:
            warnings.warn(f"{where}: pickles[{key!r}] is {value!r}, not a step count; ignored", stacklevel=2)
            out.append(None)
    return out[0], out[1]
