"""The package's rooms and the direction of its imports (README "Layout").

Every import of a pcnmpc module by another one, at module level or inside a function, is read from
the source with ``ast``: rooms import only rooms of a lower layer (or their own), and no module
imports itself back through others.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pcnmpc

from conftest import ROOT

# The source tree, not the installed package (whose wheel also carries data files).
PKG = ROOT / "python" / "pcnmpc"

# Lowest first. A room may import its own modules and those of the layers below it.
LAYERS: list[set[str]] = [
    {"_core", "errors", "rotations", "resources"},
    {"io"},
    {"config"},
    {"sim"},
    {"vision"},
    {"estimation", "control"},
    {"loop"},
    {"experiments", "gym"},
    {"bench"},
    {"apps"},
]
# The public face re-exports from every room; ``pcnmpc.scenes`` is the short name of sim.scenes.
TOP = {"__init__", "__main__", "scenes"}


def _module_name(path: Path) -> str:
    rel = path.relative_to(PKG).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__" and len(parts) > 1:
        parts = parts[:-1]
    return ".".join(parts)


def _imports(path: Path, name: str) -> set[str]:
    """The pcnmpc modules that ``path`` (module ``name``) imports, as dotted names below pcnmpc."""
    tree = ast.parse(path.read_text(), str(path))
    is_pkg = path.name == "__init__.py"
    package = name.split(".") if is_pkg else name.split(".")[:-1]
    if name == "__init__":
        package = []
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                if a.name.startswith("pcnmpc."):
                    out.add(a.name[len("pcnmpc.") :])
        elif isinstance(node, ast.ImportFrom):
            if node.level == 0:
                if not (node.module or "").startswith("pcnmpc"):
                    continue
                base = (node.module or "").split(".")[1:]
            else:
                up = node.level - 1
                base = package[: len(package) - up] if up else list(package)
                base = base + (node.module.split(".") if node.module else [])
            for a in node.names:
                candidate = ".".join([*base, a.name])
                # ``from . import tags`` names a module; ``from .x import f`` names a member of x.
                if (PKG / Path(*candidate.split("."))).with_suffix(".py").is_file() or (
                    PKG / Path(*candidate.split(".")) / "__init__.py"
                ).is_file():
                    out.add(candidate)
                elif base:
                    out.add(".".join(base))
    return {m for m in out if m}


def _graph() -> dict[str, set[str]]:
    graph = {}
    for path in sorted(PKG.rglob("*.py")):
        name = _module_name(path)
        graph[name] = _imports(path, name)
    return graph


def _room(module: str) -> str:
    return module.split(".")[0]


def _layer(room: str) -> int:
    for i, rooms in enumerate(LAYERS):
        if room in rooms:
            return i
    raise AssertionError(f"room {room!r} is in no layer of test_layout.LAYERS")


def test_every_room_has_a_layer():
    rooms = {_room(m) for m in _graph()} - TOP
    for room in rooms:
        _layer(room)


def test_imports_run_one_way():
    bad = []
    for mod, deps in _graph().items():
        if _room(mod) in TOP:
            continue
        for dep in deps:
            if _room(dep) == _room(mod):
                continue
            if _room(dep) in TOP or _layer(_room(dep)) >= _layer(_room(mod)):
                bad.append(f"{mod} -> {dep}")
    assert not bad, "imports against the layers: " + ", ".join(sorted(bad))


def test_no_import_cycles():
    graph = _graph()
    state: dict[str, int] = {}
    stack: list[str] = []
    cycles: list[list[str]] = []

    def visit(m: str) -> None:
        state[m] = 1
        stack.append(m)
        for d in sorted(graph.get(m, ())):
            if d not in graph:
                continue
            if state.get(d) == 1:
                cycles.append(stack[stack.index(d) :] + [d])
            elif d not in state:
                visit(d)
        stack.pop()
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m)
    # A package's __init__ re-exporting its own modules is not a cycle of the design.
    real = [c for c in cycles if len({_room(x) for x in c}) > 1 or len(c) > 3]
    assert not real, "import cycles: " + "; ".join(" -> ".join(c) for c in real)


def test_the_checker_sees_a_wrong_way_import(tmp_path):
    """The walk finds function-level imports: a planted upward import is reported."""
    path = PKG / "vision" / "pose.py"
    src = path.read_text() + "\n\ndef _planted():\n    from ..loop.closed_loop import ClosedLoop\n"
    fake = tmp_path / "pose.py"
    fake.write_text(src)
    deps = _imports(fake, "vision.pose")
    assert "loop.closed_loop" in deps
    assert _layer(_room("loop.closed_loop")) > _layer(_room("vision.pose"))


def test_public_api_at_the_top():
    for name in (
        "ClosedLoop",
        "Controller",
        "Estimator",
        "GeometricCamera",
        "RenderedCamera",
        "World",
        "load_platform",
        "load_scenario",
        "run_scenario",
    ):
        assert hasattr(pcnmpc, name), name
