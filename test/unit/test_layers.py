"""The package layout is the architecture (README, "What is in the box"): every module belongs to
one layer, and imports point only down the layers, so there is no package cycle.

    base  <-  core (control | plant model | gait reference)  <-  ros  <-  bags  <-  analysis  <-  studies

The test reads every import statement of the three packages, at any depth (function-level and
TYPE_CHECKING imports included), from the source files themselves."""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("exo_afoftsmc", "exo_plant_sim", "exo_reference")

#: Layer of each module, by the longest matching prefix of its dotted name.
LAYERS = {
    "exo_afoftsmc.base": "base",
    "exo_afoftsmc.control": "core",
    "exo_plant_sim": "core",
    "exo_reference": "core",
    "exo_afoftsmc.ros": "ros",
    "exo_afoftsmc.controller": "ros",
    "exo_plant_sim.node": "ros",
    "exo_reference.node": "ros",
    "exo_afoftsmc.bags": "bags",
    "exo_afoftsmc.views": "bags",
    "exo_afoftsmc.analysis": "analysis",
    "exo_afoftsmc.studies": "studies",
}
RANK = {name: i for i, name in enumerate(("base", "core", "ros", "bags", "analysis", "studies"))}

#: The three cores meet only in the base: none imports another.
CORE_PARTS = ("exo_afoftsmc.control", "exo_plant_sim", "exo_reference")
#: Each node is a top of its own: no node imports another.
NODES = ("exo_afoftsmc.controller", "exo_plant_sim.node", "exo_reference.node")
#: Distributions of ROS 2 itself (rclpy, message and service packages, the middleware).
ROS_PREFIXES = ("rclpy", "rosidl", "rmw", "rcl_", "builtin_interfaces", "std_srvs", "lifecycle_msgs")


def _module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _modules() -> dict[str, Path]:
    return {_module_name(p): p for pkg in PACKAGES for p in sorted((ROOT / pkg).rglob("*.py"))}


def _imports(path: Path) -> set[str]:
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
            found.add(node.module)
            found.update(f"{node.module}.{alias.name}" for alias in node.names)
    return found


def _owner(name: str, table) -> str | None:
    hits = [prefix for prefix in table if name == prefix or name.startswith(prefix + ".")]
    return max(hits, key=len) if hits else None


MODULES = _modules()
#: Project modules each module imports (``from pkg import module`` counts as that module).
GRAPH = {mod: {name for name in _imports(path) if name in MODULES and name != mod}
         for mod, path in MODULES.items()}


def test_every_module_has_a_layer():
    assert [m for m in MODULES if _owner(m, LAYERS) is None and m not in PACKAGES] == []


@pytest.mark.parametrize("module", sorted(m for m in MODULES if m not in PACKAGES))
def test_imports_point_down_the_layers(module):
    own = LAYERS[_owner(module, LAYERS)]
    upward = sorted(f"{name} ({LAYERS[_owner(name, LAYERS)]})" for name in GRAPH[module]
                    if name not in PACKAGES and RANK[LAYERS[_owner(name, LAYERS)]] > RANK[own])
    assert upward == [], f"{module} ({own}) imports from a higher layer"


@pytest.mark.parametrize("module", sorted(
    m for m in MODULES if _owner(m, CORE_PARTS) and LAYERS[_owner(m, LAYERS)] == "core"))
def test_the_cores_meet_only_in_the_base(module):
    part = _owner(module, CORE_PARTS)
    others = sorted(name for name in GRAPH[module]
                    if _owner(name, CORE_PARTS) not in (None, part)
                    and LAYERS[_owner(name, LAYERS)] == "core")
    assert others == []


@pytest.mark.parametrize("node", NODES)
def test_no_node_imports_another(node):
    mine = [m for m in MODULES if _owner(m, NODES) == node]
    assert mine, f"no module of {node}"
    foreign = sorted({name for m in mine for name in GRAPH[m]
                      if _owner(name, NODES) not in (None, node)})
    assert foreign == []


@pytest.mark.parametrize("module", sorted(
    m for m in MODULES if m not in PACKAGES and RANK[LAYERS[_owner(m, LAYERS)]] <= RANK["core"]))
def test_base_and_cores_import_nothing_from_ros(module):
    ros = sorted(name for name in _imports(MODULES[module])
                 if name.startswith(ROS_PREFIXES) or name.split(".")[0].endswith("_msgs"))
    assert ros == []


def test_there_is_no_cycle_between_subpackages():
    def package(mod: str) -> str:
        return mod if MODULES[mod].name == "__init__.py" else mod.rsplit(".", 1)[0]

    edges: dict[str, set[str]] = {}
    for mod, names in GRAPH.items():
        for name in names:
            a, b = package(mod), package(name)
            if a != b and not b.startswith(a + ".") and not a.startswith(b + "."):
                edges.setdefault(a, set()).add(b)
    state: dict[str, int] = {}
    path: list[str] = []

    def visit(pkg: str) -> list[str] | None:
        state[pkg] = 1
        path.append(pkg)
        for nxt in sorted(edges.get(pkg, ())):
            if state.get(nxt) == 1:
                return path[path.index(nxt):] + [nxt]
            if nxt not in state and (cycle := visit(nxt)):
                return cycle
        state[pkg] = 2
        path.pop()
        return None

    cycles = [c for pkg in sorted(edges) if pkg not in state and (c := visit(pkg))]
    assert cycles == []


def test_library_code_leaves_matplotlib_state_alone():
    """No module selects a backend or uses pyplot's global figure list: figures are drawn on
    their own Agg canvas, so a caller's backend and open figures stay as they were."""
    offenders = sorted(mod for mod, path in MODULES.items()
                       if "matplotlib.pyplot" in _imports(path) or "matplotlib.use(" in path.read_text())
    assert offenders == []
