"""The subpackage import graph of s2l_jax follows the intended layering, without cycles (read from the AST)."""

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1] / "s2l_jax"
LEAVES = ("envs", "data", "models", "diffusion", "io", "geometry", "parallel")
# what each subpackage may import besides itself and the shared leaves `io` and `geometry` (pure math);
# the integration layer may import all
ALLOWED = {
    **{leaf: set() for leaf in LEAVES},
    "policies": {"models", "diffusion", "data", "parallel"},  # host decisions split over devices
    "experts": {"envs", "data"},
    "distill": {"policies", "envs", "data", "parallel"},
    "train": {"policies", "data", "parallel"},
    "eval": {"policies", "envs", "data"},
}


def subpackage_imports() -> dict[str, set[str]]:
    """For each subpackage, the other subpackages its modules import (top-level or inside functions)."""
    graph: dict[str, set[str]] = {}
    for path in ROOT.rglob("*.py"):
        parts = path.relative_to(ROOT).parts
        if len(parts) < 2:
            continue
        pkg = parts[0]
        edges = graph.setdefault(pkg, set())
        for node in ast.walk(ast.parse(path.read_text())):
            names = []
            if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                names = [node.module]
            elif isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            for name in names:
                if name.startswith("experiments"):
                    edges.add("experiments")
                elif name.startswith("s2l_jax."):
                    target = name.split(".")[1]
                    if target != pkg:
                        edges.add(target)
    return graph


def forbidden_edges(graph: dict[str, set[str]]) -> list[str]:
    bad = []
    for pkg, targets in sorted(graph.items()):
        if pkg == "pipeline":
            bad += [f"pipeline -> {t}" for t in targets if t == "experiments"]
            continue
        allowed = ALLOWED.get(pkg)
        if allowed is None:
            bad.append(f"{pkg}: a subpackage without a place in the layering")
            continue
        bad += [f"{pkg} -> {t}" for t in sorted(targets - allowed - {"io", "geometry"})]
    return bad


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    found, state = [], {}

    def visit(node: str, path: list[str]) -> None:
        state[node] = "open"
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == "open":
                found.append([*path[path.index(nxt) :], nxt] if nxt in path else [node, nxt])
            elif nxt not in state:
                visit(nxt, [*path, nxt])
        state[node] = "done"

    for node in sorted(graph):
        if node not in state:
            visit(node, [node])
    return found


def test_no_forbidden_edge_and_no_cycle():
    graph = subpackage_imports()
    assert set(graph) >= {"envs", "policies", "pipeline", "train", "eval", "distill"}
    assert forbidden_edges(graph) == []
    assert cycles(graph) == []


def test_the_checker_catches_a_bad_edge_and_a_cycle():
    graph = {"envs": {"policies"}, "policies": {"envs"}, "eval": {"experiments"}, "pipeline": {"eval"}}
    assert forbidden_edges(graph) == ["envs -> policies", "eval -> experiments", "policies -> envs"]
    assert cycles(graph) == [["envs", "policies", "envs"]]
