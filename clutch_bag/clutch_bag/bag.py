"""rosbag2-compatible MCAP bag folders: writer, reader and repair (no ROS imports).

A bag is a folder with ``metadata.yaml`` (rosbag2 format version 9) and one or more
``<folder>_<i>.mcap`` files: profile ``ros2``, schemas ``ros2msg``, messages ``cdr``, channel
metadata ``offered_qos_profiles``, the ``rosbag2`` metadata record, zstd-compressed chunks.
The MCAP records are written by the ``mcap`` library and message definitions and type hashes
come from ``rosbags``' type store, so nothing of the format is written by hand.

Crash safety: the writer flushes the file after every finished chunk (``chunk_size``), so
after SIGKILL or power loss every finished chunk is on disk; ``read_bag`` reads such a file up
to its last whole record (``Bag.truncated`` says so) and ``repair`` rewrites it whole with a
new ``metadata.yaml``.
"""

from __future__ import annotations

import io
import json
import os
import time as wall
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer
from rosbags.typesys import Stores, get_typestore

ROSBAG2_VERSION = 9
PARAMETERS_METADATA = "clutch_rig/parameters"   # MCAP metadata record name prefix
INFINITE = {"sec": 9223372036, "nsec": 854775807}

_TYPESTORE = None


def typestore():
    """The rosbags type store of ROS 2 Kilted (message definitions, hashes, CDR)."""
    global _TYPESTORE
    if _TYPESTORE is None:
        _TYPESTORE = get_typestore(Stores.ROS2_KILTED)
    return _TYPESTORE


class BagError(Exception):
    """A bag that cannot be read or written; the message says what and where."""


def qos_dict(*, depth: int = 10, reliability: str = "reliable",
             durability: str = "volatile", history: str = "keep_last") -> dict[str, Any]:
    """One QoS profile as rosbag2 (v9) writes it in ``offered_qos_profiles``."""
    return {
        "history": history, "depth": int(depth), "reliability": reliability,
        "durability": durability, "deadline": dict(INFINITE), "lifespan": dict(INFINITE),
        "liveliness": "automatic", "liveliness_lease_duration": dict(INFINITE),
        "avoid_ros_namespace_conventions": False,
    }


@dataclass
class _Topic:
    name: str
    msgtype: str
    qos: list[dict[str, Any]]
    type_hash: str
    schema_id: int = 0
    channel_id: int = 0
    count: int = 0


class BagWriter:
    """Write a bag folder. Use as a context manager; ``close`` finalises files and metadata.

    Options are keyword-only: ``chunk_size`` (bytes per zstd chunk), ``compression``
    ('zstd', 'lz4' or 'none'), ``split_size`` (bytes) and ``split_duration`` (s of log time)
    start a new ``.mcap`` file when exceeded.
    """

    def __init__(self, path: str | Path, *, chunk_size: int = 256 * 1024,
                 compression: str = "zstd", split_size: int = 0,
                 split_duration: float = 0.0) -> None:
        self.path = Path(path)
        if self.path.exists():
            raise BagError(f"{self.path}: exists already, not overwriting")
        kinds = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
                 "none": CompressionType.NONE}
        if compression not in kinds:
            raise BagError(f"unknown compression {compression!r} (zstd, lz4, none)")
        self.compression = kinds[compression]
        self.chunk_size = chunk_size
        self.split_size = split_size
        self.split_duration_ns = int(split_duration * 1e9)
        self.path.mkdir(parents=True)
        self.topics: dict[str, _Topic] = {}
        self.metadata: dict[str, dict[str, str]] = {}
        self.files: list[dict[str, Any]] = []
        self._writer: Writer | None = None
        self._stream = None
        self._file_start: int | None = None
        self._file_end = 0
        self._file_count = 0
        self._last_chunk_bytes = 0
        self.message_count = 0
        self.start_ns: int | None = None
        self.end_ns = 0
        self.closed = False
        self._open_file()

    # ------------------------------------------------------------------ files
    def _open_file(self) -> None:
        name = f"{self.path.name}_{len(self.files)}.mcap"
        self._stream = open(self.path / name, "wb")  # noqa: SIM115 - closed in _close_file
        self._writer = Writer(self._stream, chunk_size=self.chunk_size,
                              compression=self.compression)
        self._writer.start(profile="ros2", library="clutch_bag (mcap python)")
        self.files.append({"path": name, "message_count": 0})
        self._file_start = None
        self._file_end = 0
        self._file_count = 0
        for topic in self.topics.values():
            self._register(topic)
        for name_, data in self.metadata.items():
            self._writer.add_metadata(name_, data)

    def _register(self, topic: _Topic) -> None:
        msgdef, _ = typestore().generate_msgdef(topic.msgtype, ros_version=2)
        topic.schema_id = self._writer.register_schema(
            name=topic.msgtype, encoding="ros2msg", data=msgdef.encode())
        topic.channel_id = self._writer.register_channel(
            topic=topic.name, message_encoding="cdr", schema_id=topic.schema_id,
            metadata={"offered_qos_profiles": yaml.safe_dump(topic.qos, sort_keys=False)})

    def _close_file(self) -> None:
        if self._writer is None:
            return
        self._writer.add_metadata("rosbag2", {"serialized_metadata": yaml.safe_dump(
            self._bag_info(), sort_keys=False), "ROS_DISTRO": "kilted"})
        self._writer.finish()
        self._stream.flush()
        os.fsync(self._stream.fileno())
        self._stream.close()
        entry = self.files[-1]
        start = self._file_start or 0
        entry.update(starting_time={"nanoseconds_since_epoch": start},
                     duration={"nanoseconds": max(0, self._file_end - start)},
                     message_count=self._file_count)
        self._writer = None
        self._stream = None

    # ------------------------------------------------------------------ writing
    def add_topic(self, name: str, msgtype: str,
                  qos: Iterable[Mapping[str, Any]] = ()) -> None:
        """Declare a topic before writing to it (``msgtype`` like 'std_msgs/msg/Float64')."""
        if name in self.topics:
            return
        try:
            type_hash = typestore().hash_rihs01(msgtype)
        except Exception as exc:  # an unknown type: refuse it clearly
            raise BagError(f"{name}: message type {msgtype!r} unknown to the type store "
                           f"({exc})") from None
        topic = _Topic(name, msgtype, [dict(q) for q in qos] or [qos_dict()], type_hash)
        self.topics[name] = topic
        self._register(topic)

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        """A metadata record (kept in every split file)."""
        self.metadata[name] = {str(k): str(v) for k, v in data.items()}
        self._writer.add_metadata(name, self.metadata[name])

    def add_parameters(self, node: str, values: Mapping[str, Any]) -> None:
        """The parameters of ``node`` in force (JSON values), as a metadata record."""
        self.add_metadata(f"{PARAMETERS_METADATA}/{node.lstrip('/')}",
                          {k: json.dumps(v) for k, v in values.items()})

    def write(self, topic: str, log_time_ns: int, data: bytes,
              publish_time_ns: int | None = None) -> None:
        """Write one serialized (CDR) message."""
        t = self.topics[topic]
        if self._needs_split(log_time_ns):
            self._close_file()
            self._open_file()
        self._writer.add_message(channel_id=t.channel_id, log_time=log_time_ns, data=data,
                                 publish_time=publish_time_ns if publish_time_ns is not None
                                 else log_time_ns, sequence=t.count)
        t.count += 1
        self.message_count += 1
        self._file_count += 1
        self.files[-1]["message_count"] = self._file_count
        if self.start_ns is None or log_time_ns < self.start_ns:
            self.start_ns = log_time_ns
        if self._file_start is None or log_time_ns < self._file_start:
            self._file_start = log_time_ns
        self.end_ns = max(self.end_ns, log_time_ns)
        self._file_end = max(self._file_end, log_time_ns)
        written = self._stream.tell()
        if written != self._last_chunk_bytes:  # a chunk was just written: put it on disk
            self._last_chunk_bytes = written
            self._stream.flush()

    def _needs_split(self, log_time_ns: int) -> bool:
        if self.split_size and self._stream.tell() >= self.split_size:
            return True
        return bool(self.split_duration_ns and self._file_start is not None
                    and log_time_ns - self._file_start >= self.split_duration_ns)

    def _bag_info(self) -> dict[str, Any]:
        start = self.start_ns or 0
        return {
            "version": ROSBAG2_VERSION,
            "storage_identifier": "mcap",
            "duration": {"nanoseconds": max(0, self.end_ns - start)},
            "starting_time": {"nanoseconds_since_epoch": start},
            "message_count": self.message_count,
            "topics_with_message_count": [
                {"topic_metadata": {"name": t.name, "type": t.msgtype,
                                    "serialization_format": "cdr",
                                    "offered_qos_profiles": t.qos,
                                    "type_description_hash": t.type_hash},
                 "message_count": t.count}
                for t in self.topics.values()],
            "compression_format": "",
            "compression_mode": "",
            "relative_file_paths": [f["path"] for f in self.files],
            "files": [dict(f) for f in self.files],
            "custom_data": {"recorded_by": "clutch_bag",
                            "recorded_at": wall.strftime("%Y-%m-%dT%H:%M:%S%z")},
            "ros_distro": "kilted",
        }

    def close(self) -> None:
        """Finish the current file and write ``metadata.yaml``; safe to call twice."""
        if self.closed:
            return
        self._close_file()
        info = self._bag_info()
        tmp = self.path / "metadata.yaml.tmp"
        tmp.write_text(yaml.safe_dump({"rosbag2_bagfile_information": info}, sort_keys=False))
        tmp.replace(self.path / "metadata.yaml")
        self.closed = True

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# ====================================================================== reading
@dataclass
class BagMessage:
    topic: str
    msgtype: str
    log_time_ns: int
    data: bytes


@dataclass
class Bag:
    """What a bag folder holds, read in log-time order file by file."""

    path: Path
    files: list[Path]
    topics: dict[str, str] = field(default_factory=dict)          # name -> type
    qos: dict[str, list[dict[str, Any]]] = field(default_factory=dict)
    counts: dict[str, int] = field(default_factory=dict)          # as read from the files
    metadata_counts: dict[str, int] | None = None                 # as metadata.yaml says
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    messages: list[BagMessage] = field(default_factory=list)
    truncated: bool = False
    problems: list[str] = field(default_factory=list)
    keep: frozenset[str] | None = None                            # topics whose data is kept

    def parameters(self) -> dict[str, dict[str, Any]]:
        """Parameters in force at the start, per node (from the metadata records)."""
        out = {}
        for name, data in self.metadata.items():
            if name.startswith(PARAMETERS_METADATA + "/"):
                out[name[len(PARAMETERS_METADATA) + 1:]] = {k: json.loads(v)
                                                             for k, v in data.items()}
        return out

    def of(self, topic: str) -> list[BagMessage]:
        return [m for m in self.messages if m.topic == topic]

    def decode(self, message: BagMessage):
        """The message as a rosbags dataclass."""
        return typestore().deserialize_cdr(message.data, message.msgtype)


def _mcap_files(path: Path) -> tuple[list[Path], dict[str, int] | None]:
    if not path.exists():
        raise BagError(f"{path}: no such bag folder")
    if path.is_file():
        if path.suffix != ".mcap":
            raise BagError(f"{path}: not a bag (expected a folder with metadata.yaml and "
                           ".mcap files, or an .mcap file)")
        return [path], None
    meta = path / "metadata.yaml"
    counts = None
    files: list[Path] = []
    if meta.is_file():
        try:
            info = yaml.safe_load(meta.read_text())["rosbag2_bagfile_information"]
            files = [path / p for p in info.get("relative_file_paths", [])]
            counts = {t["topic_metadata"]["name"]: int(t["message_count"])
                      for t in info.get("topics_with_message_count", [])}
        except Exception:
            raise BagError(f"{meta}: not a rosbag2 metadata file") from None
    if not files:
        files = sorted(path.glob("*.mcap"))
    if not files:
        raise BagError(f"{path}: not a bag (no metadata.yaml and no .mcap file)")
    missing = [f for f in files if not f.is_file()]
    if missing:
        raise BagError(f"{missing[0]}: listed in metadata.yaml but missing")
    return files, counts


def _read_file(bag: Bag, file: Path) -> None:
    """Read one MCAP file, via its index when whole, record by record when not."""
    with open(file, "rb") as stream:
        head = stream.read(8)
        if not head.startswith(b"\x89MCAP"):
            raise BagError(f"{file}: not an MCAP file")
        stream.seek(0)
        try:
            reader = make_reader(stream)
            summary = reader.get_summary()
            if summary is None:
                raise McapError("no summary")
            for name, data in ((m.name, m.metadata) for m in reader.iter_metadata()):
                bag.metadata.setdefault(name, dict(data))
            for schema, channel, message in reader.iter_messages(log_time_order=True):
                _take(bag, schema, channel, message)
            return
        except Exception:  # a file that lost its end: read what is whole
            bag.truncated = True
        stream.seek(0)
        data = stream.read()
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    try:
        for record in StreamReader(io.BytesIO(data), emit_chunks=False).records:
            if isinstance(record, Schema):
                schemas[record.id] = record
            elif isinstance(record, Channel):
                channels[record.id] = record
            elif isinstance(record, Message):
                channel = channels.get(record.channel_id)
                if channel is not None:
                    _take(bag, schemas.get(channel.schema_id), channel, record)
            elif isinstance(record, Metadata):
                bag.metadata.setdefault(record.name, dict(record.metadata))
    except Exception as exc:  # the torn tail: stop at the last whole record
        bag.problems.append(f"{file.name}: stopped at a damaged record ({type(exc).__name__})")
    bag.messages.sort(key=lambda m: m.log_time_ns)


def _take(bag: Bag, schema: Schema | None, channel: Channel, message: Message) -> None:
    msgtype = schema.name if schema is not None else ""
    if channel.topic not in bag.topics:
        bag.topics[channel.topic] = msgtype
        try:
            bag.qos[channel.topic] = yaml.safe_load(
                channel.metadata.get("offered_qos_profiles", "")) or []
        except yaml.YAMLError:
            bag.qos[channel.topic] = []
    bag.counts[channel.topic] = bag.counts.get(channel.topic, 0) + 1
    if bag.keep is not None and channel.topic not in bag.keep:
        return
    bag.messages.append(BagMessage(channel.topic, msgtype, message.log_time,
                                   bytes(message.data)))


def read_bag(path: str | Path, *, topics: Iterable[str] | None = None) -> Bag:
    """Read a bag folder (or one .mcap file); BagError says why it cannot be read.

    Every message is counted; only those of ``topics`` (all when None) are kept in memory.
    """
    path = Path(path)
    files, counts = _mcap_files(path)
    bag = Bag(path=path, files=files, metadata_counts=counts,
              keep=frozenset(topics) if topics is not None else None)
    if counts is None and path.is_dir():
        bag.truncated = True
        bag.problems.append("metadata.yaml missing: the recorder did not stop cleanly")
    for file in files:
        _read_file(bag, file)
    if len(files) > 1:
        bag.messages.sort(key=lambda m: m.log_time_ns)
    if not bag.counts and bag.truncated:
        raise BagError(f"{path}: no whole message could be read (corrupt or truncated)")
    return bag


def iter_topic(bag: Bag, topic: str) -> Iterator[tuple[int, Any]]:
    """(log time in ns, decoded message) of one topic."""
    for message in bag.messages:
        if message.topic == topic:
            yield message.log_time_ns, bag.decode(message)


def repair(path: str | Path, *, output: str | Path | None = None) -> Path:
    """Rewrite a (truncated) bag whole: every readable message, its topics, QoS and
    metadata records, with a new ``metadata.yaml``. Returns the repaired folder."""
    path = Path(path)
    bag = read_bag(path)
    target = Path(output) if output else path.with_name(path.name + "_repaired")
    with BagWriter(target) as writer:
        for topic, msgtype in bag.topics.items():
            writer.add_topic(topic, msgtype, bag.qos.get(topic) or ())
        for name, data in bag.metadata.items():
            if name != "rosbag2":
                writer.add_metadata(name, data)
        for message in bag.messages:
            writer.write(message.topic, message.log_time_ns, message.data)
    return target
