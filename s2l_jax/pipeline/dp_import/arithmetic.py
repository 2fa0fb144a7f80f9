"""A small evaluator over Python's AST for the arithmetic of DP's ``${eval:...}`` cfg expressions."""

from __future__ import annotations

import ast
import operator
from typing import Any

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
