"""What a bag of a rig run misses at its start, in its middle and at its end, in the plant's
own sample counter (``seq``) and time (no ROS imports).

The plant numbers its states from seq 0 at plant time 0, one per control period, so the
states a bag holds say by themselves which are not there: those before its first seq (a
recorder started after the plant, a damaged first chunk), the gaps of seq, and those after
its last seq up to the end the bag's own records give (metadata.yaml's start and duration,
the files' summary statistics, or the plant's ``stop_time`` parameter when the recorder did
not close the bag). ``StateSeq`` reads seq and time from the state messages as they stream
past (one struct read per message); ``bag_edges`` compares them with those records.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from itertools import pairwise
from typing import Any

from clutch_bag.storage.metadata import parameters_of
from clutch_bag.storage.msgtypes import typestore
from clutch_bag.storage.reader import BagMessage, BagReader
from clutch_msgs_config import interface as itf
from clutch_msgs_config.serialized import multiarray_data_offset

RECORDER_METADATA = "clutch_rig/recorder"   # the recorder's own record (clutch_bag.recorder)
RECORDER_START_METADATA = "clutch_rig/recorder_start"   # its first state, written at once
MAX_SEQ = 2.0 ** 53        # the largest seq a double holds exactly


@dataclass
class Missing:
    """Samples of the run a bag does not hold at one of its edges (or in its middle)."""

    samples: int
    first_seq: int
    last_seq: int
    first_time: float        # plant time of the first missing sample, s
    last_time: float         # of the last, s
    gaps: int = 1
    why: str = ""

    def text(self, where: str) -> str:
        seqs = f"seq {self.first_seq}" + (f"-{self.last_seq}" if self.last_seq > self.first_seq
                                          else "")
        gaps = f" in {self.gaps:,} gaps" if self.gaps > 1 else ""
        return (f"missing {where}: {self.samples:,} state sample"
                f"{'s' if self.samples != 1 else ''}{gaps} ({seqs}, t = "
                f"{self.first_time:.3f}-{self.last_time:.3f} s)"
                + (f": {self.why}" if self.why else ""))


@dataclass
class BagEdges:
    """The run's states in a bag against the run: first and last seq and plant time, the
    control period, what is missing where, and whether the recorder closed the bag."""

    period: float                      # s, the plant's control period
    first_seq: int
    last_seq: int
    first_time: float                  # s, plant time of the first state in the bag
    last_time: float
    samples: int                       # states in the bag
    start: Missing | None = None
    middle: Missing | None = None
    end: Missing | None = None
    end_known: bool = True             # something in the bag says where the run ended
    closed: bool = True                # the recorder closed the bag (metadata.yaml, summary)
    notes: list[str] = field(default_factory=list)

    @property
    def origin(self) -> float:
        """Plant time of seq 0 (s): the run's start, also when the bag misses it."""
        return self.first_time - self.first_seq * self.period

    def lines(self) -> list[str]:
        """What the bag misses, one line each (empty when it holds the whole run)."""
        out = list(self.notes)
        for where, missing in (("at the start", self.start), ("in the middle", self.middle),
                               ("at the end", self.end)):
            if missing is not None:
                out.append(missing.text(where))
        if not self.end_known:
            out.append(f"the end of the run is unknown (nothing in the bag says where it "
                       f"ended): the last state is seq {self.last_seq} at t = "
                       f"{self.last_time:.3f} s")
        return out

    def as_dict(self) -> dict[str, Any]:
        return {**asdict(self), "origin": self.origin}


class StateSeq:
    """seq, plant time and log time of every state message shown to ``add`` (the plant's
    labelled Float64MultiArray; a message of another layout is decoded whole)."""

    def __init__(self) -> None:
        self.rows: list[tuple[float, float, int]] = []   # seq, time (s), log time (ns)
        self._fast: tuple[int, int, int] | None = None    # length, seq offset, time offset

    def add(self, message: BagMessage) -> None:
        if message.topic != itf.STATE_TOPIC:
            return
        raw = message.data
        fast = self._fast
        if fast is not None and fast[0] == len(raw):
            self.rows.append((struct.unpack_from("<d", raw, fast[1])[0],
                              struct.unpack_from("<d", raw, fast[2])[0], message.log_time_ns))
            return
        try:
            msg = typestore().deserialize_cdr(raw, message.msgtype)
            labels = itf.labels_of(msg.layout.dim[0].label) if msg.layout.dim else ()
            seq, time = labels.index("seq"), labels.index("time")
            row = (float(msg.data[seq]), float(msg.data[time]), message.log_time_ns)
        except Exception:  # not the plant's state: nothing to say of the run
            return
        at = multiarray_data_offset(raw)
        if at is not None and len(msg.data) == len(labels):
            self._fast = (len(raw), at + 8 * seq, at + 8 * time)
        self.rows.append(row)

    def sorted_unique(self) -> list[tuple[float, float, int]]:
        """The rows by seq, a repeated seq once (the first), impossible ones left out."""
        seen: dict[int, tuple[float, float, int]] = {}
        for seq, time, log in self.rows:
            if (math.isfinite(seq) and math.isfinite(time) and 0 <= seq <= MAX_SEQ
                    and seq == int(seq) and 0 <= time <= 1e9):
                seen.setdefault(int(seq), (seq, time, log))
        return [seen[k] for k in sorted(seen)]


def plant_values(reader: BagReader) -> dict[str, Any]:
    """The plant's parameters in force at the start (the recorder's records)."""
    params = parameters_of(reader.metadata)
    return next((v for k, v in params.items() if k.endswith(itf.PLANT_NODE)), {})


def _period(rows: list[tuple[float, float, int]], plant: Mapping[str, Any]) -> float:
    rate = plant.get("control_rate")
    if isinstance(rate, int | float) and rate > 0:
        return 1.0 / float(rate)
    steps = sorted((b[1] - a[1]) / (b[0] - a[0]) for a, b in pairwise(rows)
                   if b[0] > a[0])
    return steps[len(steps) // 2] if steps else 1e-3


def _span(first: int, last: int, origin: float, period: float, why: str,
          gaps: int = 1) -> Missing:
    return Missing(last - first + 1, first, last, origin + first * period,
                   origin + last * period, gaps, why)


def _start_reason(reader: BagReader, first_log: int) -> str:
    started = reader.metadata.get(RECORDER_START_METADATA, {})
    if started.get("missed_at_start", "0") not in ("", "0"):
        return (f"the recorder started after the plant (it says its first state was seq "
                f"{started.get('first_seq')})")
    if any(d.kind == "chunk" and (d.start_ns is None or d.start_ns <= first_log)
           for d in reader.damage):
        return "in a damaged part of the file"
    return "not recorded (the recorder started after the plant, or the start was cut off)"


def bag_edges(states: StateSeq, reader: BagReader) -> BagEdges | None:
    """The edges of the run in a bag that ``reader`` has read (``messages()`` exhausted)
    while ``states`` saw its state messages; None without any state."""
    return edges_of_rows(states.sorted_unique(), reader)


def edges_of_rows(rows: list[tuple[float, float, int]], reader: BagReader) -> BagEdges | None:
    """The edges of the run from its states' (seq, plant time s, log time ns), sorted by
    seq without repeats, and what ``reader`` (exhausted) found; None without any state."""
    if not rows:
        return None
    plant = plant_values(reader)
    period = _period(rows, plant)
    first, last = rows[0], rows[-1]
    edges = BagEdges(period, int(first[0]), int(last[0]), first[1], last[1], len(rows))
    origin = edges.origin
    if edges.first_seq > 0:
        edges.start = _span(0, edges.first_seq - 1, origin, period,
                            _start_reason(reader, first[2]))
    missing = gaps = 0
    span: tuple[int, int] | None = None
    for a, b in pairwise(rows):
        if b[0] - a[0] > 1:
            missing += int(b[0] - a[0]) - 1
            gaps += 1
            span = (int(a[0]) + 1 if span is None else span[0], int(b[0]) - 1)
    if span is not None:
        edges.middle = _span(*span, origin, period, "gaps of seq (lost in transit, or in a "
                             "damaged part of the file)", gaps)
        edges.middle.samples = missing
    edges.closed = not reader.unfinished_files
    _end(edges, reader, plant)
    return edges


def _end(edges: BagEdges, reader: BagReader, plant: Mapping[str, Any]) -> None:
    """The end of the run: the states metadata.yaml or the files' summary statistics count
    beyond those the files hold (less those missing in the middle of a damaged file), at
    most up to the plant's stop_time; without either record, up to the stop_time."""
    held = reader.counts.get(itf.STATE_TOPIC, 0)
    counted = []
    if reader.metadata_counts and itf.STATE_TOPIC in reader.metadata_counts:
        counted.append((reader.metadata_counts[itf.STATE_TOPIC], "metadata.yaml"))
    if itf.STATE_TOPIC in reader.record_counts:
        counted.append((reader.record_counts[itf.STATE_TOPIC], "the file's summary"))
    stop = plant.get("stop_time")
    stop_seq = round(float(stop) / edges.period) if isinstance(stop, int | float) and \
        stop > 0 else None
    after = 0
    why = ""
    if counted:
        expected, source = max(counted)
        in_middle = edges.middle.samples if edges.middle is not None and reader.damage else 0
        after = max(0, expected - held - in_middle)
        why = (f"{source} counts {expected:,} states, the files hold {held:,} (the file "
               "was cut or its end is damaged)")
        if stop_seq is not None:   # the plant makes no state after its stop time
            after = min(after, max(0, stop_seq - edges.last_seq))
    elif stop_seq is not None:
        after = max(0, stop_seq - edges.last_seq)
        why = (f"up to the plant's stop_time {float(stop):g} s (the bag has no record of "
               "its own end)")
    else:
        edges.end_known = False
    info = reader.info
    total = sum(reader.counts.values())
    if info is not None and info.message_count and info.message_count != total:
        span = ((reader.end_ns or 0) - (reader.start_ns or 0)) * 1e-9
        edges.notes.append(f"metadata.yaml says {info.message_count:,} messages over "
                           f"{info.duration_ns * 1e-9:.3f} s; the files hold {total:,} "
                           f"over {span:.3f} s")
    if not edges.closed and reader.metadata_yaml == "read":
        edges.notes.append(
            f"{', '.join(reader.unfinished_files)} ends without its summary although the "
            "recorder closed the bag (metadata.yaml is written last): the file was cut or "
            f"damaged afterwards; the last state in it is seq {edges.last_seq} at t = "
            f"{edges.last_time:.3f} s")
    elif not edges.closed:
        how = ("no metadata.yaml" if reader.metadata_yaml == "not found" else
               "metadata.yaml unreadable") + f", {', '.join(reader.unfinished_files)} " \
            "without its summary"
        edges.notes.append(
            f"the recorder did not close the bag ({how}): it was killed or crashed; the last "
            f"state in the bag is seq {edges.last_seq} at t = {edges.last_time:.3f} s")
    if after > 0:
        edges.end = _span(edges.last_seq + 1, edges.last_seq + after, edges.origin,
                          edges.period, why)
