"""What `ros2 run` looks up exists after an install: ament index marker, lib/<pkg>/<exe>."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = {
    "clutch_msgs_config": [],
    "clutch_plant": ["plant_node"],
    "clutch_controller": ["controller_node"],
    "clutch_bag": ["recorder", "player", "clutch-bag-reindex"],
    "clutch_analysis": ["report", "clutch-report"],
    "clutch_sim": ["clutch-sim", "clutch-sweep", "clutch-robustness"],
    "clutch_foxglove": ["foxglove_node", "clutch-foxglove"],
    "launch_scripts": ["rig"],
    "clutch_can": ["clutch-can-dbc", "can_bridge", "clutch-can-bridge", "clutch-export",
                   "clutch-import", "clutch-can-bench"],
}


def _check_prefix(prefix: Path) -> None:
    """pip (a wheel) puts console scripts in bin/; the ament index and share/ are there."""
    for package, executables in PACKAGES.items():
        marker = prefix / "share" / "ament_index" / "resource_index" / "packages" / package
        assert marker.is_file(), f"no ament index marker for {package}"
        assert (prefix / "share" / package / "package.xml").is_file()
        for exe in executables:
            path = prefix / "bin" / exe
            assert path.is_file() and os.access(path, os.X_OK), f"missing {path}"
    config = prefix / "share" / "clutch_msgs_config" / "config"
    assert (config / "vehicle.yaml").is_file() and (config / "scenarios").is_dir()


def test_pip_install_gives_index_share_and_scripts(tmp_path):
    prefix = tmp_path / "prefix"
    # one pip process installs every package (each built and installed on its own, as pip
    # does for a list); --ignore-installed: never touch the running environment's install
    subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps",
                    "--ignore-installed", "--no-build-isolation", "--prefix", str(prefix),
                    *(str(ROOT / package) for package in PACKAGES)],
                   check=True, capture_output=True, timeout=600)
    _check_prefix(prefix)


@pytest.mark.skipif(shutil.which("colcon") is None and not
                    (Path(sys.prefix) / "bin" / "colcon").exists(), reason="colcon missing")
def test_colcon_build_gives_the_ros2_run_layout(tmp_path):
    colcon = shutil.which("colcon") or str(Path(sys.prefix) / "bin" / "colcon")
    workspace = tmp_path / "ws"
    (workspace / "src").mkdir(parents=True)
    for package in PACKAGES:
        shutil.copytree(ROOT / package, workspace / "src" / package,
                        ignore=shutil.ignore_patterns("*.egg-info", "__pycache__"))
    result = subprocess.run([colcon, "build", "--base-paths", "src"], cwd=workspace,
                            capture_output=True, text=True, timeout=600,
                            env={**os.environ, "PATH": f"{Path(sys.prefix) / 'bin'}:"
                                 f"{os.environ.get('PATH', '')}"})
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    for package in PACKAGES:
        _check_prefix_one(workspace / "install" / package, package)


def _check_prefix_one(prefix: Path, package: str) -> None:
    marker = prefix / "share" / "ament_index" / "resource_index" / "packages" / package
    assert marker.is_file(), f"no ament index marker for {package}"
    for exe in PACKAGES[package]:
        path = prefix / "lib" / package / exe
        assert path.is_file() and os.access(path, os.X_OK), f"missing {path}"
