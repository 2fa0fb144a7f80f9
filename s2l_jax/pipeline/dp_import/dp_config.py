"""`DPConfig`: DP's hydra cfg read field by field, its interpolations resolved lazily, and typed reads.

DP's cfg is hydra's, with its interpolations unresolved (``${horizon}``, ``${eval:'${n_obs_steps}-1'}``,
``${now:%Y.%m.%d}``). `DPConfig` resolves only the fields that are read: references and ``${eval:...}``
arithmetic, the latter through `safe_arithmetic`, which accepts numbers, ``+ - * / // %``, unary signs,
parentheses and DP's ``a if cond else b`` / ``and`` / ``or`` / ``not`` with True, False and None; any
other resolver (``now``) fails only when a field the importer needs uses it.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from s2l_jax.pipeline.dp_import.arithmetic import UnresolvableError, safe_arithmetic

MISSING = object()  # no default given
_ABSENT = object()  # a default that marks a missing field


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

    def get(self, dotted: str, default: Any = MISSING) -> Any:
        path = _split_key(dotted)
        try:
            node = self._node(path, (path,))
        except KeyError:
            if default is MISSING:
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

    def first(self, keys: Sequence[str], default: Any = MISSING) -> Any:
        """The value of the first of `keys` the cfg has (`default`, or an error naming them all, if none)."""
        for k in keys:
            v = self.get(k, _ABSENT)
            if v is not _ABSENT:
                return v
        if default is MISSING:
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


def as_reader(cfg: Mapping | DPConfig) -> DPConfig:
    """`cfg` as a `DPConfig` (a mapping is wrapped, a `DPConfig` returned as is)."""
    return cfg if isinstance(cfg, DPConfig) else DPConfig(cfg)


def as_int(value: Any, what: str) -> int:
    """A DP cfg value `what` as an int (an integral number or a string of digits), else a ValueError."""
    if isinstance(value, str) and re.fullmatch(r"\s*-?\d+\s*", value):
        return int(value)
    if (
        isinstance(value, bool)
        or not isinstance(value, int | float | np.integer | np.floating)
        or float(value) != int(value)
    ):
        raise ValueError(f"DP cfg `{what}` is {value!r}, not an integer")
    return int(value)


def as_bool(value: Any, what: str) -> bool:
    """A DP cfg value `what` as a bool (a bool, 0 / 1, or "true" / "false"), else a ValueError."""
    if isinstance(value, bool | np.bool_):
        return bool(value)
    if isinstance(value, int | np.integer) and int(value) in (0, 1):
        return bool(value)
    if isinstance(value, str) and value.strip().lower() in ("true", "false"):
        return value.strip().lower() == "true"
    raise ValueError(f"DP cfg `{what}` is {value!r}, not a boolean")
