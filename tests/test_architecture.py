"""The import rules of docs/architecture.md, read from every module's source with ast.

Every import counts, at module level and inside functions alike. A package is
``fieldcal.<name>`` (a subpackage or a top-level module); ``fieldcal`` alone is the root
``fieldcal/__init__.py``, which holds only the version.
"""

from __future__ import annotations

import ast
import sys
from collections import defaultdict
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parent.parent / "fieldcal"
STDLIB = frozenset(sys.stdlib_module_names) | {"__future__"}

# Exceptions to the rules below, each with its reason: (importer module, imported module) -> why.
# Keep it short; moving the code is the fix.
ALLOWED: dict[tuple[str, str], str] = {}


def module_name(path: Path, root: Path) -> str:
    parts = list(path.relative_to(root.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def imports_of(source: str, module: str, is_package: bool, known: set[str]) -> list[tuple[str, int]]:
    """Every module ``source`` imports, as absolute names with their line: (name, line).

    ``from a import b`` names ``a.b`` when that is a module of fieldcal, else ``a``.
    """
    out = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            out += [(a.name, node.lineno) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = module.split(".") if is_package else module.split(".")[:-1]
                base = base[:len(base) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            for a in node.names:
                sub = f"{target}.{a.name}"
                out.append((sub if sub in known else target, node.lineno))
    return out


def package_of(name: str) -> str:
    return ".".join(name.split(".")[:2])


def read_graph(root: Path) -> dict[str, list[tuple[str, int]]]:
    """{module: [(imported module, line), ...]} for every module under ``root``."""
    paths = sorted(root.rglob("*.py"))
    known = {module_name(p, root) for p in paths}
    return {module_name(p, root): imports_of(p.read_text(encoding="utf-8"), module_name(p, root),
                                             p.name == "__init__.py", known) for p in paths}


def violations(graph: dict[str, list[tuple[str, int]]]) -> list[str]:
    """Every broken rule as ``importer:line: imports X (rule)``."""
    bad = []

    def refuse(mod, line, target, rule):
        if (mod, target) not in ALLOWED:
            bad.append(f"{mod}:{line}: imports {target} ({rule})")

    for mod, imports in graph.items():
        pkg = package_of(mod)
        for target, line in imports:
            top = target.split(".")[0]
            internal = top == "fieldcal"
            if mod == "fieldcal" and internal:
                refuse(mod, line, target, "fieldcal/__init__.py imports nothing from fieldcal")
            if pkg == "fieldcal.errors" and internal:
                refuse(mod, line, target, "errors imports nothing from fieldcal")
            if pkg == "fieldcal.measured":
                if internal:
                    refuse(mod, line, target, "measured imports nothing from fieldcal")
                elif top not in STDLIB:
                    refuse(mod, line, target, "measured imports only the standard library")
            if pkg == "fieldcal.core":
                if internal and package_of(target) not in ("fieldcal.core", "fieldcal.errors"):
                    refuse(mod, line, target, "core imports only fieldcal.errors")
                if not internal and top not in STDLIB | {"numpy", "scipy"}:
                    refuse(mod, line, target, "core imports only numpy, scipy and the standard library")
            if pkg == "fieldcal.store":
                allowed = ("fieldcal", "fieldcal.store", "fieldcal.errors", "fieldcal.measured")
                if internal and target != "fieldcal" and package_of(target) not in allowed:
                    refuse(mod, line, target, "store imports only fieldcal.errors, fieldcal.measured "
                                              "and the version")
                if not internal and top not in STDLIB:
                    refuse(mod, line, target, "store imports only the standard library")
            if package_of(target) == "fieldcal.cli" and pkg not in ("fieldcal.cli", "fieldcal.__main__"):
                refuse(mod, line, target, "nothing imports the CLI")
    return bad


def package_cycles(graph: dict[str, list[tuple[str, int]]]) -> list[list[str]]:
    """Cycles of the package graph (Tarjan's strongly connected components of size > 1),
    each with one module-level edge per step as evidence."""
    edges: dict[str, dict[str, str]] = defaultdict(dict)
    for mod, imports in graph.items():
        for target, line in imports:
            a, b = package_of(mod), package_of(target)
            if b.startswith("fieldcal") and a != b and b != "fieldcal":
                edges[a].setdefault(b, f"{mod}:{line} -> {target}")
    return [[edges[a][b] for a in comp for b in comp if b in edges[a]] for comp in _components(edges)]


def in_function_imports(source: str) -> list[tuple[int, str]]:
    """Imports of fieldcal's own modules inside a function or method: [(line, statement)]."""
    out = []
    for fn in ast.walk(ast.parse(source)):
        if not isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)):
            continue
        for node in ast.walk(fn):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                names = ["fieldcal"] if node.level else [node.module or ""]
            else:
                continue
            if any(n == "fieldcal" or n.startswith("fieldcal.") for n in names):
                out.append((node.lineno, ast.unparse(node)))
    return sorted(set(out))


def function_level_imports(root: Path) -> list[str]:
    """``module:line: statement`` for every internal import inside a function outside the CLI
    (whose command functions import the library late for start-up time)."""
    bad = []
    for p in sorted(root.rglob("*.py")):
        mod = module_name(p, root)
        if package_of(mod) in ("fieldcal.cli", "fieldcal.__main__"):
            continue
        bad += [f"{mod}:{line}: {stmt}" for line, stmt in in_function_imports(p.read_text(encoding="utf-8"))]
    return bad


def module_cycles(graph: dict[str, list[tuple[str, int]]]) -> list[list[str]]:
    """Cycles between modules (strongly connected components of the module graph, size > 1),
    each as its modules' edges inside the component, ``importer:line -> imported``."""
    edges: dict[str, dict[str, str]] = defaultdict(dict)
    for mod, imports in graph.items():
        for target, line in imports:
            if target in graph and target != mod:
                edges[mod].setdefault(target, f"{mod}:{line} -> {target}")
    return [[edges[a][b] for a in comp for b in comp if b in edges[a]] for comp in _components(edges)]


def _components(edges: dict[str, dict[str, str]]) -> list[list[str]]:
    """Tarjan's strongly connected components of more than one node, each sorted."""
    index, low, stack, on, comps = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in list(edges[v]):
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
                comps.append(sorted(comp))

    for v in list(edges):
        if v not in index:
            visit(v)
    return comps


@pytest.fixture(scope="module")
def graph():
    g = read_graph(PACKAGE)
    assert len(g) > 100 and any(m.startswith("fieldcal.core.") for m in g)  # the walk found the package
    return g


def test_layering_rules_hold(graph):
    assert violations(graph) == []


def test_no_cycle_between_packages(graph):
    assert package_cycles(graph) == []


def test_no_cycle_between_modules(graph):
    assert module_cycles(graph) == []


def test_no_internal_import_inside_a_function_outside_the_cli():
    assert function_level_imports(PACKAGE) == []


def test_whitelist_entries_are_still_needed(graph):
    used = {(mod, target) for mod, imports in graph.items() for target, _ in imports}
    assert [k for k in ALLOWED if k not in used] == []


def _fake(tmp_path: Path, files: dict[str, str]) -> dict:
    root = tmp_path / "fieldcal"
    for rel, text in files.items():
        p = root / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text)
    return read_graph(root)


def test_the_checker_sees_violations_at_module_level_and_in_functions(tmp_path):
    g = _fake(tmp_path, {
        "__init__.py": "",
        "errors.py": "from fieldcal import points\n",
        "points.py": "",
        "measured.py": "import dataclasses\nimport numpy\nfrom fieldcal.errors import InputError\n",
        "core/__init__.py": "",
        "core/a.py": "import numpy\nfrom fieldcal.errors import InputError\n"
                     "def f():\n    import yaml\n    from fieldcal.io import sniff\n",
        "store/__init__.py": "from . import b\n",
        "store/b.py": "import sqlite3\nfrom fieldcal import __version__\nfrom fieldcal.measured import M\n"
                      "from fieldcal.points import P\ndef g():\n    import numpy\n",
        "io/__init__.py": "",
        "io/sniff.py": "from fieldcal.cli import app\n",
        "cli/__init__.py": "app = None\n",
        "__main__.py": "from fieldcal.cli import app\n",
    })
    assert violations(g) == [
        "fieldcal.core.a:4: imports yaml (core imports only numpy, scipy and the standard library)",
        "fieldcal.core.a:5: imports fieldcal.io.sniff (core imports only fieldcal.errors)",
        "fieldcal.errors:1: imports fieldcal.points (errors imports nothing from fieldcal)",
        "fieldcal.io.sniff:1: imports fieldcal.cli (nothing imports the CLI)",
        "fieldcal.measured:2: imports numpy (measured imports only the standard library)",
        "fieldcal.measured:3: imports fieldcal.errors (measured imports nothing from fieldcal)",
        "fieldcal.store.b:4: imports fieldcal.points (store imports only fieldcal.errors, "
        "fieldcal.measured and the version)",
        "fieldcal.store.b:6: imports numpy (store imports only the standard library)",
    ]


def test_the_checker_finds_a_cycle_through_a_function_level_import(tmp_path):
    g = _fake(tmp_path, {
        "__init__.py": "",
        "campaign/__init__.py": "",
        "campaign/manifest.py": "from fieldcal.procedure.load import x\n",
        "procedure/__init__.py": "",
        "procedure/load.py": "x = 1\ndef f():\n    from fieldcal.campaign import manifest\n",
    })
    assert package_cycles(g) == [["fieldcal.campaign.manifest:1 -> fieldcal.procedure.load",
                                  "fieldcal.procedure.load:3 -> fieldcal.campaign.manifest"]]


def test_the_checker_finds_a_module_cycle_inside_a_package(tmp_path):
    g = _fake(tmp_path, {
        "__init__.py": "",
        "report/__init__.py": "",
        "report/workbook.py": "from fieldcal.report import sheets\n",
        "report/sheets.py": "def f():\n    from fieldcal.report.workbook import Sheet\n",
        "report/book.py": "from fieldcal.report.workbook import x\n",
    })
    assert package_cycles(g) == []
    assert module_cycles(g) == [["fieldcal.report.sheets:2 -> fieldcal.report.workbook",
                                 "fieldcal.report.workbook:1 -> fieldcal.report.sheets"]]


def test_the_checker_finds_internal_imports_inside_functions_outside_the_cli(tmp_path):
    _fake(tmp_path, {
        "__init__.py": "",
        "io/__init__.py": "",
        "io/a.py": "import json\nfrom fieldcal import errors\n"
                   "def f():\n    import yaml\n    from fieldcal import yamlfile\n"
                   "class C:\n    def m(self):\n        from . import b\n        import fieldcal.io.b\n",
        "io/b.py": "",
        "cli/__init__.py": "def main():\n    from fieldcal.io import a\n",
    })
    assert function_level_imports(tmp_path / "fieldcal") == [
        "fieldcal.io.a:5: from fieldcal import yamlfile",
        "fieldcal.io.a:8: from . import b",
        "fieldcal.io.a:9: import fieldcal.io.b",
    ]
