"""Imports a Diffusion Policy (DP) low-dim U-Net checkpoint (``epoch=XXXX.ckpt``) as an s2l_jax checkpoint.

DP saves ``torch.save({'cfg', 'state_dicts': {'model', 'ema_model', 'optimizer'}, 'pickles'},
pickle_module=dill)``. `load_dp_checkpoint` reads such a file through a restricted unpickler: only an
allowlist of globals (torch's tensor rebuild functions, OrderedDict, omegaconf containers, plain builtin
types, ``_codecs.encode`` for the bytes of ``pickles``) resolves to the real object; any other global
becomes an inert `_Stub` class and is reported with a `BlockedGlobalWarning`, so no code from the file
runs and DP's own code need not be installed.

DP's cfg is hydra's, with its interpolations unresolved (``${horizon}``, ``${eval:'${n_obs_steps}-1'}``,
``${now:%Y.%m.%d}``). `DPConfig` resolves only the fields that are read: references and ``${eval:...}``
arithmetic, the latter by a small evaluator over Python's AST that accepts numbers, ``+ - * / // %``,
unary signs, parentheses and DP's ``a if cond else b`` / ``and`` / ``or`` / ``not`` with True, False and
None; any other resolver (``now``) fails only when a field the importer needs uses it.

`import_dp` maps the EMA weights onto our `ConditionalUnet1D`, reads the normalizers, maps DP's task
(``pusht_lowdim``, ``lift_lowdim``, ``can_lowdim``, ``square_lowdim``, each with or without ``_abs``) onto
the task registry, keeps DP's ``global_step`` as the train state's step, and writes a folder that
`load_policy` restores unchanged.
"""

from __future__ import annotations

import _codecs
import _compat_pickle
import ast
import dataclasses
import io
import logging
import operator
import pickle
import re
import types
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np

from s2l_jax.data.normalizer import Normalizer
from s2l_jax.envs import robomimic_tasks
from s2l_jax.envs.registry import task_spec
from s2l_jax.models.unet import dp_key_to_param_path, params_from_dp_state_dict
from s2l_jax.policies.diffusion_policy import make_policy
from s2l_jax.train.checkpoint import CheckpointStore, save_policy_recipe
from s2l_jax.train.state import TrainState, make_optimizer

log = logging.getLogger(__name__)

SUPPORTED_POLICIES = ("diffusion_policy.policy.diffusion_unet_lowdim_policy.DiffusionUnetLowdimPolicy",)
_SCHEDULERS = {"DDPMScheduler": "ddpm", "DDIMScheduler": "ddim"}
_UNET_PREFIXES = ("diffusion_step_encoder", "down_modules", "up_modules", "mid_modules", "final_conv")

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
# DP's low-dim robomimic observation: these obs keys, concatenated in this order (our envs' layout too)
DP_ROBOMIMIC_OBS_KEYS = ("object", *robomimic_tasks.ROBOT_KEYS)


class BlockedGlobalWarning(UserWarning):
    """A DP checkpoint names a global outside the allowlist; it was replaced by an inert stub."""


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
    # Protocol-2 pickles (torch.save's default) write a bytes object as _codecs.encode(text, 'latin1'):
    # DP's `pickles` values (dill.dumps of global_step, epoch, ...) are such bytes.
    "_codecs": {"encode"},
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


def _warn_blocked(qualname: str) -> None:
    warnings.warn(
        f"DP checkpoint: blocked the global `{qualname}` (not on the allowlist); it was replaced by an "
        "inert stub and nothing from it ran",
        BlockedGlobalWarning,
        stacklevel=3,
    )


class RestrictedUnpickler(pickle.Unpickler):
    """Resolves only allowlisted globals; every other one becomes an inert `_Stub` subclass, and is named
    in `blocked` and in a `BlockedGlobalWarning` (once per global and unpickler)."""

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
            if module == "_codecs":
                return _safe_codecs_encode
            try:
                return super().find_class(module, name)
            except (ImportError, AttributeError):  # e.g. omegaconf not installed: the node stays a stub
                return _stub_class(module, name)
        if not hasattr(self, "blocked"):
            self.blocked = []
        qualname = f"{module}.{name}"
        if qualname not in self.blocked:
            _warn_blocked(qualname)
        self.blocked.append(qualname)
        return _stub_class(module, name)


_SAFE_TYPES = {
    t.__name__: t for t in (dict, list, tuple, set, frozenset, int, float, bool, str, bytes, complex)
}
_SAFE_TYPES["NoneType"] = type(None)


def _safe_load_type(name: str) -> type:
    """dill's ``_load_type`` limited to plain data types: dill's table also holds FunctionType, CodeType
    and the like, which together with REDUCE would let a pickle build and call a function."""
    if name in _SAFE_TYPES:
        return _SAFE_TYPES[name]
    _warn_blocked(f"dill._dill._load_type({name!r})")
    return _stub_class("dill._dill._load_type", str(name))


_TEXT_ENCODINGS = {"latin1", "latin-1", "iso-8859-1", "iso8859-1", "l1", "utf-8", "utf8", "ascii"}


def _safe_codecs_encode(text: Any, encoding: str = "utf-8", errors: str = "strict") -> bytes:
    """``_codecs.encode`` as protocol-2 pickles use it: a str to bytes through a text encoding."""
    if not isinstance(text, str) or str(encoding).lower() not in _TEXT_ENCODINGS or errors != "strict":
        raise pickle.UnpicklingError(f"_codecs.encode({type(text).__name__}, {encoding!r}) is not allowed")
    return _codecs.encode(text, encoding, errors)


def _restricted_pickle_module() -> types.ModuleType:
    mod = types.ModuleType("s2l_restricted_pickle")
    mod.Unpickler = RestrictedUnpickler
    mod.load = lambda f, **kw: RestrictedUnpickler(f, **kw).load()
    mod.loads = lambda b, **kw: RestrictedUnpickler(io.BytesIO(b), **kw).load()
    return mod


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
            path, map_location="cpu", weights_only=False, pickle_module=_restricted_pickle_module()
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
    if isinstance(cfg, _Stub):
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
    if isinstance(node, _Stub) and node._module.startswith("omegaconf."):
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


# ---- DP's cfg: lazy resolution of hydra interpolations ------------------------------------------------

_MISSING = object()  # no default given
_ABSENT = object()  # a default that marks a missing field
_MAX_EXPR = 1000  # characters of one ${eval:...} expression


class UnresolvableError(ValueError):
    """An interpolation `DPConfig` cannot resolve (an unsupported resolver, a missing key, a cycle)."""


_BINOPS = {
    ast.Add: operator.add,
    ast.Sub: operator.sub,
    ast.Mult: operator.mul,
    ast.Div: operator.truediv,
    ast.FloorDiv: operator.floordiv,
    ast.Mod: operator.mod,
}


def safe_arithmetic(expr: str) -> Any:
    """The value of `expr`, parsed with `ast` and evaluated node by node (never Python's eval): int, float,
    True/False/None literals, ``+ - * / // %``, unary ``- +``, parentheses, and ``a if c else b``, ``and``,
    ``or``, ``not`` (DP's cfgs use those to pick a dimension). Anything else raises UnresolvableError."""
    expr = expr.strip()
    if len(expr) > _MAX_EXPR:
        raise UnresolvableError(f"expression longer than {_MAX_EXPR} characters")
    try:
        tree = ast.parse(expr, mode="eval")
    except SyntaxError as e:
        raise UnresolvableError(f"`{expr}` is not an arithmetic expression ({e.msg})") from None
    return _arith(tree.body, expr)


def _number(node: ast.AST, expr: str) -> int | float:
    v = _arith(node, expr)
    if not isinstance(v, int | float):
        raise UnresolvableError(f"`{expr}`: {ast.unparse(node)} is {v!r}, not a number")
    return v


def _arith(node: ast.AST, expr: str) -> Any:
    if isinstance(node, ast.Constant):
        if node.value is None or type(node.value) in (int, float, bool):
            return node.value
    elif isinstance(node, ast.UnaryOp):
        if isinstance(node.op, ast.Not):
            return not _arith(node.operand, expr)
        if isinstance(node.op, ast.USub):
            return -_number(node.operand, expr)
        if isinstance(node.op, ast.UAdd):
            return +_number(node.operand, expr)
    elif isinstance(node, ast.BinOp) and type(node.op) in _BINOPS:
        left, right = _number(node.left, expr), _number(node.right, expr)
        try:
            return _BINOPS[type(node.op)](left, right)
        except ZeroDivisionError:
            raise UnresolvableError(f"`{expr}` divides by zero") from None
    elif isinstance(node, ast.IfExp):
        return _arith(node.body if _arith(node.test, expr) else node.orelse, expr)
    elif isinstance(node, ast.BoolOp):
        value = None
        for operand in node.values:  # Python's short-circuit semantics
            value = _arith(operand, expr)
            if bool(value) == isinstance(node.op, ast.Or):
                return value
        return value
    raise UnresolvableError(f"`{expr}`: `{ast.unparse(node)}` is not plain arithmetic")


def _split_interpolations(text: str) -> list[tuple[str, str]]:
    """``text`` as [("lit", s) | ("interp", body)] at the outer level; ``\\${`` is a literal ``${``."""
    parts: list[tuple[str, str]] = []
    lit: list[str] = []
    i = 0
    while i < len(text):
        if text.startswith("\\${", i):
            lit.append("${")
            i += 3
        elif text.startswith("${", i):
            depth, j = 1, i + 2
            while j < len(text) and depth:
                if text.startswith("${", j):
                    depth, j = depth + 1, j + 2
                    continue
                if text[j] == "}":
                    depth -= 1
                j += 1
            if depth:
                raise UnresolvableError(f"unbalanced braces in {text!r}")
            if lit:
                parts.append(("lit", "".join(lit)))
                lit = []
            parts.append(("interp", text[i + 2 : j - 1]))
            i = j
        else:
            lit.append(text[i])
            i += 1
    if lit:
        parts.append(("lit", "".join(lit)))
    return parts


def _split_key(dotted: str) -> tuple[str, ...]:
    dotted = re.sub(r"\[(\w+)\]", r".\1", dotted.strip())
    return tuple(p for p in dotted.split(".") if p)


def _literal(value: Any) -> str:
    """How a value enters an ${eval:...} expression's text."""
    return repr(value) if value is None or isinstance(value, bool | int | float) else str(value)


class DPConfig:
    """Reads fields of DP's cfg (plain containers whose interpolations are unresolved), resolving on each
    read only what that field needs: ``${a.b}`` and relative ``${.a}`` / ``${..a}`` references, strings
    around them, and ``${eval:...}`` through `safe_arithmetic`. An unknown resolver raises only if a
    field that is read uses it."""

    def __init__(self, raw: Mapping[str, Any]):
        self.raw = raw

    def get(self, dotted: str, default: Any = _MISSING) -> Any:
        path = _split_key(dotted)
        try:
            node = self._node(path, (path,))
        except KeyError:
            if default is _MISSING:
                raise ValueError(f"DP cfg has no `{dotted}`") from None
            return default
        except UnresolvableError as e:
            raise ValueError(f"DP cfg `{dotted}`: {e}") from None
        try:
            return self._resolve(node, path, (path,))
        except UnresolvableError as e:
            raise ValueError(f"DP cfg `{dotted}` = {node!r}: {e}") from None

    def has(self, dotted: str) -> bool:
        path = _split_key(dotted)
        try:
            self._node(path, (path,))
        except KeyError:
            return False
        except UnresolvableError as e:
            raise ValueError(f"DP cfg `{dotted}`: {e}") from None
        return True

    def first(self, keys: Sequence[str], default: Any = _MISSING) -> Any:
        """The value of the first of `keys` the cfg has (`default`, or an error naming them all, if none)."""
        for k in keys:
            v = self.get(k, _ABSENT)
            if v is not _ABSENT:
                return v
        if default is _MISSING:
            raise ValueError(f"DP cfg has none of {', '.join(f'`{k}`' for k in keys)}")
        return default

    def resolved(self) -> dict:
        """The whole cfg with every interpolation it can resolve resolved; the others stay as written."""

        def walk(node: Any, path: tuple) -> Any:
            if isinstance(node, Mapping):
                return {k: walk(v, (*path, str(k))) for k, v in node.items()}
            if isinstance(node, list):
                return [walk(v, (*path, str(i))) for i, v in enumerate(node)]
            if isinstance(node, str) and "${" in node:
                try:
                    return self._resolve(node, path, (path,))
                except (UnresolvableError, RecursionError):
                    return node
            return node

        return walk(self.raw, ())

    # -- internals

    def _node(self, path: tuple[str, ...], stack: tuple) -> Any:
        node: Any = self.raw
        for depth, part in enumerate(path):
            if isinstance(node, str) and "${" in node:  # a container given by an interpolation
                node = self._resolve(node, path[:depth], stack)
            if isinstance(node, Mapping):
                if part not in node:
                    raise KeyError(part)
                node = node[part]
            elif (
                isinstance(node, list) and part.lstrip("-").isdigit() and -len(node) <= int(part) < len(node)
            ):
                node = node[int(part)]
            else:
                raise KeyError(part)
        return node

    def _resolve(self, node: Any, path: tuple[str, ...], stack: tuple) -> Any:
        if isinstance(node, Mapping):
            return {k: self._resolve(v, (*path, str(k)), stack) for k, v in node.items()}
        if isinstance(node, list):
            return [self._resolve(v, (*path, str(i)), stack) for i, v in enumerate(node)]
        if not (isinstance(node, str) and "${" in node):
            return node
        parts = _split_interpolations(node)
        if len(parts) == 1 and parts[0][0] == "interp":  # the whole value: keeps the referenced type
            return self._interpolation(parts[0][1], path, stack)
        return "".join(s if kind == "lit" else str(self._interpolation(s, path, stack)) for kind, s in parts)

    def _interpolation(self, body: str, path: tuple[str, ...], stack: tuple) -> Any:
        call = re.fullmatch(r"\s*([A-Za-z_][\w.]*)\s*:(.*)", body, re.S)
        if call:
            name, arg = call.group(1), call.group(2).strip()
            if name != "eval":
                raise UnresolvableError(
                    f"the resolver `{name}` is not supported (only references and ${{eval:...}} arithmetic)"
                )
            if len(arg) >= 2 and arg[0] == arg[-1] and arg[0] in "'\"":
                arg = arg[1:-1]
            text = "".join(
                s if kind == "lit" else _literal(self._interpolation(s, path, stack))
                for kind, s in _split_interpolations(arg)
            )
            return safe_arithmetic(text)
        ref = body.strip()
        if not re.fullmatch(r"\.*[\w\-]+(?:(?:\.|\[)[\w\-]+\]?)*|\.+", ref):
            raise UnresolvableError(f"`${{{body}}}` is not a reference this reader understands")
        dots = len(ref) - len(ref.lstrip("."))
        target = (path[: len(path) - dots] if dots else ()) + _split_key(ref[dots:])
        if target in stack:
            raise UnresolvableError(f"the interpolation `${{{body}}}` refers back to itself")
        try:
            node = self._node(target, (*stack, target))
        except KeyError:
            raise UnresolvableError(
                f"`${{{body}}}` refers to `{'.'.join(target)}`, which the cfg lacks"
            ) from None
        return self._resolve(node, target, (*stack, target))


# ---- cfg → our config -----------------------------------------------------------------------------


def _as_int(value: Any, what: str) -> int:
    if isinstance(value, str) and re.fullmatch(r"\s*-?\d+\s*", value):
        return int(value)
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise ValueError(f"DP cfg `{what}` is {value!r}, not an integer")
    if float(value) != int(value):
        raise ValueError(f"DP cfg `{what}` is {value!r}, not an integer")
    return int(value)


def _as_bool(value: Any, what: str) -> bool:
    if isinstance(value, bool | np.bool_):
        return bool(value)
    if isinstance(value, int | np.integer) and int(value) in (0, 1):
        return bool(value)
    if isinstance(value, str) and value.strip().lower() in ("true", "false"):
        return value.strip().lower() == "true"
    raise ValueError(f"DP cfg `{what}` is {value!r}, not a boolean")


def _reader(cfg: Mapping | DPConfig) -> DPConfig:
    return cfg if isinstance(cfg, DPConfig) else DPConfig(cfg)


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


def _require(cond: bool, msg: str) -> None:
    if not cond:
        raise ValueError(msg)


def dp_dims(cfg: Mapping | DPConfig) -> tuple[int, int]:
    """(obs_dim, action_dim) of a DP low-dim cfg: the policy's, else the top level's, else the task's."""
    cfg = _reader(cfg)
    dims = []
    for name in ("obs_dim", "action_dim"):
        keys = (f"policy.{name}", name, f"task.{name}")
        dims.append(_as_int(cfg.first(keys), name))
    return dims[0], dims[1]


# ---- DP task → our task -----------------------------------------------------------------------------

# DP fields that name the task, most specific first (a dataset path only when no name says it), and the
# fields that say whether actions are absolute
_NAME_FIELDS = ("task.task_name", "task.name", "task_name")
_PATH_FIELDS = ("task.dataset_path", "task.dataset.dataset_path")
_ABS_FIELDS = ("task.abs_action", "task.dataset.abs_action", "task.env_runner.abs_action", "abs_action")
_OBS_KEY_FIELDS = ("task.obs_keys", "task.dataset.obs_keys", "task.env_runner.obs_keys")


@dataclasses.dataclass(frozen=True)
class DPTask:
    """Our registry's task for a DP cfg, and where the cfg said so."""

    name: str  # a task of s2l_jax.envs.registry, e.g. "square_abs"
    abs_action: bool  # robomimic: 10-D absolute actions (pos, rot6d, gripper) rather than 7-D deltas
    dp_name: str  # DP's own name of it (its task.name / task_name), e.g. "square_lowdim"
    named_by: str  # the DP field the task was read from
    abs_from: str  # the DP field abs_action was read from, or how it was inferred
    dataset_path: str  # DP's task.dataset_path ("" if absent)


def _base_task(value: Any) -> str | None:
    """'pusht' or a robomimic task ('lift', 'can', 'square') named in a DP task name or dataset path."""
    tokens = set(re.split(r"[^a-z0-9]+", str(value).lower()))
    found = [t for t in ("pusht", *robomimic_tasks.TASKS) if t in tokens]
    return found[0] if len(found) == 1 else None


def dp_task(cfg: Mapping | DPConfig, obs_dim: int, action_dim: int) -> DPTask:
    """Maps DP's task (``pusht_lowdim``; ``lift_lowdim``, ``can_lowdim``, ``square_lowdim``, with or without
    ``_abs``; its ``task.task_name`` / ``task.name`` / ``task_name`` / ``task.dataset_path`` and
    ``abs_action``) onto our registry, and checks the obs and action dims and DP's robomimic obs keys."""
    cfg = _reader(cfg)
    values: dict[str, str] = {}
    for field in _NAME_FIELDS + _PATH_FIELDS:
        try:
            v = cfg.get(field, None)
        except ValueError:  # e.g. a path built with a resolver we do not have: other fields name the task
            continue
        if isinstance(v, str) and v:
            values[field] = v if field in _NAME_FIELDS else Path(v).name  # a path: its file name
    paths = {f: v for f, v in values.items() if f in _PATH_FIELDS}
    bases = {f: b for f, v in values.items() if f in _NAME_FIELDS and (b := _base_task(v)) is not None}
    if len(set(bases.values())) > 1:
        raise ValueError(f"DP cfg names different tasks: {', '.join(f'{f}={values[f]!r}' for f in bases)}")
    if not bases:  # no name says it: the dataset path's folders and file name may
        for f in paths:
            full = str(cfg.get(f))
            if (b := _base_task(full)) is not None:
                bases = {f: b}
                break
    dp_name = values.get("task.name") or values.get("task_name") or next(iter(values.values()), "")
    if bases:
        named_by, base = next(iter(bases.items()))
    else:  # a task registered under DP's own name
        registered = []
        for f, v in values.items():
            try:
                task_spec(v)
                registered.append((f, v))
            except ValueError:
                pass
        if not registered:
            raise ValueError(
                f"DP task {dp_name or '(unnamed)'!r} (from {', '.join(values) or 'no task field'}) maps to none "
                "of our tasks; supported DP tasks: pusht_lowdim, lift_lowdim, can_lowdim, square_lowdim "
                "(robomimic ones with or without _abs)"
            )
        named_by, base = registered[0]

    abs_action, abs_from = None, ""
    for field in _ABS_FIELDS:
        if cfg.has(field):
            abs_action, abs_from = _as_bool(cfg.get(field), field), field
            break
    is_robomimic = base in robomimic_tasks.TASKS
    if abs_action is None:
        named_abs = any("abs" in re.split(r"[^a-z0-9]+", v.lower()) for v in values.values())
        if named_abs:
            abs_action, abs_from = True, "the task name / dataset path (`_abs`)"
        elif is_robomimic:
            abs_action = action_dim == robomimic_tasks.ABS_ACTION_DIM
            abs_from = f"action_dim {action_dim}"
        else:
            abs_action, abs_from = False, "default"
    if base == "pusht" and abs_action:
        raise ValueError(
            f"DP cfg has {abs_from}=True for Push-T, whose actions are absolute positions already"
        )
    name = f"{base}_abs" if is_robomimic and abs_action else base
    spec = task_spec(name)
    if (spec.obs_dim, spec.action_dim) != (obs_dim, action_dim):
        hint = ""
        if is_robomimic and action_dim != spec.action_dim:
            hint = (
                f" (abs_action={abs_action} from {abs_from}; our {base} takes 7-D delta and {base}_abs "
                "10-D absolute actions)"
            )
        raise ValueError(
            f"DP task {dp_name!r} has obs_dim {obs_dim} and action_dim {action_dim}, but our task {name!r} "
            f"has {spec.obs_dim} and {spec.action_dim}{hint}"
        )
    if is_robomimic:
        keys = cfg.first(_OBS_KEY_FIELDS, None)
        if keys is not None and tuple(keys) != DP_ROBOMIMIC_OBS_KEYS:
            raise ValueError(
                f"DP cfg's obs_keys {list(keys)} differ from our low-dim observation layout "
                f"{list(DP_ROBOMIMIC_OBS_KEYS)} (concatenated in this order)"
            )
    try:
        dataset_path = str(
            cfg.first(("task.dataset_path", "task.dataset.dataset_path", "task.dataset.zarr_path"), "")
        )
    except ValueError:
        dataset_path = ""
    return DPTask(name, bool(abs_action), dp_name, named_by, abs_from, dataset_path)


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
    cfg = _reader(cfg)
    _check_policy_target(cfg)

    def pol(key: str, default: Any = _MISSING) -> Any:  # the policy's field, else the top level's
        return cfg.first((f"policy.{key}", key), default)

    model = lambda k: cfg.get(f"policy.model.{k}", DP_UNET_DEFAULTS[k])
    sched = lambda k: cfg.get(f"policy.noise_scheduler.{k}", DP_SCHEDULER_DEFAULTS[k])
    horizon, n_obs, n_act = (_as_int(pol(k), k) for k in ("horizon", "n_obs_steps", "n_action_steps"))
    flags = {
        k: _as_bool(pol(k, DP_POLICY_DEFAULTS[k]), k)
        for k in DP_POLICY_DEFAULTS
        if k != "num_inference_steps"
    }
    _require(
        flags["obs_as_global_cond"],
        "DP cfg has obs_as_global_cond=False (DP's default when the cfg leaves it out); only global "
        "(FiLM) observation conditioning is supported (obs_as_global_cond must be true)",
    )
    _require(not flags["obs_as_local_cond"], "DP cfg has obs_as_local_cond=True; not supported")
    _require(not flags["pred_action_steps_only"], "DP cfg has pred_action_steps_only=True; not supported")
    _require(
        _as_int(cfg.get("n_latency_steps", 0) or 0, "n_latency_steps") == 0,
        "DP cfg has n_latency_steps != 0; not supported",
    )
    _require(
        _as_bool(model("cond_predict_scale"), "policy.model.cond_predict_scale"),
        "DP U-Net has cond_predict_scale=False (DP's default when the cfg leaves it out): FiLM with a bias "
        "only; only FiLM scale+bias conditioning (cond_predict_scale=True) is supported",
    )
    _require(model("local_cond_dim") in (None, 0), "DP U-Net has a local_cond_dim; not supported")
    pred = sched("prediction_type")
    _require(
        pred == "epsilon", f"DP noise_scheduler.prediction_type is {pred!r}; only 'epsilon' is supported"
    )
    var = sched("variance_type")
    _require(
        var == "fixed_small", f"DP noise_scheduler.variance_type is {var!r}; only 'fixed_small' is supported"
    )
    sched_cls = str(cfg.get("policy.noise_scheduler._target_", "DDPMScheduler")).rsplit(".", 1)[-1]
    _require(sched_cls in _SCHEDULERS, f"DP noise_scheduler {sched_cls!r}; supported: {sorted(_SCHEDULERS)}")
    beta_schedule = sched("beta_schedule")
    if beta_schedule == "linear":
        _require(
            np.isclose(float(sched("beta_start")), 1e-4) and np.isclose(float(sched("beta_end")), 0.02),
            "DP linear beta schedule with non-default beta_start/beta_end is not supported",
        )
    else:
        _require(
            beta_schedule == "squaredcos_cap_v2",
            f"DP beta_schedule {beta_schedule!r} is not supported; supported: squaredcos_cap_v2, linear",
        )
    num_train = _as_int(sched("num_train_timesteps"), "num_train_timesteps")
    num_inf = pol("num_inference_steps", None)
    num_inf = num_train if num_inf is None else _as_int(num_inf, "num_inference_steps")
    # DP executes action_pred[:, start : start + n_action_steps], start = To − 1 with oa_step_convention
    offset = n_obs - 1 if flags["oa_step_convention"] else n_obs
    _require(
        offset + n_act <= horizon,
        f"DP cfg executes actions {offset}..{offset + n_act - 1} of a {horizon}-step horizon",
    )
    obs_dim, action_dim = dp_dims(cfg)
    task = dp_task(cfg, obs_dim, action_dim)

    c = ml_collections.ConfigDict(base_config.to_dict())
    base_task = c.get("task", None)
    c.task = task.name
    if "data" not in c:
        c.data = ml_collections.ConfigDict()
    c.data.abs_action = task.abs_action
    if base_task != task.name and task.name.removesuffix("_abs") != str(base_task).removesuffix("_abs"):
        # the base config's demos are another task's: name DP's dataset instead
        c.data.format = "dp_zarr" if task.name == "pusht" else "robomimic_hdf5"
        c.data.path = task.dataset_path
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
            "clip_sample": _as_bool(sched("clip_sample"), "clip_sample"),
            # diffusers counts inference timesteps up from 0; "leading" reproduces DP when k < T
            "timestep_spacing": "leading",
        }
    )
    c.model = ml_collections.ConfigDict(
        {
            "kind": "unet",
            "down_dims": tuple(_as_int(d, "down_dims") for d in model("down_dims")),
            "kernel_size": _as_int(model("kernel_size"), "kernel_size"),
            "n_groups": _as_int(model("n_groups"), "n_groups"),
            "diffusion_step_embed_dim": _as_int(
                model("diffusion_step_embed_dim"), "diffusion_step_embed_dim"
            ),
            "dtype": "float32",
        }
    )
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


# ---- DP's training progress -------------------------------------------------------------------------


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
                _restricted_pickle_module().loads(bytes(raw)) if isinstance(raw, bytes | bytearray) else raw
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


# ---- import ---------------------------------------------------------------------------------------------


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
        step = "not recorded" if self.global_step is None else str(self.global_step)
        epoch = "not recorded" if self.epoch is None else str(self.epoch)
        actions = "absolute" if self.abs_action else "delta" if self.task != "pusht" else "absolute (Push-T)"
        return (
            f"DP checkpoint: task {self.dp_task_name!r} → {self.task!r} ({actions} actions), global_step "
            f"{step}, epoch {epoch}, weights from state_dicts.{self.weights}; wrote {self.out_dir}"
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
