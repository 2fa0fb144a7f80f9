"""Imports a Diffusion Policy (DP) low-dim U-Net checkpoint (``epoch=XXXX.ckpt``) as an s2l_jax checkpoint.

DP saves ``torch.save({'cfg', 'state_dicts': {'model', 'ema_model', 'optimizer'}, 'pickles'},
pickle_module=dill)``. `load_dp_checkpoint` reads such a file through a restricted unpickler: only an
allowlist of globals (torch's tensor rebuild functions, OrderedDict, omegaconf containers, plain builtin
types) resolves to the real object; any other global becomes an inert `_Stub` class, so no code from the
file runs and DP's own code need not be installed. `import_dp` maps the EMA weights onto our
`ConditionalUnet1D`, reads the normalizers and writes a folder that `load_policy` restores unchanged.
"""

from __future__ import annotations

import _compat_pickle
import io
import pickle
import re
import types
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np

from s2l_jax.data.normalizer import Normalizer
from s2l_jax.models.unet import dp_key_to_param_path, params_from_dp_state_dict
from s2l_jax.policies.diffusion_policy import make_policy
from s2l_jax.train.checkpoint import CheckpointStore, save_policy_recipe
from s2l_jax.train.state import TrainState, make_optimizer

SUPPORTED_POLICIES = ("diffusion_policy.policy.diffusion_unet_lowdim_policy.DiffusionUnetLowdimPolicy",)
_SCHEDULERS = {"DDPMScheduler": "ddpm", "DDIMScheduler": "ddim"}
_UNET_PREFIXES = ("diffusion_step_encoder", "down_modules", "up_modules", "mid_modules", "final_conv")

# ---- restricted unpickling ------------------------------------------------------------------------

_ALLOWED: dict[str, set[str]] = {
    "torch._utils": {
        "_rebuild_tensor",
        "_rebuild_tensor_v2",
        "_rebuild_tensor_v3",
        "_rebuild_parameter",
        "_rebuild_parameter_with_state",
    },
    "torch._tensor": {"_rebuild_from_type_v2"},
    "torch": {"Size", "Tensor", "device"},
    "torch.nn.parameter": {"Parameter"},
    "collections": {"OrderedDict", "defaultdict"},
    "builtins": {
        "dict",
        "list",
        "tuple",
        "set",
        "frozenset",
        "int",
        "float",
        "bool",
        "str",
        "bytes",
        "bytearray",
        "complex",
        "slice",
        "range",
        "object",
        "NoneType",
    },
    "typing": {"Any", "Dict", "List", "Tuple", "Union", "Optional"},
    "omegaconf.dictconfig": {"DictConfig"},
    "omegaconf.listconfig": {"ListConfig"},
    "omegaconf.base": {"ContainerMetadata", "Metadata"},
    "omegaconf.nodes": {
        "AnyNode",
        "StringNode",
        "IntegerNode",
        "FloatNode",
        "BooleanNode",
        "BytesNode",
        "PathNode",
        "ValueNode",
    },
    "numpy": {"ndarray", "dtype"},
    "numpy.core.multiarray": {"_reconstruct", "scalar"},
    "numpy._core.multiarray": {"_reconstruct", "scalar"},
    "dill._dill": {"_load_type"},  # a lookup in dill's table of builtin types, e.g. 'dict' → dict
}
_TORCH_DTYPES = {
    "float32",
    "float64",
    "float16",
    "bfloat16",
    "int64",
    "int32",
    "int16",
    "int8",
    "uint8",
    "bool",
}


class _Stub:
    """Stands in for a global outside the allowlist: accepts any construction and state, runs nothing."""

    _module = "?"
    _name = "?"

    def __new__(cls, *args: Any, **kwargs: Any):
        obj = object.__new__(cls)
        obj.__dict__["_args"] = args
        return obj

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        pass

    def __setstate__(self, state: Any) -> None:
        self.__dict__["_state"] = state

    # Pickled list/dict subclasses get their items through APPENDS / SETITEMS; a stub takes and keeps them.
    def append(self, item: Any) -> None:
        self.__dict__.setdefault("_items", []).append(item)

    def extend(self, items: Any) -> None:
        self.__dict__.setdefault("_items", []).extend(items)

    def __setitem__(self, key: Any, value: Any) -> None:
        self.__dict__.setdefault("_mapping", {})[key] = value

    def __repr__(self) -> str:
        return f"<blocked {self._module}.{self._name}>"


def _stub_class(module: str, name: str) -> type:
    return type(f"Blocked_{name}", (_Stub,), {"_module": module, "_name": name})


class RestrictedUnpickler(pickle.Unpickler):
    """Resolves only allowlisted globals; every other one becomes an inert `_Stub` subclass."""

    blocked: list[str]

    def find_class(self, module: str, name: str) -> Any:
        # Protocol-2 pickles (dill's default) name Python 2 modules; map them as pickle's own find_class does.
        module, name = _compat_pickle.NAME_MAPPING.get((module, name), (module, name))
        module = _compat_pickle.IMPORT_MAPPING.get(module, module)
        if name in _ALLOWED.get(module, ()) or (module == "torch" and name in _TORCH_DTYPES):
            if module == "builtins" and name == "NoneType":
                return type(None)
            if module == "dill._dill":
                return _safe_load_type
            try:
                return super().find_class(module, name)
            except (ImportError, AttributeError):  # e.g. omegaconf not installed: the node stays a stub
                pass
        if not hasattr(self, "blocked"):
            self.blocked = []
        self.blocked.append(f"{module}.{name}")
        return _stub_class(module, name)


_SAFE_TYPES = {
    t.__name__: t for t in (dict, list, tuple, set, frozenset, int, float, bool, str, bytes, complex)
}
_SAFE_TYPES["NoneType"] = type(None)


def _safe_load_type(name: str) -> type:
    """dill's ``_load_type`` limited to plain data types: dill's table also holds FunctionType, CodeType
    and the like, which together with REDUCE would let a pickle build and call a function."""
    return _SAFE_TYPES.get(name) or _stub_class("dill._dill._load_type", str(name))


def _restricted_pickle_module() -> types.ModuleType:
    mod = types.ModuleType("s2l_restricted_pickle")
    mod.Unpickler = RestrictedUnpickler
    mod.load = lambda f, **kw: RestrictedUnpickler(f, **kw).load()
    mod.loads = lambda b, **kw: RestrictedUnpickler(io.BytesIO(b), **kw).load()
    return mod


def load_dp_checkpoint(path: str | Path) -> dict:
    """Reads a DP ``.ckpt`` into ``{'cfg', 'state_dicts', 'pickles'}`` without running code from it.

    ``cfg`` is returned as a plain dict with interpolations resolved (omegaconf is needed to read the
    DictConfig DP pickles; without it that node stays a stub and `import_dp` says so).
    """
    import torch

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no DP checkpoint at {path}")
    try:
        ckpt = torch.load(
            path, map_location="cpu", weights_only=False, pickle_module=_restricted_pickle_module()
        )
    except Exception as e:  # not a torch file at all: pickle, zip and format errors of several types
        raise ValueError(f"{path} is not a DP checkpoint: torch.load failed ({type(e).__name__}: {e})") from e
    if not isinstance(ckpt, Mapping) or "state_dicts" not in ckpt:
        raise ValueError(f"{path} is not a DP checkpoint: expected a dict with 'cfg' and 'state_dicts'")
    ckpt = dict(ckpt)
    ckpt["cfg"] = _cfg_to_dict(ckpt.get("cfg"), path)
    return ckpt


def _cfg_to_dict(cfg: Any, path: Path) -> dict:
    if isinstance(cfg, _Stub):
        raise ImportError(f"{path}: its cfg is an omegaconf DictConfig; `pip install omegaconf` to read it")
    try:
        from omegaconf import DictConfig, OmegaConf

        if isinstance(cfg, DictConfig):
            return OmegaConf.to_container(cfg, resolve=True)
        if isinstance(cfg, Mapping):
            return OmegaConf.to_container(OmegaConf.create(dict(cfg)), resolve=True)
    except ImportError:
        pass
    if isinstance(cfg, Mapping):
        return _resolve_plain(dict(cfg))
    raise ValueError(f"{path}: 'cfg' must be an omegaconf DictConfig or a dict, got {type(cfg).__name__}")


def _resolve_plain(cfg: dict) -> dict:
    """Resolves simple ``${a.b}`` interpolations in a plain dict (when omegaconf is absent)."""

    def lookup(dotted: str) -> Any:
        node: Any = cfg
        for part in dotted.split("."):
            node = node[part]
        return node

    def walk(node: Any) -> Any:
        if isinstance(node, dict):
            return {k: walk(v) for k, v in node.items()}
        if isinstance(node, list):
            return [walk(v) for v in node]
        if isinstance(node, str):
            m = re.fullmatch(r"\$\{([\w.]+)\}", node)
            if m:
                return walk(lookup(m.group(1)))
        return node

    return walk(cfg)


# ---- cfg → our config -----------------------------------------------------------------------------


def _get(cfg: Mapping, dotted: str, where: str = "cfg") -> Any:
    node: Any = cfg
    for part in dotted.split("."):
        if not isinstance(node, Mapping) or part not in node:
            raise ValueError(f"DP {where} has no `{dotted}`")
        node = node[part]
    return node


def _check_policy_target(cfg: Mapping) -> None:
    target = str(_get(cfg, "policy._target_"))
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


def _require(cond: bool, msg: str) -> None:
    if not cond:
        raise ValueError(msg)


def config_from_dp_cfg(cfg: Mapping, base_config: ml_collections.ConfigDict) -> ml_collections.ConfigDict:
    """Our teacher config for a DP low-dim U-Net cfg (resolved dict); `base_config` supplies train/eval."""
    _check_policy_target(cfg)
    pol = _get(cfg, "policy")
    model = _get(cfg, "policy.model")
    sched = _get(cfg, "policy.noise_scheduler")
    get_pol = lambda k: pol[k] if k in pol else _get(cfg, k)
    horizon, n_obs, n_act = (int(get_pol(k)) for k in ("horizon", "n_obs_steps", "n_action_steps"))
    _require(
        bool(get_pol("obs_as_global_cond")),
        "DP cfg has obs_as_global_cond=False; only global "
        "(FiLM) observation conditioning is supported (obs_as_global_cond must be true)",
    )
    _require(not pol.get("obs_as_local_cond", False), "DP cfg has obs_as_local_cond=True; not supported")
    _require(
        not pol.get("pred_action_steps_only", False), "DP cfg has pred_action_steps_only=True; not supported"
    )
    _require(int(cfg.get("n_latency_steps", 0) or 0) == 0, "DP cfg has n_latency_steps != 0; not supported")
    _require(
        model.get("cond_predict_scale", True) is not False,
        "DP U-Net has cond_predict_scale=False; only FiLM scale+bias conditioning is supported",
    )
    _require(model.get("local_cond_dim") in (None, 0), "DP U-Net has a local_cond_dim; not supported")
    pred = sched.get("prediction_type", "epsilon")
    _require(
        pred == "epsilon", f"DP noise_scheduler.prediction_type is {pred!r}; only 'epsilon' is supported"
    )
    var = sched.get("variance_type", "fixed_small")
    _require(
        var == "fixed_small", f"DP noise_scheduler.variance_type is {var!r}; only 'fixed_small' is supported"
    )
    sched_cls = str(sched.get("_target_", "DDPMScheduler")).rsplit(".", 1)[-1]
    _require(sched_cls in _SCHEDULERS, f"DP noise_scheduler {sched_cls!r}; supported: {sorted(_SCHEDULERS)}")
    beta_schedule = sched.get("beta_schedule", "linear")
    if beta_schedule == "linear":
        _require(
            np.isclose(sched.get("beta_start", 1e-4), 1e-4) and np.isclose(sched.get("beta_end", 0.02), 0.02),
            "DP linear beta schedule with non-default beta_start/beta_end is not supported",
        )
    else:
        _require(
            beta_schedule == "squaredcos_cap_v2",
            f"DP beta_schedule {beta_schedule!r} is not supported; supported: squaredcos_cap_v2, linear",
        )
    num_train = int(sched.get("num_train_timesteps", 1000))
    num_inf = pol.get("num_inference_steps")
    num_inf = num_train if num_inf is None else int(num_inf)
    # DP: start = To − 1 with oa_step_convention (its default for the U-Net low-dim policy), else To.
    offset = n_obs - 1 if pol.get("oa_step_convention", True) else n_obs
    task_name = str(cfg.get("task_name", "") or (cfg.get("task") or {}).get("name", ""))

    c = ml_collections.ConfigDict(base_config.to_dict())
    c.task = "pusht" if "pusht" in task_name.lower() else (task_name or c.task)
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
    c.diffusion = ml_collections.ConfigDict(
        {
            "num_train_steps": num_train,
            "beta_schedule": beta_schedule,
            "sampler": _SCHEDULERS[sched_cls],
            "num_inference_steps": num_inf,
            "clip_sample": bool(sched.get("clip_sample", True)),
            # diffusers counts inference timesteps up from 0; "leading" reproduces DP when k < T
            "timestep_spacing": "leading",
        }
    )
    c.model = ml_collections.ConfigDict(
        {
            "kind": "unet",
            "down_dims": tuple(int(d) for d in model.get("down_dims", (256, 512, 1024))),
            "kernel_size": int(model.get("kernel_size", 5)),
            "n_groups": int(model.get("n_groups", 8)),
            "diffusion_step_embed_dim": int(model.get("diffusion_step_embed_dim", 256)),
            "dtype": "float32",
        }
    )
    c.dp_source = ml_collections.ConfigDict({"policy_target": str(pol["_target_"]), "task_name": task_name})
    return c


# ---- state dict → params / normalizers ----------------------------------------------------------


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


def select_state_dict(state_dicts: Mapping[str, Any]) -> tuple[str, dict]:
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
    flat_exp = {
        tuple(p.key for p in kp): leaf for kp, leaf in jax.tree_util.tree_flatten_with_path(expected)[0]
    }
    flat_got = {
        tuple(p.key for p in kp): leaf for kp, leaf in jax.tree_util.tree_flatten_with_path(params)[0]
    }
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


def _global_step(pickles: Any) -> int:
    try:
        raw = (pickles or {}).get("global_step")
        step = _restricted_pickle_module().loads(raw) if isinstance(raw, bytes) else raw
        return int(step) if isinstance(step, int | np.integer) else 0
    except Exception:
        return 0


def _default_base_config() -> ml_collections.ConfigDict:
    from experiments.configs.pusht_teacher import get_config

    return get_config("gpu")


def import_dp(
    path: str | Path, out_dir: str | Path, base_config: ml_collections.ConfigDict | None = None
) -> Path:
    """Converts DP checkpoint `path` into an s2l_jax checkpoint folder `out_dir` (returned, absolute).

    The folder holds ``policy.json`` and ``latest/<step>`` with a full TrainState whose params and
    ema_params are DP's EMA weights (``model`` if the file has no ``ema_model``), so `load_policy`,
    ``python -m experiments eval --checkpoint DIR`` and the pipeline's collection stage take it as is.
    `base_config` (default: experiments/configs/pusht_teacher.py:gpu) supplies the train/eval fields.
    """
    ckpt = load_dp_checkpoint(path)
    cfg = ckpt["cfg"]
    config = config_from_dp_cfg(cfg, base_config if base_config is not None else _default_base_config())
    obs_dim = int(_get(cfg, "policy.obs_dim") if "obs_dim" in cfg.get("policy", {}) else _get(cfg, "obs_dim"))
    action_dim = int(
        _get(cfg, "policy.action_dim") if "action_dim" in cfg.get("policy", {}) else _get(cfg, "action_dim")
    )
    _, sd = select_state_dict(ckpt["state_dicts"])
    obs_norm = normalizer_from_state_dict(sd, "obs", obs_dim)
    action_norm = normalizer_from_state_dict(sd, "action", action_dim)
    policy = make_policy(config, obs_norm, action_norm)
    expected = jax.eval_shape(policy.init_params, jax.random.key(0))
    params = params_from_checked_state_dict(sd, expected)

    tx = make_optimizer(config.train, config.train.num_steps)
    state = TrainState(
        step=jnp.array(_global_step(ckpt.get("pickles")), jnp.int32),
        params=params,
        ema_params=params,
        opt_state=tx.init(params),
    )
    out_dir = Path(out_dir).absolute()
    out_dir.mkdir(parents=True, exist_ok=True)
    save_policy_recipe(out_dir, config, policy)
    CheckpointStore(out_dir).save_latest(state)
    return out_dir
