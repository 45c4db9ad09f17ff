"""The packages' layering: who may import whom, no import cycle, no private cross-module
imports, modules of a readable size (docs/architecture.md)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

# package -> the project packages it may import (the contract at the bottom, launching on top)
ALLOWED = {
    "clutch_msgs_config": set(),
    "clutch_plant": {"clutch_msgs_config"},
    "clutch_controller": {"clutch_msgs_config"},
    "clutch_bag": {"clutch_msgs_config"},
    "clutch_analysis": {"clutch_msgs_config", "clutch_bag"},
    "clutch_sim": {"clutch_msgs_config", "clutch_plant", "clutch_controller", "clutch_analysis"},
    "clutch_foxglove": {"clutch_msgs_config", "clutch_bag"},
    "clutch_can": {"clutch_msgs_config", "clutch_plant", "clutch_bag"},
    "launch_scripts": {"clutch_msgs_config", "clutch_plant", "clutch_controller", "clutch_bag",
                       "clutch_analysis", "clutch_sim", "clutch_foxglove", "clutch_can"},
}
MAX_MODULE_LINES = 800
# plotting, HTML and distributed computing belong to analysis and simulation, not recording
RECORDING_FORBIDDEN = {"matplotlib", "plotly", "dask", "distributed", "tqdm"}


def _modules() -> dict[str, Path]:
    """Every module of the project's packages by dotted name (setup.py and launch files out)."""
    found = {}
    for package in ALLOWED:
        for path in sorted((ROOT / package / package).rglob("*.py")):
            parts = path.relative_to(ROOT / package).with_suffix("").parts
            name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
            found[name] = path
    return found


MODULES = _modules()


def _imports(path: Path) -> list[tuple[str, list[str]]]:
    """(module, imported names) of every absolute import in ``path``, nested ones included."""
    result = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            result += [(alias.name, []) for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            result.append((node.module, [alias.name for alias in node.names]))
    return result


def _project_target(module: str, names: list[str]) -> list[str]:
    """The project modules an import statement loads (``from pkg import mod`` names mod)."""
    targets = [module] if module in MODULES else []
    targets += [f"{module}.{n}" for n in names if f"{module}.{n}" in MODULES]
    return targets


def test_every_package_imports_only_the_packages_below_it():
    for name, path in MODULES.items():
        package = name.split(".")[0]
        for module, _ in _imports(path):
            top = module.split(".")[0]
            if top in ALLOWED and top != package:
                assert top in ALLOWED[package], f"{path.relative_to(ROOT)} imports {module}: " \
                    f"{package} may import only {sorted(ALLOWED[package]) or 'no project package'}"


def test_no_import_cycle_between_modules():
    graph = {name: set() for name in MODULES}
    for name, path in MODULES.items():
        for module, names in _imports(path):
            graph[name].update(t for t in _project_target(module, names) if t != name)
    state: dict[str, int] = {}

    def visit(node: str, trail: list[str]) -> None:
        state[node] = 1
        for nxt in sorted(graph[node]):
            if state.get(nxt) == 1:
                cycle = [*trail[trail.index(nxt):], nxt] if nxt in trail else [node, nxt]
                pytest.fail("import cycle: " + " -> ".join(cycle))
            if nxt not in state:
                visit(nxt, [*trail, nxt])
        state[node] = 2

    for name in sorted(graph):
        if name not in state:
            visit(name, [name])


def test_no_module_imports_another_modules_private_names():
    for name, path in MODULES.items():
        for module, names in _imports(path):
            if module.split(".")[0] not in ALLOWED or module == name:
                continue
            private = [n for n in names if n.startswith("_") and not n.startswith("__")]
            assert not private, f"{path.relative_to(ROOT)} imports {private} from {module}"


def test_no_module_is_over_the_size_limit():
    for path in MODULES.values():
        lines = len(path.read_text().splitlines())
        assert lines <= MAX_MODULE_LINES, f"{path.relative_to(ROOT)}: {lines} lines"


def test_recording_needs_no_plotting_or_distributed_computing():
    for name, path in MODULES.items():
        if name.split(".")[0] != "clutch_bag":
            continue
        for module, _ in _imports(path):
            assert module.split(".")[0] not in RECORDING_FORBIDDEN, \
                f"{path.relative_to(ROOT)} imports {module}"
    xml = (ROOT / "clutch_bag" / "package.xml").read_text()
    for key in ("matplotlib", "plotly", "dask", "tqdm"):
        assert key not in xml, f"clutch_bag/package.xml depends on {key}"


def test_no_test_module_imports_another():
    # shared helpers live in conftest.py or a helper module of tests/ (not named test_*.py)
    tests = ROOT / "tests"
    test_modules = {path.stem for path in tests.glob("test_*.py")}
    for path in sorted(tests.glob("*.py")):
        imported = set()
        for module, names in _imports(path):
            parts = module.split(".")
            if parts[0] == "tests":  # from tests.test_x import ..., from tests import test_x
                imported.update(parts[1:2] or names)
            else:
                imported.add(parts[0])
        assert not imported & test_modules, \
            f"tests/{path.name} imports {sorted(imported & test_modules)}: move what they " \
            "share into conftest.py or a helper module"
