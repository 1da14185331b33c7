"""The core's rooms stand in one order, read from the imports themselves (``ast``): no import circle anywhere in the
package, no module importing a room above its own, and no module over 450 lines (docs/development.md, "Layout").

Imports inside ``if TYPE_CHECKING:`` are left out: they never run (annotations are strings under
``from __future__ import annotations``), so they tie no module to another at run time.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
PKG = "comfyui_genesistex"
#: The rooms of gtex_core, bottom to top, and the rooms each may import (besides its own and the package root:
#: ``errors`` and ``__init__``'s LOGGER_NAME / DEMO_MESH). Everything above a room may use it; nothing below.
ALLOWED = {
    "support": set(),
    "geometry": {"support"},
    "gltf": {"geometry"},
    "loading": {"support", "geometry", "gltf"},
    "render": {"support", "geometry"},
    "uv": {"support", "geometry", "render"},
    "diffusion": {"support", "geometry", "render"},
    "refine": {"support", "geometry", "render", "uv", "diffusion"},
    "export": {"geometry", "gltf", "render", "uv"},
    "evaluation": {"support", "geometry", "gltf", "loading", "render", "uv", "diffusion", "refine", "export"},
}
#: The layers of the plugin: what each may import of the others (docs/development.md).
LAYERS = {"gtex_core": set(), "nodes": {"gtex_core"}, "headless": {"gtex_core"}}
MAX_LINES = 450


def _modules() -> dict[str, Path]:
    found = {}
    for top in ("gtex_core", "nodes", "headless"):
        for path in sorted((REPO / top).rglob("*.py")):
            parts = path.relative_to(REPO).with_suffix("").parts
            name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
            found[name] = path
    return found


def _type_checking_lines(tree: ast.Module) -> set[int]:
    lines = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            for sub in node.body:
                lines.update(range(sub.lineno, sub.end_lineno + 1))
    return lines


def _imports(name: str, path: Path, modules: dict[str, Path]) -> set[str]:
    """The package modules ``name`` imports when it runs (relative and absolute, at any depth of the code)."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    skip = _type_checking_lines(tree)
    package = name.split(".") if path.name == "__init__.py" else name.split(".")[:-1]
    out = set()
    for node in ast.walk(tree):
        if not isinstance(node, ast.ImportFrom) or node.lineno in skip:
            continue
        if node.level:
            base = package[:len(package) - node.level + 1]
        elif (node.module or "").startswith(PKG + "."):
            base = []
        else:
            continue
        target = base + (node.module.removeprefix(PKG + ".").split(".") if node.module else [])
        module = ".".join(target)
        for alias in node.names:  # ``from room import module`` names a module; ``from module import name`` not
            sub = f"{module}.{alias.name}" if module else alias.name
            out.add(sub if sub in modules else module)
    return {m for m in out if m in modules and m != name}


@pytest.fixture(scope="module")
def graph():
    modules = _modules()
    return {name: _imports(name, path, modules) for name, path in modules.items()}


def _room(module: str) -> str | None:
    parts = module.split(".")
    return parts[1] if parts[0] == "gtex_core" and len(parts) > 1 and parts[1] in ALLOWED else None


def test_every_room_is_in_the_table():
    rooms = {p.name for p in (REPO / "gtex_core").iterdir() if (p / "__init__.py").is_file()}
    assert rooms == set(ALLOWED)
    loose = sorted(p.name for p in (REPO / "gtex_core").glob("*.py") if p.stem not in ("__init__", "errors"))
    assert loose == [], f"modules outside a room: {loose}"


def test_no_room_imports_a_room_it_may_not(graph):
    wrong = []
    for module, targets in graph.items():
        room = _room(module)
        if room is None:
            continue
        for target in targets:
            other = _room(target)
            if other is not None and other != room and other not in ALLOWED[room]:
                wrong.append(f"{module} -> {target}")
    assert wrong == []


def test_the_table_is_an_order():
    """Allowed directions never point both ways or round a loop: the rooms stand in one order."""
    seen, order = set(), []

    def visit(room, path):
        assert room not in path, f"rooms in a circle: {' -> '.join([*path, room])}"
        if room in seen:
            return
        for below in ALLOWED[room]:
            visit(below, [*path, room])
        seen.add(room)
        order.append(room)

    for room in ALLOWED:
        visit(room, [])
    assert order[0] == "support" and order[-1] == "evaluation"


def test_layers_import_downwards_only(graph):
    wrong = [f"{m} -> {t}" for m, targets in graph.items() for t in targets
             if t.split(".")[0] != m.split(".")[0] and t.split(".")[0] not in LAYERS.get(m.split(".")[0], set())]
    assert wrong == []


def test_no_import_circle(graph):
    state: dict[str, int] = {}
    circles = []

    def visit(module, path):
        if state.get(module) == 2:
            return
        if state.get(module) == 1:
            circles.append(" -> ".join(path[path.index(module):] + [module]))
            return
        state[module] = 1
        for target in sorted(graph[module]):
            visit(target, [*path, module])
        state[module] = 2

    for module in sorted(graph):
        visit(module, [])
    assert circles == []


def test_no_module_over_450_lines():
    long = {str(p.relative_to(REPO)): n for p in _modules().values()
            if (n := len(p.read_text(encoding="utf-8").splitlines())) > MAX_LINES}
    assert long == {}
