"""rosbag2-compatible MCAP bag folders: writer, streaming reader and repair (no ROS imports).

A bag is a folder with ``metadata.yaml`` (rosbag2 format version 9) and one or more
``<folder>_<i>.mcap`` files: profile ``ros2``, one ``ros2msg`` schema per message type,
messages ``cdr``, channel metadata ``offered_qos_profiles`` and ``topic_type_hash``, the
``rosbag2`` metadata record (``serialized_metadata``, decoded by rosbag2_storage's yaml.hpp
rules), zstd chunks with CRCs. Chunks, message indexes and records are built by the ``mcap``
library; message definitions and type hashes come from ``rosbags``' type store.

Writing: every record goes to the file as soon as it is whole (a finished chunk is on disk),
so after SIGKILL every finished chunk is readable. A chunk goes together with its message
indexes, in one write: a failed write cuts the file back to its last whole record, so the
file never holds a chunk without its indexes (rosbags skips such a chunk, mcap and our
reader would not) and a finished file's summary indexes exactly the whole chunks on it. A
write error (disk full, file size limit, I/O error) raises ``BagWriteError`` once; ``close``
then writes the tail (metadata records, summary, footer) and ``metadata.yaml`` into the room
a reserve file held back from the start. Where they still do not fit (another process took
that room, a file size limit), the last chunks are cut off again until they do (a split
file left without any goes) and their messages count as lost (``lost_counts``): every
finished bag reads the same in our reader, rosbags' AnyReader, mcap's readers and mcap_ros2
(property tests over the failure point in tests/test_bag_faults.py).

Reading (``BagReader``) streams: one chunk in memory at a time, messages in log-time order,
each exactly once. Every chunk's CRC is checked; a damaged chunk is skipped and reported
(``Damage``: file, time range, messages lost), the chunks after it are still read — through
the summary's chunk index when the summary is whole (its CRC checks), record by record
otherwise (a damaged record is stepped over by finding the next whole chunk).
"""

from __future__ import annotations

import contextlib
import errno as errnos
import io
import json
import math
import os
import struct
import sys
import time as wall
import zlib
from array import array
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml
from mcap.data_stream import ReadDataStream, RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)
from rosbags.typesys import Stores, get_typestore

ROSBAG2_VERSION = 9
DEFAULT_ROS_DISTRO = "kilted"   # the ROS 2 wheels this project runs on; ROS_DISTRO wins
PARAMETERS_METADATA = "clutch_rig/parameters"   # MCAP metadata record name prefix
INFINITE = {"sec": 9223372036, "nsec": 854775807}   # RMW_DURATION_INFINITE
MAGIC = b"\x89MCAP0\r\n"
MAX_CHUNK_BYTES = 1 << 30       # an uncompressed size beyond this is a damaged header
RESERVE_FILE = ".clutch_bag_reserve"   # disk space held back for the summary and metadata
RESERVE_MIN = 256 * 1024
FINAL_RECORDS_ROOM = 16 * 1024   # reserved for the records ``close(metadata=...)`` adds
BLOCK = 4096                     # file system allocation unit (tmpfs pages, ext4 blocks)

_TYPESTORE = None
_HEADER = struct.Struct("<BQ")            # opcode, record length
_MESSAGE_RECORD = struct.Struct("<BQHIQQ")   # opcode, length, channel, seq, log, publish
_INDEX_HEAD = struct.Struct("<BQHI")      # opcode, length, channel, byte length of entries
_MESSAGE = struct.Struct("<HIQQ")         # channel id, sequence, log time, publish time
_CHUNK_HEAD = struct.Struct("<QQQII")     # start, end, uncompressed size, crc, len(compression)


def typestore():
    """The rosbags type store of ROS 2 Kilted (message definitions, hashes, CDR)."""
    global _TYPESTORE
    if _TYPESTORE is None:
        _TYPESTORE = get_typestore(Stores.ROS2_KILTED)
    return _TYPESTORE


class BagError(Exception):
    """A bag that cannot be read or written; the message says what and where."""


_WRITE_REASONS = {
    errnos.ENOSPC: "disk full", errnos.EDQUOT: "disk quota exceeded",
    errnos.EFBIG: "file size limit reached", errnos.EROFS: "read-only file system",
    errnos.EACCES: "permission denied", errnos.EPERM: "permission denied",
    errnos.EIO: "I/O error",
}


def write_error_reason(exc: OSError) -> str:
    """A short phrase for a failed write: 'disk full', 'read-only file system', ..."""
    return _WRITE_REASONS.get(exc.errno, exc.strerror or type(exc).__name__)


class BagWriteError(BagError):
    """Writing a bag failed (disk full, file size limit, read-only, I/O error)."""

    def __init__(self, path: Path, exc: OSError) -> None:
        self.path = path
        self.errno = exc.errno
        self.reason = write_error_reason(exc)
        super().__init__(f"{path}: {self.reason} ({exc.strerror or exc})")

    @property
    def disk_full(self) -> bool:
        return self.errno in (errnos.ENOSPC, errnos.EDQUOT, errnos.EFBIG)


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


def _dump(value: Any) -> str:
    return yaml.safe_dump(value, sort_keys=False)


def _read_at(path: Path, offset: int, length: int) -> bytes:
    with open(path, "rb") as stream:
        stream.seek(offset)
        return stream.read(length)


# ====================================================================== writing
@dataclass
class _Topic:
    name: str
    msgtype: str
    qos: list[dict[str, Any]]
    type_hash: str
    count: int = 0               # messages accepted by BagWriter.write
    channel_id: int = 0


class _Sink:
    """One .mcap file on disk and the index of the whole records in it. Every write goes to
    the file at once (a finished chunk survives SIGKILL) as whole records: a chunk together
    with its message indexes, a metadata record, the tail (data end, summary, footer). A
    failed write cuts the file back to its last whole record, so the file never holds a
    record (or a chunk without its indexes) that the index does not list."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        self.offset = 0                     # bytes on disk, always after a whole record
        self.chunks: list[ChunkIndex] = []
        self.chunk_counts: list[dict[int, int]] = []   # messages per channel, per chunk
        self.metadata: list[MetadataIndex] = []
        self.channel_counts: dict[int, int] = {}
        self.schemas: dict[str, Schema] = {}      # type -> its schema record
        self.channels: dict[int, Channel] = {}
        self.error: BagWriteError | None = None
        self.tail_at: int | None = None     # where the tail (sealed) begins

    def write(self, data: bytes | bytearray | memoryview) -> None:
        view = memoryview(data)
        done = 0
        try:
            while done < len(view):
                done += os.write(self.fd, view[done:])
        except OSError as exc:
            with contextlib.suppress(OSError):  # back to the last whole record
                os.ftruncate(self.fd, self.offset)
                os.lseek(self.fd, self.offset, os.SEEK_SET)
            error = BagWriteError(self.path, exc)
            self.error = self.error or error
            raise error from None
        self.offset += len(view)

    def add_chunk(self, chunk: bytes, indexes: list[tuple[int, bytes]], info: ChunkIndex,
                  counts: dict[int, int]) -> None:
        """A chunk record and its message index records (channel, record), in one write:
        the file gets both or neither."""
        start = self.offset
        at = start + len(chunk)
        offsets = {}
        for channel_id, record in indexes:
            offsets[channel_id] = at
            at += len(record)
        self.write(b"".join([chunk, *(record for _, record in indexes)]))
        info.chunk_start_offset = start
        info.chunk_length = len(chunk)
        info.message_index_offsets = offsets
        info.message_index_length = at - start - len(chunk)
        self.chunks.append(info)
        self.chunk_counts.append(counts)
        for channel_id, n in counts.items():
            self.channel_counts[channel_id] = self.channel_counts.get(channel_id, 0) + n

    def add_metadata(self, record: bytes, name: str) -> None:
        at = self.offset
        self.write(record)
        self.metadata.append(MetadataIndex(offset=at, length=len(record), name=name))

    def cut(self, offset: int) -> None:
        """Cut the file back to ``offset`` (the start of a whole record): what followed goes
        from the index too."""
        try:
            os.ftruncate(self.fd, offset)
            os.lseek(self.fd, offset, os.SEEK_SET)
        except OSError as exc:
            error = BagWriteError(self.path, exc)
            self.error = self.error or error
            raise error from None
        self.offset = offset
        self.tail_at = None
        self.metadata = [m for m in self.metadata if m.offset < offset]
        while self.chunks and self.chunks[-1].chunk_start_offset >= offset:
            self.chunks.pop()
            for channel_id, n in self.chunk_counts.pop().items():
                self.channel_counts[channel_id] -= n

    def drop_last_chunk(self) -> bool:
        """Cut the file back to where its last chunk began (False: it has no chunk)."""
        if not self.chunks:
            return False
        self.cut(self.chunks[-1].chunk_start_offset)
        return True

    def counts(self) -> dict[str, int]:
        """Messages per topic in the indexed chunks."""
        out: dict[str, int] = {}
        for channel_id, n in self.channel_counts.items():
            channel = self.channels.get(channel_id)
            if channel is not None and n:
                out[channel.topic] = out.get(channel.topic, 0) + n
        return out

    def seal(self, schemas: Iterable[Schema] | None = None,
             channels: Iterable[Channel] | None = None,
             records: Iterable[tuple[str, Mapping[str, str]]] = ()) -> None:
        """Append the metadata ``records``, the data end, the summary of what is on disk
        (``schemas`` and ``channels``: the file's own by default), the footer and the
        magic, in one write."""
        schemas = self.schemas.values() if schemas is None else schemas
        channels = self.channels.values() if channels is None else channels
        out = RecordBuilder()
        start = self.offset
        metadata = list(self.metadata)
        for name, data in records:
            at = out.count
            Metadata(name=name, metadata=dict(data)).write(out)
            metadata.append(MetadataIndex(offset=start + at, length=out.count - at, name=name))
        DataEnd(data_section_crc=0).write(out)
        summary_start = start + out.count
        body = RecordBuilder()
        offsets = []

        def group(opcode: Opcode, items: Iterable[Any]) -> None:
            first = body.count
            for item in items:
                item.write(body)
            if body.count > first:   # no empty group (mcap doctor: SUMMARY_OFFSET_WITHOUT_GROUP)
                offsets.append(SummaryOffset(group_opcode=opcode,
                                             group_start=summary_start + first,
                                             group_length=body.count - first))

        schemas, channels = list(schemas), list(channels)
        counts = {c.id: self.channel_counts.get(c.id, 0) for c in channels}
        group(Opcode.SCHEMA, schemas)
        group(Opcode.CHANNEL, channels)
        group(Opcode.STATISTICS, [Statistics(
            message_count=sum(counts.values()), schema_count=len(schemas),
            channel_count=len(channels), attachment_count=0, metadata_count=len(metadata),
            chunk_count=len(self.chunks),
            message_start_time=min((c.message_start_time for c in self.chunks), default=0),
            message_end_time=max((c.message_end_time for c in self.chunks), default=0),
            channel_message_counts=counts)])
        group(Opcode.CHUNK_INDEX, self.chunks)
        group(Opcode.METADATA_INDEX, metadata)
        summary_offset_start = summary_start + body.count
        for offset in offsets:
            offset.write(body)
        summary = body.end()
        crc = zlib.crc32(summary)
        crc = zlib.crc32(struct.pack("<BQQQ", Opcode.FOOTER, 20, summary_start,
                                     summary_offset_start), crc)
        Footer(summary_start=summary_start, summary_offset_start=summary_offset_start,
               summary_crc=crc).write(body)
        self.write(out.end() + summary + body.end() + MAGIC)
        self.metadata = metadata
        self.tail_at = start

    def close(self) -> None:
        if self.fd < 0:
            return
        with contextlib.suppress(OSError):
            os.fsync(self.fd)
        os.close(self.fd)
        self.fd = -1

    def reopen(self) -> None:
        """Open a closed file again to cut or seal it."""
        if self.fd < 0:
            self.fd = os.open(self.path, os.O_WRONLY)
            os.lseek(self.fd, self.offset, os.SEEK_SET)


class _ChunkedFile:
    """The data section of one MCAP file, laid out as the ``mcap`` library writes it:
    header; schema and channel records inside the chunk where they are first needed;
    zstd/lz4 chunks with the CRC of their records, each followed by its message indexes;
    metadata records between chunks. Every record is serialized by the library's record
    classes except the two hot ones: the message record (one struct.pack per message) and
    the message index (one array per channel and chunk)."""

    def __init__(self, sink: _Sink, *, chunk_size: int, compression: str) -> None:
        self.sink = sink
        self.chunk_size = chunk_size
        self.compression = "" if compression == "none" else compression
        if compression == "zstd":
            import zstandard

            self._compress = zstandard.ZstdCompressor(level=3).compress
        elif compression == "lz4":
            import lz4.frame

            self._compress = lz4.frame.compress
        else:
            self._compress = bytes
        self._records = bytearray()
        self._index: dict[int, array] = {}      # channel -> (log time, offset) pairs
        self._start = self._end = 0
        self._count = 0
        out = RecordBuilder()
        Header(profile="ros2", library="clutch_bag (mcap records)").write(out)
        sink.write(MAGIC + out.end())

    @property
    def pending(self) -> int:
        """Messages in the open chunk (not on disk yet)."""
        return self._count

    def add(self, record: Schema | Channel) -> None:
        out = RecordBuilder()
        record.write(out)
        self._records += out.end()

    def add_message(self, channel_id: int, sequence: int, log_time: int,
                    publish_time: int, data: bytes) -> None:
        records = self._records
        entries = self._index.get(channel_id)
        if entries is None:
            entries = self._index[channel_id] = array("Q")
        entries.append(log_time)
        entries.append(len(records))
        records += _MESSAGE_RECORD.pack(Opcode.MESSAGE, 22 + len(data), channel_id,
                                        sequence & 0xFFFFFFFF, log_time, publish_time)
        records += data
        if self._count == 0:
            self._start = self._end = log_time
        elif log_time < self._start:
            self._start = log_time
        elif log_time > self._end:
            self._end = log_time
        self._count += 1
        if len(records) > self.chunk_size:   # as the library: after the record that crosses it
            self.flush()

    def flush(self) -> None:
        """Write the open chunk (if it holds a message) with its message indexes; on a
        write error both are gone (the messages are lost, the file stays whole)."""
        if not self._count:
            return
        data = bytes(self._records)
        index, start, end = self._index, self._start, self._end
        self._records = bytearray()
        self._index = {}
        self._count = 0
        compressed = self._compress(data)
        out = RecordBuilder()
        Chunk(compression=self.compression, data=compressed, message_start_time=start,
              message_end_time=end, uncompressed_crc=zlib.crc32(data),
              uncompressed_size=len(data)).write(out)
        indexes = []
        counts = {}
        for channel_id, entries in index.items():
            if sys.byteorder != "little":
                entries.byteswap()
            size = 8 * len(entries)
            indexes.append((channel_id, _INDEX_HEAD.pack(Opcode.MESSAGE_INDEX, 6 + size,
                                                         channel_id, size) + entries.tobytes()))
            counts[channel_id] = len(entries) // 2
        self.sink.add_chunk(out.end(), indexes, ChunkIndex(
            message_start_time=start, message_end_time=end, chunk_start_offset=0,
            chunk_length=0, message_index_offsets={}, message_index_length=0,
            compression=self.compression, compressed_size=len(compressed),
            uncompressed_size=len(data)), counts)

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        out = RecordBuilder()
        Metadata(name=name, metadata=dict(data)).write(out)
        self.sink.add_metadata(out.end(), name)


class _LibraryStream:
    """What ``mcap.writer.Writer`` writes to: a chunk record is held until its message
    indexes follow and then goes to the sink with them as one unit; a metadata record is
    indexed; anything else goes to the file at once."""

    def __init__(self, sink: _Sink) -> None:
        self.sink = sink
        self._chunk: bytes | None = None

    def tell(self) -> int:
        return self.sink.offset + (len(self._chunk) if self._chunk is not None else 0)

    def flush(self) -> None:
        pass

    def write(self, data: bytes | bytearray | memoryview) -> int:
        data = bytes(data)
        if not data:
            return 0
        if self._chunk is not None:
            chunk, self._chunk = self._chunk, None
            indexes = _index_records(data) if data[0] == Opcode.MESSAGE_INDEX else []
            start, end, size, _crc, compression, data_at = _chunk_fields(chunk, len(chunk) - 9)
            self.sink.add_chunk(chunk, indexes, ChunkIndex(
                message_start_time=start, message_end_time=end, chunk_start_offset=0,
                chunk_length=0, message_index_offsets={}, message_index_length=0,
                compression=compression, compressed_size=len(chunk) - data_at,
                uncompressed_size=size),
                {channel: (len(record) - 15) // 16 for channel, record in indexes})
            if indexes:
                return len(data)
        if data[0] == Opcode.CHUNK:
            self._chunk = data
        elif data[0] == Opcode.METADATA:
            (n,) = struct.unpack_from("<I", data, 9)
            self.sink.add_metadata(data, data[13:13 + n].decode())
        else:
            self.sink.write(data)
        return len(data)


def _index_records(data: bytes) -> list[tuple[int, bytes]]:
    """(channel, record) of each message index record in ``data``."""
    out, p = [], 0
    while p < len(data):
        _opcode, length, channel = struct.unpack_from("<BQH", data, p)
        out.append((channel, data[p:p + 9 + length]))
        p += 9 + length
    return out


class _LibraryFile:
    """The data section of one MCAP file written by ``mcap.writer.Writer`` itself (its
    chunks, message indexes and records), into the sink through ``_LibraryStream``; the
    summary is the sink's (of what reached the disk), so ``finish`` is never called."""

    def __init__(self, sink: _Sink, *, chunk_size: int, compression: str) -> None:
        from mcap.writer import CompressionType, IndexType, Writer

        self.sink = sink
        kind = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
                "none": CompressionType.NONE}[compression]
        self._mcap = Writer(_LibraryStream(sink), chunk_size=chunk_size, compression=kind,
                            index_types=IndexType.ALL)
        self._mcap.start(profile="ros2", library="clutch_bag (mcap.writer)")

    def add(self, record: Schema | Channel) -> None:
        if isinstance(record, Schema):
            given = self._mcap.register_schema(record.name, record.encoding, record.data)
        else:
            given = self._mcap.register_channel(record.topic, record.message_encoding,
                                                record.schema_id, record.metadata)
        if given != record.id:
            raise RuntimeError(f"mcap writer numbered {record} as {given}")

    def add_message(self, channel_id: int, sequence: int, log_time: int,
                    publish_time: int, data: bytes) -> None:
        self._mcap.add_message(channel_id, log_time, data, publish_time,
                               sequence & 0xFFFFFFFF)

    def flush(self) -> None:
        self._mcap.flush()

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        self._mcap.add_metadata(name, dict(data))


FinalMetadata = Mapping[str, Mapping[str, str]]


def _room_would_help(error: BagWriteError | None) -> bool:
    """Whether freeing bytes can cure ``error``: the disk or file size is full (not a
    read-only disk, an I/O error or a file system out of inodes)."""
    if error is None or not error.disk_full:
        return False
    with contextlib.suppress(OSError):
        stat = os.statvfs(error.path.parent)
        if stat.f_files and not stat.f_favail:
            return False
    return True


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

    data_section = _ChunkedFile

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
        self.files: list[dict[str, Any]] = []
        self.error: BagWriteError | None = None
        self.sealed = True                  # every file has its summary
        self.error_yaml: BagWriteError | None = None   # metadata.yaml could not be written
        self.chunks_dropped = 0             # whole chunks cut again to fit the summary
        self._sinks: list[_Sink] = []
        self._writer: _ChunkedFile | None = None
        self._sink: _Sink | None = None
        self._file_start: int | None = None
        self.message_count = 0              # messages accepted by write()
        self.start_ns: int | None = None
        self.end_ns = 0
        self.closed = False
        self._reserve_fd: int | None = None
        self._reserve_size = 0
        self._reserve_chunks = -1
        self._info_size: tuple[tuple[int, int], int] = ((-1, -1), 0)
        try:
            self._guard(self._open_file)
            self._guard(self._keep_reserve)
        except BagWriteError:   # nothing worth keeping yet: leave no half-made folder
            self._release_reserve()
            if self._sink is not None:
                self._sink.close()
            import shutil

            shutil.rmtree(self.path, ignore_errors=True)
            raise

    # ------------------------------------------------------------------ reserve
    def _bag_room(self) -> int:
        """Bytes metadata.yaml takes (its counts at their widest), for the reserve."""
        key = (len(self.topics), len(self.files))
        if self._info_size[0] != key:
            text = _dump({"rosbag2_bagfile_information": self._bag_info()})
            self._info_size = (key, len(text) + 20 * (len(self.topics) + 3 * len(self.files)
                                                      + 8))
        return self._info_size[1]

    def _file_room(self) -> int:
        """Bytes the open file's tail takes: metadata records not on disk, the rosbag2
        record, the data end, the summary (an upper bound), the footer."""
        sink = self._sink
        if sink is None:
            return 0
        channels = len(sink.channels)
        on_disk = {m.name for m in sink.metadata}
        pending = sum(64 + len(name) + sum(16 + len(k) + len(v) for k, v in data.items())
                      for name, data in self.metadata.items() if name not in on_disk)
        schemas = sum(64 + len(s.name) + len(s.data) for s in sink.schemas.values())
        channel_records = sum(64 + len(c.topic) + sum(16 + len(k) + len(v) for k, v in
                                                      c.metadata.items())
                              for c in sink.channels.values())
        return (FINAL_RECORDS_ROOM + pending + self._bag_room() + schemas + channel_records
                + 100 + 10 * channels                              # statistics
                + len(sink.chunks) * (110 + 10 * channels)         # chunk indexes
                + sum(48 + len(m.name) for m in sink.metadata)     # metadata indexes
                + 200)                                             # offsets, footer, magic

    def _keep_reserve(self) -> None:
        """Hold back disk space for this file's tail and metadata.yaml (released to write
        them), so a full disk still gets a whole bag."""
        chunks = len(self._sink.chunks) if self._sink is not None else 0
        if chunks == self._reserve_chunks:
            return
        self._reserve_chunks = chunks
        need = max(RESERVE_MIN, self._file_room() + self._bag_room() + 4 * BLOCK)
        if need <= self._reserve_size:
            return
        self._set_reserve(need + RESERVE_MIN // 4)   # headroom: one fallocate per ~200 chunks

    def _set_reserve(self, size: int) -> None:
        """Grow (fallocate) or shrink (truncate) the reserve file to ``size`` bytes."""
        if self._reserve_fd is None:
            self._reserve_fd = os.open(self.path / RESERVE_FILE,
                                       os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        if size < self._reserve_size:
            os.ftruncate(self._reserve_fd, size)
        else:
            os.posix_fallocate(self._reserve_fd, 0, size)
        self._reserve_size = size

    def _release_reserve(self) -> None:
        if self._reserve_fd is not None:
            os.close(self._reserve_fd)
            self._reserve_fd = None
            with contextlib.suppress(OSError):
                os.unlink(self.path / RESERVE_FILE)
        self._reserve_size = 0
        self._reserve_chunks = -1

    # ------------------------------------------------------------------ files
    def _guard(self, action, *args) -> Any:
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
        name = f"{self.file_stem}_{len(self.files)}.mcap"
        sink = _Sink(self.path / name)
        try:
            writer = self.data_section(sink, chunk_size=self.chunk_size,
                                       compression=self.compression)
        except BagWriteError:   # not even its header fits: no file
            sink.close()
            with contextlib.suppress(OSError):
                (self.path / name).unlink()
            raise
        self._sink, self._writer = sink, writer
        self._sinks.append(sink)
        self.files.append({"path": name, "starting_time": {"nanoseconds_since_epoch": 0},
                           "duration": {"nanoseconds": 0}, "message_count": 0})
        self._file_start = None
        for topic in self.topics.values():
            self._register(topic)
        for name_, data in self.metadata.items():
            self._writer.add_metadata(name_, data)

    def _register(self, topic: _Topic) -> None:
        sink = self._sink
        schema = sink.schemas.get(topic.msgtype)
        if schema is None:  # one schema record per type, as rosbag2 writes it
            msgdef, _ = typestore().generate_msgdef(topic.msgtype, ros_version=2)
            schema = Schema(id=len(sink.schemas) + 1, name=topic.msgtype, encoding="ros2msg",
                            data=msgdef.encode())
            sink.schemas[topic.msgtype] = schema
            self._writer.add(schema)
        metadata = {"offered_qos_profiles": _dump(topic.qos), "topic_type_hash": topic.type_hash}
        topic.channel_id = len(sink.channels) + 1
        channel = Channel(id=topic.channel_id, topic=topic.name, message_encoding="cdr",
                          schema_id=schema.id, metadata=metadata)
        sink.channels[topic.channel_id] = channel
        self._writer.add(channel)

    def _tail_records(self, sink: _Sink, final: FinalMetadata | Callable[[], FinalMetadata]
                      | None) -> list[tuple[str, dict[str, str]]]:
        """The metadata records the file's tail carries: those not on disk (a write error
        or a dropped chunk took them), the ``final`` ones, the rosbag2 record."""
        on_disk = {m.name for m in sink.metadata}
        records = [(name, data) for name, data in self.metadata.items() if name not in on_disk]
        final = final() if callable(final) else final
        records += [(name, {str(k): str(v) for k, v in data.items()})
                    for name, data in (final or {}).items()]
        records.append(("rosbag2", {"serialized_metadata": _dump(self._bag_info())}))
        return records

    def _seal(self, sink: _Sink, final: FinalMetadata | Callable[[], FinalMetadata] | None
              ) -> bool:
        """Write the file's tail; when it does not fit, drop the last chunk (its messages
        are then lost, and counted) and try again. False: not even an empty tail fits."""
        while True:
            try:
                sink.seal(records=self._tail_records(sink, final))
                return True
            except BagWriteError as exc:
                self.error = self.error or exc
                if not _room_would_help(exc) or not self._drop_chunk(sink):
                    return False

    def _drop_chunk(self, sink: _Sink) -> bool:
        try:
            dropped = sink.drop_last_chunk()
        except BagWriteError as exc:
            self.error = self.error or exc
            return False
        self.chunks_dropped += dropped
        return dropped

    def _give_back_room(self, final: FinalMetadata | Callable[[], FinalMetadata] | None
                        ) -> bool:
        """Free room (for metadata.yaml): take the last file's tail off, cut its last
        chunk (or, when it has none, the whole file and then the previous file's last
        chunk) and seal it again. False: nothing left to give."""
        if not self._sinks or (len(self._sinks) == 1 and not self._sinks[0].chunks):
            return False
        sink = self._sinks[-1]
        try:
            sink.reopen()
            if not sink.chunks:   # a file without messages: remove it whole
                sink.close()
                sink.path.unlink()
                self._sinks.pop()
                self.files.pop()
                sink = self._sinks[-1]
                sink.reopen()
            if sink.tail_at is not None:
                sink.cut(sink.tail_at)
        except OSError as exc:
            self.error = self.error or BagWriteError(sink.path, exc)
            return False
        self._drop_chunk(sink)
        return self._seal(sink, final)

    def _finish_chunks(self) -> None:
        """Write the open chunk (unless a write error came first: then it is lost)."""
        if self._writer is not None and self._sink.error is None:
            with contextlib.suppress(BagWriteError):
                self._guard(self._writer.flush)

    def _close_file(self) -> None:
        """Finish the current file at a split: last chunk, the tail (see ``_seal``)."""
        sink = self._sink
        self._finish_chunks()
        self._seal(sink, None)
        sink.close()
        self._sink = self._writer = None

    def counts_on_disk(self) -> dict[str, int]:
        """Messages per topic in whole, indexed chunks on disk (after ``close``: what the
        bag holds)."""
        counts = dict.fromkeys(self.topics, 0)
        for sink in self._sinks:
            for name, n in sink.counts().items():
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
        topic = _Topic(name, msgtype, [dict(q) for q in qos] or [qos_dict()], type_hash)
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
        self._guard(self._writer.add_metadata, name, self.metadata[name])

    def add_parameters(self, node: str, values: Mapping[str, Any]) -> None:
        """The parameters of ``node`` in force (JSON values), as a metadata record."""
        self.add_metadata(f"{PARAMETERS_METADATA}/{node.lstrip('/')}",
                          {k: json.dumps(v) for k, v in values.items()})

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
            self._writer.add_message(t.channel_id, sequence, log_time_ns, log_time_ns
                                     if publish_time_ns is None else publish_time_ns, data)
        except (BagWriteError, OSError) as exc:   # the sink's, or any other write error
            self.error = self.error or (exc if isinstance(exc, BagWriteError)
                                        else BagWriteError(self.path, exc))
            raise self.error from None
        if len(self._sink.chunks) != self._reserve_chunks:
            self._guard(self._keep_reserve)

    def _needs_split(self, log_time_ns: int) -> bool:
        if self.split_size and self._sink.offset >= self.split_size:
            return True
        return bool(self.split_duration_ns and self._file_start is not None
                    and log_time_ns - self._file_start >= self.split_duration_ns)

    def _split(self) -> None:
        """Close the current file (the reserve keeps metadata.yaml's room) and open the
        next one."""
        if self._reserve_fd is not None:
            self._guard(self._set_reserve, self._bag_room() + RESERVE_MIN // 4)
        self._reserve_chunks = -1
        self._close_file()
        if self.error is not None:
            raise self.error
        self._guard(self._open_file)
        self._guard(self._keep_reserve)

    def _bag_info(self) -> dict[str, Any]:
        """The bag's metadata as rosbag2_storage's yaml.hpp encodes BagMetadata (v9), for
        the messages on disk."""
        counts = self.counts_on_disk()
        files = []
        for entry, sink in zip(self.files, self._sinks, strict=True):
            start = min((c.message_start_time for c in sink.chunks), default=0)
            end = max((c.message_end_time for c in sink.chunks), default=0)
            files.append({**entry, "starting_time": {"nanoseconds_since_epoch": start},
                          "duration": {"nanoseconds": max(0, end - start)},
                          "message_count": sum(sink.counts().values())})
        used = [f for f in files if f["message_count"]]
        start = min((f["starting_time"]["nanoseconds_since_epoch"] for f in used), default=0)
        end = max((f["starting_time"]["nanoseconds_since_epoch"] + f["duration"]["nanoseconds"]
                   for f in used), default=0)
        return {
            "version": ROSBAG2_VERSION,
            "storage_identifier": "mcap",
            "duration": {"nanoseconds": max(0, end - start)},
            "starting_time": {"nanoseconds_since_epoch": start},
            "message_count": sum(counts.values()),
            "topics_with_message_count": [
                {"topic_metadata": {"name": t.name, "type": t.msgtype,
                                    "serialization_format": "cdr",
                                    "offered_qos_profiles": t.qos,
                                    "type_description_hash": t.type_hash},
                 "message_count": counts.get(t.name, 0)}
                for t in self.topics.values()],
            "compression_format": "",
            "compression_mode": "",
            "relative_file_paths": [f["path"] for f in files],
            "files": files,
            "custom_data": dict(self.custom_data),
            "ros_distro": self.ros_distro,
        }

    def _write_metadata_yaml(self) -> bool:
        tmp = self.path / "metadata.yaml.tmp"
        try:
            tmp.write_text(_dump({"rosbag2_bagfile_information": self._bag_info()}))
            tmp.replace(self.path / "metadata.yaml")
        except OSError as exc:
            self.error_yaml = BagWriteError(self.path / "metadata.yaml", exc)
            self.error = self.error or self.error_yaml
            with contextlib.suppress(OSError):
                tmp.unlink()
            return False
        self.error_yaml = None
        return True

    def close(self, *, metadata: FinalMetadata | Callable[[], FinalMetadata] | None = None
              ) -> None:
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
        sink = self._sink
        if sink is None and self._sinks:   # a split failed before the next file's header:
            sink = self._sinks[-1]         # the last file takes the final records
            try:
                sink.reopen()
                if sink.tail_at is not None:
                    sink.cut(sink.tail_at)
            except (OSError, BagError):
                sink = None
        if sink is not None:
            self._seal(sink, metadata)
        self._sink = self._writer = None
        while not self._write_metadata_yaml():
            if not (_room_would_help(self.error_yaml) and self._give_back_room(metadata)):
                break
        for sink in self._sinks:
            sink.close()
        self.sealed = all(sink.tail_at is not None for sink in self._sinks)

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# ====================================================================== reading
@dataclass(slots=True)
class BagMessage:
    topic: str
    msgtype: str
    log_time_ns: int
    data: bytes


@dataclass
class Damage:
    """A part of one file that could not be read (a damaged chunk or record run)."""

    file: str
    offset: int                  # byte offset of the damage in the file
    length: int                  # bytes skipped
    start_ns: int | None         # log-time range it held, when known
    end_ns: int | None
    messages: int                # messages it held: exact when ``exact``, else estimated
    exact: bool
    reason: str
    kind: str = "chunk"          # 'chunk' (held messages) or 'record' (metadata, index)


class _Damaged(Exception):
    """A record that does not parse or check."""


@dataclass
class _Summary:
    schemas: dict[int, Schema]
    channels: dict[int, Channel]
    statistics: Statistics | None
    chunks: list[ChunkIndex]
    metadata: list[MetadataIndex]


@dataclass
class _FileState:
    name: str
    size: int
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    keep: dict[int, tuple[str, str]] = field(default_factory=dict)   # channel -> topic, type
    unknown: int = 0             # messages on channels no record declares
    no_summary: bool = False     # no footer at the end: the writer did not finish
    open_gap: Damage | None = None         # skipped bytes waiting for the next good chunk


def _looks_like_magic(head: bytes) -> bool:
    """The MCAP magic, or one with a byte or two damaged."""
    return len(head) == 8 and sum(a != b for a, b in zip(head, MAGIC, strict=True)) <= 2


def _decompress(compression: str, data: bytes, size: int) -> bytes:
    if size > MAX_CHUNK_BYTES:
        raise _Damaged(f"implausible chunk size {size}")
    if compression == "zstd":
        import zstandard

        if zstandard.frame_content_size(data) not in (size, -1):
            raise _Damaged("chunk size disagrees with its zstd frame")
        out = zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
    elif compression == "lz4":
        import lz4.frame

        out = lz4.frame.decompress(data)
    elif compression == "":
        out = data
    else:
        raise _Damaged(f"unknown compression {compression!r}")
    if len(out) != size:
        raise _Damaged("chunk decompresses to the wrong size")
    return out


def _chunk_fields(raw: memoryview | bytes, length: int) -> tuple[int, int, int, int, str, int]:
    """start, end, uncompressed size, crc, compression, offset of the data (in ``raw``,
    which starts at the record's opcode); _Damaged when the fields are not consistent."""
    if length < 40 or len(raw) < 9 + 40:
        raise _Damaged("chunk record too short")
    start, end, size, crc, n = _CHUNK_HEAD.unpack_from(raw, 9)
    if n > 16 or len(raw) < 49 + n:
        raise _Damaged("damaged chunk header")
    try:
        compression = bytes(raw[41:41 + n]).decode()
    except UnicodeDecodeError:
        raise _Damaged("damaged chunk header") from None
    (data_length,) = struct.unpack_from("<Q", raw, 41 + n)
    if 40 + n + data_length != length or compression not in ("", "zstd", "lz4"):
        raise _Damaged("damaged chunk header")
    return start, end, size, crc, compression, 49 + n


def _parse(cls, payload: bytes | memoryview):
    stream = ReadDataStream(io.BytesIO(bytes(payload)))
    try:
        record = cls.read(stream)
    except Exception as exc:
        raise _Damaged(f"damaged {cls.__name__.lower()} record ({type(exc).__name__})") from None
    if stream.count > len(payload):
        raise _Damaged(f"damaged {cls.__name__.lower()} record")
    return record


def _metadata_ok(payload: bytes | memoryview) -> Metadata:
    """A Metadata record whose fields fill its length exactly (used to resynchronise)."""
    record = _parse(Metadata, payload)
    size = 4 + len(record.name.encode()) + 4 + sum(
        8 + len(k.encode()) + len(v.encode()) for k, v in record.metadata.items())
    if size != len(payload):
        raise _Damaged("damaged metadata record")
    return record


def _in_log_time_order(batches: Iterable[tuple[int, list[BagMessage]]]
                       ) -> Iterator[BagMessage]:
    """Merge per-chunk message lists (given in order of their chunks' start times) into
    log-time order, holding only the chunks that overlap in time."""
    pending: list[BagMessage] = []
    for start, messages in batches:
        if pending:
            if pending[-1].log_time_ns < start:
                yield from pending
                pending = []
            else:
                cut = 0
                while cut < len(pending) and pending[cut].log_time_ns < start:
                    cut += 1
                yield from pending[:cut]
                pending = pending[cut:]
        if pending:
            pending.extend(messages)
            pending.sort(key=_log_time)
        else:
            if any(messages[i].log_time_ns > messages[i + 1].log_time_ns
                   for i in range(len(messages) - 1)):
                messages.sort(key=_log_time)
            pending = messages
    yield from pending


def _log_time(message: BagMessage) -> int:
    return message.log_time_ns


def bag_files(path: Path) -> tuple[list[Path], dict[str, Any] | None, list[str]]:
    """The .mcap files of a bag folder (or the one file), its metadata.yaml content (None
    when missing or unreadable) and problems found on the way."""
    if not path.exists():
        raise BagError(f"{path}: no such bag folder")
    if path.is_file():
        if path.suffix != ".mcap":
            raise BagError(f"{path}: not a bag (expected a folder with metadata.yaml and "
                           ".mcap files, or an .mcap file)")
        return [path], None, []
    meta = path / "metadata.yaml"
    info = None
    problems: list[str] = []
    files: list[Path] = []
    if meta.is_file():
        try:
            info = yaml.safe_load(meta.read_text())["rosbag2_bagfile_information"]
            listed = [path / p for p in info.get("relative_file_paths", [])]
            files = list(dict.fromkeys(listed))  # a file listed twice is read once
            if len(files) < len(listed):
                problems.append("metadata.yaml lists a file more than once: read once")
        except OSError as exc:
            raise BagError(f"{meta}: cannot read it ({exc.strerror})") from None
        except Exception:
            info = None
            problems.append("metadata.yaml is not a rosbag2 metadata file: read the .mcap "
                            "files found in the folder")
    if not files:
        files = sorted(path.glob("*.mcap"), key=_file_number)
    if not files:
        raise BagError(f"{path}: not a bag (no metadata.yaml and no .mcap file)")
    missing = [f for f in files if not f.is_file()]
    if missing:
        raise BagError(f"{missing[0]}: listed in metadata.yaml but missing")
    return files, info, problems


def _file_number(file: Path) -> tuple[int, str]:
    stem = file.stem.rpartition("_")[2]
    return (int(stem) if stem.isdigit() else -1, file.name)


class BagReader:
    """Stream a bag folder (or one .mcap file): ``messages()`` yields every readable message
    once, in log-time order, holding one chunk at a time; damaged chunks are skipped and
    listed in ``damage``. ``topics`` limits which messages are yielded (every message is
    counted). After ``messages()`` is exhausted, ``counts``, ``topics``, ``metadata``,
    ``truncated``, ``damage`` and ``problems`` describe the whole bag."""

    def __init__(self, path: str | Path, *, topics: Iterable[str] | None = None) -> None:
        self.path = Path(path)
        self.files, self.info, self.problems = bag_files(self.path)
        self.keep = frozenset(topics) if topics is not None else None
        self.topics: dict[str, str] = {}                       # name -> type
        self.qos: dict[str, list[dict[str, Any]]] = {}
        self.type_hashes: dict[str, str] = {}
        self.counts: dict[str, int] = {}                       # read from the files
        self.metadata_counts: dict[str, int] | None = None     # as metadata.yaml says
        self.metadata: dict[str, dict[str, str]] = {}
        self.damage: list[Damage] = []
        self.truncated = False
        self.start_ns: int | None = None                       # first log time of the bag
        self.end_ns: int | None = None
        self._density: list[int] = [0, 0]                      # messages, compressed bytes
        if self.info is not None:
            try:
                self.metadata_counts = {}
                for t in self.info.get("topics_with_message_count") or []:
                    meta = t["topic_metadata"]
                    self.metadata_counts[meta["name"]] = int(t["message_count"])
                    self._topic(meta["name"], meta["type"], meta.get("offered_qos_profiles"),
                                meta.get("type_description_hash", ""))
                start = self.info.get("starting_time", {}).get("nanoseconds_since_epoch")
                if self.info.get("message_count"):
                    self.start_ns = int(start)
            except (KeyError, TypeError, ValueError, AttributeError, OverflowError):
                self.metadata_counts = None
                self.problems.append("metadata.yaml lists its topics wrongly: ignored")
        elif self.path.is_dir():
            self.truncated = True
            self.problems.append("metadata.yaml missing: the recorder did not stop cleanly")

    # ------------------------------------------------------------------ results
    @property
    def lost_messages(self) -> int:
        """Messages in damaged parts (exact or estimated, see ``damage``)."""
        return sum(d.messages for d in self.damage)

    def damage_summary(self) -> str | None:
        """'2 chunks damaged, ~1,600 messages lost, 0.420-0.470 s' (None when undamaged)."""
        if not self.damage:
            return None
        chunks = [d for d in self.damage if d.kind == "chunk"]
        others = len(self.damage) - len(chunks)
        approx = "" if all(d.exact for d in chunks) else "~"
        base = self.start_ns or 0
        times = [t for d in chunks for t in (d.start_ns, d.end_ns) if t is not None]
        span = (f", {(min(times) - base) * 1e-9:.3f}-{(max(times) - base) * 1e-9:.3f} s"
                if times else "")
        text = (f"{len(chunks)} chunk{'s' if len(chunks) != 1 else ''} damaged, {approx}"
                f"{self.lost_messages:,} messages lost{span}") if chunks else ""
        if others:
            text += (", " if text else "") + (f"{others} damaged record{'s' if others > 1 else ''}"
                                             " without messages skipped")
        return text

    def expected_counts(self) -> dict[str, int]:
        """Messages per topic the bag says it holds (metadata.yaml, else the files' summary
        statistics; topics it cannot tell are missing): a size hint, not a promise, and never
        more than the files' bytes (a metadata.yaml claiming 1e12 messages asked for 127 GiB)."""
        size = 0
        for file in self.files:
            with contextlib.suppress(OSError):
                size += file.stat().st_size
        return {topic: min(n, size) for topic, n in self._expected_counts().items()}

    def _expected_counts(self) -> dict[str, int]:
        if self.metadata_counts:
            return dict(self.metadata_counts)
        out: dict[str, int] = {}
        for file in self.files:
            with contextlib.suppress(OSError, _Damaged, struct.error), open(file, "rb") as f:
                st = _FileState(file.name, os.fstat(f.fileno()).st_size)
                problems = list(self.problems)
                summary = self._summary(f, st)
                self.problems[:] = problems      # reported when the file is read
                if summary is None or summary.statistics is None:
                    continue
                for channel_id, n in summary.statistics.channel_message_counts.items():
                    channel = summary.channels.get(channel_id)
                    if channel is not None:
                        out[channel.topic] = out.get(channel.topic, 0) + n
        return out

    # ------------------------------------------------------------------ reading
    def messages(self) -> Iterator[BagMessage]:
        """Every readable message once, in log-time order (file order within a file whose
        index is lost). BagError when nothing at all can be read."""
        for file in self.files:
            yield from self._read_file(file)
        self._finish()

    def _finish(self) -> None:
        summary = self.damage_summary()
        if summary:
            self.problems.append(summary + " (chunks before and after were read)")
        if self.metadata_counts is not None and not self.damage and not self.truncated:
            for topic, n in self.metadata_counts.items():
                if self.counts.get(topic, 0) != n:
                    self.problems.append(f"metadata.yaml says {n} messages on {topic}, the "
                                         f"files hold {self.counts.get(topic, 0)}")
        if not self.counts and (self.truncated or self.damage):
            raise BagError(f"{self.path}: no whole message could be read (corrupt or "
                           "truncated)")

    def _topic(self, name: str, msgtype: str, qos: Any, type_hash: str) -> None:
        if name in self.topics:
            return
        self.topics[name] = msgtype
        if isinstance(qos, str):
            try:
                qos = yaml.safe_load(qos)
            except yaml.YAMLError:
                qos = None
        self.qos[name] = qos if isinstance(qos, list) else []
        self.type_hashes[name] = type_hash or ""

    def _add_schema(self, st: _FileState, schema: Schema) -> None:
        st.schemas[schema.id] = schema
        for channel in st.channels.values():
            if channel.schema_id == schema.id:
                self._add_channel(st, channel)

    def _add_channel(self, st: _FileState, channel: Channel) -> None:
        st.channels[channel.id] = channel
        schema = st.schemas.get(channel.schema_id)
        msgtype = schema.name if schema is not None else self.topics.get(channel.topic, "")
        self._topic(channel.topic, msgtype, channel.metadata.get("offered_qos_profiles"),
                    channel.metadata.get("topic_type_hash", ""))
        known = self.topics.get(channel.topic)
        if schema is not None and msgtype and known != msgtype:
            if known:  # the file's own schema says what its messages are
                self.problems.append(f"{channel.topic}: metadata.yaml says {known}, the "
                                     f"file's schema {msgtype}: the schema's type is used")
            self.topics[channel.topic] = msgtype
        elif known == "" and msgtype:
            self.topics[channel.topic] = msgtype
        if self.keep is None or channel.topic in self.keep:
            st.keep[channel.id] = (channel.topic, msgtype)
        else:
            st.keep.pop(channel.id, None)

    def _read_file(self, file: Path) -> Iterator[BagMessage]:
        try:
            stream = open(file, "rb")  # noqa: SIM115 - closed below, also when abandoned
        except OSError as exc:
            raise BagError(f"{file}: cannot read it ({exc.strerror})") from None
        try:
            size = os.fstat(stream.fileno()).st_size
            if not _looks_like_magic(stream.read(8)):
                raise BagError(f"{file}: not an MCAP file")
            st = _FileState(file.name, size)
            summary = self._summary(stream, st)
            # the index when it covers the messages: chunk indexes, or statistics of none
            # (an unchunked file without statistics has messages no index lists)
            if summary is not None and (summary.chunks or (
                    summary.statistics is not None
                    and summary.statistics.message_count == 0)):
                yield from _in_log_time_order(self._indexed(stream, st, summary))
            else:
                yield from _in_log_time_order(self._scan(stream, st))
            if st.unknown:
                self.problems.append(f"{file.name}: {st.unknown} messages on channels no "
                                     "record declares (skipped)")
        except OSError as exc:
            raise BagError(f"{file}: cannot read it ({exc.strerror})") from None
        finally:
            stream.close()

    def _summary(self, stream, st: _FileState) -> _Summary | None:
        """The file's summary section when whole (footer, magic and CRC check)."""
        if st.size < 8 + 9 + 20 + 8:
            st.no_summary = True
            return None
        stream.seek(st.size - 37)
        tail = stream.read(37)
        opcode, length = _HEADER.unpack_from(tail, 0)
        if tail[-8:] != MAGIC or opcode != Opcode.FOOTER or length != 20:
            st.no_summary = True
            return None
        summary_start, _offsets, crc = struct.unpack_from("<QQI", tail, 9)
        if summary_start == 0:
            return None
        if not 8 <= summary_start <= st.size - 37:
            self.problems.append(f"{st.name}: damaged footer: read record by record")
            return None
        stream.seek(summary_start)
        data = stream.read(st.size - 37 - summary_start)
        if crc and zlib.crc32(tail[:25], zlib.crc32(data)) != crc:
            self.problems.append(f"{st.name}: summary damaged (CRC mismatch): read record "
                                 "by record")
            return None
        out = _Summary({}, {}, None, [], [])
        try:
            p = 0
            while p < len(data):
                opcode, length = _HEADER.unpack_from(data, p)
                payload = data[p + 9:p + 9 + length]
                if len(payload) != length:
                    raise _Damaged("summary record cut short")
                if opcode == Opcode.SCHEMA:
                    record = _parse(Schema, payload)
                    out.schemas[record.id] = record
                elif opcode == Opcode.CHANNEL:
                    record = _parse(Channel, payload)
                    out.channels[record.id] = record
                elif opcode == Opcode.STATISTICS:
                    out.statistics = _parse(Statistics, payload)
                elif opcode == Opcode.CHUNK_INDEX:
                    out.chunks.append(_parse(ChunkIndex, payload))
                elif opcode == Opcode.METADATA_INDEX:
                    out.metadata.append(_parse(MetadataIndex, payload))
                p += 9 + length
        except (_Damaged, struct.error) as exc:
            self.problems.append(f"{st.name}: summary unreadable ({exc}): read record by "
                                 "record")
            return None
        return out

    def _truncated(self, st: _FileState, where: int | None) -> None:
        self.truncated = True
        what = "ends without its summary" if where is None else \
            f"ends inside a record at byte {where:,} (no summary)"
        self.problems.append(f"{st.name}: {what}: the writer did not finish; read up to its "
                             "last whole chunk")

    def _indexed(self, stream, st: _FileState, summary: _Summary
                 ) -> Iterator[tuple[int, list[BagMessage]]]:
        """The chunks the summary indexes, each read and checked on its own."""
        for schema in summary.schemas.values():
            self._add_schema(st, schema)
        for channel in summary.channels.values():
            self._add_channel(st, channel)
        for index in summary.metadata:
            stream.seek(index.offset)
            raw = stream.read(index.length)
            try:
                if len(raw) < 9 or raw[0] != Opcode.METADATA:
                    raise _Damaged("not a metadata record")
                record = _metadata_ok(memoryview(raw)[9:])
                self.metadata.setdefault(record.name, dict(record.metadata))
            except _Damaged:
                self.problems.append(f"{st.name}: metadata record {index.name!r} damaged")
        if summary.statistics is not None and summary.statistics.message_count:
            start = summary.statistics.message_start_time
            self.start_ns = start if self.start_ns is None else min(self.start_ns, start)
        seen: set[int] = set()
        unindexed = 0    # messages in chunks the summary lists without message indexes
        for index in sorted(summary.chunks, key=lambda c: (c.message_start_time,
                                                           c.chunk_start_offset)):
            if index.chunk_start_offset in seen:
                continue
            seen.add(index.chunk_start_offset)
            stream.seek(index.chunk_start_offset)
            raw = stream.read(index.chunk_length)
            before = self._density[0]
            try:
                if len(raw) != index.chunk_length or raw[0] != Opcode.CHUNK:
                    raise _Damaged("not a chunk record")
                messages = self._chunk(st, memoryview(raw), index.chunk_length - 9)
            except _Damaged as exc:
                count, exact = self._indexed_count(stream, index)
                self.damage.append(Damage(
                    st.name, index.chunk_start_offset, index.chunk_length,
                    index.message_start_time, index.message_end_time, count, exact, str(exc)))
                continue
            if self._density[0] > before and not index.message_index_offsets:
                unindexed += self._density[0] - before
            yield index.message_start_time, messages
        if unindexed:
            self.problems.append(
                f"{st.name}: {unindexed:,} messages in chunks without message indexes: "
                "rosbags' reader skips them (clutch-bag-reindex rewrites the bag with "
                "indexes)")

    def _indexed_count(self, stream, index: ChunkIndex) -> tuple[int, bool]:
        """Messages a damaged chunk held, from its message index records when they read."""
        total = 0
        try:
            for offset in index.message_index_offsets.values():
                stream.seek(offset)
                head = stream.read(15)
                opcode, length, _channel, records = struct.unpack("<BQHI", head)
                if opcode != Opcode.MESSAGE_INDEX or records != length - 6 or records % 16:
                    raise _Damaged("message index")
                total += records // 16
        except (struct.error, _Damaged):
            return self._estimate(index.compressed_size), False
        if not index.message_index_offsets:
            return self._estimate(index.compressed_size), False
        return total, True

    def _estimate(self, compressed_bytes: int) -> int:
        messages, size = self._density
        return int(round(compressed_bytes * messages / size)) if size else 0

    def _chunk(self, st: _FileState, raw: memoryview, length: int) -> list[BagMessage]:
        """The messages of one chunk record (``raw`` from its opcode), checked whole."""
        start, end, size, crc, compression, data_at = _chunk_fields(raw, length)
        try:
            data = _decompress(compression, bytes(raw[data_at:9 + length]), size)
        except _Damaged:
            raise
        except Exception as exc:
            raise _Damaged(f"chunk does not decompress ({type(exc).__name__})") from None
        if crc and zlib.crc32(data) != crc:
            raise _Damaged("chunk CRC mismatch")
        messages, counts = self._records(st, data)
        for channel_id, n in counts.items():
            channel = st.channels.get(channel_id)
            if channel is None:
                st.unknown += n
            else:
                self.counts[channel.topic] = self.counts.get(channel.topic, 0) + n
        self._density[0] += sum(counts.values())
        self._density[1] += 9 + length
        if counts:
            self.end_ns = end if self.end_ns is None else max(self.end_ns, end)
            if self.start_ns is None:
                self.start_ns = start
        return messages

    def _records(self, st: _FileState, data: bytes
                 ) -> tuple[list[BagMessage], dict[int, int]]:
        """Walk the records of a decompressed chunk; _Damaged if they do not fit it."""
        messages: list[BagMessage] = []
        counts: dict[int, int] = {}
        keep = st.keep
        unpack_header = _HEADER.unpack_from
        unpack_message = _MESSAGE.unpack_from
        p, n = 0, len(data)
        while p < n:
            if p + 9 > n:
                raise _Damaged("record cut at the chunk's end")
            opcode, length = unpack_header(data, p)
            q = p + 9 + length
            if q > n:
                raise _Damaged("record runs past the chunk's end")
            if opcode == Opcode.MESSAGE:
                if length < 22:
                    raise _Damaged("message record too short")
                channel_id, _seq, log_time, _publish = unpack_message(data, p + 9)
                counts[channel_id] = counts.get(channel_id, 0) + 1
                kept = keep.get(channel_id)
                if kept is not None:
                    messages.append(BagMessage(kept[0], kept[1], log_time, data[p + 31:q]))
            elif opcode == Opcode.SCHEMA:
                self._add_schema(st, _parse(Schema, data[p + 9:q]))
            elif opcode == Opcode.CHANNEL:
                self._add_channel(st, _parse(Channel, data[p + 9:q]))
                keep = st.keep
            p = q
        return messages, counts

    # ------------------------------------------------------------------ no index
    def _scan(self, stream, st: _FileState) -> Iterator[tuple[int, list[BagMessage]]]:
        """Read the data section record by record; step over damage to the next record
        that checks whole (a chunk, a metadata record or the data end)."""
        p = 8
        counting: Damage | None = None    # a damaged chunk whose message indexes follow
        while p + 9 <= st.size:
            stream.seek(p)
            head = stream.read(9)
            opcode, length = _HEADER.unpack_from(head, 0)
            end = p + 9 + length
            if end > st.size or not (Opcode.HEADER <= opcode <= Opcode.DATA_END):
                p = self._step_over(stream, st, p, "damaged record")
                counting = st.open_gap
                continue
            if opcode in (Opcode.DATA_END, Opcode.FOOTER):
                break
            body = stream.read(length)
            if opcode == Opcode.MESSAGE_INDEX and counting is not None:
                if len(body) >= 6:
                    _channel, records = struct.unpack_from("<HI", body, 0)
                    if records == length - 6 and records % 16 == 0:
                        if not counting.exact:
                            counting.messages, counting.exact = 0, True
                        counting.messages += records // 16
                p = end
                continue
            counting = None
            try:
                if opcode == Opcode.CHUNK:
                    raw = memoryview(head + body)
                    messages = self._chunk(st, raw, length)
                    self._close_gap(st, raw, length)
                    if messages:
                        yield messages[0].log_time_ns, messages
                elif opcode == Opcode.SCHEMA:
                    self._add_schema(st, _parse(Schema, body))
                elif opcode == Opcode.CHANNEL:
                    self._add_channel(st, _parse(Channel, body))
                elif opcode == Opcode.METADATA:
                    record = _metadata_ok(body)
                    self.metadata.setdefault(record.name, dict(record.metadata))
                elif opcode == Opcode.MESSAGE:
                    yield from self._loose_message(st, body)
            except _Damaged as exc:
                if opcode == Opcode.CHUNK:
                    try:  # a chunk whose header holds: skip just it
                        start, stop, *_ = _chunk_fields(memoryview(head + body), length)
                    except (_Damaged, struct.error):
                        pass
                    else:
                        counting = Damage(st.name, p, 9 + length, start, stop,
                                          self._estimate(9 + length), False, str(exc))
                        self.damage.append(counting)
                        p = end
                        continue
                p = self._step_over(stream, st, p, str(exc))
                counting = st.open_gap
                continue
            p = end
        if st.no_summary:
            self._truncated(st, None)

    def _loose_message(self, st: _FileState, body: bytes) -> Iterator[tuple[int, list]]:
        """A message record outside any chunk (unchunked MCAP files)."""
        if len(body) < 22:
            raise _Damaged("message record too short")
        channel_id, _seq, log_time, _publish = _MESSAGE.unpack_from(body, 0)
        channel = st.channels.get(channel_id)
        if channel is None:
            st.unknown += 1
            return
        self.counts[channel.topic] = self.counts.get(channel.topic, 0) + 1
        if self.start_ns is None:
            self.start_ns = log_time
        self.end_ns = log_time if self.end_ns is None else max(self.end_ns, log_time)
        kept = st.keep.get(channel_id)
        if kept is not None:
            yield log_time, [BagMessage(kept[0], kept[1], log_time, body[22:])]

    def _step_over(self, stream, st: _FileState, p: int, reason: str) -> int:
        """From unreadable bytes at ``p``, the offset of the next record that checks whole;
        the bytes between are recorded as damage. None found: the file's end is torn."""
        q = self._next_whole_record(stream, st, p + 1)
        if q is None:
            self._truncated(st, p)
            st.no_summary = False
            return st.size
        stream.seek(p)
        opcode = stream.read(1)[0]
        held_messages = opcode == Opcode.CHUNK or not Opcode.HEADER <= opcode <= Opcode.DATA_END
        self.damage.append(Damage(
            st.name, p, q - p, self.end_ns if held_messages else None, None,
            self._estimate(q - p) if held_messages else 0, not held_messages, reason,
            "chunk" if held_messages else "record"))
        st.open_gap = self.damage[-1] if held_messages else None
        return q

    def _close_gap(self, st: _FileState, raw: memoryview, length: int) -> None:
        """The first whole chunk after skipped bytes ends the damage's time range."""
        if st.open_gap is not None:
            st.open_gap.end_ns = _chunk_fields(raw, length)[0]
            st.open_gap = None

    def _next_whole_record(self, stream, st: _FileState, q: int) -> int | None:
        block = 1 << 20
        wanted = tuple(bytes([op]) for op in (Opcode.CHUNK, Opcode.MESSAGE_INDEX,
                                              Opcode.METADATA, Opcode.DATA_END))
        while q < st.size:
            stream.seek(q)
            window = stream.read(block)
            i = 0
            while True:
                hits = [h for h in (window.find(w, i) for w in wanted) if h >= 0]
                if not hits:
                    break
                i = min(hits)
                if self._record_ok(stream, st, q + i):
                    return q + i
                i += 1
            q += block
        return None

    def _record_ok(self, stream, st: _FileState, at: int) -> bool:
        """A record at ``at`` that parses and checks (CRC for chunks)."""
        stream.seek(at)
        head = stream.read(9)
        if len(head) < 9:
            return False
        opcode, length = _HEADER.unpack_from(head, 0)
        if at + 9 + length > st.size:
            return False
        if opcode == Opcode.DATA_END:
            return length == 4
        if opcode == Opcode.MESSAGE_INDEX:  # channel, byte length of (time, offset) pairs
            body = stream.read(6)
            return (len(body) == 6 and length > 6
                    and struct.unpack_from("<I", body, 2)[0] == length - 6
                    and (length - 6) % 16 == 0)
        if opcode == Opcode.METADATA:
            if length > (1 << 24):
                return False
            try:
                _metadata_ok(stream.read(length))
            except _Damaged:
                return False
            return True
        if opcode != Opcode.CHUNK:
            return False
        try:
            _chunk_fields(head + stream.read(min(length, 64)), length)
        except (_Damaged, struct.error):
            return False
        stream.seek(at)
        raw = memoryview(stream.read(9 + length))
        try:
            _start, _end, size, crc, compression, data_at = _chunk_fields(raw, length)
            data = _decompress(compression, bytes(raw[data_at:]), size)
        except Exception:
            return False
        return not crc or zlib.crc32(data) == crc


@dataclass
class Bag:
    """What a bag folder holds, read whole into memory (small bags, tests, tools)."""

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
    damage: list[Damage] = field(default_factory=list)
    type_hashes: dict[str, str] = field(default_factory=dict)

    def parameters(self) -> dict[str, dict[str, Any]]:
        """Parameters in force at the start, per node (from the metadata records)."""
        return parameters_of(self.metadata)

    def of(self, topic: str) -> list[BagMessage]:
        return [m for m in self.messages if m.topic == topic]

    def decode(self, message: BagMessage):
        """The message as a rosbags dataclass."""
        return typestore().deserialize_cdr(message.data, message.msgtype)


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


def read_bag(path: str | Path, *, topics: Iterable[str] | None = None) -> Bag:
    """Read a bag folder (or one .mcap file) into memory; BagError says why it cannot be
    read. Every message is counted; only those of ``topics`` (all when None) are kept."""
    reader = BagReader(path, topics=topics)
    messages = list(reader.messages())
    return Bag(path=reader.path, files=reader.files, topics=reader.topics, qos=reader.qos,
               counts=reader.counts, metadata_counts=reader.metadata_counts,
               metadata=reader.metadata, messages=messages, truncated=reader.truncated,
               problems=reader.problems, damage=reader.damage,
               type_hashes=reader.type_hashes)


def iter_topic(bag: Bag, topic: str) -> Iterator[tuple[int, Any]]:
    """(log time in ns, decoded message) of one topic."""
    for message in bag.messages:
        if message.topic == topic:
            yield message.log_time_ns, bag.decode(message)


def repair(path: str | Path, *, output: str | Path | None = None,
           file_stem: str | None = None) -> tuple[Path, BagReader]:
    """Rewrite a (truncated or damaged) bag whole: every readable message once, every
    topic (also those without messages) with its QoS and type hash, the metadata records,
    a new ``metadata.yaml``. Returns the new folder and the reader (what was lost). A
    failed write removes the half-written folder and raises BagWriteError."""
    import shutil

    path = Path(path)
    reader = BagReader(path)
    target = Path(output) if output else path.with_name(path.name + "_repaired")
    messages = reader.messages()
    try:
        first = next(messages, None)   # reads summaries, channels and metadata of file 1
        writer = BagWriter(target, ros_distro=_distro(reader), file_stem=file_stem)
        try:
            for name, data in reader.metadata.items():
                if name != "rosbag2":
                    writer.add_metadata(name, data)
            declared = set()
            for message in ([first] if first is not None else []):
                _declare(writer, reader, declared)
                writer.write(message.topic, message.log_time_ns, message.data)
            for message in messages:
                if message.topic not in declared:
                    _declare(writer, reader, declared)
                writer.write(message.topic, message.log_time_ns, message.data)
            _declare(writer, reader, declared)
            for name, data in reader.metadata.items():  # records found after the first file
                if name != "rosbag2" and name not in writer.metadata:
                    writer.add_metadata(name, data)
        finally:
            writer.close()
        if writer.error is not None:
            raise writer.error
    except BagWriteError:
        shutil.rmtree(target, ignore_errors=True)
        raise
    except BaseException:
        if target.exists() and not (target / "metadata.yaml").exists():
            shutil.rmtree(target, ignore_errors=True)
        raise
    return target, reader


def _declare(writer: BagWriter, reader: BagReader, declared: set[str]) -> None:
    for topic, msgtype in reader.topics.items():
        if topic not in declared and msgtype:
            writer.add_topic(topic, msgtype, reader.qos.get(topic) or ())
            declared.add(topic)


def _distro(reader: BagReader) -> str | None:
    if reader.info and isinstance(reader.info.get("ros_distro"), str):
        return reader.info["ros_distro"] or None
    return None
