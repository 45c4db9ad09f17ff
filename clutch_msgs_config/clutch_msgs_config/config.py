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
from clutch_msgs_config.schema import int64_reason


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


MAX_FILE_BYTES = 1 << 20  # a parameter file or scenario: the shipped ones have ~4 kB
MAX_DEPTH = 32            # nested mappings and lists (a parameter file needs ~6)
MAX_NODES = 20_000        # YAML nodes (keys, values, collections) once aliases are expanded
MAX_INT_BITS = 4096       # an integer the loader builds at all (a ROS integer has 64 bits)
_PLAIN_EXPONENT = re.compile(r"^[-+]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)[eE][-+]?[0-9]+$")


class YamlLimitError(yaml.MarkedYAMLError):
    """A YAML text beyond the loader's limits (depth, expanded size, a recursive alias)."""


class RosYamlLoader(yaml.SafeLoader):
    """YAML as rcl reads a parameter file: a plain ``1e3`` is a double there (PyYAML's YAML
    1.1 wants ``1.0e+3`` and reads ``1e3`` as a string); a quoted one stays a string.

    Bounded work whatever the text says: mappings and lists nest at most ``MAX_DEPTH`` deep,
    and the document holds at most ``MAX_NODES`` nodes counting each alias as the nodes it
    repeats (rcl refuses aliases outright; PyYAML shares them, but every reader that walks the
    values expands them); an alias inside its own anchor is refused."""

    def __init__(self, stream: Any) -> None:
        super().__init__(stream)
        self._depth = 0
        self._nodes = 0
        self._expanded: dict[int, int] = {}  # id(anchored node) -> nodes it stands for
        self._open_anchors: set[str] = set()

    def _count(self, nodes: int, mark: Any) -> None:
        self._nodes += nodes
        if self._nodes > MAX_NODES:
            raise YamlLimitError(None, None, f"more than {MAX_NODES} values and keys once its "
                                 "aliases are expanded (an alias bomb?)", mark)

    def compose_node(self, parent: Any, index: Any) -> Any:
        if self.check_event(yaml.AliasEvent):
            event = self.peek_event()
            if event.anchor in self._open_anchors:
                raise YamlLimitError(None, None, f"the alias *{event.anchor} is inside its own "
                                     "anchor (a value that contains itself)", event.start_mark)
            node = super().compose_node(parent, index)
            self._count(self._expanded.get(id(node), 1), event.start_mark)
            return node
        event = self.peek_event()
        if self._depth >= MAX_DEPTH:
            raise YamlLimitError(None, None, f"nested deeper than {MAX_DEPTH} levels",
                                 event.start_mark)
        self._count(1, event.start_mark)
        before = self._nodes
        self._depth += 1
        if event.anchor is not None:
            self._open_anchors.add(event.anchor)
        try:
            node = super().compose_node(parent, index)
        finally:
            self._depth -= 1
            self._open_anchors.discard(event.anchor)
        if event.anchor is not None:
            self._expanded[id(node)] = 1 + self._nodes - before
        return node

    def construct_yaml_int(self, node: Any) -> int:
        """An integer scalar; one too long to write in decimal (Python's limit) is refused
        here, as a key or a value: it is far beyond a 64-bit integer anyway."""
        try:
            value = super().construct_yaml_int(node)
        except ValueError:  # more than 4300 decimal digits
            value = None
        if value is None or value.bit_length() > MAX_INT_BITS:
            raise yaml.constructor.ConstructorError(
                None, None, f"an integer of {len(node.value)} characters is beyond a 64-bit "
                "integer", node.start_mark)
        return value


RosYamlLoader.add_implicit_resolver("tag:yaml.org,2002:float", _PLAIN_EXPONENT,
                              list("-+.0123456789"))
RosYamlLoader.add_constructor("tag:yaml.org,2002:int", RosYamlLoader.construct_yaml_int)


class RosYamlDumper(yaml.SafeDumper):
    """YAML that ``RosYamlLoader`` (and rcl) read back as the same values: a string that the
    loader would take for a number (``'1e3'``) is quoted; doubles are written as ``repr``
    writes them with a ``.0`` before an exponent (``1.0e-05``), which YAML 1.1 readers such
    as ``ros2 param load`` also take as doubles; no aliases (rcl refuses them)."""

    def ignore_aliases(self, data: Any) -> bool:
        return True


RosYamlDumper.add_implicit_resolver("tag:yaml.org,2002:float", _PLAIN_EXPONENT,
                              list("-+.0123456789"))


def load_yaml(text: Any) -> Any:
    """One YAML document (a string or a stream) read as rcl reads parameter values, within the
    loader's limits (``RosYamlLoader``)."""
    return yaml.load(text, Loader=RosYamlLoader)  # a SafeLoader: no objects built


def dump_yaml(data: Any) -> str:
    """``data`` as YAML text that ``load_yaml`` reads back as the same values."""
    return yaml.dump(data, Dumper=RosYamlDumper, default_flow_style=False)


def _yaml_text(path: Path) -> str:
    """The file's text, read as UTF-8 (a byte-order mark allowed), at most MAX_FILE_BYTES."""
    if not path.is_file():
        raise ConfigError(f"{path}: no such file")
    try:
        with path.open("rb") as stream:
            data = stream.read(MAX_FILE_BYTES + 1)
    except OSError as exc:
        raise ConfigError(f"{path}: cannot be read: {exc.strerror or exc}") from None
    if len(data) > MAX_FILE_BYTES:
        raise ConfigError(f"{path}: larger than {MAX_FILE_BYTES} bytes; not a parameter file")
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        line = data.count(b"\n", 0, exc.start) + 1
        column = exc.start - (data.rfind(b"\n", 0, exc.start) + 1) + 1
        raise ConfigError(f"{path} (line {line}, column {column}): not UTF-8 text (byte "
                          f"0x{data[exc.start]:02x}); parameter files are read as UTF-8") from None


def _read_yaml(path: Path) -> Any:
    text = _yaml_text(path)
    try:
        return load_yaml(text)
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}{_yaml_problem(exc)}") from None


def _yaml_problem(exc: yaml.YAMLError) -> str:
    """`` (line L, column C): what is wrong`` of a YAML error, in one line."""
    mark = getattr(exc, "problem_mark", None)
    where = f" (line {mark.line + 1}, column {mark.column + 1})" if mark else ""
    problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
    kind = "" if isinstance(exc, YamlLimitError | yaml.constructor.ConstructorError) else (
        "malformed YAML: ")
    return f"{where}: {kind}{problem}"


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
        section = str(node).lstrip("/")
        flat = flatten(params)
        for key, value in flat.items():
            reason = int64_reason(key, value)
            if reason:
                raise ConfigError(f"{path}: {node}: {reason}")
        nodes[section] = flat
    return nodes


def _applies_to(section: str, node: str) -> bool:
    """Whether a file's section (its node name, leading "/" dropped) names ``node`` (a name in
    the root namespace, or a fully qualified ``/ns/name``), as rcl matches it: ``*`` is one
    name, ``**`` any number of them (design article "ROS 2 command line arguments"), so
    ``/**/clutch_controller`` names it too."""
    return _names_match(section.split("/"), node.strip("/").split("/"))


def _for_any_node(section: str) -> bool:
    return section.rsplit("/", 1)[-1] in ("*", "**")


def parameters_for_node(path: str | Path, node: str, *, any_node_sections: bool = True
                        ) -> dict[str, Any]:
    """The flat parameters a file gives ``node`` (``/ns/name`` or a name), as a node started
    with it would take them: sections for any node (``/**``, ``/*``) first, then the node's
    own, each in file order, a later value winning; without ``any_node_sections`` only the
    node's own. ConfigError when the file cannot be read or gives the node nothing."""
    sections = [(section, params) for section, params in read_params_file(path).items()
                if _applies_to(section, node)
                and (any_node_sections or not _for_any_node(section))]
    merged: dict[str, Any] = {}
    for _, params in sorted(sections, key=lambda item: not _for_any_node(item[0])):
        merged.update(params)
    if not merged:
        raise ConfigError(f"{path}: no parameters for {node}")
    return merged


def _names_match(pattern: list[str], names: list[str]) -> bool:
    """Whether ``pattern`` (names, ``*``, ``**``) matches ``names``: the positions in
    ``names`` the pattern can have reached, one pattern element at a time (linear in the
    pattern, however many ``**`` a hostile file writes)."""
    reached = {0}
    for head in pattern:
        if head == "**":
            reached = set(range(min(reached), len(names) + 1)) if reached else set()
        else:
            reached = {i + 1 for i in reached
                       if i < len(names) and head in ("*", names[i])}
        if not reached:
            return False
    return len(names) in reached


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
                    if _for_any_node(section):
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
        except (TypeError, ValueError, OverflowError):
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
        try:
            sets[node][name] = load_yaml(raw)
        except yaml.YAMLError as exc:
            raise ConfigError(f"--set {item!r}{_yaml_problem(exc)}") from None
    return sets
