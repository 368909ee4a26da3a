"""The package's import graph has no cycles and no layer imports a higher one.

The graph is read from the source with :mod:`ast` (nothing is imported), so an import
inside a function or under ``if TYPE_CHECKING:`` counts as much as one at the top: a
lazy import hides a dependency from the interpreter's start-up order, not from the
design. The check is the layers contract of import-linter, plus a cycle check over the
modules, plus a list of external packages some layers must never import.

To place a new module, add its dotted prefix to :data:`LAYERS` (the longest matching
prefix decides); a module that matches none fails :func:`test_every_module_has_a_layer`.
"""

from __future__ import annotations

import ast
from collections.abc import Iterable, Mapping
from pathlib import Path

import pytest

PACKAGE = "lightproto"
PACKAGE_DIR = Path(__file__).resolve().parents[1] / PACKAGE

#: Module prefix -> layer, bottom (0) to top. A module may import its own layer and those
#: below it; never a higher one. Within a layer, the cycle check keeps siblings apart.
LAYERS: dict[str, int] = {
    # 0: no lightproto imports but each other: array aliases, errors and validation, helpers
    "lightproto._typing": 0,
    "lightproto.errors": 0,
    "lightproto.validation": 0,
    "lightproto._scoped": 0,
    "lightproto._pipeline": 0,
    # 1: pure geometry; bytes in and out (images, EXIF tags, atomic writes)
    "lightproto.geometry": 1,
    "lightproto.io": 1,
    "lightproto._io": 1,
    # 2: the camera and the small value types
    "lightproto.camera": 2,
    "lightproto.types": 2,
    "lightproto.imageio": 2,
    # 3: numpy building blocks
    "lightproto.prototypes": 3,
    "lightproto.matching": 3,
    "lightproto.rasterize": 3,
    "lightproto.metrics": 3,
    "lightproto.solvers": 3,
    "lightproto.calibration": 3,
    "lightproto.verification": 3,  # what a 2D detector says about a 3D detection's box (numpy only)
    "lightproto.testing": 3,
    # 4: torch backends; datasets
    "lightproto.features": 4,
    "lightproto.data": 4,
    "lightproto.testing.datasets": 4,  # tiny NOCS datasets, written with lightproto.data
    # 5: model files
    "lightproto.modelfile": 5,
    # 6: the detector and what uses it
    "lightproto.detector": 6,
    "lightproto.evaluation": 6,
    "lightproto.viz": 6,
    # 7: training (it validates with the detector and calibrates with the evaluation)
    "lightproto.training": 7,
    "lightproto.losses": 7,  # the old path: a re-export of lightproto.training.losses
    "lightproto.testing.models": 7,  # tiny model files: a backend, a bank and build_model_file
    # 8: the command line and the public package
    "lightproto.commands": 8,
    "lightproto.cli": 8,
    "lightproto": 8,
}

#: Module prefix -> external top-level packages it must never import (not even lazily).
FORBIDDEN_EXTERNAL: dict[str, tuple[str, ...]] = {
    "lightproto.solvers": ("torch", "torchvision"),
    "lightproto.verification": ("torch",),
}


# ----------------------------------------------------------------------------- the checker


def module_name(path: Path, root: Path, package: str) -> str:
    """Dotted name of the module in ``path`` (a ``.py`` file under the package folder ``root``)."""
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join([package, *parts])


def _resolve(module: str, is_package: bool, level: int, target: str | None) -> str:
    """Absolute name of the module a relative ``from`` import at ``level`` names."""
    if level == 0:
        return target or ""
    base = module.split(".") if is_package else module.split(".")[:-1]
    base = base[: len(base) - (level - 1)] if level > 1 else base
    return ".".join([*base, target] if target else base)


def import_graph(root: Path, package: str) -> tuple[dict[str, set[str]], dict[str, set[str]]]:
    """The import graph of a package folder, read with ``ast`` (no module is imported).

    Every ``import`` and ``from ... import`` statement counts, wherever it is (module
    level, functions, ``TYPE_CHECKING`` blocks). ``from pkg import name`` is an edge to
    ``pkg.name`` where that is a module of the package, else to ``pkg``.

    Args:
        root: the package folder (holding ``__init__.py``).
        package: its import name.

    Returns:
        ``(internal, external)``: module -> the package's modules it imports, and module ->
        the top-level names of other packages it imports.
    """
    files = {module_name(p, root, package): p for p in sorted(root.rglob("*.py"))}
    internal: dict[str, set[str]] = {m: set() for m in files}
    external: dict[str, set[str]] = {m: set() for m in files}

    def add(src: str, name: str) -> None:
        if name == package or name.startswith(package + "."):
            # the longest prefix that is a module of the package (``a.b.c`` of a function ``c`` is ``a.b``)
            while name not in files and "." in name:
                name = name.rsplit(".", 1)[0]
            if name in files and name != src:
                internal[src].add(name)
        else:
            external[src].add(name.split(".")[0])

    for mod, path in files.items():
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        is_package = path.name == "__init__.py"
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                for alias in node.names:
                    add(mod, alias.name)
            elif isinstance(node, ast.ImportFrom):
                if node.module == "__future__":
                    continue
                base = _resolve(mod, is_package, node.level, node.module)
                for alias in node.names:
                    sub = f"{base}.{alias.name}"
                    add(mod, sub if sub in files else base)
    return internal, external


def find_cycles(graph: Mapping[str, Iterable[str]]) -> list[list[str]]:
    """One cycle ``[a, b, ..., a]`` per strongly connected component of more than one module.

    Tarjan's algorithm (iterative), then a shortest cycle through the component's first
    module by breadth-first search, so that the report names a concrete import chain.
    """
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    on_stack: set[str] = set()
    stack: list[str] = []
    components: list[list[str]] = []
    counter = 0
    for start in sorted(graph):
        if start in index:
            continue
        work: list[tuple[str, Iterable[str]]] = [(start, iter(sorted(graph.get(start, ()))))]
        index[start] = low[start] = counter
        counter += 1
        stack.append(start)
        on_stack.add(start)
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
                    m = stack.pop()
                    on_stack.discard(m)
                    comp.append(m)
                    if m == node:
                        break
                if len(comp) > 1:
                    components.append(sorted(comp))
    cycles = []
    for comp in components:
        members, first = set(comp), comp[0]
        parent: dict[str, str] = {}
        frontier = [first]
        while frontier and first not in parent:
            nxt = []
            for m in frontier:
                for c in sorted(graph.get(m, ())):
                    if c in members and c not in parent:
                        parent[c] = m
                        nxt.append(c)
            frontier = nxt
        path = [first]
        m = parent[first]
        while m != first:
            path.append(m)
            m = parent[m]
        path.append(first)
        cycles.append(path[::-1])
    return cycles


def layer_of(module: str, layers: Mapping[str, int]) -> int | None:
    """The layer of the longest prefix of ``module`` in ``layers`` (whole dotted parts), or None.

    A key without a dot (the package itself) names that one module, not everything in it,
    so that a new module matches no entry until it is placed.
    """
    parts = module.split(".")
    for k in range(len(parts), 1 if len(parts) > 1 else 0, -1):
        prefix = ".".join(parts[:k])
        if prefix in layers:
            return layers[prefix]
    return None


def layer_violations(graph: Mapping[str, Iterable[str]], layers: Mapping[str, int]) -> list[str]:
    """``"a (layer i) imports b (layer j > i)"`` for every import of a higher layer."""
    out = []
    for src in sorted(graph):
        ls = layer_of(src, layers)
        for dst in sorted(graph[src]):
            ld = layer_of(dst, layers)
            if ls is not None and ld is not None and ld > ls:
                out.append(f"{src} (layer {ls}) imports {dst} (layer {ld})")
    return out


def external_violations(external: Mapping[str, Iterable[str]], forbidden: Mapping[str, tuple[str, ...]]) -> list[str]:
    """``"a imports torch"`` for every module under a prefix of ``forbidden`` importing a listed package."""
    out = []
    for src in sorted(external):
        for prefix, names in forbidden.items():
            if src == prefix or src.startswith(prefix + "."):
                out.extend(f"{src} imports {n}" for n in sorted(set(external[src]) & set(names)))
    return out


# ----------------------------------------------------------------------------- the package


@pytest.fixture(scope="module")
def graph() -> tuple[dict[str, set[str]], dict[str, set[str]]]:
    return import_graph(PACKAGE_DIR, PACKAGE)


def test_the_graph_is_read(graph):
    internal, external = graph
    assert "lightproto.geometry" in internal["lightproto.detector.core"]
    assert "lightproto.detector" in internal["lightproto"]  # the lazy import in __getattr__
    assert "torch" in external["lightproto.detector.core"]  # imported inside functions


def test_every_module_has_a_layer(graph):
    internal, _ = graph
    assert [m for m in internal if layer_of(m, LAYERS) is None] == []


def test_no_import_cycles(graph):
    internal, _ = graph
    cycles = find_cycles(internal)
    assert cycles == [], "import cycles:\n" + "\n".join(" -> ".join(c) for c in cycles)


def test_no_layer_imports_a_higher_one(graph):
    internal, _ = graph
    bad = layer_violations(internal, LAYERS)
    assert bad == [], "upward imports:\n" + "\n".join(bad)


def test_no_forbidden_external_imports(graph):
    _, external = graph
    bad = external_violations(external, FORBIDDEN_EXTERNAL)
    assert bad == [], "forbidden imports:\n" + "\n".join(bad)


def test_solvers_sit_below_features_training_and_detector():
    for upper in ("lightproto.features", "lightproto.training", "lightproto.detector"):
        assert layer_of(upper, LAYERS) > layer_of("lightproto.solvers.pose", LAYERS)


# ----------------------------------------------------------------------------- the checker can fail


def _write_package(root: Path, files: dict[str, str]) -> Path:
    for rel, text in files.items():
        p = root / "pkg" / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text, encoding="utf-8")
    return root / "pkg"


def test_checker_finds_a_planted_cycle_through_a_lazy_relative_import(tmp_path):
    pkg = _write_package(
        tmp_path,
        {
            "__init__.py": "",
            "a.py": "from .b import g\n",
            "b.py": "def g():\n    from . import c\n",
            "sub/__init__.py": "",
            "sub/c.py": "",
            "c.py": "import pkg.a\n",
        },
    )
    internal, _ = import_graph(pkg, "pkg")
    assert internal["pkg.b"] == {"pkg.c"}
    assert find_cycles(internal) == [["pkg.a", "pkg.b", "pkg.c", "pkg.a"]]


def test_checker_finds_a_planted_upward_import_and_a_forbidden_package(tmp_path):
    pkg = _write_package(
        tmp_path,
        {
            "__init__.py": "",
            "low/__init__.py": "",
            "low/x.py": "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from ..high import y\n",
            "low/z.py": "def f():\n    import torch.nn\n",
            "high.py": "from .low.x import *\ndef y(): ...\n",
        },
    )
    internal, external = import_graph(pkg, "pkg")
    layers = {"pkg": 9, "pkg.low": 0, "pkg.high": 1}
    assert layer_violations(internal, layers) == ["pkg.low.x (layer 0) imports pkg.high (layer 1)"]
    assert find_cycles(internal) == [["pkg.high", "pkg.low.x", "pkg.high"]]
    assert external_violations(external, {"pkg.low": ("torch",)}) == ["pkg.low.z imports torch"]


def test_layer_of_uses_the_longest_prefix_and_the_root_only_for_itself():
    layers = {"p": 9, "p.a": 1, "p.a.b": 2}
    assert [layer_of(m, layers) for m in ("p", "p.a", "p.a.c", "p.a.b.d", "p.z")] == [9, 1, 1, 2, None]


def test_relative_imports_resolve_from_packages_and_modules():
    assert _resolve("p.a.b", False, 1, "c") == "p.a.c"
    assert _resolve("p.a", True, 1, "c") == "p.a.c"
    assert _resolve("p.a.b", False, 2, None) == "p"
    assert _resolve("p.a.b", False, 0, "q.r") == "q.r"
