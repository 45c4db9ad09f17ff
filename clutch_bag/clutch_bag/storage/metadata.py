"""The bag's metadata: rosbag2's ``metadata.yaml`` as a typed structure (one writer, one
parser), QoS profiles as rosbag2 writes them, and the parameter records.

``BagInfo.to_yaml`` writes what rosbag2_storage's yaml.hpp encodes for a ``BagMetadata``
(version 9; the same text, without its top key, is the ``serialized_metadata`` of the
``rosbag2`` MCAP metadata record). ``BagInfo.parse`` reads any version leniently: a file that
is no rosbag2 metadata raises ``MetadataError``; a topic list, start time or message count
it cannot read leaves ``topics`` None (the files then say what the bag holds).
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from clutch_msgs_config.config import BoundedYamlLoader

ROSBAG2_VERSION = 9
DEFAULT_ROS_DISTRO = "kilted"   # the ROS 2 wheels this project runs on; ROS_DISTRO wins
INFO_KEY = "rosbag2_bagfile_information"
INFINITE = {"sec": 9223372036, "nsec": 854775807}   # RMW_DURATION_INFINITE
PARAMETERS_METADATA = "clutch_rig/parameters"   # MCAP metadata record name prefix


class MetadataError(ValueError):
    """A metadata.yaml that is not rosbag2 metadata (no information map or file list)."""


def qos_dict(*, depth: int = 10, reliability: str = "reliable",
             durability: str = "volatile", history: str = "keep_last",
             deadline: Mapping[str, int] | None = None,
             lifespan: Mapping[str, int] | None = None, liveliness: str = "automatic",
             liveliness_lease_duration: Mapping[str, int] | None = None,
             avoid_ros_namespace_conventions: bool = False) -> dict[str, Any]:
    """One QoS profile as rosbag2 (v9) writes it in ``offered_qos_profiles``: policy names
    as rmw spells them, durations as {sec, nsec} (infinite by default)."""
    return {
        "history": history, "depth": int(depth), "reliability": reliability,
        "durability": durability, "deadline": dict(deadline or INFINITE),
        "lifespan": dict(lifespan or INFINITE), "liveliness": liveliness,
        "liveliness_lease_duration": dict(liveliness_lease_duration or INFINITE),
        "avoid_ros_namespace_conventions": bool(avoid_ros_namespace_conventions),
    }


MAX_METADATA_BYTES = 16 << 20  # metadata.yaml of a bag with 20,000 files has 3 MB


class MetadataLoader(BoundedYamlLoader):
    """YAML as rosbag2 writes it: plain values, no anchors or aliases (yaml-cpp's emitter in
    rosbag2_storage writes none). An alias is refused, so a few hundred bytes cannot expand
    into millions of values for every reader that walks them; nesting, the number of values
    and the size of integers are bounded (``BoundedYamlLoader``), so any text reads or is a
    ``yaml.YAMLError`` within a few seconds."""

    max_depth = 32          # rosbag2 nests ~6 deep (a topic's QoS durations)
    max_nodes = 400_000     # ~8 per file entry, ~60 per topic: 20,000 files take ~170,000
    allow_aliases = False
    aliases_note = "rosbag2 writes none"


def load_metadata_yaml(text: str) -> Any:
    """One YAML document of rosbag2 metadata (MetadataLoader's rules; at most
    MAX_METADATA_BYTES characters)."""
    if len(text) > MAX_METADATA_BYTES:
        raise yaml.YAMLError(f"larger than {MAX_METADATA_BYTES} bytes")
    return yaml.load(text, Loader=MetadataLoader)  # a SafeLoader: no objects built


def read_metadata_text(path: Path) -> str:
    """The text of a metadata.yaml, read as UTF-8 (rosbag2 writes UTF-8) and at most
    MAX_METADATA_BYTES + 1 bytes of it; OSError, UnicodeDecodeError, or MetadataError when
    it is larger."""
    with path.open("rb") as stream:
        data = stream.read(MAX_METADATA_BYTES + 1)
    if len(data) > MAX_METADATA_BYTES:
        raise MetadataError(f"larger than {MAX_METADATA_BYTES} bytes")
    return data.decode("utf-8")


def dump_yaml(value: Any) -> str:
    """YAML text in rosbag2's key order (as given, not sorted)."""
    return yaml.safe_dump(value, sort_keys=False)


# libyaml's emitter, where PyYAML has it: the same text as safe_dump's for the bag's
# metadata, several times faster (the writer sizes its disk reserve by it on every topic)
_FAST_DUMPER = getattr(yaml, "CSafeDumper", yaml.SafeDumper)


def yaml_length(value: Any) -> int:
    """Characters of ``dump_yaml(value)``, measured with the fastest emitter at hand."""
    return len(yaml.dump(value, Dumper=_FAST_DUMPER, sort_keys=False))


def parse_qos(value: Any) -> list:
    """QoS profiles from metadata.yaml (a list) or a channel's ``offered_qos_profiles``
    (YAML text); [] when they do not read as a list."""
    if isinstance(value, str):
        try:
            value = load_metadata_yaml(value)
        except yaml.YAMLError:
            return []
    return value if isinstance(value, list) else []


@dataclass
class TopicInfo:
    """One entry of ``topics_with_message_count``."""

    name: str
    msgtype: str
    qos: list[dict[str, Any]]
    type_hash: str = ""
    message_count: int = 0
    serialization_format: str = "cdr"

    def to_dict(self) -> dict[str, Any]:
        return {"topic_metadata": {"name": self.name, "type": self.msgtype,
                                   "serialization_format": self.serialization_format,
                                   "offered_qos_profiles": self.qos,
                                   "type_description_hash": self.type_hash},
                "message_count": self.message_count}

    @classmethod
    def parse(cls, node: Any) -> TopicInfo:
        """KeyError, TypeError, ValueError or OverflowError when ``node`` does not read."""
        meta = node["topic_metadata"]
        try:
            count = int(node["message_count"])
        except (ValueError, OverflowError):
            raise ValueError(f"message_count {node['message_count']!r} is not a whole "
                             "number") from None
        return cls(meta["name"], meta["type"], parse_qos(meta.get("offered_qos_profiles")),
                   meta.get("type_description_hash") or "", count,
                   meta.get("serialization_format", "cdr"))


@dataclass
class FileInfo:
    """One entry of ``files``: an .mcap file's first log time, span and messages."""

    path: str
    starting_time_ns: int = 0
    duration_ns: int = 0
    message_count: int = 0

    def to_dict(self) -> dict[str, Any]:
        return {"path": self.path,
                "starting_time": {"nanoseconds_since_epoch": self.starting_time_ns},
                "duration": {"nanoseconds": self.duration_ns},
                "message_count": self.message_count}


@dataclass
class BagInfo:
    """A bag's rosbag2 metadata (times in ns since the epoch, durations in ns)."""

    topics: list[TopicInfo] | None          # None: listed in a way that does not read
    relative_file_paths: list[str]
    files: list[FileInfo] = field(default_factory=list)
    starting_time_ns: int = 0
    duration_ns: int = 0
    message_count: int = 0
    custom_data: dict[str, str] = field(default_factory=dict)
    ros_distro: str = ""
    version: int = ROSBAG2_VERSION
    storage_identifier: str = "mcap"
    compression_format: str = ""
    compression_mode: str = ""
    defects: list[str] = field(default_factory=list)   # parts that did not read (parse)

    @classmethod
    def of(cls, topics: list[TopicInfo], files: list[FileInfo], *,
           custom_data: Mapping[str, str], ros_distro: str) -> BagInfo:
        """The metadata of these topics and files: the bag's span is that of the files
        holding messages, its message count the topics' sum."""
        used = [f for f in files if f.message_count]
        start = min((f.starting_time_ns for f in used), default=0)
        end = max((f.starting_time_ns + f.duration_ns for f in used), default=0)
        return cls(topics=topics, relative_file_paths=[f.path for f in files], files=files,
                   starting_time_ns=start, duration_ns=max(0, end - start),
                   message_count=sum(t.message_count for t in topics),
                   custom_data=dict(custom_data), ros_distro=ros_distro)

    def to_dict(self) -> dict[str, Any]:
        """The information map in yaml.hpp's key order."""
        return {
            "version": self.version,
            "storage_identifier": self.storage_identifier,
            "duration": {"nanoseconds": self.duration_ns},
            "starting_time": {"nanoseconds_since_epoch": self.starting_time_ns},
            "message_count": self.message_count,
            "topics_with_message_count": [t.to_dict() for t in self.topics or []],
            "compression_format": self.compression_format,
            "compression_mode": self.compression_mode,
            "relative_file_paths": list(self.relative_file_paths),
            "files": [f.to_dict() for f in self.files],
            "custom_data": self.custom_data,
            "ros_distro": self.ros_distro,
        }

    def to_yaml(self) -> str:
        """The text of ``metadata.yaml``."""
        return dump_yaml({INFO_KEY: self.to_dict()})

    def yaml_length(self) -> int:
        """Characters of ``to_yaml()`` (without making that text: a faster emitter)."""
        return yaml_length({INFO_KEY: self.to_dict()})

    def serialized(self) -> str:
        """The ``serialized_metadata`` of the ``rosbag2`` MCAP metadata record."""
        return dump_yaml(self.to_dict())

    @classmethod
    def parse(cls, text: str) -> BagInfo:
        """The metadata in the text of a ``metadata.yaml``. MetadataError says what is wrong
        when it is no rosbag2 metadata (not YAML: where; no information map or file list:
        which key); a part it cannot read is left at its default and named in ``defects``."""
        try:
            doc = load_metadata_yaml(text)
        except yaml.YAMLError as exc:
            raise MetadataError(f"not valid YAML ({yaml_error_place(exc)})") from None
        if doc is None:
            raise MetadataError("empty (no YAML document)")
        if not isinstance(doc, dict) or INFO_KEY not in doc:
            raise MetadataError(f"no {INFO_KEY!r} map at its top (top level: "
                                f"{_kind(doc)})")
        info = doc[INFO_KEY]
        if not isinstance(info, dict):
            raise MetadataError(f"{INFO_KEY!r} is {_kind(info)}, not a map")
        paths = info.get("relative_file_paths", [])
        if not isinstance(paths, list) or not all(isinstance(p, str) for p in paths):
            raise MetadataError("relative_file_paths is not a list of file names")
        defects: list[str] = []
        out = cls(topics=None, relative_file_paths=paths,
                  files=_lenient(lambda: [_file_info(f) for f in info.get("files") or []], [],
                                 "files", defects),
                  custom_data=_lenient(lambda: {str(k): str(v) for k, v in
                                                info.get("custom_data", {}).items()}, {},
                                       "custom_data", defects),
                  ros_distro=info.get("ros_distro") if isinstance(info.get("ros_distro"), str)
                  else "",
                  version=_lenient(lambda: int(info["version"]), 0, "version", defects),
                  storage_identifier=str(info.get("storage_identifier", "")),
                  compression_format=str(info.get("compression_format", "")),
                  compression_mode=str(info.get("compression_mode", "")),
                  duration_ns=_lenient(lambda: int(info["duration"]["nanoseconds"]), 0,
                                       "duration.nanoseconds", defects))
        out.defects = defects
        topics = []
        for i, node in enumerate(info.get("topics_with_message_count") or []):
            try:
                topics.append(TopicInfo.parse(node))
            except (KeyError, TypeError, ValueError, AttributeError, OverflowError) as exc:
                defects.append(f"topics_with_message_count[{i}]{_topic_name(node)}: "
                               f"{_why(exc)}")
                return out
        try:
            count = info.get("message_count")
            out.message_count = int(count) if count else 0
        except (TypeError, ValueError, OverflowError) as exc:
            defects.append(f"message_count: {_why(exc)}")
            return out
        if out.message_count:
            try:
                out.starting_time_ns = int(info.get("starting_time", {})
                                           .get("nanoseconds_since_epoch"))
            except (KeyError, TypeError, ValueError, AttributeError, OverflowError) as exc:
                defects.append(f"starting_time.nanoseconds_since_epoch: {_why(exc)}")
                return out
        out.topics = topics
        return out


def yaml_error_place(exc: yaml.YAMLError) -> str:
    """'line 3, column 7: could not find expected ':'' of a YAML error (lines from 1)."""
    mark = getattr(exc, "problem_mark", None) or getattr(exc, "context_mark", None)
    problem = getattr(exc, "problem", None) or str(exc)
    if mark is None:  # a ReaderError (a control character) says where on its second line
        return " ".join(str(problem).split())
    return f"line {mark.line + 1}, column {mark.column + 1}: {problem}"


def _kind(value: Any) -> str:
    return {dict: "a map", list: "a list", str: "a string", type(None): "empty"}.get(
        type(value), f"a {type(value).__name__}")


def _topic_name(node: Any) -> str:
    try:
        return f" ({node['topic_metadata']['name']})"
    except (KeyError, TypeError):
        return ""


def _why(exc: BaseException) -> str:
    """What a lookup or conversion error says of the value it met."""
    if isinstance(exc, KeyError):
        return f"no key {exc.args[0]!r}"
    return str(exc) if isinstance(exc, ValueError) else f"{type(exc).__name__}: {exc}"


def _lenient(read, default, key: str = "", defects: list[str] | None = None):
    """``read()``, or ``default`` when the part of the map it reads is malformed (then
    named with what is wrong in ``defects``)."""
    try:
        return read()
    except (KeyError, TypeError, ValueError, AttributeError, OverflowError) as exc:
        if defects is not None and key:
            defects.append(f"{key}: {_why(exc)}")
        return default


def _file_info(node: Any) -> FileInfo:
    return FileInfo(str(node["path"]), int(node["starting_time"]["nanoseconds_since_epoch"]),
                    int(node["duration"]["nanoseconds"]), int(node["message_count"]))


def parameters_record(node: str, values: Mapping[str, Any]) -> tuple[str, dict[str, str]]:
    """The metadata record (name, data) of the parameters of ``node`` (JSON values)."""
    return (f"{PARAMETERS_METADATA}/{node.lstrip('/')}",
            {k: json.dumps(v) for k, v in values.items()})


def parameters_of(metadata: Mapping[str, Mapping[str, str]]) -> dict[str, dict[str, Any]]:
    """Parameters in force at the start, per node, from a bag's metadata records."""
    out = {}
    for name, data in metadata.items():
        if name.startswith(PARAMETERS_METADATA + "/"):
            values = {}
            for k, v in data.items():
                try:
                    values[k] = json.loads(v)
                except ValueError:
                    values[k] = v
            out[name[len(PARAMETERS_METADATA) + 1:]] = values
    return out
