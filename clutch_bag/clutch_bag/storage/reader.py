"""Stream a bag folder (or one .mcap file), also a damaged or truncated one (no ROS imports).

``BagReader`` holds one chunk in memory at a time and yields messages in log-time order,
each exactly once. Every chunk's CRC is checked; a damaged chunk is skipped and reported
(``Damage``: file, time range, messages lost), the chunks after it are still read: through
the summary's chunk index when the summary is whole (its CRC checks), record by record
otherwise (a damaged record is stepped over by finding the next whole chunk).
"""

from __future__ import annotations

import contextlib
import os
import struct
import zlib
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO

from mcap.opcode import Opcode
from mcap.records import Channel, ChunkIndex, Schema

from clutch_bag.storage.errors import BagError
from clutch_bag.storage.metadata import BagInfo, MetadataError, parse_qos, read_metadata_text
from clutch_bag.storage.records import (
    HEADER,
    MAGIC,
    MESSAGE,
    DamagedRecord,
    Summary,
    chunk_fields,
    decompress,
    looks_like_magic,
    next_whole_record,
    parse_metadata,
    parse_record,
    parse_summary,
)
from clutch_bag.storage.reserve import RESERVE_FILE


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
    data_start: int = 8          # where the records begin (after a damaged start: later)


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


def bag_files(path: Path) -> tuple[list[Path], BagInfo | None, list[str], str]:
    """The .mcap files of a bag folder (or the one file), its metadata.yaml (None when
    missing or unreadable), problems found on the way and the state of metadata.yaml:
    'read', 'not found', 'unreadable' (not text, not YAML, not rosbag2's) or '' (a file)."""
    if not path.exists():
        raise BagError(f"{path}: no such bag folder")
    if path.is_file():
        if path.suffix != ".mcap":
            raise BagError(f"{path}: not a bag (expected a folder with metadata.yaml and "
                           ".mcap files, or an .mcap file)")
        return [path], None, [], ""
    meta = path / "metadata.yaml"
    info = None
    problems: list[str] = []
    files: list[Path] = []
    state = "not found"
    if meta.is_file():
        state = "unreadable"
        try:
            info = BagInfo.parse(read_metadata_text(meta))
        except OSError as exc:
            raise BagError(f"{meta}: cannot read it ({exc.strerror})") from None
        except UnicodeDecodeError as exc:
            problems.append(f"metadata.yaml is not a rosbag2 metadata file: not UTF-8 text "
                            f"(byte {exc.start:,}): the .mcap files in the folder were read "
                            "without it")
        except MetadataError as exc:
            problems.append(f"metadata.yaml is not a rosbag2 metadata file: {exc}: the "
                            ".mcap files in the folder were read without it")
        else:
            state = "read"
            problems += [f"metadata.yaml: {d}: not used" for d in info.defects]
            listed = [path / p for p in info.relative_file_paths]
            files = list(dict.fromkeys(listed))  # a file listed twice is read once
            if len(files) < len(listed):
                problems.append("metadata.yaml lists a file more than once: read once")
    if not files:
        files = sorted(path.glob("*.mcap"), key=_file_number)
    if not files:
        raise BagError(f"{path}: not a bag (no metadata.yaml and no .mcap file)")
    missing = [f for f in files if not f.is_file()]
    if missing:
        raise BagError(f"{missing[0]}: listed in metadata.yaml but missing")
    return files, info, problems, state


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
        self.files, self.info, self.problems, self.metadata_yaml = bag_files(self.path)
        self.keep = frozenset(topics) if topics is not None else None
        self.topics: dict[str, str] = {}                       # name -> type
        self.qos: dict[str, list[dict[str, Any]]] = {}
        self.counts: dict[str, int] = {}                       # read from the files
        self.metadata_counts: dict[str, int] | None = None     # as metadata.yaml says
        self.metadata: dict[str, dict[str, str]] = {}
        self.damage: list[Damage] = []
        self.truncated = False
        self.start_ns: int | None = None                       # first log time of the bag
        self.end_ns: int | None = None
        self._density: list[int] = [0, 0]                      # messages, compressed bytes
        # what the files' own summaries (statistics) say they hold, where they are whole
        self.record_counts: dict[str, int] = {}
        self.record_end_ns: int | None = None
        self.unfinished_files: list[str] = []    # files without their summary
        self.skipped_head: list[str] = []        # files whose start (magic) was damaged
        reserve = self.path / RESERVE_FILE
        self.reserve_bytes = reserve.stat().st_size if reserve.is_file() else 0
        if self.info is not None:
            if self.info.topics is None:
                self.problems.append("metadata.yaml lists its topics wrongly: ignored")
            else:
                self.metadata_counts = {t.name: t.message_count for t in self.info.topics}
                for t in self.info.topics:
                    self._topic(t.name, t.msgtype, t.qos)
                if self.info.message_count:
                    self.start_ns = self.info.starting_time_ns
        if self.reserve_bytes:
            self.problems.append(
                f"{RESERVE_FILE} ({self.reserve_bytes / 1024:,.0f} KiB) is left in the folder: "
                "disk space the recorder held back for the bag's end, so the recorder did "
                "not close the bag; it holds no bag data (clutch-bag-reindex removes it)")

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
        more than the files' bytes (metadata.yaml may claim any count)."""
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
            with contextlib.suppress(OSError, DamagedRecord, struct.error), \
                    open(file, "rb") as f:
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
        if self.metadata_yaml == "not found":
            self.problems.append(
                "metadata.yaml not found and " + ", ".join(self.unfinished_files)
                + " without its summary: the recorder did not close the bag (killed or "
                "crashed)" if self.unfinished_files else
                "metadata.yaml not found, but the .mcap files are whole (their summaries "
                "check): it was removed, or the recorder stopped right before writing it")
        summary = self.damage_summary()
        if summary:
            self.problems.append(summary + " (chunks before and after were read)")
        if self.metadata_counts is not None:
            where = (" (the rest was in the damaged or cut part of the files)"
                     if self.damage or self.truncated else "")
            differ = sorted(((topic, n) for topic, n in self.metadata_counts.items()
                             if self.counts.get(topic, 0) != n), key=lambda item: -item[1])
            if differ:
                topic, n = differ[0]
                others = ", ".join(f"{t} {m:,} vs {self.counts.get(t, 0):,}"
                                   for t, m in differ[1:4])
                more = (f"; so on {len(differ) - 1} more topic{'s' if len(differ) > 2 else ''}"
                        f" ({others}{', ...' if len(differ) > 4 else ''})"
                        if len(differ) > 1 else "")
                held = self.counts.get(topic, 0)
                agree = (f" (the file's own summary counts {held} too: metadata.yaml is "
                         "wrong)" if self.record_counts.get(topic) == held and not where
                         else "")
                self.problems.append(f"metadata.yaml says {n} messages on {topic}, the "
                                     f"files hold {held}{more}{where}{agree}")
        if not self.counts and (self.truncated or self.damage):
            raise BagError(f"{self.path}: no whole message could be read (corrupt or "
                           "truncated)")

    def _topic(self, name: str, msgtype: str, qos: Any) -> None:
        if name in self.topics:
            return
        self.topics[name] = msgtype
        self.qos[name] = parse_qos(qos)

    def _add_schema(self, st: _FileState, schema: Schema) -> None:
        st.schemas[schema.id] = schema
        for channel in st.channels.values():
            if channel.schema_id == schema.id:
                self._add_channel(st, channel)

    def _add_channel(self, st: _FileState, channel: Channel) -> None:
        st.channels[channel.id] = channel
        schema = st.schemas.get(channel.schema_id)
        msgtype = schema.name if schema is not None else self.topics.get(channel.topic, "")
        self._topic(channel.topic, msgtype, channel.metadata.get("offered_qos_profiles"))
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
            st = _FileState(file.name, size)
            if not looks_like_magic(stream.read(8)):
                self._damaged_head(stream, st, file)
            summary = self._summary(stream, st)
            # the index when it covers the messages: chunk indexes, or statistics of none
            # (an unchunked file without statistics has messages no index lists)
            if summary is None:
                self.unfinished_files.append(st.name)
            else:
                self._note_statistics(summary)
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

    def _damaged_head(self, stream: BinaryIO, st: _FileState, file: Path) -> None:
        """A file whose magic is damaged: an MCAP file still when its header record follows
        at byte 8 or a whole chunk follows anywhere (the bytes before are counted as
        damage); BagError otherwise."""
        stream.seek(8)
        head = stream.read(9)
        header_ok = (len(head) == 9 and head[0] == Opcode.HEADER
                     and HEADER.unpack_from(head, 0)[1] < 4096)
        at = 8 if header_ok else next_whole_record(stream, st.size, 0)
        if at is None:
            raise BagError(f"{file}: not an MCAP file (no magic, and no whole record in it)")
        self.damage.append(Damage(st.name, 0, at, None, None, 0, True,
                                  "damaged magic (file start)", "record"))
        self.skipped_head.append(st.name)
        st.data_start = at
        self.problems.append(f"{st.name}: its first {at:,} bytes are damaged (no MCAP magic): "
                             "read from the first whole record after them")

    def _summary(self, stream: BinaryIO, st: _FileState) -> Summary | None:
        """The file's summary section when whole (footer, magic and CRC check)."""
        if st.size < 8 + 9 + 20 + 8:
            st.no_summary = True
            return None
        stream.seek(st.size - 37)
        tail = stream.read(37)
        opcode, length = HEADER.unpack_from(tail, 0)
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
        try:
            return parse_summary(data)
        except (DamagedRecord, struct.error) as exc:
            self.problems.append(f"{st.name}: summary unreadable ({exc}): read record by "
                                 "record")
            return None

    def _note_statistics(self, summary: Summary) -> None:
        """What a whole summary's statistics say the file holds (``record_counts``)."""
        stats = summary.statistics
        if stats is None:
            return
        for channel_id, n in stats.channel_message_counts.items():
            channel = summary.channels.get(channel_id)
            if channel is not None:
                self.record_counts[channel.topic] = self.record_counts.get(channel.topic, 0) + n
        if stats.message_count:
            end = stats.message_end_time
            self.record_end_ns = end if self.record_end_ns is None else max(
                self.record_end_ns, end)

    def _truncated(self, st: _FileState, where: int | None) -> None:
        self.truncated = True
        what = "ends without its summary" if where is None else \
            f"ends inside a record at byte {where:,} (no summary)"
        self.problems.append(f"{st.name}: {what}: the writer did not finish; read up to its "
                             "last whole chunk")

    def _indexed(self, stream: BinaryIO, st: _FileState, summary: Summary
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
                    raise DamagedRecord("not a metadata record")
                record = parse_metadata(memoryview(raw)[9:])
                self.metadata.setdefault(record.name, dict(record.metadata))
            except DamagedRecord:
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
                    raise DamagedRecord("not a chunk record")
                messages = self._chunk(st, memoryview(raw), index.chunk_length - 9)
            except DamagedRecord as exc:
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

    def _indexed_count(self, stream: BinaryIO, index: ChunkIndex) -> tuple[int, bool]:
        """Messages a damaged chunk held, from its message index records when they read."""
        total = 0
        try:
            for offset in index.message_index_offsets.values():
                stream.seek(offset)
                head = stream.read(15)
                opcode, length, _channel, records = struct.unpack("<BQHI", head)
                if opcode != Opcode.MESSAGE_INDEX or records != length - 6 or records % 16:
                    raise DamagedRecord("message index")
                total += records // 16
        except (struct.error, DamagedRecord):
            return self._estimate(index.compressed_size), False
        if not index.message_index_offsets:
            return self._estimate(index.compressed_size), False
        return total, True

    def _estimate(self, compressed_bytes: int) -> int:
        messages, size = self._density
        return int(round(compressed_bytes * messages / size)) if size else 0

    def _chunk(self, st: _FileState, raw: memoryview, length: int) -> list[BagMessage]:
        """The messages of one chunk record (``raw`` from its opcode), checked whole."""
        start, end, size, crc, compression, data_at = chunk_fields(raw, length)
        try:
            data = decompress(compression, bytes(raw[data_at:9 + length]), size)
        except DamagedRecord:
            raise
        except Exception as exc:
            raise DamagedRecord(f"chunk does not decompress ({type(exc).__name__})") from None
        if crc and zlib.crc32(data) != crc:
            raise DamagedRecord("chunk CRC mismatch")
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
        """Walk the records of a decompressed chunk; DamagedRecord if they do not fit it."""
        messages: list[BagMessage] = []
        counts: dict[int, int] = {}
        keep = st.keep
        unpack_header = HEADER.unpack_from
        unpack_message = MESSAGE.unpack_from
        p, n = 0, len(data)
        while p < n:
            if p + 9 > n:
                raise DamagedRecord("record cut at the chunk's end")
            opcode, length = unpack_header(data, p)
            q = p + 9 + length
            if q > n:
                raise DamagedRecord("record runs past the chunk's end")
            if opcode == Opcode.MESSAGE:
                if length < 22:
                    raise DamagedRecord("message record too short")
                channel_id, _seq, log_time, _publish = unpack_message(data, p + 9)
                counts[channel_id] = counts.get(channel_id, 0) + 1
                kept = keep.get(channel_id)
                if kept is not None:
                    messages.append(BagMessage(kept[0], kept[1], log_time, data[p + 31:q]))
            elif opcode == Opcode.SCHEMA:
                self._add_schema(st, parse_record(Schema, data[p + 9:q]))
            elif opcode == Opcode.CHANNEL:
                self._add_channel(st, parse_record(Channel, data[p + 9:q]))
                keep = st.keep
            p = q
        return messages, counts

    # ------------------------------------------------------------------ no index
    def _scan(self, stream: BinaryIO, st: _FileState
              ) -> Iterator[tuple[int, list[BagMessage]]]:
        """Read the data section record by record; step over damage to the next record
        that checks whole (a chunk, a metadata record or the data end)."""
        p = st.data_start
        counting: Damage | None = None    # a damaged chunk whose message indexes follow
        while p + 9 <= st.size:
            stream.seek(p)
            head = stream.read(9)
            opcode, length = HEADER.unpack_from(head, 0)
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
                    self._add_schema(st, parse_record(Schema, body))
                elif opcode == Opcode.CHANNEL:
                    self._add_channel(st, parse_record(Channel, body))
                elif opcode == Opcode.METADATA:
                    record = parse_metadata(body)
                    self.metadata.setdefault(record.name, dict(record.metadata))
                elif opcode == Opcode.MESSAGE:
                    yield from self._loose_message(st, body)
            except DamagedRecord as exc:
                if opcode == Opcode.CHUNK:
                    try:  # a chunk whose header holds: skip just it
                        start, stop, *_ = chunk_fields(memoryview(head + body), length)
                    except (DamagedRecord, struct.error):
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

    def _loose_message(self, st: _FileState, body: bytes
                       ) -> Iterator[tuple[int, list[BagMessage]]]:
        """A message record outside any chunk (unchunked MCAP files)."""
        if len(body) < 22:
            raise DamagedRecord("message record too short")
        channel_id, _seq, log_time, _publish = MESSAGE.unpack_from(body, 0)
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

    def _step_over(self, stream: BinaryIO, st: _FileState, p: int, reason: str) -> int:
        """From unreadable bytes at ``p``, the offset of the next record that checks whole;
        the bytes between are recorded as damage. None found: the file's end is torn."""
        q = next_whole_record(stream, st.size, p + 1)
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
            st.open_gap.end_ns = chunk_fields(raw, length)[0]
            st.open_gap = None
