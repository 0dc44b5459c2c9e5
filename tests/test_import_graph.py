"""The import graph between sbmvtrack's packages and between its modules: no cycle, and every import in
the pipeline's direction.

Nodes are the subpackages (``foundation``, ``models``, ``energy``, ``losses``, ``data``, ``training``,
``tracking``, ``evaluation``, ``analysis``, ``apps``, ``commands``) and the top-level ``cli``. Every
``import`` statement counts, function-level ones included, read with :mod:`ast` (nothing is imported).
``ALLOWED`` is the intended direction of docs/architecture.md written out: models -> losses -> data ->
training and models -> tracking -> evaluation -> analysis, the foundation below everything, the apps and
commands on top. The same edges between single modules (``sbmvtrack.analysis.report`` ->
``sbmvtrack.analysis.plots``) must hold no cycle either: a
cycle hidden by an import inside a function is still one.
"""

from __future__ import annotations

import ast
import functools
import re
from collections import defaultdict
from collections.abc import Callable
from pathlib import Path

import sbmvtrack

ROOT = Path(sbmvtrack.__file__).parent
PACKAGE = "sbmvtrack"

_FOUNDATION = {"foundation"}  # errors, config, paths, fileio, runtime, lifetime, preflight, timing, identity
_MODEL_LEVEL = _FOUNDATION | {"models", "energy"}
_PIPELINE = _MODEL_LEVEL | {"losses", "data", "training", "tracking", "evaluation", "analysis"}

# node -> the nodes it may import. A node missing here fails the test: a new package gets its place.
# Inside a node (the foundation's modules, the apps) the order is left to the module-level cycle check.
ALLOWED: dict[str, set[str]] = {
    "sbmvtrack": {"tracking"},  # the package's __init__: the public API, loaded lazily from tracking
    "foundation": set(),  # imported by everything, imports none of the packages
    # model level: the network (and its checkpoint format), and its energy accounting; models imports
    # only the foundation
    "models": _FOUNDATION,
    "energy": _FOUNDATION | {"models"},
    # learning: models -> losses -> data -> training (data needs nothing from losses)
    "losses": _MODEL_LEVEL,
    "data": _FOUNDATION,
    "training": _MODEL_LEVEL | {"losses", "data"},
    # inference: models -> tracking -> evaluation (running trackers) -> analysis (scoring what they wrote);
    # none of them imports training
    "tracking": _MODEL_LEVEL | {"data"},
    "evaluation": _MODEL_LEVEL | {"data", "tracking"},
    "analysis": _MODEL_LEVEL | {"data", "evaluation"},
    # the applications: the experiment steps the demo and the study share, the demo, the study (it reuses
    # the demo's recipe) and the profile report
    "apps": _PIPELINE,
    # the commands use everything below; the command line only parses, calls a command and reports errors
    "commands": _PIPELINE | {"apps"},
    "cli": _FOUNDATION | {"commands", "data", "tracking"},
}

_MODULE_NAME = re.compile(rf"^{PACKAGE}(\.\w+)+(:\w+)?$")


def _module_of(path: Path) -> str:
    parts = path.relative_to(ROOT.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {_module_of(p): p for p in sorted(ROOT.rglob("*.py"))}


def node_of(module: str) -> str:
    """'sbmvtrack.models.fuse' -> 'models', 'sbmvtrack.foundation.config' -> 'config', 'sbmvtrack' -> 'sbmvtrack'."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else parts[0]


def _known(module: str) -> str:
    """The longest prefix of a dotted name that is one of the package's modules (the rest is an attribute)."""
    while module not in MODULES and "." in module:
        module = module.rpartition(".")[0]
    return module


def _imported(node: ast.Import | ast.ImportFrom, module: str, is_package: bool,
              known: Callable[[str], str] = _known) -> list[str]:
    """The modules one import statement in ``module`` reads (relative imports resolved)."""
    if isinstance(node, ast.Import):
        return [known(alias.name) for alias in node.names]
    base = node.module or ""
    if node.level:
        here = module.split(".") if is_package else module.split(".")[:-1]
        anchor = ".".join(here[: len(here) - node.level + 1])
        base = f"{anchor}.{base}" if base else anchor
    return [known(f"{base}.{alias.name}") for alias in node.names]


def import_targets(tree: ast.AST, module: str, is_package: bool = False,
                   known: Callable[[str], str] = _known) -> list[tuple[int, str]]:
    """(line, imported module) of every import statement anywhere in ``tree``, function bodies included;
    ``known`` maps a dotted name to the module it reads."""
    found = {(node.lineno, target) for node in ast.walk(tree) if isinstance(node, (ast.Import, ast.ImportFrom))
             for target in _imported(node, module, is_package, known)}
    return sorted(found)


Edge = tuple[str, str]


@functools.cache
def _parse(path: Path) -> ast.AST:
    return ast.parse(path.read_text(encoding="utf-8"), str(path))


@functools.cache
def static_edges() -> dict[Edge, list[str]]:
    """(importer node, imported node) -> 'file:line imports module' of each import between two nodes."""
    edges: dict[Edge, list[str]] = defaultdict(list)
    for module, path in MODULES.items():
        for line, target in import_targets(_parse(path), module, path.name == "__init__.py"):
            if target.split(".")[0] == PACKAGE and node_of(target) != node_of(module):
                where = f"{path.relative_to(ROOT.parent)}:{line} imports {target}"
                edges[node_of(module), node_of(target)].append(where)
    return edges


@functools.cache
def named_edges() -> dict[Edge, list[str]]:
    """Modules named by a string literal ('sbmvtrack.x.y' or 'sbmvtrack.x.y:attr', for importlib): lazy
    imports that the import statements do not show."""
    edges: dict[Edge, list[str]] = defaultdict(list)
    for module, path in MODULES.items():
        for node in ast.walk(_parse(path)):
            if isinstance(node, ast.Constant) and isinstance(node.value, str) and _MODULE_NAME.match(node.value):
                target = node.value.partition(":")[0]
                if target in MODULES and node_of(target) != node_of(module):
                    where = f"{path.relative_to(ROOT.parent)}:{node.lineno} names '{node.value}'"
                    edges[node_of(module), node_of(target)].append(where)
    return edges


def module_edges(modules: dict[str, Path]) -> dict[Edge, list[str]]:
    """(importer module, imported module) -> 'file:line' of each import between two of ``modules``."""
    edges: dict[Edge, list[str]] = defaultdict(list)
    for module, path in modules.items():
        known = functools.partial(_known_in, modules=modules)
        for line, target in import_targets(_parse(path), module, path.name == "__init__.py", known):
            if target in modules and target != module:
                edges[module, target].append(f"{path.name}:{line}")
    return edges


def _known_in(module: str, modules: dict[str, Path]) -> str:
    while module not in modules and "." in module:
        module = module.rpartition(".")[0]
    return module




def _reachable(graph: dict[str, set[str]], start: str) -> set[str]:
    seen, todo = set(), [start]
    while todo:
        for nxt in graph.get(todo.pop(), ()):
            if nxt not in seen:
                seen.add(nxt)
                todo.append(nxt)
    return seen


def _shortest_cycle(graph: dict[str, set[str]], start: str) -> list[str]:
    """start -> ... -> start, breadth first."""
    paths, seen = [[start]], {start}
    while paths:
        path = paths.pop(0)
        for nxt in sorted(graph.get(path[-1], ())):
            if nxt == start:
                return path + [start]
            if nxt not in seen:
                seen.add(nxt)
                paths.append(path + [nxt])
    return []


def cycle_groups(edges: dict[Edge, list[str]]) -> list[tuple[set[str], list[str]]]:
    """Each group of mutually dependent nodes (a strongly connected component), with its shortest cycle
    through the group's first node."""
    graph: dict[str, set[str]] = defaultdict(set)
    for a, b in edges:
        graph[a].add(b)
    reach = {n: _reachable(graph, n) for n in list(graph)}
    found, covered = [], set()
    for n in sorted(graph):
        if n in reach[n] and n not in covered:
            group = {m for m in reach[n] if n in reach.get(m, set())}
            covered |= group
            found.append((group, _shortest_cycle(graph, n)))
    return found


def _describe(edge_list: list[Edge], edges: dict[Edge, list[str]]) -> str:
    return "\n".join(f"  {a} -> {b}:\n" + "\n".join(f"      {w}" for w in edges[a, b]) for a, b in edge_list)


def _describe_group(group: set[str], cycle: list[str], edges: dict[Edge, list[str]]) -> str:
    inside = sorted(e for e in edges if e[0] in group and e[1] in group)
    return f"{' -> '.join(cycle)} (all edges among {', '.join(sorted(group))}):\n" + _describe(inside, edges)


def test_every_module_has_a_place_in_the_layers():
    unplaced = sorted({node_of(m) for m in MODULES} - set(ALLOWED))
    assert not unplaced, f"add {unplaced} to ALLOWED in {Path(__file__).name} (which nodes may each import)"


def test_no_import_cycle_between_packages():
    edges = static_edges()
    found = cycle_groups(edges)
    report = "\n".join(_describe_group(group, cycle, edges) for group, cycle in found)
    assert not found, "import cycles between packages:\n" + report


def test_no_import_cycle_between_modules():
    edges = module_edges(MODULES)
    found = list(cycle_groups(edges))
    report = "\n".join(_describe_group(group, cycle, edges) for group, cycle in found)
    assert not found, "import cycles between modules:\n" + report


def _package(folder: Path, sources: dict[str, str]) -> dict[str, Path]:
    """A package ``pkg`` of the given module sources under ``folder``: module name -> path."""
    package = folder / "pkg"
    package.mkdir()
    for stem, text in sources.items():
        (package / f"{stem}.py").write_text(text)
    return {f"pkg.{p.stem}" if p.stem != "__init__" else "pkg": p for p in package.glob("*.py")}


def test_the_module_cycle_check_sees_a_cycle_hidden_in_a_function(tmp_path):
    modules = _package(tmp_path, {"__init__": "", "a": "from pkg import b\n", "b": "def f():\n    from .c import g\n",
                                  "c": "import pkg.a\n", "d": "from pkg.a import x\n"})
    groups = cycle_groups(module_edges(modules))
    assert groups == [({"pkg.a", "pkg.b", "pkg.c"}, ["pkg.a", "pkg.b", "pkg.c", "pkg.a"])]


def test_imports_follow_the_pipeline_direction():
    edges = static_edges()
    forbidden = sorted(e for e in edges if e[1] not in ALLOWED.get(e[0], set()))
    assert not forbidden, "imports against the layer direction (ALLOWED):\n" + _describe(forbidden, edges)


def test_modules_named_for_a_lazy_import_follow_the_pipeline_direction():
    edges = named_edges()
    forbidden = sorted(e for e in edges if e[1] not in ALLOWED.get(e[0], set()))
    assert not forbidden, "modules named by string against the layer direction:\n" + _describe(forbidden, edges)


def test_the_graph_reader_sees_relative_function_level_and_named_imports():
    source = ("import torch\nfrom ..foundation import config\n\n"
              "def f():\n    from ..models.fuse import fuse_for_inference\n")
    assert import_targets(ast.parse(source), "sbmvtrack.data.loader") == [
        (1, "torch"), (2, "sbmvtrack.foundation.config"), (5, "sbmvtrack.models.fuse")]
    assert import_targets(ast.parse("from .writer import MANIFEST"), "sbmvtrack.data.synthetic", True) == [
        (1, "sbmvtrack.data.synthetic.writer")]
    assert ("training", "losses") in static_edges()
    assert any("commands.data" in w for w in named_edges()["cli", "commands"])  # 'sbmvtrack.commands.data'
    graph = {("a", "b"): [], ("b", "c"): [], ("c", "a"): [], ("c", "d"): [], ("d", "e"): []}
    assert cycle_groups(graph) == [({"a", "b", "c"}, ["a", "b", "c", "a"])]


def _defined_at_top(tree: ast.Module) -> set[str]:
    """The names a module defines itself: functions, classes and assignments at its top level."""
    names: set[str] = set()
    for node in tree.body:
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            names.add(node.name)
        elif isinstance(node, (ast.Assign, ast.AnnAssign, ast.AugAssign)):
            targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            names |= {n.id for t in targets for n in ast.walk(t) if isinstance(n, ast.Name)}
    return names


def reexported_imports(modules: dict[str, Path]) -> list[str]:
    """'file:line imports NAME from MODULE' for each name taken from a module (not a package's
    ``__init__``, the package's public API) that does not define it but only imports it itself."""
    found = []
    for module, path in modules.items():
        for node in ast.walk(_parse(path)):
            if not isinstance(node, ast.ImportFrom):
                continue
            base = _imported(node, module, path.name == "__init__.py", lambda m: m)[0].rpartition(".")[0]
            source = modules.get(base)
            if source is None or source.name == "__init__.py":
                continue
            defined = _defined_at_top(_parse(source))
            found += [f"{path}:{node.lineno} imports {a.name} from {base}"
                      for a in node.names if a.name not in defined and f"{base}.{a.name}" not in modules]
    return found


def test_every_name_is_imported_from_its_home():
    found = reexported_imports(MODULES)
    assert not found, "names imported through a module that only re-exports them:\n" + "\n".join(found)


def test_the_reexport_check_sees_a_name_passed_on(tmp_path):
    modules = _package(tmp_path, {"__init__": "from .home import thing\n", "home": "def thing():\n    pass\n",
                                  "relay": "from pkg.home import thing\n",
                                  "user": "from pkg.relay import thing\nfrom pkg import thing as t\n"
                                          "from .home import thing\n"})
    assert [line.rpartition(":")[2] for line in reexported_imports(modules)] == ["1 imports thing from pkg.relay"]
