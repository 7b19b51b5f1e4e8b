"""The package's layers point one way, read from the code's own imports.

Every module of ``app/`` belongs to one layer; a module may import its own layer and
the layers below it, never one above, and no set of modules imports itself in a
loop (at any depth, lazy imports inside functions included).  ``TYPE_CHECKING``
imports are left out: they are annotations, not dependencies.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2] / "app"

LAYERS: list[tuple[str, ...]] = [
    # 0: leaves every layer may use
    ("app.errors", "app.resources", "app.colours"),
    # 1: the core: no threads, no I/O beyond reading the models, no viser
    ("app.model", "app.geometry", "app.tasks", "app.limits", "app.hqp", "app.control"),
    # 2: the file format, turned into core records and scenes
    ("app.scenario",),
    # 3: the control loop around the controller
    ("app.runtime",),
    # 4: its two users, side by side (neither imports the other)
    ("app.sim",),
    ("app.web",),
    # 5: tools that measure the product
    ("app.devtools",),
    # 6: the entry points
    ("app.cli", "app.__main__", "app"),
]
SIDE_BY_SIDE = {"app.sim": 4, "app.web": 4}
"""Layers that share a rank: the index in LAYERS differs, the rank does not."""


def _module(path: Path) -> str:
    parts = list(path.relative_to(ROOT.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _layer(module: str) -> tuple[int, str]:
    best: tuple[int, str] | None = None
    for rank, group in enumerate(LAYERS):
        for prefix in group:
            if (module == prefix or module.startswith(prefix + ".")) and (
                    best is None or len(prefix) > len(best[1])):
                best = (rank, prefix)
    assert best is not None, f"{module} belongs to no layer: add it to LAYERS"
    return best


def _rank(module: str) -> int:
    index, prefix = _layer(module)
    order = [4 if p in SIDE_BY_SIDE else i for i, g in enumerate(LAYERS) for p in g]
    flat = [p for g in LAYERS for p in g]
    return order[flat.index(prefix)] if prefix in flat else index


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text())
    skip: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            skip.update(id(n) for b in node.body for n in ast.walk(b))
    out: set[str] = set()
    for node in ast.walk(tree):
        if id(node) in skip:
            continue
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            if node.module == "app" or node.module.startswith("app."):
                for alias in node.names:
                    sub = f"{node.module}.{alias.name}"
                    out.add(sub if (ROOT.parent / sub.replace(".", "/")).with_suffix(".py")
                            .exists() else node.module)
        elif isinstance(node, ast.Import):
            out.update(a.name for a in node.names if a.name.startswith("app."))
    return out


def _graph() -> dict[str, set[str]]:
    modules = {_module(p): p for p in ROOT.rglob("*.py")}
    return {m: {d for d in _imports(p) if d in modules and d != m} for m, p in modules.items()}


def test_every_import_points_down_or_sideways_within_a_layer() -> None:
    wrong = []
    for module, deps in _graph().items():
        for dep in deps:
            if dep == "app":
                continue
            mine, theirs = _layer(module), _layer(dep)
            if _rank(dep) > _rank(module) or (
                    _rank(dep) == _rank(module) and SIDE_BY_SIDE.get(mine[1]) is not None
                    and mine[1] != theirs[1]):
                wrong.append(f"{module} ({mine[1]}) imports {dep} ({theirs[1]})")
    assert wrong == [], "\n".join(sorted(wrong))


def test_no_import_cycle() -> None:
    graph = _graph()
    # Package __init__ modules that only re-export their own modules are not cycles
    # of their package: leave out the edge from a submodule to its own package.
    for module in graph:
        graph[module] = {d for d in graph[module] if not module.startswith(d + ".")}
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    cycles: list[list[str]] = []
    counter = [0]

    def visit(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                cycles.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    assert cycles == [], cycles


def test_the_layer_test_sees_a_violation() -> None:
    """The check itself: the core importing the web would be caught."""
    assert _rank("app.web.server") > _rank("app.tasks.rcm")
    assert _rank("app.sim.runner") == _rank("app.web.scene")
    assert _layer("app.scenario.scene")[1] == "app.scenario"
