"""The package's import graph: packages import downward only, and no import cycle exists.

Every module of ``torchrl_tg`` is parsed (not imported) and every ``import`` / ``from ... import``
statement is collected, including the ones inside functions and methods (a function-level import
hides a cycle from the interpreter until the function runs, but it is still a cycle).

- packages are ordered (:data:`PACKAGE_ORDER`, the order CONTRIBUTING.md draws): a module may import
  its own package and the packages of lower levels only, so no package-level cycle can form;
- no cycle may exist between ``torchrl_tg`` modules either (``from pkg import name`` counts as
  importing ``pkg.name`` when that is a module, else ``pkg`` itself, i.e. its ``__init__``).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE_DIR = Path(__file__).resolve().parents[1] / "torchrl_tg"
#: the packages (top-level modules and subpackages of ``torchrl_tg``), lowest level first; a package
#: may import those of its own or a lower level. ``<root>`` is ``torchrl_tg/__init__.py``.
PACKAGE_ORDER = (
    ("_kwargs", "errors", "stats", "run_folder"),  # foundations: standard library (and torch) only
    ("tabular",),  # exact oracles: self-contained
    ("modules",),  # the sigma-point kernel maths and networks: torch only
    ("envs",),  # the noise draws, kl_ball's among them, use the sigma-point kernel
    ("objectives",),
    ("collectors",),
    ("training",),
    ("evaluation",),
    ("adapters",),  # TG inside TorchRL's own trainers and config registry
    ("<root>",),
)
LEVEL = {pkg: level for level, group in enumerate(PACKAGE_ORDER) for pkg in group}


def _module_names(package_dir: Path) -> dict[str, Path]:
    root = package_dir.name
    out = {}
    for path in sorted(package_dir.rglob("*.py")):
        parts = list(path.relative_to(package_dir).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join([root, *parts])] = path
    return out


def _is_package(name: str, modules: dict[str, Path]) -> bool:
    return modules[name].name == "__init__.py"


def _resolve(target: str, modules: dict[str, Path]) -> str | None:
    """The longest prefix of ``target`` that is one of the package's modules."""
    parts = target.split(".")
    while parts:
        name = ".".join(parts)
        if name in modules:
            return name
        parts.pop()
    return None


def import_graph(package_dir: Path) -> dict[str, dict[str, list[int]]]:
    """``{module: {imported module: [line numbers]}}`` over the package's own modules."""
    modules = _module_names(package_dir)
    root = package_dir.name
    graph: dict[str, dict[str, list[int]]] = {}
    for name, path in modules.items():
        edges: dict[str, list[int]] = {}
        tree = ast.parse(path.read_text(), filename=str(path))
        package = name if _is_package(name, modules) else name.rpartition(".")[0]
        for node in ast.walk(tree):
            targets: list[str] = []
            if isinstance(node, ast.Import):
                targets = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base_parts = package.split(".")
                    base_parts = base_parts[: len(base_parts) - (node.level - 1)]
                    base = ".".join(base_parts + ([node.module] if node.module else []))
                else:
                    base = node.module or ""
                targets = [f"{base}.{alias.name}" for alias in node.names]
            for target in targets:
                if target != root and not target.startswith(root + "."):
                    continue
                resolved = _resolve(target, modules)
                if resolved is not None and resolved != name:
                    edges.setdefault(resolved, []).append(node.lineno)
        graph[name] = edges
    return graph


def package_of(module: str) -> str:
    """``torchrl_tg.envs.noise`` -> ``envs``; ``torchrl_tg`` -> ``<root>``."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "<root>"


def package_graph(graph: dict[str, dict[str, list[int]]]) -> dict[str, dict[str, list[int]]]:
    """The module graph collapsed to packages (edges between different packages only)."""
    out: dict[str, dict[str, list[int]]] = {}
    for name, edges in graph.items():
        a = package_of(name)
        out.setdefault(a, {})
        for target, lines in edges.items():
            b = package_of(target)
            if b != a:
                out[a].setdefault(b, []).extend(lines)
    return out


def layer_violations(graph: dict[str, dict[str, list[int]]]) -> list[str]:
    """``"module:line imports target"`` for each import of a higher-level (or unlisted) package."""
    out = []
    for name, edges in sorted(graph.items()):
        a = package_of(name)
        for target, lines in sorted(edges.items()):
            b = package_of(target)
            if a == b:
                continue
            if a not in LEVEL or b not in LEVEL or LEVEL[b] > LEVEL[a]:
                out += [f"{name}:{line} imports {target} ({a} -> {b})" for line in lines]
    return out


def find_cycles(graph: dict[str, dict[str, list[int]]]) -> list[list[str]]:
    """One cycle (``[a, b, ..., a]``) per strongly connected component with more than one module."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    components: list[list[str]] = []
    counter = [0]

    def strongconnect(v: str) -> None:  # Tarjan; the package is small, recursion is fine
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on_stack.add(v)
        for w in graph.get(v, {}):
            if w not in index:
                strongconnect(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                components.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            strongconnect(v)

    cycles = []
    for comp in components:
        members = set(comp)
        start = comp[0]
        # breadth-first search back to start inside the component gives a shortest cycle
        prev: dict[str, str] = {}
        frontier = [start]
        found = None
        while frontier and found is None:
            nxt = []
            for v in frontier:
                for w in sorted(graph[v]):
                    if w not in members:
                        continue
                    if w == start:
                        found = v
                        break
                    if w not in prev:
                        prev[w] = v
                        nxt.append(w)
                if found is not None:
                    break
            frontier = nxt
        path = [start]
        v = found
        while v != start:
            path.append(v)
            v = prev[v]
        path.append(start)
        cycles.append([path[0], *reversed(path[1:-1]), start])
    return cycles


def _describe(cycle: list[str], graph: dict[str, dict[str, list[int]]]) -> str:
    return " -> ".join(
        f"{a} (line {graph[a][b][0]})" for a, b in zip(cycle, cycle[1:])
    ) + f" -> {cycle[-1]}"


# ------------------------------------------------------------------------------------------ tests
@pytest.fixture(scope="module")
def graph():
    return import_graph(PACKAGE_DIR)


def test_graph_sees_function_level_and_relative_imports(tmp_path):
    pkg = tmp_path / "torchrl_tg"
    (pkg / "envs").mkdir(parents=True)
    (pkg / "training").mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "envs" / "__init__.py").write_text("from .a import x\n")
    (pkg / "envs" / "a.py").write_text("def f():\n    from torchrl_tg.training import ckpt\n")
    (pkg / "training" / "__init__.py").write_text("")
    (pkg / "training" / "ckpt.py").write_text("import torchrl_tg.envs.a\n")
    g = import_graph(pkg)
    assert g["torchrl_tg.envs"] == {"torchrl_tg.envs.a": [1]}
    assert g["torchrl_tg.envs.a"] == {"torchrl_tg.training.ckpt": [2]}
    assert layer_violations(g) == ["torchrl_tg.envs.a:2 imports torchrl_tg.training.ckpt (envs -> training)"]
    assert package_graph(g)["envs"] == {"training": [2]} and package_graph(g)["training"] == {"envs": [1]}
    assert find_cycles(package_graph(g)) == [["envs", "training", "envs"]]
    (cycle,) = find_cycles(g)
    assert cycle == ["torchrl_tg.envs.a", "torchrl_tg.training.ckpt", "torchrl_tg.envs.a"]
    assert "line 2" in _describe(cycle, g)


def test_graph_covers_the_package(graph):
    assert "torchrl_tg.envs.noisy_velocity" in graph
    assert "torchrl_tg.envs.noise" in graph["torchrl_tg.envs.noisy_velocity"]
    assert "torchrl_tg.envs.noise" in graph["torchrl_tg.collectors.vector"]
    assert "torchrl_tg.collectors.state" in graph["torchrl_tg.training.checkpoint"]


def test_every_package_has_a_level(graph):
    unlisted = sorted({package_of(m) for m in graph} - set(LEVEL))
    assert not unlisted, f"packages missing from PACKAGE_ORDER (give each a level): {unlisted}"


def test_packages_import_downward_only(graph):
    bad = layer_violations(graph)
    order = " < ".join("/".join(group) for group in PACKAGE_ORDER)
    assert not bad, f"imports against the package order {order}:\n" + "\n".join(bad)


def test_no_package_cycles(graph):
    pkgs = package_graph(graph)
    cycles = find_cycles(pkgs)
    assert not cycles, "import cycles between torchrl_tg packages:\n" + "\n".join(
        _describe(c, pkgs) for c in cycles
    )


def test_no_import_cycles(graph):
    cycles = find_cycles(graph)
    assert not cycles, "import cycles between torchrl_tg modules:\n" + "\n".join(
        _describe(c, graph) for c in cycles
    )
