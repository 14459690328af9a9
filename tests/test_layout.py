"""The library's layout: light top-level imports, no import cycles, short files, self-contained docs.

* ``import qprate``, ``import qprate.multiarm``, ``qprate.tasks``, ``qprate.sources``,
  ``qprate.sim`` and ``qprate.plotting`` must not load MuJoCo, OpenCV or matplotlib: the
  plant, the cameras, the vision pipeline and the figures are imported on first use.
  ``import qprate`` itself loads only the exceptions (no Pinocchio, SciPy or QP solver), and
  the device adapters import their optional package (pygame, pyspacemouse) only when a
  device is opened; a missing one is a named error saying which extra to install.
* The static import graph of ``qprate/`` has no cycle. An edge ``a -> b`` is an import of
  ``b`` executed when ``a`` is imported: a module-level import, or one in a module-level
  ``if`` / ``try`` / ``with`` block or a class body. Imports inside ``if TYPE_CHECKING:``
  and inside functions (which run on call, like the lazy ``__getattr__`` of a package)
  are not edges. ``from pkg import name`` is an edge to ``pkg.name`` when that is a
  module of the library, else to ``pkg``.
* Between packages (each subpackage of ``qprate`` and each top-level module one unit),
  no cycle either, counting also the deferred ``import`` statements (inside functions;
  still not those under ``TYPE_CHECKING``): a deferred import may make a heavy dependency
  lazy, it must not hide a cycle such as ``plotting -> sim -> plotting``. Name lookups
  through ``importlib.import_module`` (the PEP 562 ``__getattr__`` that keeps a moved name
  importable from its old place, optional device plugins) are aliases, not dependencies,
  and are not counted.
* No library file (``.py`` or ``.c``, outside the vendored ``qprate/_native/daqp/``) is
  longer than :data:`MAX_LINES` lines.
* The library's docstrings cite the project's own ``docs/`` pages, nothing else.
"""

from __future__ import annotations

import ast
import itertools
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "qprate"
VENDORED = PACKAGE / "_native" / "daqp"
MAX_LINES = 600
HEAVY = ("mujoco", "cv2", "matplotlib")
#: Optional packages of the device adapters (extras ``gamepad``, ``spacemouse``).
OPTIONAL = ("pygame", "pyspacemouse")
#: What ``import qprate`` must not load either: the kinematics and the QP stack come on first use.
STACK = ("pinocchio", "scipy", "casadi", "osqp", "qpsolvers", "proxsuite")


# ---------------------------------------------------------------------- the static import graph
def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _library_modules() -> dict[str, Path]:
    """Every module of the package, by dotted name (packages by their ``__init__.py``)."""
    return {
        _module_name(p): p
        for p in sorted(PACKAGE.rglob("*.py"))
        if VENDORED not in p.parents and "__pycache__" not in p.parts
    }


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
    )


def _import_time_imports(tree: ast.Module) -> list[ast.Import | ast.ImportFrom]:
    """Imports executed when the module is imported (not in functions, not under TYPE_CHECKING)."""
    found: list[ast.Import | ast.ImportFrom] = []

    def visit(nodes: list[ast.stmt]) -> None:
        for node in nodes:
            if isinstance(node, (ast.Import, ast.ImportFrom)):
                found.append(node)
            elif isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                continue
            elif isinstance(node, ast.If):
                if not _is_type_checking(node.test):
                    visit(node.body)
                visit(node.orelse)
            elif isinstance(node, ast.Try):
                visit(node.body)
                for handler in node.handlers:
                    visit(handler.body)
                visit(node.orelse)
                visit(node.finalbody)
            elif isinstance(node, (ast.With, ast.AsyncWith, ast.For, ast.AsyncFor, ast.While, ast.ClassDef)):
                visit(node.body)
                visit(getattr(node, "orelse", []))
            elif sys.version_info >= (3, 11) and isinstance(node, ast.TryStar):
                visit(node.body)
                for handler in node.handlers:
                    visit(handler.body)
                visit(node.orelse)
                visit(node.finalbody)

    visit(tree.body)
    return found


def _all_imports(tree: ast.Module) -> list[ast.Import | ast.ImportFrom]:
    """Every import of the module, deferred ones included, except those under ``if TYPE_CHECKING:``."""
    found: list[ast.Import | ast.ImportFrom] = []

    def visit(node: ast.AST) -> None:
        if isinstance(node, ast.If) and _is_type_checking(node.test):
            for child in node.orelse:
                visit(child)
            return
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            found.append(node)
        for child in ast.iter_child_nodes(node):
            visit(child)

    visit(tree)
    return found


def _resolve(module: str, is_package: bool, node: ast.ImportFrom) -> str:
    """Absolute name of the module a ``from ... import`` names (relative levels resolved)."""
    if node.level == 0:
        return node.module or ""
    base = module.split(".") if is_package else module.split(".")[:-1]
    if node.level > 1:
        base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def import_graph(*, deferred: bool = False) -> dict[str, set[str]]:
    """Edges ``module -> modules of the library it imports at import time`` (also later, if ``deferred``)."""
    collect = _all_imports if deferred else _import_time_imports
    modules = _library_modules()
    graph: dict[str, set[str]] = {name: set() for name in modules}
    for name, path in modules.items():
        is_package = path.name == "__init__.py"
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        for node in collect(tree):
            targets: list[str] = []
            if isinstance(node, ast.Import):
                for alias in node.names:
                    parts = alias.name.split(".")
                    # ``import a.b.c`` imports the deepest library module it names.
                    for k in range(len(parts), 0, -1):
                        if ".".join(parts[:k]) in modules:
                            targets.append(".".join(parts[:k]))
                            break
            else:
                base = _resolve(name, is_package, node)
                for alias in node.names:
                    sub = f"{base}.{alias.name}"
                    if sub in modules:
                        targets.append(sub)
                    elif base in modules:
                        targets.append(base)
            graph[name].update(t for t in targets if t != name)
    return graph


def package_graph(graph: dict[str, set[str]]) -> dict[str, set[str]]:
    """``graph`` with each subpackage of ``qprate`` collapsed into one node (``qprate.sim.log`` -> ``qprate.sim``)."""

    def unit(name: str) -> str:
        return ".".join(name.split(".")[:2])

    out: dict[str, set[str]] = {}
    for a, targets in graph.items():
        out.setdefault(unit(a), set()).update(unit(b) for b in targets if unit(b) != unit(a))
    for targets in list(out.values()):
        for b in targets:
            out.setdefault(b, set())
    return out


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle of ``graph`` as ``[a, b, ..., a]``, or None (iterative depth-first search)."""
    white, grey, black = 0, 1, 2
    colour = dict.fromkeys(graph, white)
    for root in sorted(graph):
        if colour[root] != white:
            continue
        stack: list[tuple[str, list[str]]] = [(root, sorted(graph[root]))]
        colour[root] = grey
        while stack:
            node, todo = stack[-1]
            if not todo:
                colour[node] = black
                stack.pop()
                continue
            nxt = todo.pop(0)
            if colour.get(nxt, black) == grey:
                path = [n for n, _ in stack]
                return [*path[path.index(nxt) :], nxt]
            if colour.get(nxt) == white:
                colour[nxt] = grey
                stack.append((nxt, sorted(graph[nxt])))
    return None


def all_cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """One cycle through each strongly connected component that has one (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    on_stack: set[str] = set()
    stack: list[str] = []
    components: list[set[str]] = []
    counter = 0

    def strongconnect(v: str) -> None:
        nonlocal counter
        index[v] = low[v] = counter
        counter += 1
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                strongconnect(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = set()
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.add(w)
                if w == v:
                    break
            if len(comp) > 1:
                components.append(comp)

    for v in sorted(graph):
        if v not in index:
            strongconnect(v)
    cycles = []
    for comp in components:
        sub = {v: graph[v] & comp for v in comp}
        cycle = find_cycle(sub)
        if cycle is not None:
            cycles.append(cycle)
    return cycles


# ---------------------------------------------------------------------- the graph tools themselves
def test_find_cycle_reports_the_cycle() -> None:
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": set()}) is None
    assert all_cycles({"a": {"b"}, "b": {"a"}, "c": {"d"}, "d": {"c"}, "e": {"a"}}) == [
        ["a", "b", "a"],
        ["c", "d", "c"],
    ]


def test_import_time_imports_skip_functions_and_type_checking() -> None:
    tree = ast.parse(
        textwrap.dedent(
            """
            import a
            from typing import TYPE_CHECKING
            if TYPE_CHECKING:
                import b
            else:
                import c
            try:
                import d
            except ImportError:
                import e
            class K:
                import f
            def g():
                import h
            """
        )
    )
    names = [alias.name for node in _import_time_imports(tree) for alias in node.names]
    assert names == ["a", "TYPE_CHECKING", "c", "d", "e", "f"]


def test_relative_imports_resolve() -> None:
    node = ast.parse("from ..sim.log import RunLog").body[0]
    assert isinstance(node, ast.ImportFrom)
    assert _resolve("qprate.multiarm.cell", False, node) == "qprate.sim.log"
    node = ast.parse("from .cell import Cell").body[0]
    assert isinstance(node, ast.ImportFrom)
    assert _resolve("qprate.multiarm", True, node) == "qprate.multiarm.cell"
    graph = import_graph()
    assert "qprate.errors" in graph["qprate.sim._gl"]
    assert {"qprate.sources.marker", "qprate.sources.poses"} <= graph["qprate.sources.vision"]
    assert not any(t.startswith("qprate.sim") for t in graph["qprate.plotting"])  # TYPE_CHECKING only


def test_deferred_imports_and_packages() -> None:
    tree = ast.parse("import a\nif TYPE_CHECKING:\n    import b\ndef f():\n    import c\n")
    assert [alias.name for node in _all_imports(tree) for alias in node.names] == ["a", "c"]
    graph = {
        "qprate.sim.log": {"qprate.errors"},
        "qprate.sim": {"qprate.sim.log"},
        "qprate.plotting": {"qprate.sim.log"},
    }
    assert package_graph(graph) == {
        "qprate.sim": {"qprate.errors"},
        "qprate.errors": set(),
        "qprate.plotting": {"qprate.sim"},
    }


# ---------------------------------------------------------------------- the layout
def test_no_import_cycles() -> None:
    cycles = all_cycles(import_graph())
    assert not cycles, "import cycles among qprate's modules:\n" + "\n".join(" -> ".join(c) for c in cycles)


def test_no_import_cycles_between_packages() -> None:
    graph = import_graph(deferred=True)
    cycles = all_cycles(package_graph(graph))
    lines = []
    for cycle in cycles:
        lines.append(" -> ".join(cycle))
        for a, b in itertools.pairwise(cycle):
            via = sorted(f"{m} -> {t}" for m in graph for t in graph[m] if package_graph({m: {t}}).get(a) == {b})
            lines.append(f"    {a} -> {b} via {', '.join(via)}")
    packages = package_graph(graph)
    mutual = sorted({tuple(sorted((a, b))) for a in packages for b in packages[a] if a in packages.get(b, ())})
    lines += [f"  mutual: {a} <-> {b}" for a, b in mutual]
    assert not cycles, "import cycles between qprate's packages (deferred imports counted):\n" + "\n".join(lines)


def _loaded(statement: str, modules: tuple[str, ...]) -> list[str]:
    """Which of ``modules`` a fresh interpreter has imported after running ``statement``."""
    code = f"import sys; {statement}; print(' '.join(m for m in {modules!r} if m in sys.modules))"
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, check=False)
    assert run.returncode == 0, f"{statement!r} failed:\n{run.stderr}"
    return run.stdout.split()


@pytest.mark.parametrize(
    "statement",
    ["import qprate", "import qprate; import qprate.multiarm", "import qprate.tasks", "import qprate.sources",
     "import qprate.sim", "import qprate.plotting", "import qprate.sources.devices", "import qprate.cli"],
)
def test_top_level_imports_are_light(statement: str) -> None:
    loaded = _loaded(statement, HEAVY + OPTIONAL)
    assert not loaded, f"{statement!r} imports {', '.join(loaded)}"


def test_import_qprate_loads_only_the_exceptions() -> None:
    loaded = _loaded("import qprate", STACK)
    assert not loaded, f"'import qprate' imports {', '.join(loaded)}"
    assert _loaded("import qprate; qprate.Arm", STACK)[:1] == ["pinocchio"]  # the lazy name still resolves


def test_heavy_parts_load_their_dependency_when_used() -> None:
    assert _loaded("import qprate.sim; qprate.sim.Plant", HEAVY) == ["mujoco"]
    assert _loaded("import qprate.sources; qprate.sources.MarkerDetector", HEAVY) == ["cv2"]
    assert _loaded("from qprate.plotting import _new; _new(1)", HEAVY) == ["matplotlib"]


@pytest.mark.parametrize(("adapter", "package", "extra"), [("Gamepad", "pygame", "gamepad"),
                                                            ("SpaceMouse", "pyspacemouse", "spacemouse")])
def test_missing_device_package_names_the_extra(monkeypatch: pytest.MonkeyPatch, adapter: str, package: str,
                                                extra: str) -> None:
    import qprate.sources.devices as devices
    from qprate.errors import DeviceUnavailableError

    cls = getattr(devices, adapter)
    monkeypatch.setitem(sys.modules, package, None)  # makes "import <package>" fail as if not installed
    with pytest.raises(DeviceUnavailableError) as info:
        cls()
    hint = f'pip install "qprate[{extra}]"'
    assert info.value.reason == "missing_package" and info.value.hint == hint and info.value.device == extra
    assert f"'{hint}'" in str(info.value) and f"'{package}'" in str(info.value) and "not installed" in str(info.value)


def test_broken_device_package_is_not_reported_as_missing(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from qprate.errors import DeviceUnavailableError
    from qprate.sources.devices import Gamepad

    (tmp_path / "pygame.py").write_text("import qprate_test_no_such_sdl_binding\n")  # installed, but broken
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.delitem(sys.modules, "pygame", raising=False)
    with pytest.raises(DeviceUnavailableError) as info:
        Gamepad()
    text = str(info.value)
    assert "installed but cannot be imported" in text and "qprate_test_no_such_sdl_binding" in text
    assert "not installed" not in text and info.value.hint == 'pip install "qprate[gamepad]"'


def test_lazy_names_resolve() -> None:
    code = textwrap.dedent(
        """
        import sys
        import qprate, qprate.multiarm, qprate.sources, qprate.sim
        missing = [f"{m.__name__}.{n}" for m in (qprate, qprate.multiarm, qprate.sources, qprate.sim)
                   for n in m.__all__ if getattr(m, n, None) is None]
        print(" ".join(missing))
        from qprate.multiarm import BeamScene
        from qprate.sources import VisionSource
        from qprate.sim import Plant
        print("ok", BeamScene.__name__, VisionSource.__name__, Plant.__name__)
        """
    )
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, check=False)
    assert run.returncode == 0, run.stderr
    missing, ok = run.stdout.splitlines()
    assert not missing.strip(), f"names in __all__ that do not resolve: {missing}"
    assert ok == "ok BeamScene VisionSource Plant"


def _library_files() -> list[Path]:
    return sorted(
        p
        for p in PACKAGE.rglob("*")
        if p.suffix in (".py", ".c") and VENDORED not in p.parents and "__pycache__" not in p.parts
    )


def test_library_files_are_short() -> None:
    long = []
    for path in _library_files():
        with path.open(encoding="utf-8") as f:
            n = sum(1 for _ in f)
        if n > MAX_LINES:
            long.append((n, path.relative_to(ROOT).as_posix()))
    assert not long, f"library files longer than {MAX_LINES} lines:\n" + "\n".join(
        f"  {name}: {n}" for n, name in sorted(long, reverse=True)
    )


def test_docstrings_cite_the_project_docs() -> None:
    offenders = []
    for path in sorted(p for p in PACKAGE.rglob("*") if p.is_file() and "__pycache__" not in p.parts):
        if path.suffix in (".so", ".pyc", ".pyd", ".dll"):
            continue
        try:
            text = path.read_text(encoding="utf-8")
        except UnicodeDecodeError:
            continue
        lines = [i for i, line in enumerate(text.splitlines(), 1) if "DESIGN.md" in line]
        if lines:
            offenders.append(f"  {path.relative_to(ROOT).as_posix()}: lines {', '.join(map(str, lines))}")
    assert not offenders, "files citing DESIGN.md (cite docs/ instead):\n" + "\n".join(offenders)


def test_cited_docs_exist() -> None:
    pages = {"architecture.md", "equations.md", "qp.md", "stability.md"}
    missing = [name for name in sorted(pages) if not (ROOT / "docs" / name).is_file()]
    assert not missing, f"missing docs pages: {missing}"
