"""One .mcap file being written: whole records on disk at once, and its data section.

``McapFile`` owns the file and the index of the whole records in it; every write goes to
the file at once (a finished chunk survives SIGKILL) as whole records, and a failed write
cuts the file back to its last whole record. ``DataSection`` lays out the data section as
the ``mcap`` library's writer does (the chunks, message indexes, schema, channel and
metadata records; tests/test_bag_golden.py and test_bag_faults.py hold it to those bytes),
packing the two hot records itself. No ROS imports.
"""

from __future__ import annotations

import contextlib
import os
import struct
import sys
import zlib
from array import array
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from mcap.data_stream import RecordBuilder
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

from clutch_bag.storage.errors import BagWriteError
from clutch_bag.storage.records import INDEX_HEAD, MAGIC, MESSAGE_RECORD

LIBRARY = "clutch_bag (mcap records)"   # the header's library field


class McapFile:
    """One .mcap file on disk and the index of the whole records in it: a chunk together
    with its message indexes, a metadata record, the tail (data end, summary, footer). The
    file never holds a record (or a chunk without its indexes) that the index does not
    list."""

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

    def _failed(self, exc: OSError) -> BagWriteError:
        error = BagWriteError(self.path, exc)
        self.error = self.error or error
        return error

    def write(self, data: bytes | bytearray | memoryview) -> None:
        """Append ``data`` (whole records); on an error the file is cut back to before it."""
        view = memoryview(data)
        done = 0
        try:
            while done < len(view):
                done += os.write(self.fd, view[done:])
        except OSError as exc:
            with contextlib.suppress(OSError):  # back to the last whole record
                os.ftruncate(self.fd, self.offset)
                os.lseek(self.fd, self.offset, os.SEEK_SET)
            raise self._failed(exc) from None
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
            raise self._failed(exc) from None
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


class DataSection:
    """The data section of one MCAP file, laid out as the ``mcap`` library writes it:
    header; schema and channel records inside the chunk where they are first needed;
    zstd/lz4 chunks with the CRC of their records, each followed by its message indexes;
    metadata records between chunks. Every record is serialized by the library's record
    classes except the two hot ones: the message record (one struct.pack per message) and
    the message index (one array per channel and chunk)."""

    def __init__(self, file: McapFile, *, chunk_size: int, compression: str) -> None:
        self.file = file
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
        Header(profile="ros2", library=LIBRARY).write(out)
        file.write(MAGIC + out.end())

    def add(self, record: Schema | Channel) -> None:
        """A schema or channel record, into the open chunk."""
        out = RecordBuilder()
        record.write(out)
        self._records += out.end()

    def add_message(self, channel_id: int, sequence: int, log_time: int,
                    publish_time: int, data: bytes) -> None:
        """One message (times in ns), into the open chunk; a full chunk goes to the file."""
        records = self._records
        entries = self._index.get(channel_id)
        if entries is None:
            entries = self._index[channel_id] = array("Q")
        entries.append(log_time)
        entries.append(len(records))
        records += MESSAGE_RECORD.pack(Opcode.MESSAGE, 22 + len(data), channel_id,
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
            indexes.append((channel_id, INDEX_HEAD.pack(Opcode.MESSAGE_INDEX, 6 + size,
                                                        channel_id, size) + entries.tobytes()))
            counts[channel_id] = len(entries) // 2
        self.file.add_chunk(out.end(), indexes, ChunkIndex(
            message_start_time=start, message_end_time=end, chunk_start_offset=0,
            chunk_length=0, message_index_offsets={}, message_index_length=0,
            compression=self.compression, compressed_size=len(compressed),
            uncompressed_size=len(data)), counts)

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        """A metadata record, between chunks."""
        out = RecordBuilder()
        Metadata(name=name, metadata=dict(data)).write(out)
        self.file.add_metadata(out.end(), name)
