"""The package's import contract: folders by role, imports one way, no circle.

Layers, lowest first: the ROS-free core (``path_tracking_mpc/*.py``) <- ``sim_plant`` (plants)
<- ``bag`` and ``ros`` <- ``nodes`` and ``stack`` <- ``analysis`` <- ``studies`` <- ``cli``.
A module imports its own layer or lower ones only; ``nodes`` and ``stack`` do not import each
other (the launcher starts nodes as processes, by module name). Every import statement counts,
the ones inside functions too. The graph is read from the source (ast), not by importing it.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("path_tracking_mpc", "sim_plant")

#: layer of each role, lowest first; same number = same floor
LAYER = {"core": 0, "sim_plant": 1, "bag": 2, "ros": 2, "nodes": 3, "stack": 3, "analysis": 4,
         "studies": 5, "cli": 6}
#: pairs on one floor that must not import each other
APART = {("nodes", "stack"), ("stack", "nodes"), ("bag", "ros")}
#: where a mapping becomes a typed Params (config.as_params): the edges, never the middle
AS_PARAMS_EDGES = {
    "path_tracking_mpc.controller",       # PathTrackingController.from_params (public API)
    "path_tracking_mpc.scenario",         # Scenario.from_params (public API)
    "path_tracking_mpc.analysis.from_bag",  # a bag's stored parameters
    "path_tracking_mpc.studies.runner",   # run_closed_loop (a study's entry)
    "path_tracking_mpc.studies.excite",   # ptmpc excite
    "path_tracking_mpc.studies.identify",  # identify() and ptmpc identify (bags' parameters)
}


def module_name(path: Path, root: Path) -> str:
    name = path.relative_to(root).with_suffix("").as_posix().replace("/", ".")
    return name[: -len(".__init__")] if name.endswith(".__init__") else name


def role(module: str) -> str:
    parts = module.split(".")
    if module == "path_tracking_mpc.cli":
        return "cli"
    if parts[0] == "sim_plant":
        return "sim_plant"
    if len(parts) > 2 or (len(parts) == 2 and parts[1] in LAYER):
        if parts[1] in LAYER:
            return parts[1]
    return "core"


def _absolute(level: int, module: str | None, current: str, is_package: bool) -> str:
    if level == 0:
        return module or ""
    base = current.split(".") if is_package else current.split(".")[:-1]
    base = base[: len(base) - (level - 1)]
    return ".".join(base + ([module] if module else []))


def import_graph(root: Path) -> dict[str, set[str]]:
    """module -> the project modules it imports (any statement, at any depth)."""
    files = [f for pkg in PACKAGES for f in sorted((root / pkg).rglob("*.py"))]
    modules = {module_name(f, root): f for f in files}
    graph: dict[str, set[str]] = {}
    for name, f in modules.items():
        is_package = f.name == "__init__.py"
        targets = set()
        for node in ast.walk(ast.parse(f.read_text(), str(f))):
            if isinstance(node, ast.ImportFrom):
                src = _absolute(node.level, node.module, name, is_package)
                for alias in node.names:
                    sub = f"{src}.{alias.name}"
                    targets.add(sub if sub in modules else src)
            elif isinstance(node, ast.Import):
                targets |= {a.name for a in node.names}
        graph[name] = {t for t in targets if t in modules and t != name}
    return graph


def layer_violations(graph: dict[str, set[str]]) -> list[str]:
    out = []
    for a, targets in sorted(graph.items()):
        for b in sorted(targets):
            ra, rb = role(a), role(b)
            if LAYER[rb] > LAYER[ra] or (ra, rb) in APART:
                out.append(f"{a} ({ra}) imports {b} ({rb})")
    return out


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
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
            if len(comp) > 1:
                found.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def test_imports_run_one_way():
    graph = import_graph(ROOT)
    assert len(graph) > 40, "the package was not found"
    assert layer_violations(graph) == []


def test_no_import_circle():
    assert cycles(import_graph(ROOT)) == []


def test_every_module_has_a_role_folder():
    """The core is the package root only; every other module sits in its role's folder."""
    graph = import_graph(ROOT)
    roles = {m: role(m) for m in graph}
    assert roles["path_tracking_mpc.mpc"] == "core"
    assert roles["path_tracking_mpc.ros.lockstep"] == "ros"
    assert roles["path_tracking_mpc.nodes.plant_simulator"] == "nodes"
    assert not [m for m in graph if m.startswith("sim_plant.") and "node" in m], "sim_plant holds plants only"
    core = [m for m, r in roles.items() if r == "core"]
    assert all(m.count(".") <= 1 for m in core), core


def test_as_params_only_at_the_edges():
    calls = set()
    for pkg in PACKAGES:
        for f in (ROOT / pkg).rglob("*.py"):
            for node in ast.walk(ast.parse(f.read_text())):
                if isinstance(node, ast.Call) and getattr(node.func, "id", getattr(node.func, "attr", None)) \
                        == "as_params":
                    calls.add(module_name(f, ROOT))
    assert calls <= AS_PARAMS_EDGES, calls - AS_PARAMS_EDGES


#: modules whose function-level imports are explained once, in the module docstring
LAZY_BY_DOCSTRING = {"path_tracking_mpc.cli"}


def unexplained_lazy_imports(root: Path) -> list[str]:
    """Imports inside functions without a comment on their line or the line above saying why
    (a measured start-up cost, an optional dependency, rclpy kept out of the bag analysis)."""
    out = []
    for pkg in PACKAGES:
        for f in sorted((root / pkg).rglob("*.py")):
            if module_name(f, root) in LAZY_BY_DOCSTRING:
                continue
            text = f.read_text()
            lines = text.splitlines()
            for fn in ast.walk(ast.parse(text)):
                if not isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
                    continue
                for node in ast.walk(fn):
                    if isinstance(node, (ast.Import, ast.ImportFrom)):
                        here = lines[node.end_lineno - 1][node.end_col_offset:]
                        above = lines[node.lineno - 2].strip() if node.lineno > 1 else ""
                        if "#" not in here and not above.startswith("#"):
                            out.append(f"{f.relative_to(root)}:{node.lineno}")
    return out


def test_imports_inside_functions_say_why():
    assert unexplained_lazy_imports(ROOT) == []


def test_the_lazy_import_check_sees_an_unexplained_one(tmp_path):
    root = _tree(tmp_path, {"path_tracking_mpc/a.py": "def f():\n    import json\n",
                            "path_tracking_mpc/b.py": "def f():\n    import scipy  # on use: 0.8 s\n",
                            "path_tracking_mpc/c.py": "def f():\n    # optional\n    import numba\n"})
    assert unexplained_lazy_imports(root) == ["path_tracking_mpc/a.py:2"]


def _tree(tmp_path: Path, files: dict[str, str]) -> Path:
    for rel, text in files.items():
        p = tmp_path / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text)
    for pkg in PACKAGES:
        (tmp_path / pkg).mkdir(exist_ok=True)
        (tmp_path / pkg / "__init__.py").touch()
    return tmp_path


@pytest.mark.parametrize("files, want", [
    # the core reaching a study, inside a function (a hidden upward arrow)
    ({"path_tracking_mpc/mpc.py": "def f():\n    from .studies import runner\n",
      "path_tracking_mpc/studies/__init__.py": "", "path_tracking_mpc/studies/runner.py": ""},
     ["path_tracking_mpc.mpc (core) imports path_tracking_mpc.studies.runner (studies)"]),
    # the stack reaching the analysis
    ({"path_tracking_mpc/stack/__init__.py": "",
      "path_tracking_mpc/stack/launcher.py": "from ..analysis import from_bag\n",
      "path_tracking_mpc/analysis/__init__.py": "", "path_tracking_mpc/analysis/from_bag.py": ""},
     ["path_tracking_mpc.stack.launcher (stack) imports path_tracking_mpc.analysis.from_bag (analysis)"]),
    # a plant importing a node
    ({"sim_plant/base.py": "from path_tracking_mpc.nodes import plant_simulator\n",
      "path_tracking_mpc/nodes/__init__.py": "", "path_tracking_mpc/nodes/plant_simulator.py": ""},
     ["sim_plant.base (sim_plant) imports path_tracking_mpc.nodes.plant_simulator (nodes)"]),
    # downward only: clean
    ({"path_tracking_mpc/studies/__init__.py": "",
      "path_tracking_mpc/studies/runner.py": "from ..mpc import x\nimport sim_plant\n",
      "path_tracking_mpc/mpc.py": ""}, []),
])
def test_the_layer_check_sees_an_upward_import(tmp_path, files, want):
    assert layer_violations(import_graph(_tree(tmp_path, files))) == want


def test_the_circle_check_sees_a_circle(tmp_path):
    root = _tree(tmp_path, {"path_tracking_mpc/a.py": "from . import b\n",
                            "path_tracking_mpc/b.py": "def f():\n    from .a import x\n"})
    assert cycles(import_graph(root)) == [["path_tracking_mpc.a", "path_tracking_mpc.b"]]
