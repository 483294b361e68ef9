"""The code's layout holds: no import circles in the atp package (lazy imports inside functions count),
its sub-packages layered without circles either, and no function longer than MAX_FUNCTION_LINES
outside the tests and benchmarks."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "atp"
SOURCES = [ROOT / "atp", ROOT / "service", ROOT / "client", ROOT / "sim_harness", ROOT / "ui", ROOT / "ros2"]
MAX_FUNCTION_LINES = 100
# The layers, lowest first: a sub-package may import its own layer's and lower ones, never a higher one.
LAYERS = [
    {"atp.errors", "atp.constants", "atp.metric"},
    {"atp.kernels"},
    {"atp.robot"},
    {"atp.learn"},
    {"atp.store"},
    {"atp.plan"},
    {"atp.cli", "atp.warm_kernels"},
]


def module_names() -> dict[str, Path]:
    out = {}
    for f in PACKAGE.rglob("*.py"):
        parts = f.relative_to(ROOT).with_suffix("").parts
        out[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = f
    return out


def import_graph() -> dict[str, set[str]]:
    """module -> the atp modules it imports anywhere in its source (module level or inside functions)."""
    mods = module_names()

    def resolve(name: str) -> str:
        while name and name not in mods:
            name = name.rpartition(".")[0]
        return name

    graph: dict[str, set[str]] = {m: set() for m in mods}
    for m, f in mods.items():
        for node in ast.walk(ast.parse(f.read_text())):
            if isinstance(node, ast.Import):
                graph[m].update(resolve(a.name) for a in node.names if a.name.split(".")[0] == "atp")
            elif isinstance(node, ast.ImportFrom) and node.module and node.module.split(".")[0] == "atp":
                assert node.level == 0, f"{f}: relative import"
                for a in node.names:
                    full = f"{node.module}.{a.name}"
                    graph[m].add(full if full in mods else resolve(node.module))
        graph[m] -= {m, "atp"}
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one node (Tarjan's algorithm)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def layer_of(module: str) -> int:
    for i, layer in enumerate(LAYERS):
        if any(module == p or module.startswith(p + ".") for p in layer):
            return i
    raise AssertionError(f"{module} is in no layer of tests/test_layout.py: add it where it belongs")


def test_no_import_circles_between_modules():
    assert cycles(import_graph()) == []


def test_the_cycle_finder_finds_a_circle():
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


def test_sub_packages_import_only_their_own_layer_and_lower_ones():
    wrong = [(m, d) for m, deps in import_graph().items() for d in deps if layer_of(d) > layer_of(m)]
    assert wrong == [], "imports of a higher layer (module, imported)"


def test_the_kernels_import_only_each_other():
    graph = import_graph()
    kernels = {m: deps for m, deps in graph.items() if m.startswith("atp.kernels")}
    assert kernels and all(d.startswith("atp.kernels") for deps in kernels.values() for d in deps), kernels


def test_no_function_over_the_limit():
    long = []
    for folder in SOURCES:
        for f in folder.rglob("*.py"):
            for node in ast.walk(ast.parse(f.read_text())):
                if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                    lines = node.end_lineno - node.lineno + 1
                    if lines > MAX_FUNCTION_LINES:
                        long.append((str(f.relative_to(ROOT)), node.name, lines))
    assert long == [], f"functions over {MAX_FUNCTION_LINES} lines"
