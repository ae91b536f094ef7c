"""The layers import one way (core <- ROS helpers <- nodes <- operator tools), with no cycle anywhere.

Read from the source with ``ast`` (every import, also those inside functions), so a lazy import that
points the wrong way fails here as surely as a top-level one. Inside the core the subpackages stand
in floors (``CORE_FLOORS``): physics below design, sim, vision, coil and analysis. Run-time loads count
as edges too: a string naming a first-party module (``"tentacle_core.coil.backends.sim:SimCoilBackend"``,
an ``importlib.import_module`` argument) and the model registry ``MODEL_MODULES`` of
``tentacle_core/physics/__init__.py`` (``get_model`` imports its modules by name).
"""

from __future__ import annotations

import ast
import re
import subprocess
import sys
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src"
#: package -> the first-party packages it may import
ALLOWED = {
    "tentacle_core": set(),
    "tentacle_ros": {"tentacle_core", "tentacle_msgs"},
    "tentacle_design_node": {"tentacle_core", "tentacle_ros", "tentacle_msgs"},
    "coil_driver_node": {"tentacle_core", "tentacle_ros", "tentacle_msgs"},
    "vision_node": {"tentacle_core", "tentacle_ros", "tentacle_msgs"},
    "sim_camera_node": {"tentacle_core", "tentacle_ros", "tentacle_msgs"},
    "camera_node": {"tentacle_core", "tentacle_ros", "tentacle_msgs"},
    "tentacle_lab": {
        "tentacle_core",
        "tentacle_ros",
        "tentacle_msgs",
        "tentacle_design_node",
        "coil_driver_node",
        "vision_node",
        "sim_camera_node",
        "camera_node",
    },
}
FIRST_PARTY = set(ALLOWED) | {"tentacle_msgs"}
#: packages a package runs (as processes) without importing: the launcher starts the nodes
RUNS = {"tentacle_lab": {"tentacle_design_node", "coil_driver_node", "vision_node", "sim_camera_node", "camera_node"}}
ROS_MODULES = (
    "rclpy",
    "rcl_interfaces",
    "sensor_msgs",
    "std_msgs",
    "std_srvs",
    "diagnostic_msgs",
    "geometry_msgs",
    "lifecycle_msgs",
    "builtin_interfaces",
    "tentacle_msgs",
)


def _modules(package: str) -> dict[str, Path]:
    root = SRC / package / package
    out = {}
    for path in root.rglob("*.py"):
        rel = path.relative_to(root.parent).with_suffix("")
        parts = list(rel.parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


def _from_target(module: str, path: Path, node: ast.ImportFrom) -> str:
    """The absolute module a ``from ... import`` reads from (relative imports resolved)."""
    if not node.level:
        return node.module or ""
    base = module.split(".") if path.name == "__init__.py" else module.split(".")[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def _imports(module: str, path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), str(path))
    found: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            target = _from_target(module, path, node)
            found.add(target)
            found.update(f"{target}.{alias.name}" for alias in node.names)
    return found


def _module_imports(module: str, path: Path) -> set[str]:
    """The first-party modules a module imports: ``from pkg import sub`` is an edge to ``pkg.sub`` (the
    package itself is loaded first anyway), ``from pkg import name`` one to ``pkg``."""
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found.update(m for alias in node.names if (m := _known_module(alias.name)))
        elif isinstance(node, ast.ImportFrom):
            target = _from_target(module, path, node)
            for alias in node.names:
                m = f"{target}.{alias.name}" if f"{target}.{alias.name}" in ALL_MODULES else _known_module(target)
                if m:
                    found.add(m)
    return found


ALL_MODULES = {name: path for package in ALLOWED for name, path in _modules(package).items()}

#: the core's floors, lowest first: a unit (a top-level module or subpackage of tentacle_core) imports
#: only units on floors below its own, and nothing beside it (the plant and the measurement, sim and
#: vision, must not share code; neither may design and coil)
CORE_FLOORS: tuple[frozenset[str], ...] = (
    frozenset({"config", "values", "progress", "liveness"}),
    frozenset({"scene"}),
    frozenset({"physics", "bags"}),
    frozenset({"design", "sim", "vision", "coil"}),
    frozenset({"analysis"}),
)
#: what the physics must not import, nor name in a string
ABOVE_PHYSICS = ("design", "sim", "vision", "analysis", "coil")
MODEL_REGISTRY = "tentacle_core.physics"
#: a string that is a dotted first-party module path ("pkg.mod", "pkg.mod:Attr"): a load by name
_MODULE_STRING = re.compile(rf"((?:{'|'.join(sorted(FIRST_PARTY))})(?:\.\w+)+)(?::\w+)?")


def _strings(path: Path) -> list[str]:
    """Every string constant of a module (docstrings included)."""
    return [
        n.value
        for n in ast.walk(ast.parse(path.read_text(), str(path)))
        if isinstance(n, ast.Constant) and isinstance(n.value, str)
    ]


def _known_module(dotted: str) -> str | None:
    """The longest prefix of ``dotted`` that is one of our modules (None if none is)."""
    parts = dotted.split(".")
    for end in range(len(parts), 0, -1):
        if ".".join(parts[:end]) in ALL_MODULES:
            return ".".join(parts[:end])
    return None


def _registry_modules() -> set[str]:
    """The modules ``get_model`` loads by name: the values of ``MODEL_MODULES`` (read, not imported)."""
    path = ALL_MODULES[MODEL_REGISTRY]
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        targets = (
            node.targets if isinstance(node, ast.Assign) else [node.target] if isinstance(node, ast.AnnAssign) else []
        )
        if any(isinstance(t, ast.Name) and t.id == "MODEL_MODULES" for t in targets):
            assert node.value is not None
            registry = ast.literal_eval(node.value)
            return {f"{MODEL_REGISTRY}.{module}" for module in registry.values()}
    raise AssertionError(f"{path}: no MODEL_MODULES dict found (the test follows the model registry through it)")


def _run_time_edges(module: str, path: Path) -> set[str]:
    """Modules a module loads at run time: named in its strings, and the model registry's entries."""
    named = (hit.group(1) for s in _strings(path) if (hit := _MODULE_STRING.fullmatch(s.strip())))
    found = {m for dotted in named if (m := _known_module(dotted))}
    if module == MODEL_REGISTRY:
        found |= _registry_modules()
    return found - {module}


def _edges(module: str, path: Path) -> set[str]:
    """Every first-party module a module imports or loads (``_imports`` and ``_run_time_edges``)."""
    return (_module_imports(module, path) | _run_time_edges(module, path)) - {module}


def _core_unit(module: str) -> str:
    """``tentacle_core.physics.elastica`` -> ``physics``; ``tentacle_core.scene`` -> ``scene``."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else ""


def _floor(unit: str) -> int:
    return next(i for i, units in enumerate(CORE_FLOORS) if unit in units)


@pytest.mark.parametrize("package", sorted(ALLOWED))
def test_packages_import_only_the_layers_below(package: str):
    wrong = []
    for module, path in _modules(package).items():
        for target in _imports(module, path):
            top = target.split(".")[0]
            if top in FIRST_PARTY and top != package and top not in ALLOWED[package]:
                wrong.append(f"{module} imports {target}")
    assert not wrong, "\n".join(sorted(wrong))


def test_the_core_imports_nothing_of_ros():
    wrong = [
        f"{module} imports {target}"
        for module, path in _modules("tentacle_core").items()
        for target in _imports(module, path)
        if target.split(".")[0] in ROS_MODULES
    ]
    assert not wrong, "\n".join(sorted(wrong))


def test_every_core_unit_has_a_floor():
    units = {_core_unit(m) for m in _modules("tentacle_core")} - {""}
    placed = set().union(*CORE_FLOORS)
    assert units <= placed, f"give these a floor in CORE_FLOORS: {sorted(units - placed)}"


def test_core_units_import_only_the_floors_below():
    wrong = []
    for module, path in _modules("tentacle_core").items():
        unit = _core_unit(module)
        if not unit:
            continue
        for target in _edges(module, path):
            other = _core_unit(target)
            if target.startswith("tentacle_core") and other and other != unit and _floor(other) >= _floor(unit):
                wrong.append(f"{module} ({unit}, floor {_floor(unit)}) loads {target} ({other}, floor {_floor(other)})")
    assert not wrong, "\n".join(sorted(wrong))


def test_physics_does_not_even_name_the_layers_above():
    pattern = re.compile(rf"\btentacle_core\.({'|'.join(ABOVE_PHYSICS)})\b")
    wrong = [
        f"{module}: {s.strip().splitlines()[0][:80]!r}"
        for module, path in _modules("tentacle_core").items()
        if _core_unit(module) == "physics"
        for s in _strings(path)
        if pattern.search(s)
    ]
    assert not wrong, "physics names a layer above it:\n" + "\n".join(sorted(wrong))


def test_the_model_registry_is_followed_as_edges():
    registry = _registry_modules()
    assert {f"{MODEL_REGISTRY}.elastica", f"{MODEL_REGISTRY}.fem3d"} <= registry
    assert registry <= set(ALL_MODULES), f"MODEL_MODULES names missing modules: {sorted(registry - set(ALL_MODULES))}"
    assert registry <= _edges(MODEL_REGISTRY, ALL_MODULES[MODEL_REGISTRY])


def test_no_module_import_cycle():
    # run-time loads (the model registry, module paths in strings) are edges like any import
    graph = {m: _edges(m, p) for m, p in ALL_MODULES.items()}
    # a package's __init__ is imported by its children implicitly; only explicit edges count
    state: dict[str, int] = {}
    cycles: list[list[str]] = []

    def visit(node: str, stack: list[str]) -> None:
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph[node]):
            if state.get(nxt) == 1:
                cycles.append(stack[stack.index(nxt) :] + [nxt])
            elif nxt not in state:
                visit(nxt, stack)
        stack.pop()
        state[node] = 2

    for module in sorted(graph):
        if module not in state:
            visit(module, [])
    assert not cycles, "\n".join(" -> ".join(c) for c in cycles)


def test_importing_every_core_module_leaves_rclpy_out():
    code = (
        "import importlib, pkgutil, sys, tentacle_core\n"
        "for m in pkgutil.walk_packages(tentacle_core.__path__, 'tentacle_core.'):\n"
        "    importlib.import_module(m.name)\n"
        f"ros = sorted(k for k in sys.modules if k.split('.')[0] in {ROS_MODULES!r})\n"
        "print(','.join(ros))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == ""


def test_package_xml_dependencies_match_the_imports():
    for package in ALLOWED:
        xml = (SRC / package / "package.xml").read_text()
        used = {t.split(".")[0] for m, p in _modules(package).items() for t in _imports(m, p)}
        for dep in (used & FIRST_PARTY) - {package}:
            assert f"<exec_depend>{dep}</exec_depend>" in xml, f"{package}/package.xml lacks {dep}"
        for dep in FIRST_PARTY - used - {package} - RUNS.get(package, set()):
            assert f"<exec_depend>{dep}</exec_depend>" not in xml, f"{package}/package.xml declares unused {dep}"
