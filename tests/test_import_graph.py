"""The package graph is one-way and acyclic: ``fmu_models`` <- ``anchortools`` <- ``export``.

Every module of the three packages is parsed with :mod:`ast`; every ``import`` statement counts,
at module level or inside a function (relative imports resolved). Asserted:

* ``fmu_models`` imports nothing from ``anchortools`` or ``export``;
* ``anchortools`` imports nothing from ``export``;
* no import cycle between the packages, nor between the modules of one package (strongly
  connected components of the module graph of more than one module).

Importing ``a.b.c`` is an edge to the module ``a.b.c`` only (not to the package ``__init__``
files on the way), so a package that re-exports its submodules is not a cycle by itself.
"""

from __future__ import annotations

import ast
import functools
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("fmu_models", "anchortools", "export")


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _modules() -> dict[str, Path]:
    out = {}
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            out[_module_name(path)] = path
    return out


def _targets(name: str, path: Path, modules: dict[str, Path]) -> set[str]:
    """Modules of the three packages that module ``name`` imports anywhere in its source."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found: set[str] = set()

    def resolve(dotted: str) -> str | None:
        # the longest prefix that is one of our modules ("a.b.func" -> "a.b")
        parts = dotted.split(".")
        for k in range(len(parts), 0, -1):
            cand = ".".join(parts[:k])
            if cand in modules:
                return cand
        return None

    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - (node.level - 1)]
                stem = ".".join(base + ([node.module] if node.module else []))
            else:
                stem = node.module
            names = [f"{stem}.{a.name}" for a in node.names] + [stem]
            # "from pkg import name": the submodule pkg.name if it is one, else pkg itself
            names = [n for n in names[:-1] if n in modules] or [stem]
        else:
            continue
        for n in names:
            target = resolve(n)
            if target is not None and target != name:
                found.add(target)
    return found


@functools.lru_cache(maxsize=1)
def _graph() -> dict[str, set[str]]:
    """Parsed once per test process (the tests only read it)."""
    modules = _modules()
    return {name: _targets(name, path, modules) for name, path in modules.items()}


def _strongly_connected(graph: dict[str, set[str]]) -> list[tuple[str, ...]]:
    """Components of more than one node (Tarjan, iterative), each sorted."""
    index, low, on_stack, stack, out = {}, {}, set(), [], []
    counter = 0
    for root in sorted(graph):
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = counter
        counter += 1
        stack.append(root)
        on_stack.add(root)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = counter
                    counter += 1
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(graph.get(child, ())))))
                elif child in on_stack:
                    low[node] = min(low[node], index[child])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[node])
            if low[node] == index[node]:
                comp = []
                while True:
                    w = stack.pop()
                    on_stack.discard(w)
                    comp.append(w)
                    if w == node:
                        break
                if len(comp) > 1:
                    out.append(tuple(sorted(comp)))
    return out


def _top(module: str) -> str:
    return module.split(".")[0]


def test_the_graph_sees_every_kind_of_import():
    graph = _graph()
    assert "fmu_models.layout" in graph["anchortools.core.samples"]  # absolute, module level
    assert "fmu_models.base" in graph["fmu_models.rod.arm"]  # relative, two levels
    assert "fmu_models.catalog" in graph["anchortools.cli.fmu"]  # inside a function


def test_fmu_models_imports_neither_anchortools_nor_export():
    bad = sorted((m, t) for m, ts in _graph().items() if _top(m) == "fmu_models" for t in ts
                 if _top(t) in ("anchortools", "export"))
    assert bad == []


def test_anchortools_does_not_import_export():
    bad = sorted((m, t) for m, ts in _graph().items() if _top(m) == "anchortools" for t in ts if _top(t) == "export")
    assert bad == []


def test_no_cycle_between_packages():
    graph = _graph()
    packages = {p: {_top(t) for m, ts in graph.items() if _top(m) == p for t in ts} - {p} for p in PACKAGES}
    assert _strongly_connected(packages) == []


def test_no_cycle_between_modules():
    assert _strongly_connected(_graph()) == []


#: The layers of ``anchortools``, lowest first: a module imports only from its own layer and
#: the layers below it (``versions`` is below everything; ``cli`` and ``__main__`` on top).
LAYERS = ("versions", "core", "models", "analysis", "data", "io", "fmu", "studies", "cli")


def _layer(module: str) -> int:
    parts = module.split(".")
    name = parts[1] if len(parts) > 1 else "cli"  # the package __init__ re-exports lazily: top
    return LAYERS.index("cli" if name == "__main__" else name)


def test_every_anchortools_module_is_in_a_layer():
    stray = sorted(m for m in _graph() if m.count(".") == 1 and _top(m) == "anchortools"
                   and m.split(".")[1] not in (*LAYERS, "__main__"))
    assert stray == []


def test_anchortools_layers_import_downward_only():
    upward = sorted((m, t) for m, ts in _graph().items() if _top(m) == "anchortools" for t in ts
                    if _top(t) == "anchortools" and t != "anchortools" and _layer(t) > _layer(m))
    assert upward == []


def test_the_packages_ship_no_test_helpers():
    """Test helpers live in ``tests/`` (``fmu_testing``, ``strict_fmu``, ``conftest``): no module of
    the installed packages is one, nor imports one, nor imports pytest."""
    helpers = {"fmu_testing", "strict_fmu", "conftest", "_toy_plant", "pytest"}
    modules = _modules()
    assert sorted(m for m in modules if m.split(".")[-1] in {"testing", "conftest", *helpers}) == []
    bad = []
    for name, path in modules.items():
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                bad += [(name, a.name) for a in node.names if a.name.split(".")[0] in helpers]
            elif isinstance(node, ast.ImportFrom) and not node.level and node.module.split(".")[0] in helpers:
                bad.append((name, node.module))
    assert bad == []
