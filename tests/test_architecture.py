"""The import graph of ``citysim_twin``, read from the source with :mod:`ast` (no module is
imported, so nothing here depends on SUMO, pxr or the data): no circles, arrows only run down the
layers, libsumo/traci only in the SUMO session, no SUMO in the SUMO-free floors, and no import of
the package's own modules hidden inside a function.

Every edge counts, wherever it sits (module top, ``if TYPE_CHECKING:``, a function body): a
circle or an upward arrow behind a lazy import is still one, only hidden.

**Layers.** A unit is a sub-package (``io``, ``network``…) or a top-level module (``geo``,
``tracks``…). A unit may import itself, any unit of a lower rank, and a unit of its own rank only
where :data:`SAME_RANK_ALLOWED` lists the pair. The ranks follow the real graph after the
hallway refactor (issue 13):

0. ``errors``, ``units``, the package ``__init__`` (``__version__``): import nothing of ours.
1. ``paths``, ``fileio``, ``console``: file locations, atomic writes, progress; stand alone.
2. ``geo``: the georeference (needs ``units``).
3. ``tracks`` (the canonical table), ``scenario`` (site configuration; holds a ``Georeference``).
4. ``io`` (raw formats in, canonical objects out) and ``sumo`` (the libsumo/traci session): the two
   doors to the outside world; neither knows the other.
5. ``network``: builds nets with netconvert from ``io`` readers; its signal check runs a ``sumo``
   session in a subprocess.
6. the features that work on a built net or a track table: ``synth`` (synthetic recordings),
   ``replay`` (tracks → SUMO), ``safety`` (conflicts), ``export`` (3D maps).
7. ``calibration`` and ``cosim``: built from replay/pair simulations and exports; ``plots`` (site
   figures and the HTML landing page: draws track tables with safety's figure helpers).
8. ``pipeline`` (one function per job, including which recording a job reads: resolving one may
   synthesise a sample and build a network) and ``testing`` (fixtures for tests and benchmarks:
   nothing in the library may import them, so they sit above it).
9. ``commands``, ``cli``, ``__main__``: the command line on top.

A new unit fails :func:`test_every_unit_has_a_rank` until it is given a rank here.
"""

from __future__ import annotations

import ast
from dataclasses import dataclass
from pathlib import Path

import pytest

PACKAGE = "citysim_twin"
SRC = Path(__file__).resolve().parents[1] / "src" / PACKAGE

LAYERS: dict[str, int] = {
    "errors": 0, "units": 0, PACKAGE: 0,
    "paths": 1, "fileio": 1, "console": 1,
    "geo": 2,
    "tracks": 3, "scenario": 3,
    "io": 4, "sumo": 4,
    "network": 5,
    "lane_inference": 5,  # lanes inferred from trajectories (no import of network)
    "synth": 6, "replay": 6, "safety": 6, "export": 6,
    "signal_inference": 6,  # signals inferred from trajectories (uses network's compass)
    "calibration": 7, "cosim": 7, "plots": 7,
    "sweep": 7,  # what-if sweeps: replay + safety per run, on Dask
    "pipeline": 8, "testing": 8,
    "commands": 9, "cli": 9, "__main__": 9,
}
SAME_RANK_ALLOWED: set[tuple[str, str]] = {
    ("__main__", "cli"),   # ``python -m citysim_twin`` runs the CLI
    ("cli", "commands"),   # the CLI dispatches to its sub-commands
}
SUMO_SESSION = f"{PACKAGE}.sumo.session"
"""The only module that may import libsumo or traci."""
SUMO_FREE = ("io", "geo", "tracks", "safety")
"""Units that never import SUMO (neither ``citysim_twin.sumo`` nor sumolib/libsumo/traci)."""


@dataclass(frozen=True)
class Import:
    """One import statement's target, as written in ``path`` at ``line``."""

    importer: str          # dotted module name of the importing file
    target: str            # dotted module name imported (ours resolved to a module or package)
    path: Path
    line: int
    in_function: bool      # inside a def/lambda body (run only when called)
    dynamic: bool = False  # importlib.import_module / __import__ with a literal name

    @property
    def where(self) -> str:
        try:
            shown = self.path.relative_to(SRC.parents[1])
        except ValueError:
            shown = self.path
        return f"{shown}:{self.line}"


def module_files(root: Path) -> dict[str, Path]:
    """Dotted module name → file for every module under the package folder ``root``."""
    out = {}
    for path in sorted(root.rglob("*.py")):
        parts = list(path.relative_to(root.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
        out[".".join(parts)] = path
    return out


def _absolute(module: str, is_package: bool, node: ast.ImportFrom) -> str:
    """The absolute module an ``ImportFrom`` names (relative imports resolved)."""
    if not node.level:
        return node.module or ""
    base = module.split(".")
    base = base[: len(base) - node.level + (1 if is_package else 0)]
    return ".".join(base + ([node.module] if node.module else []))


def _literal_module(call: ast.Call) -> str | None:
    """The module name of ``importlib.import_module("x")`` / ``__import__("x")``; for an
    f-string, its literal start (``f"citysim_twin.commands.{name}"`` → ``citysim_twin.commands``)."""
    func = call.func
    name = func.attr if isinstance(func, ast.Attribute) else func.id if isinstance(func, ast.Name) else ""
    if name not in ("import_module", "__import__") or not call.args:
        return None
    arg = call.args[0]
    if isinstance(arg, ast.Constant) and isinstance(arg.value, str):
        return arg.value
    if isinstance(arg, ast.JoinedStr) and arg.values and isinstance(arg.values[0], ast.Constant):
        return str(arg.values[0].value).rstrip(".")
    return None


def is_ours(name: str) -> bool:
    """True for ``citysim_twin`` and its modules."""
    return name == PACKAGE or name.startswith(PACKAGE + ".")


class _ImportVisitor(ast.NodeVisitor):
    """Collects the imports of one module, noting those inside a function body."""

    def __init__(self, module: str, path: Path, modules: dict[str, Path]):
        self.module, self.path, self.modules = module, path, modules
        self.is_package = path.name == "__init__.py"
        self.depth = 0
        self.found: list[Import] = []

    def _add(self, target: str, node: ast.AST, *, dynamic: bool = False) -> None:
        self.found.append(Import(self.module, target, self.path, getattr(node, "lineno", 0),
                                 self.depth > 0, dynamic))

    def _ours(self, name: str) -> str:
        """Longest existing module of ours that ``name`` starts with (the name if none)."""
        parts = name.split(".")
        while parts and ".".join(parts) not in self.modules:
            parts.pop()
        return ".".join(parts) if parts else name

    def _function(self, node: ast.AST) -> None:
        self.depth += 1
        self.generic_visit(node)
        self.depth -= 1

    visit_FunctionDef = visit_AsyncFunctionDef = visit_Lambda = _function

    def visit_Import(self, node: ast.Import) -> None:
        for alias in node.names:
            self._add(self._ours(alias.name) if is_ours(alias.name) else alias.name, node)

    def visit_ImportFrom(self, node: ast.ImportFrom) -> None:
        base = _absolute(self.module, self.is_package, node)
        if not is_ours(base):
            self._add(base, node)
            return
        for alias in node.names:
            full = f"{base}.{alias.name}"
            self._add(full if full in self.modules else self._ours(base), node)

    def visit_Call(self, node: ast.Call) -> None:
        name = _literal_module(node)
        if name is not None and is_ours(name):
            self._add(self._ours(name), node, dynamic=True)
        self.generic_visit(node)


def read_imports(root: Path = SRC) -> tuple[dict[str, Path], list[Import]]:
    """Every module of the package at ``root`` and every import in it (parsed, not executed)."""
    modules = module_files(root)
    found: list[Import] = []
    for module, path in modules.items():
        visitor = _ImportVisitor(module, path, modules)
        visitor.visit(ast.parse(path.read_text(encoding="utf-8"), filename=str(path)))
        found += visitor.found
    return modules, found


def unit_of(module: str) -> str:
    """``citysim_twin.network.refine`` → ``network``; ``citysim_twin.geo`` → ``geo``."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else PACKAGE


def find_cycles(modules: dict[str, Path], imports: list[Import]) -> list[list[Import]]:
    """One import circle (as the list of edges that close it) per strongly connected component
    of the module graph with more than one module, or a module importing itself."""
    edges: dict[str, dict[str, Import]] = {m: {} for m in modules}
    for imp in imports:
        if imp.target in modules:
            edges[imp.importer].setdefault(imp.target, imp)
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    components: list[list[str]] = []

    def connect(v: str) -> None:  # Tarjan's algorithm (graphs here are small: recursion is fine)
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in edges[v]:
            if w not in index:
                connect(w)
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
            if len(comp) > 1 or v in edges[v]:
                components.append(sorted(comp))

    for v in sorted(edges):
        if v not in index:
            connect(v)
    cycles = []
    for comp in components:
        members = set(comp)
        start = comp[0]
        # breadth-first from start back to start inside the component: the shortest circle
        paths: dict[str, list[Import]] = {start: []}
        queue = [start]
        circle: list[Import] | None = None
        while queue and circle is None:
            v = queue.pop(0)
            for w, imp in sorted(edges[v].items()):
                if w == start:
                    circle = paths[v] + [imp]
                    break
                if w in members and w not in paths:
                    paths[w] = paths[v] + [imp]
                    queue.append(w)
        assert circle is not None
        cycles.append(circle)
    return cycles


def upward_imports(imports: list[Import]) -> list[str]:
    """Imports of a unit of a higher rank, or of the same rank without a listed permission."""
    bad = []
    for imp in imports:
        if not is_ours(imp.target):
            continue
        a, b = unit_of(imp.importer), unit_of(imp.target)
        if a == b or a not in LAYERS or b not in LAYERS:
            continue
        if LAYERS[b] > LAYERS[a]:
            bad.append(f"{imp.where}: {imp.importer} (rank {LAYERS[a]}) imports {imp.target} "
                       f"(rank {LAYERS[b]})")
        elif LAYERS[b] == LAYERS[a] and (a, b) not in SAME_RANK_ALLOWED:
            bad.append(f"{imp.where}: {imp.importer} imports {imp.target}, a unit of the same "
                       f"rank {LAYERS[a]} (not in SAME_RANK_ALLOWED)")
    return bad


@pytest.fixture(scope="module")
def graph() -> tuple[dict[str, Path], list[Import]]:
    return read_imports()


def _by_place(problem: str) -> tuple[str, int, str]:
    """Sort key of a ``path:line: message`` problem: by file, then by line number."""
    place, _, message = problem.partition(": ")
    path, _, line = place.rpartition(":")
    return (path, int(line), message) if line.isdigit() else (place, 0, message)


def _listing(problems: list[str], what: str, hint: str = "") -> str:
    """The failure message: how many ``what`` and each problem, sorted by place."""
    unique = sorted(set(problems), key=_by_place)
    listed = "\n".join(unique)
    return f"{len(unique)} {what}{hint}:\n{listed}"


def test_no_import_cycles(graph):
    modules, imports = graph
    problems = []
    for circle in find_cycles(modules, imports):
        chain = " -> ".join([circle[0].importer] + [imp.target for imp in circle])
        steps = "; ".join(f"{imp.where} imports {imp.target}" for imp in circle)
        problems.append(f"{chain}  ({steps})")
    assert not problems, _listing(problems, "import circle(s)")


def test_every_unit_has_a_rank(graph):
    modules, _ = graph
    missing = sorted({unit_of(m) for m in modules} - set(LAYERS))
    assert not missing, f"units without a rank in LAYERS ({__file__}): {missing}"


def test_imports_run_down_the_layers(graph):
    _, imports = graph
    problems = upward_imports(imports)
    assert not problems, _listing(problems, "import(s) up the layers",
                                  " (arrows run down only: move the shared piece down, or the "
                                  "caller up)")


def test_libsumo_and_traci_only_in_the_sumo_session(graph):
    _, imports = graph
    problems = [f"{imp.where}: {imp.importer} imports {imp.target}; only {SUMO_SESSION} may"
                for imp in imports
                if imp.target.split(".")[0] in ("libsumo", "traci") and imp.importer != SUMO_SESSION]
    assert not problems, _listing(problems, "import(s) of libsumo/traci outside the SUMO session")


def test_sumo_free_floors_import_no_sumo(graph):
    _, imports = graph
    problems = [f"{imp.where}: {imp.importer} imports {imp.target}; {unit_of(imp.importer)} "
                f"stays SUMO-free" for imp in imports
                if unit_of(imp.importer) in SUMO_FREE
                and (imp.target.split(".")[0] in ("sumolib", "libsumo", "traci")
                     or (is_ours(imp.target) and unit_of(imp.target) == "sumo"))]
    assert not problems, _listing(problems, "SUMO import(s) in io/, geo, tracks or safety/")


def test_own_modules_are_imported_at_module_top(graph):
    _, imports = graph
    problems = [f"{imp.where}: {imp.importer} imports {imp.target} "
                f"{'dynamically' if imp.dynamic else 'inside a function'}"
                for imp in imports if is_ours(imp.target) and (imp.in_function or imp.dynamic)]
    assert not problems, _listing(problems, "hidden import(s) of citysim_twin modules",
                                  " (import them at the module top; a circle that makes is a "
                                  "layering problem: move the shared piece down)")


# The checker itself, on a small package written here.

def _package(tmp_path: Path, files: dict[str, str]) -> Path:
    root = tmp_path / PACKAGE
    for name, text in files.items():
        path = root / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text, encoding="utf-8")
    return root


def test_checker_finds_a_circle_hidden_in_a_function(tmp_path):
    root = _package(tmp_path, {
        "__init__.py": "",
        "export/__init__.py": "",
        "export/a.py": "from citysim_twin.export.b import B\n",
        "export/b.py": "def f():\n    from citysim_twin.export import a\n    return a\n",
        "export/c.py": "import citysim_twin.export.a as a\n",
    })
    modules, imports = read_imports(root)
    cycles = find_cycles(modules, imports)
    assert [[(i.importer, i.target, i.line) for i in c] for c in cycles] == [[
        ("citysim_twin.export.a", "citysim_twin.export.b", 1),
        ("citysim_twin.export.b", "citysim_twin.export.a", 2)]]
    hidden = [i for i in imports if i.in_function]
    assert [(i.importer, i.target) for i in hidden] == [("citysim_twin.export.b", "citysim_twin.export.a")]


def test_checker_finds_upward_and_dynamic_imports(tmp_path):
    root = _package(tmp_path, {
        "__init__.py": "",
        "geo.py": "from citysim_twin.io import lanes\n",
        "io/__init__.py": "",
        "io/lanes.py": "import importlib\n\ndef f(n):\n"
                       "    return importlib.import_module(f'citysim_twin.io.{n}')\n",
        "sumo/__init__.py": "",
        "sumo/session.py": "import libsumo\n",
        "safety/__init__.py": "from .events import E\nimport sumolib\n",
        "safety/events.py": "E = 1\n",
    })
    _, imports = read_imports(root)
    assert [s.split(": ", 1)[1].split(" (")[0] for s in upward_imports(imports)] == [
        "citysim_twin.geo"]
    dynamic = [(i.importer, i.target, i.in_function) for i in imports if i.dynamic]
    assert dynamic == [("citysim_twin.io.lanes", "citysim_twin.io", True)]
    relative = [i.target for i in imports if i.importer == "citysim_twin.safety"]
    assert relative == ["citysim_twin.safety.events", "sumolib"]
