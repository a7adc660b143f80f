"""The layers import one way: sim_core <- studies <- server <- web <- auv_ppc <- scripts
(README "Layout"), and no package's modules import each other in a circle.

Every import of every module is read from its syntax tree, those inside functions too (a
lazy import is still a dependency), so an upward import or a circle fails here before review.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
#: the layers, bottom first: a module may import its own layer and those below it (scripts/
#: holds the maintainers' programs, which nothing imports)
LAYERS = ("sim_core", "studies", "server", "web", "auv_ppc", "scripts")
#: the pure core computes; it starts no process, opens no socket, serves nothing
NOT_IN_CORE = (
    "multiprocessing",
    "subprocess",
    "socket",
    "asyncio",
    "threading",
    "concurrent",
    "fastapi",
    "starlette",
    "uvicorn",
    "websockets",
    "viser",
    "httpx",
    "sqlite3",
    "matplotlib",
    "server",
    "web",
    "auv_ppc",
)
#: studies start processes, talk to a Dask scheduler and write SQLite (so none of the core's
#: rule), but serve nothing: the web stack is the service's
NOT_IN_STUDIES = ("fastapi", "starlette", "uvicorn", "websockets", "viser", "httpx", "matplotlib")


def imported_modules(source: str) -> list[tuple[int, str]]:
    """(line, dotted module) of every import in ``source``, at any depth; relative imports
    are skipped (none of the packages uses them, and they cannot leave their package)."""
    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            found.append((node.lineno, node.module))
    return found


def violations(package: str, source: str) -> list[str]:
    """The imports in a module of ``package`` that reach a layer above it (or, for the core,
    anything that is not numerics)."""
    rank = LAYERS.index(package)
    out = []
    for line, module in imported_modules(source):
        top = module.split(".")[0]
        if top in LAYERS and LAYERS.index(top) > rank:
            out.append(f"line {line}: imports {module} ({top} is above {package})")
        elif package == "sim_core" and top in NOT_IN_CORE:
            out.append(f"line {line}: imports {module} (sim_core is pure numerics)")
        elif package == "studies" and top in NOT_IN_STUDIES:
            out.append(f"line {line}: imports {module} (studies serve nothing)")
    return out


def modules() -> list[tuple[str, Path]]:
    return [(pkg, p) for pkg in LAYERS for p in sorted((ROOT / pkg).rglob("*.py"))]


@pytest.mark.parametrize(("package", "path"), modules(), ids=[str(p.relative_to(ROOT)) for _, p in modules()])
def test_no_module_imports_a_layer_above_it(package, path):
    assert violations(package, path.read_text()) == []


def test_every_package_has_modules():
    # a renamed package would leave the parametrised test above with nothing to check
    for pkg in LAYERS:
        assert list((ROOT / pkg).glob("*.py")), pkg


def test_the_check_sees_lazy_and_from_imports():
    src = (
        "import numpy\nfrom sim_core import vehicle\n"
        "def f():\n    from web.view import COL\n    import server.model\n"
    )
    assert violations("server", src) == ["line 4: imports web.view (web is above server)"]
    assert len(violations("sim_core", src)) == 2
    assert violations("auv_ppc", src) == []
    assert violations("sim_core", "import multiprocessing as mp\n") == [
        "line 1: imports multiprocessing (sim_core is pure numerics)"
    ]
    assert violations("studies", src) == [
        "line 4: imports web.view (web is above studies)",
        "line 5: imports server.model (server is above studies)",
    ]
    assert violations("studies", "import multiprocessing, sqlite3\nfrom distributed import Client\n") == []
    assert violations("studies", "import fastapi\n") == ["line 1: imports fastapi (studies serve nothing)"]


# --- circles inside a package ---------------------------------------------------------------


def module_name(path: Path) -> str:
    """The dotted name of a module file (a package's ``__init__.py``: the package)."""
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imported_names(source: str, modules: set[str]) -> set[str]:
    """The modules among ``modules`` that the imports in ``source`` name, at any depth:
    ``import a.b`` names a.b; ``from a import b`` names a.b where that is a module, else a
    (a name a's ``__init__`` defines)."""
    found = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            found |= {alias.name for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            for alias in node.names:
                sub = f"{node.module}.{alias.name}"
                found.add(sub if sub in modules else node.module)
    return found & modules


def import_graph(sources: dict[str, str]) -> dict[str, set[str]]:
    """Module -> the other modules of its package it imports. ``sources`` maps each dotted
    module name to its source."""
    modules = set(sources)
    siblings = {m.removeprefix("scripts.") for m in modules if m.startswith("scripts.")}
    graph: dict[str, set[str]] = {}
    for name, source in sources.items():
        package = name.split(".")[0]
        names = imported_names(source, modules)
        if package == "scripts":  # a script imports its siblings by their bare names
            names |= {f"scripts.{m}" for m in imported_names(source, siblings)}
        graph[name] = {m for m in names if m != name and m.split(".")[0] == package}
    return graph


def circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The import circles of ``graph``: each set of modules that reach each other, sorted."""
    reach: dict[str, set[str]] = {}
    for start in graph:
        seen: set[str] = set()
        todo = list(graph[start])
        while todo:
            m = todo.pop()
            if m not in seen:
                seen.add(m)
                todo += graph.get(m, ())
        reach[start] = seen
    found = {tuple(sorted(m for m in graph if m in reach[start] and start in reach[m])) for start in graph}
    return sorted(list(c) for c in found if c)


def package_sources(package: str) -> dict[str, str]:
    return {module_name(p): p.read_text() for p in sorted((ROOT / package).rglob("*.py"))}


@pytest.mark.parametrize("package", LAYERS)
def test_no_package_imports_itself_in_a_circle(package):
    assert circles(import_graph(package_sources(package))) == []


def test_the_circle_check_sees_lazy_imports_and_modules_named_in_from_imports():
    sources = {
        "pkg.a": "from pkg import b\n",  # b, the module (not the package's __init__)
        "pkg.b": "def f():\n    from pkg.c import g\n",
        "pkg.c": "import numpy\nfrom pkg.a import X\n",
        "pkg": "from pkg.a import X\n",
        "pkg.d": "from pkg import X\n",  # the package itself: no circle through it
    }
    graph = import_graph(sources)
    assert graph["pkg.a"] == {"pkg.b"} and graph["pkg.d"] == {"pkg"}
    assert circles(graph) == [["pkg.a", "pkg.b", "pkg.c"]]
    scripts = {"scripts.x": "from y import Y\n", "scripts.y": "import x\n"}
    assert circles(import_graph(scripts)) == [["scripts.x", "scripts.y"]]
    assert circles(import_graph({"pkg.a": "from pkg import b\n", "pkg.b": "import os\n"})) == []


#: where a private name of another package is allowed: the dashboard's one fenced use of
#: viser's transport (web.app.viser_transport, behind its version check, issue 21)
PRIVATE_ALLOWED = {"web/app.py"}
#: private-looking names that are their library's documented API
DOCUMENTED = {"os._exit"}  # the exit of a forked child that must not run the parent's handlers


def private_uses(package: str, source: str) -> list[str]:
    """Leading-underscore names of another package or library that ``source`` touches:
    imported (``from x import _y``, ``x._y``), read as an attribute of anything but
    ``self``/``cls``, or asked for by ``getattr(o, "_y")``."""
    found = []

    def private(name: str) -> bool:
        return name.startswith("_") and not name.startswith("__")

    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            top = node.module.split(".")[0]
            if top == package:
                continue
            parts = node.module.split(".") + [a.name for a in node.names]
            if any(private(p) for p in parts):
                found.append(
                    f"{node.lineno}: from {node.module} import {', '.join(a.name for a in node.names)}"
                )
        elif isinstance(node, ast.Import):
            for a in node.names:
                if a.name.split(".")[0] != package and any(private(p) for p in a.name.split(".")):
                    found.append(f"{node.lineno}: import {a.name}")
        elif isinstance(node, ast.Attribute) and private(node.attr):
            if isinstance(node.value, ast.Name) and node.value.id in ("self", "cls"):
                continue
            text = ast.unparse(node)
            if text not in DOCUMENTED:
                found.append(f"{node.lineno}: {text}")
        elif (
            isinstance(node, ast.Call)
            and isinstance(node.func, ast.Name)
            and node.func.id in ("getattr", "setattr", "hasattr")
        ):
            if (
                len(node.args) > 1
                and isinstance(node.args[1], ast.Constant)
                and isinstance(node.args[1].value, str)
            ):
                if private(node.args[1].value):
                    found.append(f"{node.lineno}: {ast.unparse(node)}")
    return found


@pytest.mark.parametrize("package", LAYERS)
def test_no_module_touches_another_packages_private_names(package):
    bad = {}
    for path in sorted((ROOT / package).rglob("*.py")):
        rel = path.relative_to(ROOT).as_posix()
        if rel in PRIVATE_ALLOWED:
            continue
        uses = private_uses(package, path.read_text())
        if uses:
            bad[rel] = uses
    assert bad == {}


def test_the_private_check_sees_imports_attributes_and_getattr():
    source = (
        "from sim_core._jit import jit\n"
        "import numba._helperlib\n"
        "def f(pool, o):\n"
        "    self._ok = 1\n"
        "    n = len(pool._processes)\n"
        "    return getattr(o, '_secret'), os._exit\n"
    )
    uses = private_uses("server", source)
    assert [u.split(":")[0] for u in uses] == ["1", "2", "5", "6"], uses
    assert private_uses("sim_core", "from sim_core._jit import jit\n") == []  # its own package
