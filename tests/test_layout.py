"""The package's layout rules, checked on the source: rooms, private names, import circles, sizes.

A *room* is a subpackage of extrinsplat (io, raster, masks, grouping, semantics, index, build,
testing, evaluation, viewer) or a top-level module (edit, viz, hub); the private top-level modules
(`_checks`, `_numba_setup`) are shared by every room.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src"
PACKAGE = SRC / "extrinsplat"
MAX_LINES = 800


def _modules() -> dict[str, Path]:
    out = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = list(path.relative_to(SRC).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


MODULES = _modules()


def _room(module: str) -> str:
    """The room of a module; "" for the package root and its shared private modules."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 and not parts[1].startswith("_") else ""


def _is_package(module: str) -> bool:
    return MODULES[module].name == "__init__.py"


def _imports(module: str):
    """(imported module, imported names, line) of every import of extrinsplat in `module`,
    function-level imports included (a circle through a lazy import is still a circle)."""
    tree = ast.parse(MODULES[module].read_text(), str(MODULES[module]))
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.split(".")[0] == "extrinsplat":
                    yield alias.name, (), node.lineno
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = module.split(".") if _is_package(module) else module.split(".")[:-1]
                base = base[: len(base) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if target.split(".")[0] == "extrinsplat":
                yield target, tuple(a.name for a in node.names), node.lineno


def _edges(module: str) -> set[str]:
    """The modules `module` depends on; `from pkg import submodule` depends on the submodule."""
    out = set()
    for target, names, _ in _imports(module):
        subs = [f"{target}.{n}" for n in names if f"{target}.{n}" in MODULES]
        out.update(subs)
        if len(subs) < len(names) or not names:
            out.add(target)
    out.discard(module)
    return {m for m in out if m in MODULES}


def test_every_module_is_found():
    assert {
        "extrinsplat.io",
        "extrinsplat.raster",
        "extrinsplat.grouping",
        "extrinsplat.index",
        "extrinsplat.build",
        "extrinsplat.testing.naive",
    } <= set(MODULES)


@pytest.mark.parametrize("module", sorted(MODULES))
def test_no_module_is_over_the_size_limit(module):
    n = len(MODULES[module].read_text().splitlines())
    assert n <= MAX_LINES, f"{MODULES[module]} has {n} lines (at most {MAX_LINES}): split it by concern"


def test_no_room_imports_another_rooms_private_names():
    bad = []
    for module in MODULES:
        for target, names, line in _imports(module):
            if _room(target) in ("", _room(module)):
                continue  # the package root's shared helpers, or the same room
            private_module = any(p.startswith("_") for p in target.split(".")[2:])
            private_names = [n for n in names if n.startswith("_")]
            if private_module or private_names:
                bad.append(f"{MODULES[module].relative_to(SRC)}:{line} imports {target} {private_names or ''}")
    assert not bad, "private names used across rooms:\n" + "\n".join(bad)


def _cycle(graph: dict[str, set[str]]) -> list[str] | None:
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(node):
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                return stack[stack.index(nxt) :] + [nxt]
            if nxt not in state and (found := visit(nxt)):
                return found
        stack.pop()
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state and (found := visit(node)):
            return found
    return None


def test_there_is_no_import_circle_between_modules():
    graph = {m: _edges(m) for m in MODULES}
    # a package's __init__ re-exports its own modules: that edge is not a circle in the design
    for m in MODULES:
        if _is_package(m):
            graph[m] = {t for t in graph[m] if not t.startswith(m + ".")}
    cycle = _cycle(graph)
    assert cycle is None, "import circle: " + " -> ".join(cycle)


def test_the_rooms_depend_on_each_other_in_one_direction():
    graph: dict[str, set[str]] = {}
    for m in MODULES:
        if _room(m) == "":
            continue
        graph.setdefault(_room(m), set()).update(_room(t) for t in _edges(m) if _room(t) not in ("", _room(m)))
    cycle = _cycle(graph)
    assert cycle is None, "rooms import each other in a circle: " + " -> ".join(cycle)
