"""The layers import one way (core <- ROS helpers <- nodes <- operator tools), with no cycle anywhere.

Read from the source with ``ast`` (every import, also those inside functions), so a lazy import that
points the wrong way fails here as surely as a top-level one.
"""

from __future__ import annotations

import ast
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
    "tentacle_lab": {
        "tentacle_core",
        "tentacle_ros",
        "tentacle_msgs",
        "tentacle_design_node",
        "coil_driver_node",
        "vision_node",
        "sim_camera_node",
    },
}
FIRST_PARTY = set(ALLOWED) | {"tentacle_msgs"}
#: packages a package runs (as processes) without importing: the launcher starts the nodes
RUNS = {"tentacle_lab": {"tentacle_design_node", "coil_driver_node", "vision_node", "sim_camera_node"}}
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


def _imports(module: str, path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), str(path))
    found: set[str] = set()
    is_package = path.name == "__init__.py"
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = module.split(".") if is_package else module.split(".")[:-1]
                base = base[: len(base) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            found.add(target)
            found.update(f"{target}.{alias.name}" for alias in node.names)
    return found


ALL_MODULES = {name: path for package in ALLOWED for name, path in _modules(package).items()}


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


def test_no_module_import_cycle():
    graph = {m: {t for t in _imports(m, p) if t in ALL_MODULES and t != m} for m, p in ALL_MODULES.items()}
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
