"""The package layout's import rule (docs/architecture.md, "Layout"): who may import whom.

Read from the source with ``ast`` (every import statement, including the lazy ones inside functions),
so a wrong-way dependency fails here whether or not the code path runs. The ruff banned-import rule
(ruff.toml, TID251) enforces the ROS-free core separately; the last tests check that it is on.
"""

from __future__ import annotations

import ast
import shutil
import subprocess
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PKG = REPO / "fivebar_ros"

#: the layers of the package: each may import the ones listed (and itself); BASE is open to all.
BASE = {"errors", "resources", "topics", "command_gate", "diagnostics", "procstat", "pkg"}
ALLOWED: dict[str, set[str]] = {
    "model": set(),
    "control": {"model"},
    "estimation": {"model"},
    "can": set(),
    "parameters": set(),  # the node parameter schemas: base only (errors, resources)
    "sim": {"model", "control", "estimation", "can"},
    "planning": {"model", "control", "sim"},
    "identification": {"model", "sim"},
    "realtime": {"model", "control", "estimation", "can", "sim"},  # the one-thread loop over the cores
    "trial": {"model", "control", "estimation", "sim", "msg", "nodes"},  # nodes.qos: the publishers' QoS
    "nodes": {"model", "control", "estimation", "can", "sim", "msg", "parameters", "realtime"},
    "cli": {"model", "control", "estimation", "can", "sim", "planning", "trial", "identification"},
    "bench": {"model", "control", "estimation", "can", "sim", "planning", "trial", "nodes", "msg", "cli", "identification",
              "realtime"},
}
#: ROS-only modules: imported only by the layers that run ROS
ROS_MODULES = ("rclpy", "rosidl_runtime_py", "launch", "launch_ros", "fivebar_ros.msg")
ROS_LAYERS = {"nodes", "trial", "bench"}


def _layer(module: str) -> str:
    """The layer of a dotted fivebar_ros module name (subpackage, or the top-level module's name)."""
    parts = module.split(".")
    if len(parts) < 2:
        return "pkg"
    return parts[1]


def _module_of(path: Path) -> str:
    rel = path.relative_to(REPO).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _imports(path: Path) -> list[tuple[int, str]]:
    """(line, absolute module) of every import in ``path``; ``from fivebar_ros import x`` -> fivebar_ros.x."""
    out: list[tuple[int, str]] = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            assert node.level == 0, f"{path}:{node.lineno}: relative import (the package uses absolute ones)"
            mod = node.module or ""
            if mod == "fivebar_ros":
                out += [(node.lineno, f"fivebar_ros.{a.name}") for a in node.names]
            else:
                out.append((node.lineno, mod))
    return out


def _sources() -> list[Path]:
    return sorted(p for p in PKG.rglob("*.py") if "msg" not in p.relative_to(PKG).parts)


def test_every_layer_is_known() -> None:
    layers = {_layer(_module_of(p)) for p in _sources()}
    top_level = {p.stem for p in PKG.glob("*.py")} - {"__init__"}
    assert layers - {"pkg"} <= set(ALLOWED) | top_level
    assert top_level <= BASE, f"top-level modules outside the base layer: {top_level - BASE}"


def test_imports_follow_the_layers() -> None:
    wrong = []
    for path in _sources():
        me = _layer(_module_of(path))
        allowed = BASE | {me} | ALLOWED.get(me, set())
        if me in BASE:
            allowed = BASE  # the base imports only the base
        for line, mod in _imports(path):
            if mod.startswith("fivebar_ros."):
                target = _layer(mod)
                if target not in allowed:
                    wrong.append(f"{path.relative_to(REPO)}:{line}: {me} imports {mod}")
    assert not wrong, "imports against docs/architecture.md's layers:\n" + "\n".join(wrong)


def test_ros_modules_only_in_the_ros_layers() -> None:
    wrong = []
    for path in _sources():
        me = _layer(_module_of(path))
        for line, mod in _imports(path):
            if me not in ROS_LAYERS and any(mod == r or mod.startswith(r + ".") for r in ROS_MODULES):
                wrong.append(f"{path.relative_to(REPO)}:{line}: {mod}")
    assert not wrong, "ROS imports in the ROS-free core:\n" + "\n".join(wrong)


def _import_graph() -> dict[str, set[str]]:
    """module -> the fivebar_ros modules it imports (every statement, lazy ones too).

    ``from fivebar_ros.x import y`` is an edge to the module ``fivebar_ros.x.y`` where that is a
    module, else to ``fivebar_ros.x``; an import of a package is an edge to its ``__init__``.
    """
    modules = {_module_of(p): p for p in _sources()}
    graph: dict[str, set[str]] = {}
    for name, path in modules.items():
        edges: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Import):
                edges |= {a.name for a in node.names if a.name in modules}
            elif isinstance(node, ast.ImportFrom) and node.module:
                for a in node.names:
                    sub = f"{node.module}.{a.name}"
                    if sub in modules:
                        edges.add(sub)
                    elif node.module in modules:
                        edges.add(node.module)
        graph[name] = edges - {name}
    return graph


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (each holds an import cycle)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    out: list[list[str]] = []

    def visit(v: str) -> None:  # Tarjan's algorithm; the graph is ~150 modules deep at most
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_cycle_finder_finds_a_cycle_through_a_lazy_import() -> None:
    """The finder itself: a two-module cycle and a three-module one are found, a chain is not."""
    assert _cycles({"a": {"b"}, "b": {"a"}, "c": {"a"}}) == [["a", "b"]]
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == [["a", "b", "c"]]
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": set()}) == []


def test_import_graph_has_no_cycle() -> None:
    """No module imports one that imports it back, directly or through others, lazily or not: a
    cycle makes what a module holds at import depend on which of the two was imported first."""
    graph = _import_graph()
    assert "fivebar_ros.parameters.rules" in graph["fivebar_ros.parameters.schema"]  # the graph is read
    assert not _cycles(graph), f"import cycles in fivebar_ros: {_cycles(graph)}"


def test_every_subpackage_has_an_init_and_the_package_is_typed() -> None:
    for d in PKG.iterdir():
        if d.is_dir() and d.name != "msg" and not d.name.startswith(("_", ".")) and any(d.glob("*.py")):
            assert (d / "__init__.py").is_file(), f"{d} has no __init__.py"
    assert (PKG / "py.typed").is_file()


@pytest.mark.parametrize("where, banned", [
    ("fivebar_ros/model/new_module.py", True),
    ("fivebar_ros/control/new_module.py", True),
    ("fivebar_ros/sim/new_module.py", True),
    ("fivebar_ros/cli/new_module.py", True),
    ("fivebar_ros/nodes/new_module.py", False),
    ("fivebar_ros/trial/new_module.py", False),
])
def test_ruff_bans_rclpy_outside_the_ros_layers(where: str, banned: bool) -> None:
    """The ruff rule is live: the same source is refused in the core and accepted in nodes/ and trial/."""
    ruff = shutil.which("ruff") or str(REPO / ".venv" / "bin" / "ruff")
    src = "def f() -> None:\n    import rclpy\n\n    rclpy.init()\n"
    res = subprocess.run([ruff, "check", "--no-cache", "--stdin-filename", where, "-"], input=src, text=True,
                         capture_output=True, cwd=REPO, check=False)
    assert ("TID251" in res.stdout) is banned, res.stdout + res.stderr
    assert (res.returncode != 0) is banned
