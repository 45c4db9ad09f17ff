"""Each package.xml declares what its modules import, with a rosdep key that resolves."""

from __future__ import annotations

import ast
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("clutch_msgs_config", "clutch_plant", "clutch_controller", "clutch_bag",
            "clutch_analysis", "clutch_sim", "launch_scripts", "clutch_foxglove", "clutch_can")

# import name -> the key in package.xml (ROS packages by name, Python modules by rosdep key)
IMPORT_KEYS = {
    "rclpy": "rclpy", "std_msgs": "std_msgs", "std_srvs": "std_srvs",
    "rosgraph_msgs": "rosgraph_msgs", "rcl_interfaces": "rcl_interfaces",
    "diagnostic_msgs": "diagnostic_msgs", "launch": "launch", "launch_ros": "launch_ros",
    "ament_index_python": "ament_index_python",
    "numpy": "python3-numpy", "numba": "python3-numba", "yaml": "python3-yaml",
    "matplotlib": "python3-matplotlib", "rosbags": "python3-rosbags-pip",
    "mcap": "python3-mcap-pip", "mcap_ros2": "mcap-ros2-support",
    "zstandard": "python3-zstandard", "lz4": "python3-lz4",
    "dask": "python3-dask", "distributed": "python3-distributed",
    "plotly": "python3-plotly-pip", "tqdm": "python3-tqdm", "foxglove": "python3-foxglove-sdk-pip",
    "websockets": "python3-websockets",
    "can": "python3-can-pip", "cantools": "python3-cantools-pip", "asammdf": "python3-asammdf-pip",
    "optuna": "python3-optuna-pip",
    **{name: name for name in PACKAGES},
}
# rosdep keys that ros/rosdistro defines (rosdep/python.yaml, checked by hand at commit
# 8468e88ccd, 2026-08-22); every other non-ROS key must be in rosdep/clutch_rig.yaml
ROSDISTRO_KEYS = {"python3-numpy", "python3-numba", "python3-yaml", "python3-matplotlib",
                  "python3-rosbags-pip", "mcap-ros2-support", "python3-pytest", "python3-tqdm",
                  "python3-websockets"}
ROS_PACKAGES = {"rclpy", "std_msgs", "std_srvs", "rosgraph_msgs", "rcl_interfaces",
                "diagnostic_msgs", "launch", "launch_ros", "ament_index_python"}


def imports_of(package: str) -> dict[str, str]:
    """Top-level modules imported anywhere in the package (module -> first file), setup.py
    (a build file) and setuptools' build/ and *.egg-info output excluded."""
    found: dict[str, str] = {}
    for path in sorted((ROOT / package).rglob("*.py")):
        if path.name == "setup.py" or any(
                p.endswith(".egg-info") or p == "build" for p in path.parts):
            continue
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            else:
                continue
            for name in names:
                top = name.split(".")[0]
                if top not in sys.stdlib_module_names:
                    found.setdefault(top, str(path.relative_to(ROOT)))
    return found


def declared(package: str, tag: str = "exec_depend") -> set[str]:
    tree = ET.parse(ROOT / package / "package.xml")
    tags = {tag, "depend"}
    return {e.text.strip() for e in tree.getroot() if e.tag in tags and e.text}


@pytest.mark.parametrize("package", PACKAGES)
def test_package_xml_covers_every_import(package):
    keys = declared(package)
    for module, where in imports_of(package).items():
        assert module in IMPORT_KEYS, f"{where} imports {module}: add its rosdep key to " \
            "IMPORT_KEYS and to package.xml"
        if module == package:
            continue
        assert IMPORT_KEYS[module] in keys, \
            f"{package}/package.xml lacks <exec_depend>{IMPORT_KEYS[module]}</exec_depend> " \
            f"({where} imports {module})"


def test_every_rosdep_key_is_defined():
    local = yaml.safe_load((ROOT / "rosdep" / "clutch_rig.yaml").read_text())
    assert not set(local) & ROSDISTRO_KEYS, "a key rosdistro defines is shadowed locally"
    for package in PACKAGES:
        for key in declared(package) | declared(package, "test_depend"):
            if key in ROS_PACKAGES or key in PACKAGES:
                continue
            assert key in ROSDISTRO_KEYS or key in local, f"{package}: rosdep key {key} " \
                "is defined neither by rosdistro nor by rosdep/clutch_rig.yaml"
            for platform in ("debian", "ubuntu"):
                if key in local:
                    assert platform in local[key], f"{key}: no {platform} rule"
