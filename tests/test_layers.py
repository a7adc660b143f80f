"""The layers import one way: sim_core <- studies <- server <- web <- auv_ppc (README "Layout").

Every import of every module is read from its syntax tree, those inside functions too (a
lazy import is still a dependency), so an upward import fails here before review.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
#: the layers, bottom first: a module may import its own layer and those below it
LAYERS = ("sim_core", "studies", "server", "web", "auv_ppc")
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
