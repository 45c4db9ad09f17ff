"""Write a rosbag2-compatible MCAP bag folder (no ROS imports).

A bag is a folder with ``metadata.yaml`` (rosbag2 format version 9) and one or more
``<folder>_<i>.mcap`` files: profile ``ros2``, one ``ros2msg`` schema per message type,
messages ``cdr``, channel metadata ``offered_qos_profiles`` and ``topic_type_hash``, the
``rosbag2`` metadata record (``serialized_metadata``, decoded by rosbag2_storage's yaml.hpp
rules), zstd chunks with CRCs. Message definitions and type hashes come from rosbags' type
store.

Every record goes to the file as soon as it is whole (a finished chunk is on disk), so
after SIGKILL every finished chunk is readable. A chunk goes together with its message
indexes, in one write: a failed write cuts the file back to its last whole record, so the
file never holds a chunk without its indexes (rosbags skips such a chunk, mcap and our
reader would not) and a finished file's summary indexes exactly the whole chunks on it. A
write error (disk full, file size limit, I/O error) raises ``BagWriteError`` once; ``close``
then writes the tail (metadata records, summary, footer) and ``metadata.yaml`` into the room
the reserve (``storage.reserve``) held back from the start. Where they still do not fit
(another process took that room, a file size limit), the last chunks are cut off again until
they do (a split file left without any goes) and their messages count as lost
(``lost_counts``): every finished bag reads the same in our reader, rosbags' AnyReader,
mcap's readers and mcap_ros2 (property tests over the failure point in
tests/test_bag_faults.py).
"""

from __future__ import annotations

import contextlib
import copy
import math
import os
import shutil
import time as wall
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mcap.records import Channel, Schema

from clutch_bag.storage.errors import BagError, BagWriteError
from clutch_bag.storage.mcapfile import DataSection, McapFile
from clutch_bag.storage.metadata import (
    DEFAULT_ROS_DISTRO,
    BagInfo,
    FileInfo,
    TopicInfo,
    dump_yaml,
    parameters_record,
    qos_dict,
)
from clutch_bag.storage.msgtypes import typestore
from clutch_bag.storage.reserve import (
    RESERVE_MIN,
    SpaceReserve,
    metadata_yaml_room,
    room_would_help,
    tail_room,
)

FinalMetadata = Mapping[str, Mapping[str, str]]
FinalRecords = FinalMetadata | Callable[[], FinalMetadata] | None


@dataclass
class _Topic:
    name: str
    msgtype: str
    qos: list[dict[str, Any]]
    type_hash: str
    count: int = 0               # messages accepted by BagWriter.write
    channel_id: int = 0


_QOS_TEXTS: dict[str, str] = {}  # repr of a QoS profile list -> its YAML text


def _qos_text(qos: list[dict[str, Any]]) -> str:
    """``dump_yaml(qos)``, made once per distinct profile list (a rig's 17 topics have four:
    PyYAML's emitter was most of a recorder's start)."""
    key = repr(qos)
    text = _QOS_TEXTS.get(key)
    if text is None:
        text = _QOS_TEXTS[key] = dump_yaml(qos)
    return text


class BagWriter:
    """Write a bag folder. Use as a context manager; ``close`` finalises files and metadata.

    Options are keyword-only: ``chunk_size`` (bytes per zstd chunk), ``compression``
    ('zstd', 'lz4' or 'none'), ``split_size`` (bytes) and ``split_duration`` (s of log time)
    start a new ``.mcap`` file when exceeded; ``ros_distro`` (default: $ROS_DISTRO or
    'kilted'); ``custom_data`` (strings) goes into the rosbag2 metadata; ``file_stem`` names
    the files ``<file_stem>_<i>.mcap`` (default: the folder's name).

    A failed write raises ``BagWriteError``; ``error`` keeps it and every later ``write``
    raises it again. ``close`` still finalises what is on disk (see the module doc);
    ``counts_on_disk()`` and ``lost_counts()`` then say what the bag holds and what it lost.
    """

    def __init__(self, path: str | Path, *, chunk_size: int = 256 * 1024,
                 compression: str = "zstd", split_size: int = 0,
                 split_duration: float = 0.0, ros_distro: str | None = None,
                 custom_data: Mapping[str, str] | None = None,
                 file_stem: str | None = None) -> None:
        self.path = Path(path)
        self.file_stem = file_stem or self.path.name
        if self.path.exists():
            raise BagError(f"{self.path}: exists already, not overwriting")
        if compression not in ("zstd", "lz4", "none"):
            raise BagError(f"unknown compression {compression!r} (zstd, lz4, none)")
        if not (chunk_size >= 1 and split_size >= 0 and 0.0 <= split_duration < math.inf):
            raise BagError(f"chunk_size {chunk_size} must be >= 1, split_size {split_size} and "
                           f"split_duration {split_duration} >= 0 (0: no split)")
        self.compression = compression
        self.chunk_size = chunk_size
        self.split_size = split_size
        self.split_duration_ns = int(split_duration * 1e9)
        self.ros_distro = ros_distro or os.environ.get("ROS_DISTRO") or DEFAULT_ROS_DISTRO
        self.custom_data = {"recorded_by": "clutch_bag",
                            "recorded_at": wall.strftime("%Y-%m-%dT%H:%M:%S%z"),
                            **{str(k): str(v) for k, v in (custom_data or {}).items()}}
        try:
            self.path.mkdir(parents=True)
        except OSError as exc:
            raise BagWriteError(self.path, exc) from None
        self.topics: dict[str, _Topic] = {}
        self.metadata: dict[str, dict[str, str]] = {}
        self.error: BagWriteError | None = None
        self.sealed = True                  # every file has its summary
        self.error_yaml: BagWriteError | None = None   # metadata.yaml could not be written
        self.chunks_dropped = 0             # whole chunks cut again to fit the summary
        self._files: list[McapFile] = []
        self._file: McapFile | None = None  # the open file and its data section
        self._section: DataSection | None = None
        self._file_start: int | None = None
        self.message_count = 0              # messages accepted by write()
        self.start_ns: int | None = None
        self.end_ns = 0
        self.closed = False
        self._reserve = SpaceReserve(self.path)
        self._reserve_chunks = -1           # chunks in the open file when last sized
        self._yaml_room: tuple[tuple[int, int], int] = ((-1, -1), 0)
        try:
            self._guard(self._open_file)
            self._guard(self._keep_reserve)
        except BagWriteError:   # nothing worth keeping yet: leave no half-made folder
            self._reserve.release()
            if self._file is not None:
                self._file.close()
            shutil.rmtree(self.path, ignore_errors=True)
            raise

    # ------------------------------------------------------------------ reserve
    def _metadata_yaml_room(self) -> int:
        """Bytes metadata.yaml takes (its counts at their widest), for the reserve."""
        key = (len(self.topics), len(self._files))
        if self._yaml_room[0] != key:
            self._yaml_room = (key, metadata_yaml_room(self._bag_info().yaml_length(), *key))
        return self._yaml_room[1]

    def _pending_records(self, file: McapFile) -> list[tuple[str, dict[str, str]]]:
        """The metadata records a file's tail must carry because they are not on disk (a
        write error or a dropped chunk took them)."""
        on_disk = {m.name for m in file.metadata}
        return [(name, data) for name, data in self.metadata.items() if name not in on_disk]

    def _keep_reserve(self) -> None:
        """Hold back disk space for the open file's tail and metadata.yaml."""
        chunks = len(self._file.chunks) if self._file is not None else 0
        if chunks == self._reserve_chunks:
            return
        self._reserve_chunks = chunks
        room = self._metadata_yaml_room()
        if self._file is not None:
            room += tail_room(self._file, self._pending_records(self._file), room)
        self._reserve.cover(room)

    def _release_reserve(self) -> None:
        self._reserve.release()
        self._reserve_chunks = -1

    # ------------------------------------------------------------------ files
    def _guard(self, action: Callable[..., Any], *args: Any) -> Any:
        """Run a write step; an OSError becomes the writer's BagWriteError."""
        try:
            return action(*args)
        except BagWriteError as exc:
            self.error = self.error or exc
            raise
        except OSError as exc:
            error = BagWriteError(self.path, exc)
            self.error = self.error or error
            raise error from None

    def _open_file(self) -> None:
        path = self.path / f"{self.file_stem}_{len(self._files)}.mcap"
        file = McapFile(path)
        try:
            section = DataSection(file, chunk_size=self.chunk_size,
                                  compression=self.compression)
        except BagWriteError:   # not even its header fits: no file
            file.close()
            with contextlib.suppress(OSError):
                path.unlink()
            raise
        self._file, self._section = file, section
        self._files.append(file)
        self._file_start = None
        for topic in self.topics.values():
            self._register(topic)
        for name, data in self.metadata.items():
            section.add_metadata(name, data)

    def _register(self, topic: _Topic) -> None:
        file = self._file
        schema = file.schemas.get(topic.msgtype)
        if schema is None:  # one schema record per type, as rosbag2 writes it
            msgdef, _ = typestore().generate_msgdef(topic.msgtype, ros_version=2)
            schema = Schema(id=len(file.schemas) + 1, name=topic.msgtype, encoding="ros2msg",
                            data=msgdef.encode())
            file.schemas[topic.msgtype] = schema
            self._section.add(schema)
        metadata = {"offered_qos_profiles": _qos_text(topic.qos),
                    "topic_type_hash": topic.type_hash}
        topic.channel_id = len(file.channels) + 1
        channel = Channel(id=topic.channel_id, topic=topic.name, message_encoding="cdr",
                          schema_id=schema.id, metadata=metadata)
        file.channels[topic.channel_id] = channel
        self._section.add(channel)

    def _tail_records(self, file: McapFile, final: FinalRecords
                      ) -> list[tuple[str, dict[str, str]]]:
        """The metadata records the file's tail carries: those not on disk, the ``final``
        ones, the rosbag2 record."""
        records = self._pending_records(file)
        final = final() if callable(final) else final
        records += [(name, {str(k): str(v) for k, v in data.items()})
                    for name, data in (final or {}).items()]
        records.append(("rosbag2", {"serialized_metadata": self._bag_info().serialized()}))
        return records

    def _seal(self, file: McapFile, final: FinalRecords) -> bool:
        """Write the file's tail; when it does not fit, drop the last chunk (its messages
        are then lost, and counted) and try again. False: not even an empty tail fits."""
        while True:
            try:
                file.seal(records=self._tail_records(file, final))
                return True
            except BagWriteError as exc:
                self.error = self.error or exc
                if not room_would_help(exc) or not self._drop_chunk(file):
                    return False

    def _drop_chunk(self, file: McapFile) -> bool:
        try:
            dropped = file.drop_last_chunk()
        except BagWriteError as exc:
            self.error = self.error or exc
            return False
        self.chunks_dropped += dropped
        return dropped

    def _give_back_room(self, final: FinalRecords) -> bool:
        """Free room (for metadata.yaml): take the last file's tail off, cut its last
        chunk (or, when it has none, the whole file and then the previous file's last
        chunk) and seal it again. False: nothing left to give."""
        if not self._files or (len(self._files) == 1 and not self._files[0].chunks):
            return False
        file = self._files[-1]
        try:
            file.reopen()
            if not file.chunks:   # a file without messages: remove it whole
                file.close()
                file.path.unlink()
                self._files.pop()
                file = self._files[-1]
                file.reopen()
            if file.tail_at is not None:
                file.cut(file.tail_at)
        except OSError as exc:
            self.error = self.error or BagWriteError(file.path, exc)
            return False
        self._drop_chunk(file)
        return self._seal(file, final)

    def _finish_chunks(self) -> None:
        """Write the open chunk (unless a write error came first: then it is lost)."""
        if self._section is not None and self._file.error is None:
            with contextlib.suppress(BagWriteError):
                self._guard(self._section.flush)

    def _close_file(self) -> None:
        """Finish the current file at a split: last chunk, the tail (see ``_seal``)."""
        file = self._file
        self._finish_chunks()
        self._seal(file, None)
        file.close()
        self._file = self._section = None

    def counts_on_disk(self) -> dict[str, int]:
        """Messages per topic in whole, indexed chunks on disk (after ``close``: what the
        bag holds)."""
        counts = dict.fromkeys(self.topics, 0)
        for file in self._files:
            for name, n in file.counts().items():
                counts[name] = counts.get(name, 0) + n
        return counts

    def lost_counts(self) -> dict[str, int]:
        """Messages per topic that ``write`` accepted but the bag does not hold: after a
        write error, the open chunk and any chunk dropped to make room for the summary."""
        on_disk = self.counts_on_disk()
        return {name: t.count - on_disk.get(name, 0) for name, t in self.topics.items()
                if t.count > on_disk.get(name, 0)}

    # ------------------------------------------------------------------ writing
    def add_topic(self, name: str, msgtype: str,
                  qos: Iterable[Mapping[str, Any]] = ()) -> None:
        """Declare a topic before writing to it (``msgtype`` like 'std_msgs/msg/Float64')."""
        if name in self.topics:
            return
        self._check()
        try:
            type_hash = typestore().hash_rihs01(msgtype)
        except Exception as exc:  # an unknown type: refuse it clearly
            raise BagError(f"{name}: message type {msgtype!r} unknown to the type store "
                           f"({exc})") from None
        # a copy of its own: a profile shared between topics would be written as a YAML alias
        topic = _Topic(name, msgtype, [copy.deepcopy(dict(q)) for q in qos] or [qos_dict()],
                       type_hash)
        self.topics[name] = topic
        self._guard(self._register, topic)
        self._reserve_chunks = -1
        self._guard(self._keep_reserve)

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        """A metadata record (kept in every split file)."""
        self._check()
        self.metadata[name] = {str(k): str(v) for k, v in data.items()}
        self._reserve_chunks = -1
        self._guard(self._keep_reserve)
        self._guard(self._section.add_metadata, name, self.metadata[name])

    def add_parameters(self, node: str, values: Mapping[str, Any]) -> None:
        """The parameters of ``node`` in force (JSON values), as a metadata record."""
        self.add_metadata(*parameters_record(node, values))

    def _check(self) -> None:
        if self.error is not None:
            raise self.error
        if self.closed:
            raise BagError(f"{self.path}: closed")

    def write(self, topic: str, log_time_ns: int, data: bytes,
              publish_time_ns: int | None = None) -> None:
        """Write one serialized (CDR) message (BagWriteError when the disk refuses it)."""
        if self.error is not None:
            raise self.error
        t = self.topics[topic]
        if (self.split_size or self.split_duration_ns) and self._needs_split(log_time_ns):
            self._split()
        sequence = t.count
        t.count += 1
        self.message_count += 1
        if self._file_start is None:
            self._file_start = log_time_ns
        if self.start_ns is None:
            self.start_ns = log_time_ns
        if log_time_ns > self.end_ns:
            self.end_ns = log_time_ns
        try:
            self._section.add_message(t.channel_id, sequence, log_time_ns, log_time_ns
                                      if publish_time_ns is None else publish_time_ns, data)
        except (BagWriteError, OSError) as exc:   # the file's, or any other write error
            self.error = self.error or (exc if isinstance(exc, BagWriteError)
                                        else BagWriteError(self.path, exc))
            raise self.error from None
        if len(self._file.chunks) != self._reserve_chunks:
            self._guard(self._keep_reserve)

    def _needs_split(self, log_time_ns: int) -> bool:
        if self.split_size and self._file.offset >= self.split_size:
            return True
        return bool(self.split_duration_ns and self._file_start is not None
                    and log_time_ns - self._file_start >= self.split_duration_ns)

    def _split(self) -> None:
        """Close the current file (the reserve keeps metadata.yaml's room) and open the
        next one."""
        if self._reserve.held:
            self._guard(self._reserve.resize, self._metadata_yaml_room() + RESERVE_MIN // 4)
        self._reserve_chunks = -1
        self._close_file()
        if self.error is not None:
            raise self.error
        self._guard(self._open_file)
        self._guard(self._keep_reserve)

    def _bag_info(self) -> BagInfo:
        """The bag's rosbag2 metadata, for the messages on disk."""
        counts = self.counts_on_disk()
        files = []
        for file in self._files:
            start = min((c.message_start_time for c in file.chunks), default=0)
            end = max((c.message_end_time for c in file.chunks), default=0)
            files.append(FileInfo(file.path.name, start, max(0, end - start),
                                  sum(file.counts().values())))
        topics = [TopicInfo(t.name, t.msgtype, t.qos, t.type_hash, counts.get(t.name, 0))
                  for t in self.topics.values()]
        return BagInfo.of(topics, files, custom_data=self.custom_data,
                          ros_distro=self.ros_distro)

    def _write_metadata_yaml(self) -> bool:
        tmp = self.path / "metadata.yaml.tmp"
        try:
            tmp.write_text(self._bag_info().to_yaml())
            tmp.replace(self.path / "metadata.yaml")
        except OSError as exc:
            self.error_yaml = BagWriteError(self.path / "metadata.yaml", exc)
            self.error = self.error or self.error_yaml
            with contextlib.suppress(OSError):
                tmp.unlink()
            return False
        self.error_yaml = None
        return True

    def close(self, *, metadata: FinalRecords = None) -> None:
        """Finish the current file and write ``metadata.yaml``; safe to call twice.

        ``metadata`` (records, or a function returning them, called once the bag's
        contents are final so it can state ``counts_on_disk``/``lost_counts``) goes into
        the last file's tail, also after a write error: the reserve holds room for it.
        Where the tail or metadata.yaml still does not fit, the last chunks are cut off
        again until they do (their messages count as lost): every file stays whole and
        indexed, and the summary, metadata.yaml and the records agree. After a write error
        nothing is raised (``error`` says what)."""
        if self.closed:
            return
        self.closed = True
        self._finish_chunks()    # the open chunk still outside the reserve
        self._release_reserve()
        file = self._file
        if file is None and self._files:   # a split failed before the next file's header:
            file = self._files[-1]         # the last file takes the final records
            try:
                file.reopen()
                if file.tail_at is not None:
                    file.cut(file.tail_at)
            except (OSError, BagError):
                file = None
        if file is not None:
            self._seal(file, metadata)
        self._file = self._section = None
        while not self._write_metadata_yaml():
            if not (room_would_help(self.error_yaml) and self._give_back_room(metadata)):
                break
        for file in self._files:
            file.close()
        self.sealed = all(file.tail_at is not None for file in self._files)

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
