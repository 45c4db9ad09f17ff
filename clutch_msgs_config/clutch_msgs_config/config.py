"""YAML configuration: ROS 2 parameter files and scenarios, with errors that name file and key.

Parameter files use the ``ros2 run --ros-args --params-file`` layout, so the same files serve
``ros2 launch``, the rig launcher and the offline tools::

    /**:                      # every node
      ros__parameters:
        vehicle: {mass: 1200.0, ...}
    clutch_controller:        # one node
      ros__parameters:
        slip_pid: {p: 1.52}

A scenario (``config/scenarios/<name>.yaml``) names parameter overrides per node, a duration,
optionally a ``preset`` (a parameter file of ``config/``, e.g. ``paper``: the paper's
controller, applied after the other files) and, for open-loop runs, fixed torques instead of
the controller.
"""

from __future__ import annotations

import functools
import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import yaml

from clutch_msgs_config.interface import CONTROLLER_NODE, PLANT_NODE
from clutch_msgs_config.params import (
    SCHEMAS,
    ParameterError,
    ParamValue,
    validate_overrides,
)


class ConfigError(ValueError):
    """A configuration file that cannot be used; the message names the file and the key."""


def config_dir() -> Path:
    """Folder of the YAML files shipped with the package."""
    return Path(str(resources.files("clutch_msgs_config") / "config"))


def fastdds_profile() -> Path:
    """The rig's Fast DDS profile (faster discovery on a loaded machine; config/fastdds.xml)."""
    return config_dir() / "fastdds.xml"


def dds_environment(env: dict[str, str]) -> dict[str, str]:
    """``env`` with the rig's discovery settings where it has none of its own: this host only
    (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``) and the rig's Fast DDS profile."""
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    if not (env.get("FASTDDS_DEFAULT_PROFILES_FILE") or env.get("FASTRTPS_DEFAULT_PROFILES_FILE")):
        env["FASTDDS_DEFAULT_PROFILES_FILE"] = str(fastdds_profile())
    return env


def default_param_files() -> list[Path]:
    return [config_dir() / name for name in ("vehicle.yaml", "plant.yaml", "controller.yaml")]


def preset_file(name: str) -> Path:
    """A parameter file shipped in ``config/`` by name (``paper``: the paper's controller)."""
    path = config_dir() / f"{name}.yaml"
    if name in ("vehicle", "plant", "controller") or not path.is_file():
        known = sorted(p.stem for p in config_dir().glob("*.yaml")
                       if p.stem not in ("vehicle", "plant", "controller"))
        raise ConfigError(f"unknown preset {name!r}; known: {', '.join(known)}")
    return path


def paper_files() -> list[Path]:
    """The default parameter files with the paper's controller (config/paper.yaml) on top."""
    return [*default_param_files(), preset_file("paper")]


class RosYamlLoader(yaml.SafeLoader):
    """YAML as rcl reads a parameter file: a plain ``1e3`` is a double there (PyYAML's YAML
    1.1 wants ``1.0e+3`` and reads ``1e3`` as a string); a quoted one stays a string."""


RosYamlLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)[eE][-+]?[0-9]+$"), list("-+.0123456789"))


def load_yaml(text: Any) -> Any:
    """One YAML document (a string or a stream) read as rcl reads parameter values."""
    return yaml.load(text, Loader=RosYamlLoader)  # a SafeLoader: no objects built


def _read_yaml(path: Path) -> Any:
    if not path.is_file():
        raise ConfigError(f"{path}: no such file")
    try:
        with path.open(encoding="utf-8") as stream:
            return load_yaml(stream)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" (line {mark.line + 1}, column {mark.column + 1})" if mark else ""
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise ConfigError(f"{path}{where}: malformed YAML: {problem}") from None


def flatten(tree: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """``{'a': {'b': 1}}`` -> ``{'a.b': 1}`` (ROS parameter names)."""
    flat: dict[str, Any] = {}
    for key, value in tree.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            flat.update(flatten(value, f"{name}."))
        else:
            flat[name] = value
    return flat


def read_params_file(path: str | Path) -> dict[str, dict[str, Any]]:
    """Node name (or ``/**``) -> flat parameter dict, as written in a ROS 2 parameter file."""
    path = Path(path)
    try:
        stamp = path.stat().st_mtime_ns
    except OSError:
        stamp = None
    return {node: dict(params) for node, params in _read_params_cached(path, stamp).items()}


@functools.lru_cache(maxsize=64)
def _read_params_cached(path: Path, stamp: int | None) -> dict[str, dict[str, Any]]:
    data = _read_yaml(path)
    if data is None:
        return {}
    if not isinstance(data, Mapping):
        raise ConfigError(f"{path}: expected node names at the top level")
    nodes: dict[str, dict[str, Any]] = {}
    for node, body in data.items():
        if not isinstance(body, Mapping) or "ros__parameters" not in body:
            raise ConfigError(f"{path}: {node}: expected a 'ros__parameters' mapping")
        params = body["ros__parameters"] or {}
        if not isinstance(params, Mapping):
            raise ConfigError(f"{path}: {node}.ros__parameters: expected a mapping")
        nodes[str(node).lstrip("/")] = flatten(params)
    return nodes


def _applies_to(section: str, node: str) -> bool:
    """Whether a file's section (its node name, leading "/" dropped) names ``node`` in the
    root namespace, as rcl matches it: ``*`` is one name, ``**`` any number of them (design
    article "ROS 2 command line arguments"), so ``/**/clutch_controller`` names it too."""
    return _names_match(section.split("/"), [node])


def _names_match(pattern: list[str], names: list[str]) -> bool:
    if not pattern:
        return not names
    head, rest = pattern[0], pattern[1:]
    if head == "**":
        return any(_names_match(rest, names[i:]) for i in range(len(names) + 1))
    return bool(names) and head in ("*", names[0]) and _names_match(rest, names[1:])


def node_params(node: str, files: Iterable[str | Path] | None = None,
                overrides: Mapping[str, Any] | None = None) -> dict[str, ParamValue]:
    """Validated parameter values of ``node`` from ``files`` (later ones win) and overrides.

    Keys a file sets for every node (``/**``) that ``node`` does not have are skipped; keys
    set for ``node`` itself must exist in its schema.
    """
    schema = SCHEMAS[node]
    names = {spec.name for spec in schema}
    merged: dict[str, Any] = {}
    origin: dict[str, str] = {}
    for path in files if files is not None else default_param_files():
        for section, params in read_params_file(path).items():
            if not _applies_to(section, node):
                continue
            for key, value in params.items():
                if key in ("use_sim_time",):
                    continue
                if key not in names:
                    if section.rsplit("/", 1)[-1] in ("*", "**"):  # a section for any node
                        continue
                    raise ConfigError(f"{path}: {section}: unknown parameter {key!r}")
                merged[key] = value
                origin[key] = f"{path}: {section}.{key}"
    for key, value in (overrides or {}).items():
        merged[key] = value
        origin[key] = f"override {key}"
    try:
        return validate_overrides(node, merged)
    except ParameterError as exc:
        bad = next((k for k in origin if str(exc).startswith(k) or f"{k} " in str(exc)), None)
        where = origin.get(bad, "configuration") if bad else "configuration"
        raise ConfigError(f"{where}: {exc}") from None


@dataclass(frozen=True)
class Scenario:
    """A named run: overrides per node, duration (s) and optional open-loop torques (N*m)."""

    name: str
    description: str = ""
    duration: float = 3.0
    plant: dict[str, Any] = field(default_factory=dict)
    controller: dict[str, Any] = field(default_factory=dict)
    open_loop: dict[str, float] | None = None
    source: str = ""
    preset: str | None = None  # a parameter file of config/ applied after the others

    @property
    def model(self) -> str:
        return str(self.plant.get("model", "driveline"))

    def params(self, node: str, files: Iterable[str | Path] | None = None,
               extra: Mapping[str, Any] | None = None) -> dict[str, ParamValue]:
        own = self.plant if node == PLANT_NODE else self.controller
        shared = {k: v for k, v in self.plant.items() if k.startswith("vehicle.")}
        merged = {**shared, **own, **(extra or {})}
        if self.preset:
            files = [*(files if files is not None else default_param_files()),
                     preset_file(self.preset)]
        return node_params(node, files, merged)


SCENARIO_KEYS = {"name", "description", "duration", "vehicle", "plant", "controller",
                 "open_loop", "preset"}


def scenario_names() -> list[str]:
    return sorted(p.stem for p in (config_dir() / "scenarios").glob("*.yaml"))


def load_scenario(name_or_path: str | Path) -> Scenario:
    """A scenario by name (shipped) or by path; ConfigError names the file and key."""
    path = Path(name_or_path)
    if not path.suffix:
        path = config_dir() / "scenarios" / f"{name_or_path}.yaml"
        if not path.is_file():
            raise ConfigError(f"unknown scenario {str(name_or_path)!r}; known: "
                              f"{', '.join(scenario_names())}")
    data = _read_yaml(path)
    if not isinstance(data, Mapping):
        raise ConfigError(f"{path}: expected a mapping of scenario keys")
    unknown = sorted(set(data) - SCENARIO_KEYS)
    if unknown:
        raise ConfigError(f"{path}: unknown key {unknown[0]!r} (allowed: "
                          f"{', '.join(sorted(SCENARIO_KEYS))})")
    vehicle = {f"vehicle.{k}": v for k, v in flatten(data.get("vehicle") or {}).items()}
    plant = {**vehicle, **flatten(data.get("plant") or {})}
    controller = {**vehicle, **flatten(data.get("controller") or {})}
    open_loop = data.get("open_loop")
    if open_loop is not None:
        if not isinstance(open_loop, Mapping) or set(open_loop) - {"engine_torque",
                                                                    "clutch_torque"}:
            raise ConfigError(f"{path}: open_loop: expected engine_torque and clutch_torque")
        try:
            open_loop = {k: float(open_loop.get(k, 0.0)) for k in ("engine_torque",
                                                                    "clutch_torque")}
        except (TypeError, ValueError):
            raise ConfigError(f"{path}: open_loop: torques must be numbers") from None
    duration = data.get("duration", 3.0)
    if isinstance(duration, bool) or not isinstance(duration, int | float) or not \
            0 < duration <= 600:
        raise ConfigError(f"{path}: duration: must be a number of seconds in (0, 600]")
    preset = data.get("preset")
    if preset is not None:
        if not isinstance(preset, str):
            raise ConfigError(f"{path}: preset: expected the name of a parameter file")
        try:
            preset_file(preset)
        except ConfigError as exc:
            raise ConfigError(f"{path}: preset: {exc}") from None
    scenario = Scenario(name=str(data.get("name", path.stem)),
                        description=str(data.get("description", "")),
                        duration=float(duration), plant=plant, controller=controller,
                        open_loop=open_loop, source=str(path), preset=preset)
    for node in (PLANT_NODE, CONTROLLER_NODE):  # fail now, naming the file, not mid-run
        try:
            scenario.params(node)
        except ConfigError as exc:
            raise ConfigError(f"{path}: {exc}") from None
    return scenario


def parse_sets(items: Sequence[str]) -> dict[str, dict[str, Any]]:
    """``NODE:NAME=VALUE`` items (``--set``) as {node: {name: value}}; values read as YAML."""
    sets: dict[str, dict[str, Any]] = {PLANT_NODE: {}, CONTROLLER_NODE: {}}
    for item in items:
        node, sep, rest = item.partition(":")
        name, eq, raw = rest.partition("=")
        if not sep or not eq or node not in sets:
            raise ConfigError(f"--set {item!r}: expected {PLANT_NODE}|{CONTROLLER_NODE}:"
                              "NAME=VALUE")
        sets[node][name] = load_yaml(raw)
    return sets
