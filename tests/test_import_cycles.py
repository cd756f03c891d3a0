"""No import cycle among our modules (agent/, world/, protocol/, deploy/), lazy imports included.

Every module is parsed (AST, nothing imported); `import a.b` and `from a.b import c` count as an
edge to a.b, or to a.b.c when c is a submodule; not to the importer's own packages, which Python has
always started to initialise before it. Two graphs are checked: module-level imports (a cycle there
can fail at import time), and all imports, those inside functions too (an import kept lazy to delay
a heavy library still makes the two modules depend on each other: such a cycle is a design knot,
not a start-up trick).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("agent", "world", "protocol", "deploy")


def module_files() -> dict[str, Path]:
    modules = {}
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            modules[".".join(parts)] = path
    return modules


def _resolve(module: str, current: str, level: int, is_package: bool) -> str:
    if not level:
        return module
    base = current.split(".") if is_package else current.split(".")[:-1]
    base = base[: len(base) - (level - 1)]
    return ".".join(base + ([module] if module else []))


def module_imports(name: str, path: Path, known: set[str], lazy: bool = False) -> set[str]:
    """Our modules that `name` imports at module level (top-level statements, incl. if/try
    blocks); with `lazy`, also inside functions and class bodies."""
    tree = ast.parse(path.read_text(), filename=str(path))
    edges: set[str] = set()
    pending = list(tree.body)
    while pending:
        node = pending.pop()
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)) and not lazy:
            continue
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = _resolve(node.module or "", name, node.level, path.name == "__init__.py")
            submodules = [
                f"{base}.{alias.name}" for alias in node.names if f"{base}.{alias.name}" in known
            ]
            targets = submodules + ([base] if len(submodules) < len(node.names) else [])
        else:
            pending.extend(
                child for child in ast.iter_child_nodes(node) if isinstance(child, ast.stmt)
            )
            continue
        for target in targets:
            while target and target not in known:  # `import a.b.c` of a non-module -> its module
                target = target.rpartition(".")[0]
            if target and not (name == target or name.startswith(target + ".")):  # own packages
                edges.add(target)
    return edges


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle (a list of modules, first == last) or None; iterative depth-first search."""
    state: dict[str, int] = {}  # 1 = on the stack, 2 = done
    for root in sorted(graph):
        if state.get(root):
            continue
        stack = [(root, iter(sorted(graph[root])))]
        path = [root]
        state[root] = 1
        while stack:
            node, children = stack[-1]
            child = next(children, None)
            if child is None:
                state[node] = 2
                stack.pop()
                path.pop()
            elif state.get(child) == 1:
                return [*path[path.index(child) :], child]
            elif not state.get(child):
                state[child] = 1
                stack.append((child, iter(sorted(graph.get(child, ())))))
                path.append(child)
    return None


def import_graph(lazy: bool = False) -> dict[str, set[str]]:
    files = module_files()
    known = set(files)
    return {name: module_imports(name, path, known, lazy) for name, path in files.items()}


def test_finder_reports_a_hand_built_cycle():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": set(), "c": {"a", "b"}}) is None


def test_submodule_imports_count_as_edges(tmp_path):
    known = {"world", "world.city_map", "world.config", "world.env"}
    path = tmp_path / "probe.py"
    path.write_text(
        "from world import city_map\nimport world.config\nfrom world.env import SwarmWorld\n"
        "def later():\n    import world.robots\n"
    )
    assert module_imports("probe", path, known) == {"world.city_map", "world.config", "world.env"}
    assert module_imports("world.env", path, known) == {"world.city_map", "world.config"}
    everything = {"world.city_map", "world.config", "world.env", "world.robots"}
    assert module_imports("probe", path, known | {"world.robots"}, lazy=True) == everything


def test_lazy_imports_in_methods_and_nested_blocks_count(tmp_path):
    path = tmp_path / "probe.py"
    path.write_text(
        "class K:\n    def m(self):\n        if True:\n            from a import b\n"
        "def f():\n    try:\n        import a.c\n    except ImportError:\n        pass\n"
    )
    known = {"a", "a.b", "a.c"}
    assert module_imports("probe", path, known) == set()
    assert module_imports("probe", path, known, lazy=True) == {"a.b", "a.c"}


@pytest.mark.parametrize("lazy", [False, True], ids=["module_level", "lazy_included"])
def test_no_import_cycle_among_our_modules(lazy):
    graph = import_graph(lazy)
    assert len(graph) > 50  # every package was read
    cycle = find_cycle(graph)
    assert cycle is None, "import cycle: " + " -> ".join(cycle)
