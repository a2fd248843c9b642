"""The package's import structure: no import cycles between modules, and imports point down the layers.

The import graph is read from the source with :mod:`ast` (nothing is imported to build it): every
``import`` and ``from … import`` of a ``sigmaslam`` module, at module level and inside functions
alike, relative imports resolved. Imports under ``if TYPE_CHECKING:`` are left out (they never run).
``from pkg import name`` is an edge to the module ``pkg.name`` when that is a module, else to
``pkg``. Importing ``a.b.c`` also runs ``a/__init__`` and ``a/b/__init__``, so the edge is also
drawn to those packages, except to the importer's own enclosing packages (they are already being
initialized when it runs). Imports through :func:`importlib.import_module` with a computed name
(the CLI's lazy subcommands, ``sigmaslam bench NAME``) are not seen; they point from the top layer
down anyway.

The layer table (:data:`LAYERS`) is defined here once; ``docs/architecture.md`` explains it.
Import lines in files that are being rewritten elsewhere are listed as known exceptions
(:data:`KNOWN_CYCLE_EDGES`, :data:`KNOWN_LAYER_VIOLATIONS`): the tests fail on any cycle or
violation that is not listed, and also on a listed one that no longer occurs, so the lists can only
shrink.
"""

from __future__ import annotations

import ast
import itertools
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

import pytest

import sigmaslam

PACKAGE = "sigmaslam"
SOURCE = Path(sigmaslam.__file__).resolve().parent

#: the layers, lowest first: a component (a subpackage, or a top-level module, by its name under
#: ``sigmaslam``) may import components of its own layer or of lower ones, never of higher ones.
#: ``""`` is the package root ``sigmaslam/__init__.py`` (``__version__``), at the bottom.
LAYERS: tuple[tuple[str, frozenset[str]], ...] = (
    # errors, named choices, configuration machinery, dense linear algebra, rotations
    ("base", frozenset({"", "errors", "choices", "config", "linalg", "geometry", "quantiles"})),
    ("support", frozenset({"compiled", "outputs", "jobs"})),  # numba kernels; result folders, JSON; job pools
    ("gaussian", frozenset({"gaussian"})),  # moment-matching rules
    ("filter", frozenset({"filter"})),  # predict / update / augment on (x, P) and index blocks
    ("slam", frozenset({"slam"})),  # state layout, engine, association, models
    ("readers and metrics", frozenset({"datasets", "eval"})),  # files and synthetic data; errors, PCRB
    ("front ends", frozenset({"features", "sim"})),  # plane extraction; the 2D simulator and its study
    ("pipeline", frozenset({"pipeline"})),  # planar and 2D SLAM runs, their result folders
    ("results", frozenset({"report", "reference"})),  # HTML report; GTSAM smoothing reference of a run
    ("benchmarks", frozenset({"benchmarks"})),
    ("app", frozenset({"cli", "data", "__main__"})),  # the command line (and python -m); the example data
)

#: import edges (importer, imported) that close a cycle and sit in files other engineers are
#: rewriting: the value names the import line, e.g.
#: ``("sigmaslam.pipeline.stream", "sigmaslam.pipeline.run"): "pipeline/stream.py:74 from .run import …"``.
#: Remove an entry when its import goes. Empty: the cycle there was (pipeline.run <-> pipeline.stream)
#: is broken, and the files being rewritten close none.
KNOWN_CYCLE_EDGES: dict[tuple[str, str], str] = {}

#: import edges (importer, imported) that point up the layers, in files being rewritten elsewhere.
KNOWN_LAYER_VIOLATIONS: dict[tuple[str, str], str] = {}


@dataclass(frozen=True)
class Import:
    """One import statement that makes ``importer`` load ``imported``."""

    importer: str
    imported: str
    path: str
    line: int
    text: str
    lazy: bool  # inside a function

    def where(self) -> str:
        return f"{self.path}:{self.line}: {self.text}" + ("  (in a function)" if self.lazy else "")


# --------------------------------------------------------------------------- building the graph


def module_files(root: Path, package: str = PACKAGE) -> dict[str, tuple[Path, bool]]:
    """``{dotted module name: (file, is a package __init__)}`` of every ``.py`` file under ``root``."""
    out = {}
    for path in sorted(root.rglob("*.py")):
        parts = [package, *path.relative_to(root).with_suffix("").parts]
        is_package = parts[-1] == "__init__"
        if is_package:
            parts = parts[:-1]
        out[".".join(parts)] = (path, is_package)
    return out


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def _statements(tree: ast.AST):
    """``(import node, inside a function)`` for every executed import (``TYPE_CHECKING`` bodies skipped)."""
    stack: list[tuple[ast.AST, bool]] = [(tree, False)]
    while stack:
        node, lazy = stack.pop()
        if isinstance(node, ast.Import | ast.ImportFrom):
            yield node, lazy
            continue
        if isinstance(node, ast.If) and _is_type_checking(node.test):
            children = node.orelse
        else:
            children = list(ast.iter_child_nodes(node))
        inner = lazy or isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.Lambda)
        stack.extend((c, inner) for c in children)


def _absolute(module: str, is_package: bool, node: ast.ImportFrom) -> str:
    if node.level == 0:
        return node.module or ""
    base = module.split(".") if is_package else module.split(".")[:-1]
    if node.level > 1:
        base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def _with_parents(target: str, importer: str, modules: dict, package: str) -> list[str]:
    """``target`` and the packages its import initializes that are not the importer's own."""
    parts = target.split(".")
    own = {".".join(importer.split(".")[:k]) for k in range(1, importer.count(".") + 2)}
    chain = [".".join(parts[:k]) for k in range(1, len(parts) + 1)]
    return [m for m in chain if m in modules and m not in own and m != package]


def import_graph(root: Path = SOURCE, package: str = PACKAGE) -> dict[str, dict[str, list[Import]]]:
    """``graph[importer][imported]``: the import statements by which module ``importer`` loads
    module ``imported`` (both inside ``package``)."""
    modules = module_files(root, package)
    graph: dict[str, dict[str, list[Import]]] = {m: defaultdict(list) for m in modules}
    for module, (path, is_package) in modules.items():
        source = path.read_text(encoding="utf-8")
        rel = str(path.relative_to(root.parent))
        for node, lazy in _statements(ast.parse(source, filename=str(path))):
            if isinstance(node, ast.Import):
                targets = [alias.name for alias in node.names]
            else:
                base = _absolute(module, is_package, node)
                targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in modules else base for a in node.names]
            text = ast.get_source_segment(source, node) or ast.unparse(node)
            text = " ".join(text.split())
            for target in targets:
                if target != package and not target.startswith(package + "."):
                    continue
                for imported in _with_parents(target, module, modules, package):
                    if imported == module:
                        continue
                    edges = graph[module][imported]
                    imp = Import(module, imported, rel, node.lineno, text, lazy)
                    if imp not in edges:
                        edges.append(imp)
    return graph


def edges_of(graph) -> set[tuple[str, str]]:
    return {(a, b) for a, targets in graph.items() for b in targets}


# --------------------------------------------------------------------------- cycles


def strongly_connected(nodes, edges: set[tuple[str, str]]) -> list[set[str]]:
    """The strongly connected components with more than one node (Tarjan, iterative)."""
    succ = defaultdict(list)
    for a, b in sorted(edges):
        succ[a].append(b)
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    on_stack: set[str] = set()
    stack: list[str] = []
    out = []
    counter = 0
    for start in sorted(nodes):
        if start in index:
            continue
        work = [(start, iter(succ[start]))]
        index[start] = low[start] = counter
        counter += 1
        stack.append(start)
        on_stack.add(start)
        while work:
            v, it = work[-1]
            for w in it:
                if w not in index:
                    index[w] = low[w] = counter
                    counter += 1
                    stack.append(w)
                    on_stack.add(w)
                    work.append((w, iter(succ[w])))
                    break
                if w in on_stack:
                    low[v] = min(low[v], index[w])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[v])
                if low[v] == index[v]:
                    comp = set()
                    while True:
                        w = stack.pop()
                        on_stack.discard(w)
                        comp.add(w)
                        if w == v:
                            break
                    if len(comp) > 1:
                        out.append(comp)
    return out


def shortest_cycle(component: set[str], edges: set[tuple[str, str]]) -> list[str]:
    """A shortest cycle through the first node of ``component``: ``[m0, m1, …, m0]`` (BFS)."""
    succ = defaultdict(list)
    for a, b in sorted(edges):
        if a in component and b in component:
            succ[a].append(b)
    start = min(component)
    parent = {start: None}
    queue = [start]
    for v in queue:
        for w in succ[v]:
            if w == start:
                path = [v]
                while parent[path[-1]] is not None:
                    path.append(parent[path[-1]])
                return [*reversed(path), start]
            if w not in parent:
                parent[w] = v
                queue.append(w)
    raise AssertionError(f"no cycle through {start}")  # a component always has one


def describe_cycle(cycle: list[str], graph) -> str:
    lines = [" -> ".join(cycle)]
    for a, b in itertools.pairwise(cycle):
        lines += [f"    {a} -> {b}: {imp.where()}" for imp in graph[a][b]]
    return "\n".join(lines)


def cycles_report(graph, ignore: set[tuple[str, str]] = frozenset()) -> list[str]:
    """One described cycle per strongly connected component of the graph without ``ignore``."""
    edges = edges_of(graph) - set(ignore)
    return [describe_cycle(shortest_cycle(c, edges), graph) for c in strongly_connected(graph, edges)]


# --------------------------------------------------------------------------- layers


def component(module: str, package: str = PACKAGE) -> str:
    """``sigmaslam.slam.engine`` -> ``slam``; ``sigmaslam.filter`` -> ``filter``; the root -> ``""``."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else ""


def layer_of(layers=LAYERS) -> dict[str, int]:
    """``{component: its layer's index}``, lowest layer 0."""
    rank = {}
    for k, (_, members) in enumerate(layers):
        for name in members:
            assert name not in rank, f"{name!r} is in two layers"
            rank[name] = k
    return rank


def layer_violations(graph, layers=LAYERS) -> dict[tuple[str, str], list[Import]]:
    """Imports that point to a higher layer, by (importer, imported) module."""
    rank = layer_of(layers)
    return {(a, b): imps for a, targets in graph.items() for b, imps in targets.items()
            if rank[component(b)] > rank[component(a)]}


def stale_cycle_exceptions(graph, known) -> list[tuple[str, str]]:
    """Listed cycle-closing imports that are no import any more, or no longer on a cycle."""
    edges = edges_of(graph)
    components = strongly_connected(graph, edges)
    return [(a, b) for a, b in known if (a, b) not in edges or not any(a in c and b in c for c in components)]


def stale_layer_exceptions(graph, known, layers=LAYERS) -> list[tuple[str, str]]:
    """Listed imports up the layers that no longer occur."""
    current = layer_violations(graph, layers)
    return [edge for edge in known if edge not in current]


# --------------------------------------------------------------------------- the tests


@pytest.fixture(scope="module")
def graph():
    return import_graph()


def test_the_graph_sees_module_level_function_level_and_relative_imports(graph):
    # known facts of the source, one of each kind, so that a broken parser cannot pass silently
    assert "sigmaslam.gaussian.base" in graph["sigmaslam.filter"]  # from .gaussian.base import …
    assert "sigmaslam.compiled" in graph["sigmaslam.gaussian.base"]  # from .. import compiled
    assert any(i.lazy for i in graph["sigmaslam.outputs"]["sigmaslam.compiled"])  # in software_versions
    assert "sigmaslam.gaussian" in graph["sigmaslam.filter"]  # the package whose __init__ runs
    assert "sigmaslam.datasets" in graph["sigmaslam.features.extract"]  # from ..datasets.scan runs it too
    assert "sigmaslam.sim" not in graph["sigmaslam.sim.study"]  # not its own package


def test_every_component_has_a_layer(graph):
    rank = layer_of()
    missing = sorted({component(m) for m in graph} - set(rank))
    assert not missing, f"place these in LAYERS (tests/test_architecture.py, docs/architecture.md): {missing}"
    unused = sorted(set(rank) - {component(m) for m in graph})
    assert not unused, f"LAYERS names components that do not exist: {unused}"


def test_the_layer_map_of_the_package_and_of_the_docs_match_the_table():
    rank = layer_of()
    doc_map = {name for name in rank if name}
    words = set(sigmaslam.__doc__.replace(",", " ").split())
    assert doc_map <= words, f"sigmaslam/__init__.py's layer map misses {sorted(doc_map - words)}"
    doc = Path(__file__).resolve().parents[1] / "docs" / "architecture.md"
    if not doc.is_file():  # an installed package tested without its repository
        pytest.skip("docs/architecture.md is not beside the tests")
    rows = {}
    for line in doc.read_text(encoding="utf-8").splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if line.startswith("| ") and len(cells) >= 2 and cells[0] in {n for n, _ in LAYERS}:
            rows[cells[0]] = {w.strip("`(),") for w in cells[1].split() if w.startswith("`")}
    for name, members in LAYERS:
        assert name in rows, f"docs/architecture.md's layer table has no row {name!r}"
        listed = {m for m in rows[name] if m in rank}
        assert listed == members - {""}, f"docs/architecture.md, layer {name!r}: {sorted(listed)}"


def test_no_import_cycles(graph):
    found = cycles_report(graph, ignore=set(KNOWN_CYCLE_EDGES))
    assert not found, "import cycles between modules:\n" + "\n".join(found)


def test_known_cycle_exceptions_still_occur(graph):
    """Each listed exception must still be an import that closes a cycle, else delete it from the list."""
    stale = [f"{a} -> {b} ({KNOWN_CYCLE_EDGES[a, b]})"
             for a, b in stale_cycle_exceptions(graph, KNOWN_CYCLE_EDGES)]
    assert not stale, "no longer a cycle, remove from KNOWN_CYCLE_EDGES:\n" + "\n".join(stale)


def test_imports_point_down_the_layers(graph):
    names = [name for name, _ in LAYERS]
    rank = layer_of()
    bad = {edge: imps for edge, imps in layer_violations(graph).items() if edge not in KNOWN_LAYER_VIOLATIONS}
    lines = [f"{a} (layer '{names[rank[component(a)]]}') imports {b} (layer '{names[rank[component(b)]]}'):\n"
             + "\n".join(f"    {i.where()}" for i in imps) for (a, b), imps in sorted(bad.items())]
    assert not bad, "imports up the layers:\n" + "\n".join(lines)


def test_known_layer_violations_still_occur(graph):
    stale = [f"{a} -> {b} ({KNOWN_LAYER_VIOLATIONS[a, b]})"
             for a, b in stale_layer_exceptions(graph, KNOWN_LAYER_VIOLATIONS)]
    assert not stale, "no longer a violation, remove from KNOWN_LAYER_VIOLATIONS:\n" + "\n".join(stale)


def test_exceptions_are_edges_of_the_source(graph):
    edges = edges_of(graph)
    unknown = [e for e in [*KNOWN_CYCLE_EDGES, *KNOWN_LAYER_VIOLATIONS] if e not in edges]
    assert not unknown, f"listed exceptions that are no import of the source: {unknown}"


# --------------------------------------------------------------------------- self-test on synthetic source


def _write(root: Path, files: dict[str, str]) -> Path:
    for name, text in files.items():
        path = root / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text, encoding="utf-8")
    return root


def test_self_test_finds_a_cycle_through_a_function_level_relative_import(tmp_path):
    root = _write(tmp_path / "pkg", {
        "__init__.py": "",
        "low.py": "import os\n",
        "sub/__init__.py": "from .a import f\n",
        "sub/a.py": "from ..low import os\nfrom . import b\n\ndef f():\n    return b\n",
        "sub/b.py": "def g():\n    from .a import f\n    return f\n",
        "typed.py": "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from .sub import a\n",
    })
    g = import_graph(root, "pkg")
    assert set(g["pkg.sub.a"]) == {"pkg.low", "pkg.sub.b"}
    assert [i.lazy for i in g["pkg.sub.b"]["pkg.sub.a"]] == [True]
    assert g["pkg.typed"] == {}  # TYPE_CHECKING imports are not executed
    found = cycles_report(g)
    assert len(found) == 1 and found[0].splitlines()[0] == "pkg.sub.a -> pkg.sub.b -> pkg.sub.a"
    assert "pkg/sub/b.py:2: from .a import f  (in a function)" in found[0]
    assert cycles_report(g, ignore={("pkg.sub.b", "pkg.sub.a")}) == []


def test_self_test_counts_the_packages_an_import_initializes(tmp_path):
    # x imports y.inner, which runs y/__init__, which imports x: a real cycle with no direct back edge
    root = _write(tmp_path / "pkg", {
        "__init__.py": "",
        "x.py": "import pkg.y.inner\n",
        "y/__init__.py": "from .. import x\n",
        "y/inner.py": "",
    })
    g = import_graph(root, "pkg")
    assert set(g["pkg.x"]) == {"pkg.y", "pkg.y.inner"}
    assert cycles_report(g)[0].splitlines()[0] == "pkg.x -> pkg.y -> pkg.x"


def test_self_test_finds_an_import_up_the_layers(tmp_path):
    root = _write(tmp_path / "sigmaslam", {
        "__init__.py": "",
        "geometry.py": "from .slam import engine\n",
        "slam/__init__.py": "",
        "slam/engine.py": "from ..geometry import rot\n",
    })
    g = import_graph(root, "sigmaslam")
    layers = (("base", frozenset({"", "geometry"})), ("slam", frozenset({"slam"})))
    assert set(layer_violations(g, layers)) == {("sigmaslam.geometry", "sigmaslam.slam.engine"),
                                                ("sigmaslam.geometry", "sigmaslam.slam")}


def test_self_test_known_exceptions_hide_only_themselves_and_go_stale(tmp_path):
    files = {"__init__.py": "", "a.py": "from . import b\n", "b.py": "from . import a\n",
             "c.py": "from . import d\n", "d.py": ""}
    g = import_graph(_write(tmp_path / "v1" / "pkg", files), "pkg")
    known = {("pkg.b", "pkg.a"): "b.py:1"}
    assert cycles_report(g, ignore=set(known)) == [] and stale_cycle_exceptions(g, known) == []
    # a new cycle next to the listed one is reported
    g = import_graph(_write(tmp_path / "v2" / "pkg", {**files, "d.py": "from . import c\n"}), "pkg")
    assert [r.splitlines()[0] for r in cycles_report(g, ignore=set(known))] == ["pkg.c -> pkg.d -> pkg.c"]
    # the listed import fixed: the exception is stale
    g = import_graph(_write(tmp_path / "v3" / "pkg", {**files, "b.py": ""}), "pkg")
    assert stale_cycle_exceptions(g, known) == [("pkg.b", "pkg.a")]
    # ... and so is a listed layer violation that went away
    layers = (("low", frozenset({"", "d", "b"})), ("high", frozenset({"a", "c"})))
    assert stale_layer_exceptions(g, {("pkg.b", "pkg.a"): "b.py:1"}, layers) == [("pkg.b", "pkg.a")]
    assert set(layer_violations(import_graph(tmp_path / "v1" / "pkg", "pkg"), layers)) == {("pkg.b", "pkg.a")}
