"""ROS at the edges: only rclpy adapters (modules under a `nodes` package) import rclpy.

Every other module of both packages must import on a machine without ROS, and none of them may import
rclpy (directly or via another module).
"""

from __future__ import annotations

import ast
import importlib
import pkgutil
import subprocess
import sys
from pathlib import Path

import pytest

import tp_policy_node
import tp_wam_bridge

PACKAGES = (tp_wam_bridge, tp_policy_node)
ROS_ONLY = ("rclpy", "rosidl_runtime_py", "launch", "launch_ros", "launch_testing", "rosbag2_py")


def is_adapter(modname: str) -> bool:
    return ".nodes." in modname


def all_modules():
    for pkg in PACKAGES:
        yield pkg.__name__, Path(pkg.__file__)
        for info in pkgutil.walk_packages(pkg.__path__, prefix=pkg.__name__ + "."):
            spec = importlib.util.find_spec(info.name)
            yield info.name, Path(spec.origin)


def imported_roots(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    roots = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            roots.update(a.name.split(".")[0] for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            roots.add(node.module.split(".")[0])
    return roots


def test_found_modules():
    names = [n for n, _ in all_modules()]
    assert "tp_wam_bridge.cell_spec" in names and "tp_wam_bridge.msgs.convert" in names


def test_no_core_module_imports_ros():
    offenders = []
    for name, path in all_modules():
        if is_adapter(name):
            continue
        bad = imported_roots(path) & set(ROS_ONLY)
        if bad:
            offenders.append(f"{name} imports {sorted(bad)}")
    assert not offenders, "ROS imported outside an adapter (tp_*.nodes.*): " + "; ".join(offenders)


def test_core_modules_import_without_rclpy():
    core = [name for name, _ in all_modules() if not is_adapter(name)]
    # A fresh interpreter, with rclpy made unimportable even where ROS is installed.
    code = (
        "import sys, importlib\n"
        "class Block:\n"
        "    def find_spec(self, name, path=None, target=None):\n"
        f"        if name.split('.')[0] in {ROS_ONLY!r}: raise ImportError('blocked: ' + name)\n"
        "sys.meta_path.insert(0, Block())\n"
        f"for m in {core!r}:\n"
        "    importlib.import_module(m)\n"
        "leaked = [m for m in sys.modules if m.split('.')[0] == 'rclpy']\n"
        "assert not leaked, leaked\n"
        "print(len(sys.modules))\n"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-3000:]


@pytest.mark.parametrize("pkg", PACKAGES, ids=lambda p: p.__name__)
def test_adapters_live_in_nodes_packages(pkg):
    for name, path in all_modules():
        if not name.startswith(pkg.__name__) or not is_adapter(name):
            continue
        assert path.parent.name == "nodes", f"{name}: adapters belong in {pkg.__name__}.nodes"
