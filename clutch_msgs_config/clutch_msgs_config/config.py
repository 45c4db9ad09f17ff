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

import contextlib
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
    check_consistency,
    specs_by_name,
    validate_overrides,
)
from clutch_msgs_config.schema import check_value, coerce, int64_reason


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


try:  # libyaml's event parser (C), when PyYAML has it: the composer below stays Python's
    from yaml._yaml import CParser as _EventParser
except ImportError:  # pragma: no cover - a PyYAML built without libyaml
    from yaml.parser import Parser
    from yaml.reader import Reader
    from yaml.scanner import Scanner

    class _EventParser(Reader, Scanner, Parser):  # type: ignore[no-redef]
        """PyYAML's own reader, scanner and parser: YAML events from a stream."""

        def __init__(self, stream: Any) -> None:
            Reader.__init__(self, stream)
            Scanner.__init__(self)
            Parser.__init__(self)


class BoundedYamlLoader(yaml.composer.Composer, yaml.constructor.SafeConstructor,
                        yaml.resolver.Resolver, _EventParser):
    """PyYAML's safe loader (no objects built) with bounded work whatever the text says:
    mappings and lists nest at most ``max_depth`` deep, and the document holds at most
    ``max_nodes`` nodes counting each alias as the nodes it repeats (every reader that walks
    the values expands them); an alias inside its own anchor is refused; an integer beyond
    ``MAX_INT_BITS`` and a scalar that does not convert (a timestamp of month 13, a base-60
    float beyond a double) are refused with their place. Every refusal is a ``yaml.YAMLError``
    with a mark. The events come from libyaml where PyYAML has it (~6x faster on a large
    file); composing, the limits and the values are PyYAML's own Python code."""

    max_depth = 32          # nested mappings and lists (a parameter file needs ~6)
    max_nodes = 20_000      # YAML nodes (keys, values, collections), aliases expanded
    allow_aliases = True    # False: an alias is refused, saying ``aliases_note``
    aliases_note = "this file takes none"

    def __init__(self, stream: Any) -> None:
        _EventParser.__init__(self, stream)
        yaml.composer.Composer.__init__(self)
        yaml.constructor.SafeConstructor.__init__(self)
        yaml.resolver.Resolver.__init__(self)
        self._depth = 0
        self._nodes = 0
        self._expanded: dict[int, int] = {}  # id(anchored node) -> nodes it stands for
        self._open_anchors: set[str] = set()

    def _count(self, nodes: int, mark: Any) -> None:
        self._nodes += nodes
        if self._nodes > self.max_nodes:
            bomb = " once its aliases are expanded (an alias bomb?)" if self.allow_aliases else ""
            raise YamlLimitError(None, None, f"more than {self.max_nodes} values and keys{bomb}",
                                 mark)

    def compose_node(self, parent: Any, index: Any) -> Any:
        if self.check_event(yaml.AliasEvent):
            event = self.peek_event()
            if not self.allow_aliases:
                raise YamlLimitError(None, None, f"an alias (*{event.anchor}); "
                                     f"{self.aliases_note}", event.start_mark)
            if event.anchor in self._open_anchors:
                raise YamlLimitError(None, None, f"the alias *{event.anchor} is inside its own "
                                     "anchor (a value that contains itself)", event.start_mark)
            node = super().compose_node(parent, index)
            self._count(self._expanded.get(id(node), 1), event.start_mark)
            return node
        event = self.peek_event()
        if self._depth >= self.max_depth:
            raise YamlLimitError(None, None, f"nested deeper than {self.max_depth} levels",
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

    def construct_object(self, node: Any, deep: bool = False) -> Any:
        """A node's value; a scalar that does not convert is a ConstructorError at it."""
        try:
            return super().construct_object(node, deep)
        except (ValueError, OverflowError, TypeError) as exc:
            if isinstance(exc, yaml.YAMLError):
                raise
            raise yaml.constructor.ConstructorError(
                None, None, f"{str(node.value)[:40]!r} cannot be read as a value "
                f"({str(exc)[:120]})", node.start_mark) from None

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


BoundedYamlLoader.add_constructor("tag:yaml.org,2002:int", BoundedYamlLoader.construct_yaml_int)


class RosYamlLoader(BoundedYamlLoader):
    """YAML as rcl reads a parameter file, within ``BoundedYamlLoader``'s limits: a plain
    ``1e3`` is a double there (PyYAML's YAML 1.1 wants ``1.0e+3`` and reads ``1e3`` as a
    string); a quoted one stays a string. Aliases are counted as the nodes they repeat (rcl
    refuses them outright)."""

    max_depth = MAX_DEPTH
    max_nodes = MAX_NODES


RosYamlLoader.add_implicit_resolver("tag:yaml.org,2002:float", _PLAIN_EXPONENT,
                              list("-+.0123456789"))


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


def read_yaml_file(path: str | Path) -> Any:
    """The one YAML document of a file (UTF-8, at most MAX_FILE_BYTES, ``RosYamlLoader``'s
    limits); ConfigError (one line naming the file and the place) when it cannot be used."""
    path = Path(path)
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
    data = read_yaml_file(path)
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


def _file_vehicle(path: Path, sections: Mapping[str, Mapping[str, Any]]
                  ) -> dict[str, tuple[Any, str]]:
    """The ``vehicle.*`` values the node sections of one file (``clutch_plant``,
    ``/**/clutch_controller``, ...; not ``/**``) give, as {name: (value, where)}: one vehicle
    for both rig nodes, over the file's sections for any node. Two values for the two nodes
    are a ConfigError (``share_vehicle``)."""
    by_node: dict[str, dict[str, Any]] = {n: {} for n in RIG_NODES}
    where: dict[tuple[str, str], str] = {}
    for section, params in sections.items():
        if _for_any_node(section):
            continue
        for owner in (n for n in RIG_NODES if _applies_to(section, n)):
            for key, value in params.items():
                if is_vehicle(key):
                    by_node[owner][key] = value
                    where[owner, key] = f"{path}: {section}.{key}"
    shared = share_vehicle(by_node, lambda n, k: f"{where[n, k]} = {by_node[n][k]!r}")
    return {key: (value, next(where[n, key] for n in RIG_NODES if (n, key) in where))
            for key, value in shared[PLANT_NODE].items()}


def node_params(node: str, files: Iterable[str | Path] | None = None,
                overrides: Mapping[str, Any] | None = None) -> dict[str, ParamValue]:
    """Validated parameter values of ``node`` from ``files`` (later ones win) and overrides.

    Keys a file sets for every node (``/**``) that ``node`` does not have are skipped; keys
    set for ``node`` itself must exist in its schema. A ``vehicle.*`` value in a section of
    either rig node is the vehicle of both, over the file's sections for any node.
    """
    merged, origin = _file_params(node, files)
    for key, value in (overrides or {}).items():
        merged[key] = value
        origin[key] = f"override {key}"
    return _validated(node, merged, origin)


def _file_params(node: str, files: Iterable[str | Path] | None
                 ) -> tuple[dict[str, Any], dict[str, str]]:
    """The values ``files`` give ``node`` (``node_params``' rules, not yet validated) and,
    per key, where it comes from (``path: section.key``)."""
    names = {spec.name for spec in SCHEMAS[node]}
    merged: dict[str, Any] = {}
    origin: dict[str, str] = {}
    for path in files if files is not None else default_param_files():
        sections = read_params_file(path)
        for section, params in sections.items():
            if not _applies_to(section, node):
                continue
            for key, value in params.items():
                if key in ("use_sim_time",):
                    continue
                if key not in names:
                    if _for_any_node(section):
                        continue
                    raise ConfigError(f"{path}: {section}: unknown parameter {key!r}")
                if _for_any_node(section) or not is_vehicle(key):
                    merged[key] = value
                    origin[key] = f"{path}: {section}.{key}"
        for key, (value, where) in _file_vehicle(path, sections).items():
            merged[key] = value  # the vehicle a node section names, for every rig node
            origin[key] = where
    return merged, origin


def _validated(node: str, merged: Mapping[str, Any], origin: Mapping[str, str]
               ) -> dict[str, ParamValue]:
    """``validate_overrides`` of ``merged``; a refusal names where the value came from."""
    try:
        return validate_overrides(node, merged)
    except ParameterError as exc:
        bad = next((k for k in origin if str(exc).startswith(k) or f"{k} " in str(exc)), None)
        where = origin.get(bad, "configuration") if bad else "configuration"
        raise ConfigError(f"{where}: {exc}") from None


class NodeBase:
    """One node's merged files and overrides, validated once, for many runs that each add
    their own settings (``with_settings``): the values and the refusals of ``node_params``
    with those settings as the last overrides, at the cost of checking only the settings
    and the cross-parameter rules (``check_consistency``) per run."""

    def __init__(self, node: str, files: Iterable[str | Path] | None,
                 overrides: Mapping[str, Any]) -> None:
        self.node = node
        self.error: ConfigError | None = None
        try:
            self.merged, self.origin = _file_params(node, files)
        except ConfigError as exc:  # raised by each run, in the order node_params meets it
            self.error, self.merged, self.origin = exc, {}, {}
        for key, value in overrides.items():
            self.merged[key] = value
            self.origin[key] = f"override {key}"
        self.specs = specs_by_name(SCHEMAS[node])
        self.values: dict[str, ParamValue] | None = None
        if self.error is not None:
            return
        # a base that fails may be mended by a run's settings: those runs check it whole
        with contextlib.suppress(ParameterError):
            self.values = validate_overrides(node, self.merged)
        # each run gets lists of its own, as validate_overrides gives them
        self.lists = [k for k, v in (self.values or {}).items() if isinstance(v, list)]

    def with_settings(self, settings: Mapping[str, Any]) -> dict[str, ParamValue]:
        """``node_params(node, files, {**overrides, **settings})``; ConfigError as it."""
        if self.error is not None:
            raise ConfigError(str(self.error)) from None
        values = self._checked(settings)
        if values is None:  # refused (or a base only the settings mend): the whole check
            merged = {**self.merged, **settings}
            origin = {**self.origin, **{key: f"override {key}" for key in settings}}
            return _validated(self.node, merged, origin)
        return values

    def _checked(self, settings: Mapping[str, Any]) -> dict[str, ParamValue] | None:
        """The values with ``settings`` applied when the base and every setting pass each
        rule, else None (the same coercion and checks as ``validate_overrides``)."""
        if self.values is None:
            return None
        values = dict(self.values)
        for key in self.lists:
            values[key] = list(values[key])
        for name, value in settings.items():
            spec = self.specs.get(name)
            if spec is None:
                return None
            value = coerce(spec, value)
            if check_value(spec, value):
                return None
            values[name] = value
        return None if check_consistency(values) else values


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

    def _overrides(self) -> dict[str, dict[str, Any]]:
        """The scenario's overrides of both nodes, its ``vehicle.*`` shared by both."""
        return share_vehicle({PLANT_NODE: self.plant, CONTROLLER_NODE: self.controller},
                             lambda n, k: f"scenario {self.name}: {n}.{k} = "
                             f"{(self.plant if n == PLANT_NODE else self.controller)[k]!r}")

    def _files(self, files: Iterable[str | Path] | None) -> list[str | Path] | None:
        """``files`` (None: the shipped ones) with the preset last."""
        files = list(files) if files is not None else None
        if self.preset:
            files = [*(files if files is not None else default_param_files()),
                     preset_file(self.preset)]
        return files

    def params(self, node: str, files: Iterable[str | Path] | None = None,
               extra: Mapping[str, Any] | None = None) -> dict[str, ParamValue]:
        """``node``'s validated values: ``files`` (None: the shipped ones), the preset, the
        scenario (its ``vehicle.*`` shared by both nodes), then ``extra``, which is this node's
        alone: give both nodes' settings to ``resolve`` to have their ``vehicle.*`` shared."""
        scenario = self._overrides()
        return node_params(node, self._files(files), {**scenario[node], **(extra or {})})

    def resolve(self, files: Iterable[str | Path] | None = None,
                sets: Mapping[str, Mapping[str, Any]] | None = None
                ) -> dict[str, dict[str, ParamValue]]:
        """Both rig nodes' validated values for a run: the shipped files < ``files`` (in
        order) < the scenario < ``sets`` ({node: {name: value}}, the run's own settings), each
        ``vehicle.*`` one value for both nodes at every level (docs/offline.md, "One name, one
        meaning"). ConfigError when a setting has no place or the nodes disagree."""
        shared = collect_sets(sets)
        return self.resolver(files).resolve_collected(shared)

    def resolver(self, files: Iterable[str | Path] | None = None) -> RunResolver:
        """``resolve`` for many runs over the same ``files``: the files and the scenario read
        and checked once (a sweep's points); a refusal is raised by the run that meets it."""
        try:
            scenario = self._overrides()
            files = self._files(files)
        except ConfigError as exc:  # raised by each run, as ``resolve`` raises it
            return RunResolver({}, exc)
        return RunResolver({node: NodeBase(node, files, scenario[node]) for node in RIG_NODES})


def collect_sets(sets: Mapping[str, Mapping[str, Any]] | None) -> dict[str, dict[str, Any]]:
    """``collect_settings`` of {node: {name: value}} (each labelled ``node:name=value``)."""
    return collect_settings(Setting(node, name, value, f"{node}:{name}={value!r}")
                            for node, values in (sets or {}).items()
                            for name, value in values.items())


class RunResolver:
    """``Scenario.resolve(files, sets)`` of one scenario and files for many runs (each node's
    base a ``NodeBase``): the same values, the same refusals."""

    def __init__(self, bases: Mapping[str, NodeBase], error: ConfigError | None = None) -> None:
        self.bases = dict(bases)
        self.error = error  # the scenario's or the preset's refusal, raised by every run

    def resolve_collected(self, shared: Mapping[str, Mapping[str, Any]]
                          ) -> dict[str, dict[str, ParamValue]]:
        """Both rig nodes' values of one run whose settings ``shared`` ({node: {name: value}})
        are placed and their ``vehicle.*`` shared (``collect_settings``); ``Scenario.resolve``'s
        values and refusals."""
        if self.error is not None:
            raise ConfigError(str(self.error)) from None
        return {node: self.bases[node].with_settings(shared[node]) for node in RIG_NODES}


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
    data = read_yaml_file(path)
    if not isinstance(data, Mapping):
        raise ConfigError(f"{path}: expected a mapping of scenario keys")
    unknown = sorted(set(data) - SCENARIO_KEYS)
    if unknown:
        raise ConfigError(f"{path}: unknown key {unknown[0]!r} (allowed: "
                          f"{', '.join(sorted(SCENARIO_KEYS))})")
    vehicle = {f"vehicle.{k}": v for k, v in flatten(data.get("vehicle") or {}).items()}
    sections = {PLANT_NODE: flatten(data.get("plant") or {}),
                CONTROLLER_NODE: flatten(data.get("controller") or {})}
    # a vehicle value in the plant's or the controller's section is the vehicle of both,
    # over the top-level vehicle mapping
    key_of = {PLANT_NODE: "plant", CONTROLLER_NODE: "controller"}
    shared = share_vehicle(sections, lambda n, k: f"{path}: {key_of[n]}.{k} = "
                           f"{sections[n][k]!r}")
    plant = {**vehicle, **shared[PLANT_NODE]}
    controller = {**vehicle, **shared[CONTROLLER_NODE]}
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


RIG_NODES = (PLANT_NODE, CONTROLLER_NODE)
MODEL_ERROR_HINT = (f"for a controller that believes another vehicle, set {CONTROLLER_NODE}:"
                    "model_error.gear or model_error.{mass,engine_inertia,clutch_inertia,"
                    "gearbox_inertia}")


def is_vehicle(name: str) -> bool:
    """Whether ``name`` is vehicle data (``vehicle.*``): one value that both nodes share."""
    return name.startswith("vehicle.")


@dataclass(frozen=True)
class Setting:
    """One parameter setting as a user writes it: ``node`` (None: not named), ``name``,
    ``value`` and ``label`` (how an error names it, e.g. ``--set clutch_plant:x=1``)."""

    node: str | None
    name: str
    value: Any
    label: str


def place_setting(node: str | None, name: str) -> tuple[str, ...]:
    """The rig nodes a setting ``[node:]name`` is written to, before ``vehicle.*`` is shared:
    a ``vehicle.*`` name the node written (both if none); another name that node alone (it
    must have it) or, without a node, every node whose schema has it. ConfigError: an unknown
    node or name, or a node without the name (the message names the node that has it)."""
    owners = _owners(name)
    if node is not None and node not in RIG_NODES:
        raise ConfigError(f"unknown node {node!r}: expected {PLANT_NODE} or {CONTROLLER_NODE}")
    if not owners:
        raise ConfigError(f"unknown parameter {name!r} (neither {PLANT_NODE} nor "
                          f"{CONTROLLER_NODE} has it)")
    if node is not None and node not in owners:
        raise ConfigError(f"{node} has no parameter {name!r} (it is {' and '.join(owners)}'s)")
    if node is not None:
        return (node,)
    return owners


@functools.lru_cache(maxsize=4096)
def _owners(name: str) -> tuple[str, ...]:
    """The rig nodes whose schema has ``name`` (the schemas are fixed at import)."""
    return tuple(n for n in RIG_NODES if any(s.name == name for s in SCHEMAS[n]))


def share_vehicle(by_node: Mapping[str, Mapping[str, Any]],
                  label: Any = None) -> dict[str, dict[str, Any]]:
    """``by_node`` ({node: {name: value}}, one precedence level) with each ``vehicle.*`` value
    given to both rig nodes. Two different values for the two nodes are a ConfigError naming
    both (``label(node, name)`` says where each comes from) and pointing to ``model_error.*``,
    the named way to give the controller another belief."""
    out = {node: dict(by_node.get(node) or {}) for node in RIG_NODES}
    plant, controller = out[PLANT_NODE], out[CONTROLLER_NODE]
    for key in [k for k in {**plant, **controller} if is_vehicle(k)]:
        if key in plant and key in controller and not _same(plant[key], controller[key]):
            name = label or (lambda n, k: f"{n}:{k}={out[n][k]!r}")
            raise ConfigError(f"{name(PLANT_NODE, key)} and {name(CONTROLLER_NODE, key)} give "
                              f"the vehicle two values of {key}; vehicle.* is one vehicle for "
                              f"both nodes (set it once); {MODEL_ERROR_HINT}")
        value = plant[key] if key in plant else controller[key]
        plant[key] = controller[key] = value
    return out


def _same(a: Any, b: Any) -> bool:
    """Whether two settings are one value (1800 and 1800.0 are; True and 1 are not)."""
    return a == b and isinstance(a, bool) == isinstance(b, bool)


def collect_settings(settings: Iterable[Setting]) -> dict[str, dict[str, Any]]:
    """The settings of one precedence level (in order, a later one of a node's name winning)
    as {node: {name: value}} for both rig nodes: each placed by ``place_setting``, then
    ``vehicle.*`` shared (``share_vehicle``). ConfigError names the setting at fault."""
    by_node: dict[str, dict[str, Any]] = {n: {} for n in RIG_NODES}
    labels: dict[tuple[str, str], str] = {}
    for setting in settings:
        try:
            nodes = place_setting(setting.node, setting.name)
        except ConfigError as exc:
            raise ConfigError(f"{setting.label}: {exc}") from None
        for node in nodes:
            by_node[node][setting.name] = setting.value
            labels[node, setting.name] = setting.label
    return share_vehicle(by_node, lambda n, k: labels[n, k])


def split_setting(text: str) -> tuple[str | None, str, str]:
    """``[NODE:]NAME=VALUE`` as (node or None, name, value text); ConfigError if malformed."""
    left, eq, raw = text.partition("=")
    node, colon, name = left.partition(":")
    if not colon:
        node, name = None, left
    name = name.strip()
    if not eq or not name:
        raise ConfigError(f"expected [{PLANT_NODE}|{CONTROLLER_NODE}:]NAME=VALUE")
    return (node.strip() if node is not None else None), name, raw


def add_setting_arguments(parser: Any, *, sets: bool = True, files_note: str = "",
                          sets_note: str = "") -> None:
    """The options every tool reads settings with, declared once: ``--params-file``
    (repeatable; files over the shipped ones) and, with ``sets``, ``--set [NODE:]NAME=VALUE``
    (``parse_sets``); a note per tool says where its own settings come in."""
    parser.add_argument("--params-file", action="append", default=[], metavar="FILE",
                        help="extra ROS 2 parameter file(s), applied over the shipped ones"
                        + (f"; {files_note}" if files_note else ""))
    if sets:
        parser.add_argument("--set", action="append", default=[],
                            metavar="[NODE:]NAME=VALUE",
                            help="one parameter, e.g. clutch_controller:slip_pid.p=2.0 or "
                            "vehicle.gear=2; vehicle.* is one value for both nodes however "
                            "written (docs/offline.md, \"One name, one meaning\")"
                            + (f"; {sets_note}" if sets_note else ""))


def parse_sets(items: Sequence[str], option: str = "--set") -> dict[str, dict[str, Any]]:
    """``[NODE:]NAME=VALUE`` items (``--set``, ``set:=``) as {node: {name: value}} for both
    rig nodes, values read as YAML, with the one meaning every tool gives them
    (docs/offline.md, "One name, one meaning"): ``vehicle.*`` is the vehicle, the same value
    in both nodes however it is written; another name goes to the node written, or without
    one to every node that has it. ConfigError (one line) when an item has no place."""
    settings = []
    for item in items:
        try:
            node, name, raw = split_setting(item)
        except ConfigError as exc:
            raise ConfigError(f"{option} {item!r}: {exc}") from None
        try:
            value = load_yaml(raw)
        except yaml.YAMLError as exc:
            raise ConfigError(f"{option} {item!r}{_yaml_problem(exc)}") from None
        settings.append(Setting(node, name, value, f"{option} {item}"))
    return collect_settings(settings)
