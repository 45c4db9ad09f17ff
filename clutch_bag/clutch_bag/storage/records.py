"""MCAP records one at a time: their byte layouts, and parsing and checking single records
read from a file that may be damaged (no ROS imports)."""

from __future__ import annotations

import io
import struct
import zlib
from dataclasses import dataclass
from typing import BinaryIO, TypeVar

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import (
    Channel,
    ChunkIndex,
    McapRecord,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
)

MAGIC = b"\x89MCAP0\r\n"
MAX_CHUNK_BYTES = 1 << 30       # an uncompressed size beyond this is a damaged header
HEADER = struct.Struct("<BQ")            # opcode, record length
MESSAGE_RECORD = struct.Struct("<BQHIQQ")   # opcode, length, channel, seq, log, publish
INDEX_HEAD = struct.Struct("<BQHI")      # opcode, length, channel, byte length of entries
MESSAGE = struct.Struct("<HIQQ")         # channel id, sequence, log time, publish time
CHUNK_HEAD = struct.Struct("<QQQII")     # start, end, uncompressed size, crc, len(compression)
SCAN_BLOCK = 1 << 20            # bytes searched at a time for the next whole record

Record = TypeVar("Record", bound=McapRecord)


class DamagedRecord(Exception):
    """A record that does not parse or check."""


def looks_like_magic(head: bytes) -> bool:
    """The MCAP magic, or one with a byte or two damaged."""
    return len(head) == 8 and sum(a != b for a, b in zip(head, MAGIC, strict=True)) <= 2


def decompress(compression: str, data: bytes, size: int) -> bytes:
    """A chunk's records from its compressed ``data`` of ``size`` bytes uncompressed."""
    if size > MAX_CHUNK_BYTES:
        raise DamagedRecord(f"implausible chunk size {size}")
    if compression == "zstd":
        import zstandard

        if zstandard.frame_content_size(data) not in (size, -1):
            raise DamagedRecord("chunk size disagrees with its zstd frame")
        out = zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
    elif compression == "lz4":
        import lz4.frame

        out = lz4.frame.decompress(data)
    elif compression == "":
        out = data
    else:
        raise DamagedRecord(f"unknown compression {compression!r}")
    if len(out) != size:
        raise DamagedRecord("chunk decompresses to the wrong size")
    return out


def chunk_fields(raw: memoryview | bytes, length: int) -> tuple[int, int, int, int, str, int]:
    """start, end, uncompressed size, crc, compression, offset of the data (in ``raw``,
    which starts at the record's opcode); DamagedRecord when the fields do not agree."""
    if length < 40 or len(raw) < 9 + 40:
        raise DamagedRecord("chunk record too short")
    start, end, size, crc, n = CHUNK_HEAD.unpack_from(raw, 9)
    if n > 16 or len(raw) < 49 + n:
        raise DamagedRecord("damaged chunk header")
    try:
        compression = bytes(raw[41:41 + n]).decode()
    except UnicodeDecodeError:
        raise DamagedRecord("damaged chunk header") from None
    (data_length,) = struct.unpack_from("<Q", raw, 41 + n)
    if 40 + n + data_length != length or compression not in ("", "zstd", "lz4"):
        raise DamagedRecord("damaged chunk header")
    return start, end, size, crc, compression, 49 + n


def parse_record(cls: type[Record], payload: bytes | memoryview) -> Record:
    """A record of class ``cls`` from its payload (after opcode and length)."""
    stream = ReadDataStream(io.BytesIO(bytes(payload)))
    try:
        record = cls.read(stream)
    except Exception as exc:
        raise DamagedRecord(f"damaged {cls.__name__.lower()} record "
                            f"({type(exc).__name__})") from None
    if stream.count > len(payload):
        raise DamagedRecord(f"damaged {cls.__name__.lower()} record")
    return record


def parse_metadata(payload: bytes | memoryview) -> Metadata:
    """A Metadata record whose fields fill its length exactly (used to resynchronise)."""
    record = parse_record(Metadata, payload)
    size = 4 + len(record.name.encode()) + 4 + sum(
        8 + len(k.encode()) + len(v.encode()) for k, v in record.metadata.items())
    if size != len(payload):
        raise DamagedRecord("damaged metadata record")
    return record


@dataclass
class Summary:
    """The records of a file's summary section."""

    schemas: dict[int, Schema]
    channels: dict[int, Channel]
    statistics: Statistics | None
    chunks: list[ChunkIndex]
    metadata: list[MetadataIndex]


def parse_summary(data: bytes) -> Summary:
    """The summary section ``data`` (from its first record to the footer) parsed; the
    records it does not use (summary offsets) are skipped. DamagedRecord or struct.error
    when a record does not read."""
    out = Summary({}, {}, None, [], [])
    p = 0
    while p < len(data):
        opcode, length = HEADER.unpack_from(data, p)
        payload = data[p + 9:p + 9 + length]
        if len(payload) != length:
            raise DamagedRecord("summary record cut short")
        if opcode == Opcode.SCHEMA:
            record = parse_record(Schema, payload)
            out.schemas[record.id] = record
        elif opcode == Opcode.CHANNEL:
            record = parse_record(Channel, payload)
            out.channels[record.id] = record
        elif opcode == Opcode.STATISTICS:
            out.statistics = parse_record(Statistics, payload)
        elif opcode == Opcode.CHUNK_INDEX:
            out.chunks.append(parse_record(ChunkIndex, payload))
        elif opcode == Opcode.METADATA_INDEX:
            out.metadata.append(parse_record(MetadataIndex, payload))
        p += 9 + length
    return out


def record_ok(stream: BinaryIO, size: int, at: int) -> bool:
    """Whether a record at byte ``at`` of a file of ``size`` bytes parses and checks (the
    CRC for chunks)."""
    stream.seek(at)
    head = stream.read(9)
    if len(head) < 9:
        return False
    opcode, length = HEADER.unpack_from(head, 0)
    if at + 9 + length > size:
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
            parse_metadata(stream.read(length))
        except DamagedRecord:
            return False
        return True
    if opcode != Opcode.CHUNK:
        return False
    try:
        chunk_fields(head + stream.read(min(length, 64)), length)
    except (DamagedRecord, struct.error):
        return False
    stream.seek(at)
    raw = memoryview(stream.read(9 + length))
    try:
        _start, _end, uncompressed, crc, compression, data_at = chunk_fields(raw, length)
        data = decompress(compression, bytes(raw[data_at:]), uncompressed)
    except Exception:
        return False
    return not crc or zlib.crc32(data) == crc


def next_whole_record(stream: BinaryIO, size: int, start: int) -> int | None:
    """The offset of the first record at or after ``start`` that checks whole (a chunk, a
    message index, a metadata record or the data end); None when there is none."""
    wanted = tuple(bytes([op]) for op in (Opcode.CHUNK, Opcode.MESSAGE_INDEX,
                                          Opcode.METADATA, Opcode.DATA_END))
    q = start
    while q < size:
        stream.seek(q)
        window = stream.read(SCAN_BLOCK)
        i = 0
        while True:
            hits = [h for h in (window.find(w, i) for w in wanted) if h >= 0]
            if not hits:
                break
            i = min(hits)
            if record_ok(stream, size, q + i):
                return q + i
            i += 1
        q += SCAN_BLOCK
    return None
