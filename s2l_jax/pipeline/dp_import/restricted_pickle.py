"""An unpickler that resolves only an allowlist of globals and turns every other one into an inert stub.

DP saves ``torch.save({'cfg', 'state_dicts': {'model', 'ema_model', 'optimizer'}, 'pickles'},
pickle_module=dill)``. Only an allowlist of globals (torch's tensor rebuild functions, OrderedDict,
omegaconf containers, plain builtin types, ``_codecs.encode`` for the bytes of ``pickles``) resolves to the
real object; any other global becomes an inert `Stub` class and is reported with a `BlockedGlobalWarning`,
so no code from the file runs and DP's own code need not be installed.
"""

from __future__ import annotations

import _codecs
import _compat_pickle
import io
import pickle
import types
import warnings
from typing import Any


class BlockedGlobalWarning(UserWarning):
    """A DP checkpoint names a global outside the allowlist; it was replaced by an inert stub."""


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


class Stub:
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
    return type(f"Blocked_{name}", (Stub,), {"_module": module, "_name": name})


def _warn_blocked(qualname: str) -> None:
    warnings.warn(
        f"DP checkpoint: blocked the global `{qualname}` (not on the allowlist); it was replaced by an "
        "inert stub and nothing from it ran",
        BlockedGlobalWarning,
        stacklevel=3,
    )


class RestrictedUnpickler(pickle.Unpickler):
    """Resolves only allowlisted globals; every other one becomes an inert `Stub` subclass, and is named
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


def restricted_pickle_module() -> types.ModuleType:
    """A ``pickle_module`` for ``torch.load`` (``Unpickler``, ``load``, ``loads``) built on
    `RestrictedUnpickler`."""
    mod = types.ModuleType("s2l_restricted_pickle")
    mod.Unpickler = RestrictedUnpickler
    mod.load = lambda f, **kw: RestrictedUnpickler(f, **kw).load()
    mod.loads = lambda b, **kw: RestrictedUnpickler(io.BytesIO(b), **kw).load()
    return mod
