"""The import graph of ``occdata`` and ``occdata.converters`` has no cycles, the core imports no converter, and
``import occdata.store`` stays light.

The graph is read from the source with :mod:`ast`, not by importing: an edge ``a -> b`` is an explicit import of
module ``b`` written in module ``a``, wherever it stands (module level or inside a function: a lazy import that
closes a circle is still a circle), except under ``if TYPE_CHECKING:``. ``importlib.import_module("...")`` with a
literal string counts; ``from X import name`` counts as importing ``X.name`` when that is a submodule, else ``X``.
A package's ``__init__`` importing its submodules is an ordinary edge; the parent package Python imports before a
submodule is not an edge (only explicit imports are).
"""

from __future__ import annotations

import ast
import subprocess
import sys
import textwrap
from dataclasses import dataclass
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
# package name -> its folder (pyproject.toml [tool.setuptools] package-dir: converters/ ships as occdata.converters)
ROOTS = {"occdata": REPO / "occdata", "occdata.converters": REPO / "converters"}


@dataclass(frozen=True)
class Edge:
    source: str
    target: str
    path: Path
    line: int
    lazy: bool  # inside a function

    def where(self) -> str:
        try:
            path = self.path.relative_to(REPO)
        except ValueError:
            path = self.path
        return f"{path}:{self.line}{' (inside a function)' if self.lazy else ''}"


def find_modules(roots: dict[str, Path]) -> dict[str, Path]:
    """Module name -> source file of every module under ``roots`` (package name -> folder)."""
    modules: dict[str, Path] = {}
    for package, folder in roots.items():
        for path in sorted(folder.rglob("*.py")):
            parts = path.relative_to(folder).with_suffix("").parts
            if "__pycache__" in parts:
                continue
            # a folder without __init__.py is a namespace package: its modules import all the same
            if parts[-1] == "__init__":
                parts = parts[:-1]
            modules[".".join((package, *parts))] = path
    return modules


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
    )


def _resolve(name: str | None, level: int, module: str, is_package: bool) -> str:
    """The absolute module named by ``from <level dots><name> import ...`` written in ``module``."""
    if level == 0:
        return name or ""
    package = module.split(".") if is_package else module.split(".")[:-1]
    if level - 1 > len(package) - 1:
        raise ValueError(f"relative import beyond the top-level package in {module}")
    base = package[: len(package) - (level - 1)]
    return ".".join([*base, name] if name else base)


class _Imports(ast.NodeVisitor):
    """The modules one source file names in its imports: (absolute name, line, inside a function)."""

    def __init__(self, module: str, is_package: bool, known: set[str]):
        self.module, self.is_package, self.known = module, is_package, known
        self.found: list[tuple[str, int, bool]] = []
        self.depth = 0  # function nesting

    def _add(self, name: str, line: int) -> None:
        self.found.append((name, line, self.depth > 0))

    def visit_If(self, node: ast.If) -> None:
        if _is_type_checking(node.test):
            for child in node.orelse:  # the else branch runs
                self.visit(child)
            return
        self.generic_visit(node)

    def _function(self, node: ast.AST) -> None:
        self.depth += 1
        self.generic_visit(node)
        self.depth -= 1

    visit_FunctionDef = visit_AsyncFunctionDef = visit_Lambda = _function

    def visit_Import(self, node: ast.Import) -> None:
        for alias in node.names:
            self._add(alias.name, node.lineno)

    def visit_ImportFrom(self, node: ast.ImportFrom) -> None:
        base = _resolve(node.module, node.level, self.module, self.is_package)
        plain = False
        for alias in node.names:
            if f"{base}.{alias.name}" in self.known:
                self._add(f"{base}.{alias.name}", node.lineno)
            else:
                plain = True
        if plain:
            self._add(base, node.lineno)

    def visit_Call(self, node: ast.Call) -> None:
        func = node.func
        named = (isinstance(func, ast.Attribute) and func.attr == "import_module") or (
            isinstance(func, ast.Name) and func.id in ("import_module", "__import__")
        )
        if named and node.args and isinstance(node.args[0], ast.Constant) and isinstance(node.args[0].value, str):
            name = node.args[0].value
            if name.startswith("."):  # import_module(".x", package): relative to this module's package
                level = len(name) - len(name.lstrip("."))
                self._add(_resolve(name[level:] or None, level, self.module, self.is_package), node.lineno)
            else:
                self._add(name, node.lineno)
        self.generic_visit(node)


def import_graph(modules: dict[str, Path]) -> dict[str, list[Edge]]:
    """Module -> its edges to other modules of ``modules`` (imports of anything else left out)."""
    known = set(modules)
    graph: dict[str, list[Edge]] = {}
    for module, path in modules.items():
        visitor = _Imports(module, path.name == "__init__.py", known)
        visitor.visit(ast.parse(path.read_text(encoding="utf-8"), filename=str(path)))
        edges: dict[str, Edge] = {}
        for name, line, lazy in visitor.found:
            # `import a.b.c` of a name that is not a module of ours (a.b.c a class?) -> the longest module prefix
            while name and name not in known:
                name = name.rpartition(".")[0]
            if name and name != module and name not in edges:
                edges[name] = Edge(module, name, path, line, lazy)
        graph[module] = list(edges.values())
    return graph


def find_cycles(graph: dict[str, list[Edge]], limit: int = 500) -> list[list[Edge]]:
    """Every elementary cycle of ``graph`` (Johnson's algorithm, at most ``limit``), each as its edges.

    A cycle is found once, starting at its least module: the cycles through each module in turn, among the modules
    not before it.
    """
    succ = {m: sorted(e.target for e in edges) for m, edges in graph.items()}
    edge_of = {(e.source, e.target): e for edges in graph.values() for e in edges}
    order = sorted(succ)
    cycles: list[list[str]] = []
    for i, start in enumerate(order):
        _circuits(start, set(order[i:]), succ, cycles, limit)
    return [[edge_of[a, b] for a, b in zip(c, [*c[1:], c[0]], strict=True)] for c in cycles]


def _circuits(start: str, allowed: set[str], succ: dict[str, list[str]], cycles: list[list[str]], limit: int) -> None:
    """Append to ``cycles`` every elementary cycle through ``start`` among ``allowed`` (Johnson's circuit search)."""
    blocked: set[str] = set()
    blocked_by: dict[str, set[str]] = {}
    path = [start]

    def unblock(node: str) -> None:
        stack = [node]
        while stack:
            n = stack.pop()
            if n in blocked:
                blocked.discard(n)
                stack.extend(blocked_by.pop(n, ()))

    def circuit(node: str) -> bool:
        closed = False
        blocked.add(node)
        for nxt in succ.get(node, ()):
            if nxt not in allowed or len(cycles) >= limit:
                continue
            if nxt == start:
                cycles.append(list(path))
                closed = True
            elif nxt not in blocked:
                path.append(nxt)
                closed |= circuit(nxt)
                path.pop()
        if closed:
            unblock(node)
        else:
            for nxt in succ.get(node, ()):
                if nxt in allowed:
                    blocked_by.setdefault(nxt, set()).add(node)
        return closed

    circuit(start)


def format_cycles(cycles: list[list[Edge]]) -> str:
    lines = []
    for cycle in cycles:
        lines.append(" -> ".join([e.source for e in cycle] + [cycle[0].source]))
        lines.extend(f"    {e.source} -> {e.target}  at {e.where()}" for e in cycle)
    return "\n".join(lines)


def test_roots_are_the_installed_packages():
    tomllib = pytest.importorskip("tomllib")
    package_dir = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]["package-dir"]
    assert {name: REPO / folder for name, folder in package_dir.items()} == ROOTS


def test_no_import_cycles():
    modules = find_modules(ROOTS)
    assert "occdata.converters.kitti.convert" in modules and "occdata.store.reader" in modules
    cycles = find_cycles(import_graph(modules))
    if cycles:
        pytest.fail(f"{len(cycles)} import cycle(s) among the occdata modules:\n{format_cycles(cycles)}", pytrace=False)


CONVERTERS = "occdata.converters"
"""The plug-ins: only the command line (``occdata.cli``) may import them; the core drives them through what it
owns (``occdata.formats``, ``occdata.pipeline``, ``occdata.geometry``)."""


def _within(name: str, package: str) -> bool:
    return name == package or name.startswith(package + ".")


def imports_across(graph: dict[str, list[Edge]], source: str, target: str, allowed: tuple[str, ...] = ()) -> list[Edge]:
    """The edges from a module of package ``source`` (but those of the ``allowed`` packages, and the target's
    own) to a module of package ``target``, in source order."""
    return [
        e
        for module, edges in sorted(graph.items())
        if _within(module, source) and not _within(module, target) and not any(_within(module, a) for a in allowed)
        for e in edges
        if _within(e.target, target)
    ]


def core_imports_of_converters(graph: dict[str, list[Edge]]) -> list[Edge]:
    """The edges from a module of the core (``occdata`` but ``occdata.converters.*`` and ``occdata.cli.*``) to a
    converter module, in source order."""
    return imports_across(graph, "occdata", CONVERTERS, allowed=("occdata.cli",))


def test_core_imports_no_converter():
    modules = find_modules(ROOTS)
    assert "occdata.cli.convert_kitti" in modules and "occdata.synth.waymo" in modules
    wrong = core_imports_of_converters(import_graph(modules))
    if wrong:
        listed = "\n".join(f"    {e.source} -> {e.target}  at {e.where()}" for e in wrong)
        pytest.fail(f"the core imports the converters (only occdata.cli may):\n{listed}", pytrace=False)


LAYERS = [
    ("occdata.transforms", "occdata.labels", "transforms move geometry only; the label stage makes the labels"),
    ("occdata.transforms", "occdata.store", "transforms are pure functions of a sample"),
    ("occdata.sample", "occdata.labels", "a sample's leaves are plain data, below the labels made from them"),
    ("occdata.sample", "occdata.store", "a sample's leaves are plain data (occdata.sample_reader reads them)"),
    ("occdata.labels", "occdata.transforms", "labels are pure functions of the final leaves"),
    ("occdata.labels", "occdata.store", "labels are pure functions; the store keeps them"),
    ("occdata.labels", "occdata.dataset", "labels are pure functions; the dataset calls them"),
    ("occdata.geometry", "occdata.labels", "geometry is the bottom floor"),
    ("occdata.geometry", "occdata.store", "geometry is the bottom floor"),
    ("occdata.store", "occdata.dataset", "the store knows no dataset"),
    ("occdata.store", "occdata.transforms", "the store knows no augmentation"),
    ("occdata.eval", "occdata.dataset", "evaluation reads the store, not training samples"),
    ("occdata.export", "occdata.dataset", "an export writes the store's frames, not training samples"),
    ("occdata.export", "occdata.transforms", "an export writes the frames as stored"),
    ("occdata.store", "occdata.export", "the store knows no export"),
    ("occdata.labels", "occdata.export", "labels are pure functions; the export calls them"),
]
"""(package, package it must not import, why): the one direction the layers point."""


@pytest.mark.parametrize(("source", "target", "why"), LAYERS, ids=[f"{s}-{t}" for s, t, _ in LAYERS])
def test_layers_point_one_way(source, target, why):
    graph = import_graph(find_modules(ROOTS))
    assert any(_within(m, source) for m in graph) and any(_within(m, target) for m in graph)
    wrong = imports_across(graph, source, target)
    if wrong:
        listed = "\n".join(f"    {e.source} -> {e.target}  at {e.where()}" for e in wrong)
        pytest.fail(f"{source} must not import {target} ({why}):\n{listed}", pytrace=False)


def private_imports(modules: dict[str, Path]) -> list[str]:
    """``from <a module of ours> import _name`` statements: a module's underscore names are its own."""
    known = set(modules)
    found = []
    for module, path in sorted(modules.items()):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), filename=str(path))):
            if isinstance(node, ast.ImportFrom):
                base = _resolve(node.module, node.level, module, path.name == "__init__.py")
                if base in known or any(f"{base}.{a.name}" in known for a in node.names):
                    found += [
                        f"{path.relative_to(REPO)}:{node.lineno}: {base} {a.name}"
                        for a in node.names
                        if a.name.startswith("_") and not a.name.startswith("__") and f"{base}.{a.name}" not in known
                    ]
    return found


def test_no_module_imports_another_modules_private_names():
    wrong = private_imports(find_modules(ROOTS))
    assert not wrong, "underscore names imported from another module:\n" + "\n".join(wrong)


def test_converter_rule_on_a_synthetic_package(tmp_path):
    _write(
        tmp_path / "occdata",
        {
            "__init__.py": "",
            "cli/__init__.py": "",
            "cli/run.py": "from occdata.converters.kitti import convert\n",  # allowed: the command line
            "core.py": "def f():\n    from occdata.converters.kitti.convert import run\n",  # lazy: still wrong
            "other.py": "import importlib\nimportlib.import_module('occdata.converters')\n",
            "clip.py": "from occdata.converters.kitti import convert\n",  # named like the CLI, not the CLI
            "fine.py": "from occdata import core\n",
        },
    )
    _write(
        tmp_path / "conv",
        {"__init__.py": "", "kitti/__init__.py": "", "kitti/convert.py": "from occdata import core\n"},
    )
    modules = find_modules({"occdata": tmp_path / "occdata", "occdata.converters": tmp_path / "conv"})
    found = [(e.source, e.target, e.lazy) for e in core_imports_of_converters(import_graph(modules))]
    assert found == [
        ("occdata.clip", "occdata.converters.kitti.convert", False),
        ("occdata.core", "occdata.converters.kitti.convert", True),
        ("occdata.other", "occdata.converters", False),
    ]


# occdata.labels' compiled (numba) and torch kernels: what a reader of a store never needs
LABEL_KERNELS = ("occdata.labels.depth_index", "occdata.labels.voxel_labels", "occdata.labels.frustum_torch")


def test_store_import_is_light():
    """``import occdata.store`` (every reader, every DataLoader worker) loads no numba, OpenCV, label kernel or
    converter (OpenCV alone takes ~140 ms to import)."""
    modules = find_modules(ROOTS)
    assert [k for k in LABEL_KERNELS if k not in modules] == [], "a kernel module was renamed: update LABEL_KERNELS"
    code = textwrap.dedent(
        f"""
        import sys
        import occdata.store
        kernels = {set(LABEL_KERNELS)!r}
        for name in sorted(sys.modules):
            if (
                name in ("numba", "cv2") or name.startswith(("numba.", "cv2.")) or name in kernels
                or name == "occdata.converters" or name.startswith("occdata.converters.")
            ):
                print(name)
        """
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, check=False)
    assert result.returncode == 0, result.stderr
    loaded = result.stdout.split()
    heavy = {p: [n for n in loaded if n == p or n.startswith(p + ".")] for p in ("numba", "cv2")}
    others = [n for n in loaded if not any(n in group for group in heavy.values())]
    if loaded:
        listed = others + [f"{p} (and {len(g) - 1} {p}.* modules)" for p, g in heavy.items() if g]
        chains = _import_chains("occdata.store", others + [g[0] for g in heavy.values() if g])
        pytest.fail(f"import occdata.store loads modules it must not: {', '.join(listed)}\n{chains}", pytrace=False)


def _import_chains(module: str, targets: list[str]) -> str:
    """Who imported each of ``targets`` when ``module`` was imported: ``module -> ... -> target`` (-X importtime)."""
    result = subprocess.run(
        [sys.executable, "-X", "importtime", "-c", f"import {module}"], capture_output=True, text=True, cwd=REPO
    )
    # "import time: self | cumulative | <2 spaces a level>name", a module's line after those of what it imported
    rows = []
    for line in result.stderr.splitlines():
        if line.startswith("import time:") and line.count("|") == 2:
            name = line.rsplit("|", 1)[1][1:]
            rows.append((len(name) - len(name.lstrip()), name.strip()))
    lines = []
    for target in targets:
        at = next((i for i, (_, name) in enumerate(rows) if name == target), None)
        if at is None:
            continue
        chain, depth = [target], rows[at][0]
        for level, name in rows[at + 1 :]:
            if level < depth:
                chain.append(name)
                depth = level
        lines.append("    " + " -> ".join(reversed(chain)))
    return "\n".join(lines)


# --- the checker itself, on a synthetic package: it must find every kind of circle and nothing else ---------------


def _write(root: Path, files: dict[str, str]) -> None:
    for name, source in files.items():
        path = root / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(textwrap.dedent(source), encoding="utf-8")


def test_cycle_finder_on_a_synthetic_package(tmp_path):
    _write(
        tmp_path / "pkg",
        {
            # the package imports its submodules, and they import from it: no edge child -> parent unless explicit
            "__init__.py": "from . import a, sub\nfrom .b import thing\n",
            # a <-> b: one at module level, one lazy inside a function
            "a.py": "import pkg.b\n",
            "b.py": "thing = 1\ndef f():\n    from . import a\n",
            # c -> d -> e -> c, through `from X import submodule`, a relative `..`, and importlib with a literal
            "c.py": "from pkg.sub import d\n",
            "sub/__init__.py": "",
            "sub/d.py": "from ..sub2 import e\n",
            "sub2/__init__.py": "",
            "sub2/e.py": "import importlib\ndef g():\n    importlib.import_module('pkg.c')\n",
            # not cycles: under TYPE_CHECKING; an import of a non-module name; a non-literal importlib call
            "f.py": "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from pkg import g\nelse:\n    pass\n",
            "g.py": "from pkg.f import TYPE_CHECKING\nimport importlib\nimportlib.import_module('pkg.' + 'g')\n",
            # a cycle closed in the else branch of an `if typing.TYPE_CHECKING:` (that branch runs)
            "h.py": "import typing\nif typing.TYPE_CHECKING:\n    pass\nelse:\n    from pkg import i\n",
            "i.py": "from .h import x\n",
            "ns/x.py": "from pkg.a import z\n",  # a namespace package (no __init__.py)
        },
    )
    # a second root mapped to another folder, as converters/ is installed as occdata.converters
    other = {"__init__.py": "", "m.py": "from pkg.other.n import y\n", "n.py": "import pkg.other.m\n"}
    _write(tmp_path / "other", other)
    modules = find_modules({"pkg": tmp_path / "pkg", "pkg.other": tmp_path / "other"})
    assert "pkg.other.m" in modules and "pkg.sub2.e" in modules and "pkg.ns.x" in modules
    graph = import_graph(modules)
    edges = {(e.source, e.target) for es in graph.values() for e in es}
    assert ("pkg", "pkg.a") in edges and ("pkg", "pkg.sub") in edges and ("pkg", "pkg.b") in edges
    assert ("pkg.a", "pkg") not in edges and ("pkg.b", "pkg.a") in edges and ("pkg.f", "pkg.g") not in edges
    assert ("pkg.g", "pkg.f") in edges and ("pkg.g", "pkg.g") not in edges
    found = {" -> ".join([e.source for e in c] + [c[0].source]) for c in find_cycles(graph)}
    assert found == {
        "pkg.a -> pkg.b -> pkg.a",
        "pkg.c -> pkg.sub.d -> pkg.sub2.e -> pkg.c",
        "pkg.h -> pkg.i -> pkg.h",
        "pkg.other.m -> pkg.other.n -> pkg.other.m",
    }
    lazy = [e for c in find_cycles(graph) for e in c if e.lazy]
    assert {(e.source, e.target) for e in lazy} == {("pkg.b", "pkg.a"), ("pkg.sub2.e", "pkg.c")}


def test_cycle_finder_enumerates_overlapping_cycles():
    def graph_of(pairs):
        graph = {n: [] for p in pairs for n in p}
        for a, b in pairs:
            graph[a].append(Edge(a, b, Path(a), 1, False))
        return graph

    # two cycles sharing x, and a chain into them that is not part of any
    cycles = find_cycles(graph_of([("x", "y"), ("y", "x"), ("x", "z"), ("z", "w"), ("w", "x"), ("q", "x")]))
    assert sorted(" -> ".join([e.source for e in c] + [c[0].source]) for c in cycles) == [
        "w -> x -> z -> w",
        "x -> y -> x",
    ]
    assert find_cycles(graph_of([("a", "b"), ("b", "c")])) == []
