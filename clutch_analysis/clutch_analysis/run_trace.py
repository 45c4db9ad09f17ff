"""A run's trace from the labelled topics of its bag: columns, joined by ``seq``, and the
samples lost in transit.

Labelled Float64MultiArray messages are decoded in batches straight from their CDR bytes into
column arrays (``LabelledTable``): the layout most messages of the first batch share (their
bytes before the doubles) is decoded once by rosbags, which gives the labels; every message
with those bytes is read as doubles in place, any other goes through rosbags. The run is never
held as messages. ``trace_from_tables`` joins the controller's answers to the plant's states
by ``seq`` and counts the gaps of ``seq`` (``SampleGaps``).

Every topic of the rig may have other publishers (the recorder records them all), so a table
leaves out, and counts by reason (``LabelledTable.left_out``), the messages no rig node
publishes: another layout than the run's, bytes that do not decode, a ``seq`` that is no whole
number from its first value (0 for states, -1 for answers: a safe command) to 2^53 or more
periods than the plant's time holds at its highest rate, a ``time`` that is not finite or
outside 0..1e9 s. What they would say of the run is not believed.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from clutch_bag.bag import BagMessage, typestore
from clutch_msgs_config import interface as itf
from clutch_msgs_config.params import PLANT, specs_by_name
from clutch_msgs_config.serialized import MultiArrayCodec, multiarray_data_offset

MAX_TIME = 1e9             # s: a plant time beyond is no run's (the controller refuses it too)
MAX_SEQ = 2.0 ** 53        # the largest seq a double holds exactly
# a plant publishes one state per period: its seq cannot exceed its time over the shortest
# period the contract allows (its highest control_rate), plus the first sample
MAX_RATE = float(specs_by_name(PLANT)["control_rate"].max)   # Hz
UNDECODABLE = f"does not decode as {itf.FLOAT64_MULTI_ARRAY}"
OTHER_LAYOUT = "another layout (labels, length) than the run's"


class ReportError(Exception):
    """A bag that holds no run of the rig."""


def impossible_rows(rows: np.ndarray, labels: tuple[str, ...], seq_min: float
                    ) -> list[tuple[str, np.ndarray]]:
    """(reason, which rows) for the rows of a labelled table (columns in ``labels`` order)
    whose ``seq`` or ``time`` no rig node publishes; each row counts under its first reason.
    ``seq_min`` is the lowest seq the topic's publisher sends."""
    out = []
    bad = np.zeros(len(rows), bool)
    with np.errstate(invalid="ignore", over="ignore"):
        if "seq" in labels:
            seq = rows[:, labels.index("seq")]
            wrong = ~((seq >= seq_min) & (seq <= MAX_SEQ) & (seq == np.floor(seq)))
            out.append((f"impossible seq (not a whole number from {seq_min:g} to 2^53)", wrong))
            bad |= wrong
        if "time" in labels:
            sample_time = rows[:, labels.index("time")]
            wrong = ~((sample_time >= 0.0) & (sample_time <= MAX_TIME)) & ~bad
            out.append((f"impossible time (not finite, or outside 0..{MAX_TIME:g} s)", wrong))
            bad |= wrong
            if "seq" in labels:
                wrong = (rows[:, labels.index("seq")] > 1.0 + sample_time * MAX_RATE) & ~bad
                out.append((f"impossible seq (more periods than its time holds at "
                            f"{MAX_RATE:g} Hz)", wrong))
    return [(reason, wrong) for reason, wrong in out if wrong.any()]


class LabelledTable:
    """Rows of one labelled Float64MultiArray topic, decoded in batches into columns.

    ``keep`` limits the labels stored (all by default); ``capacity`` (rows, e.g. the bag's
    message count for the topic) sizes the column store once, so a long run is held once,
    in whole-run arrays, never in pieces that would have to be joined. ``seq_min`` is the
    lowest seq the topic's own publisher sends (rows below are left out)."""

    BATCH = 8192

    def __init__(self, topic: str, *, keep: Iterable[str] | None = None,
                 capacity: int = 0, seq_min: float = -1.0) -> None:
        self.topic = topic
        self.keep = tuple(keep) if keep is not None else None
        self.seq_min = seq_min
        self.labels: tuple[str, ...] = ()       # every label of the messages
        self.stored: tuple[str, ...] = ()       # the labels kept, in column order
        self.pending: list[BagMessage] = []
        self.left_out: Counter[str] = Counter()  # messages left out, by reason
        self.decoded = 0                        # messages that decoded (kept or not)
        self.decode_error = ""                  # the first decoding error's text
        self.size = 0
        self._capacity = capacity
        self._columns = np.zeros((0, 0), order="F")
        self._times = np.zeros(0, np.int64)
        self._pick: list[int] = []
        self._codec: MultiArrayCodec | None = None   # reads the messages in place

    @property
    def skipped(self) -> int:
        """Messages left out (any reason)."""
        return sum(self.left_out.values())

    def add(self, message: BagMessage) -> None:
        self.pending.append(message)
        if len(self.pending) >= self.BATCH:
            self.flush()

    def _decode(self, message: BagMessage) -> tuple[Any, tuple[str, ...]] | None:
        """(the message decoded by rosbags, its labels); None (counted) when its bytes do not
        decode."""
        try:
            msg = typestore().deserialize_cdr(message.data, message.msgtype)
            labels = itf.labels_of(msg.layout.dim[0].label) if msg.layout.dim else ()
        except Exception as exc:  # any decoder failure: bytes of no message
            self.left_out[UNDECODABLE] += 1
            self.decode_error = self.decode_error or f"{type(exc).__name__}: {exc}"
            return None
        self.decoded += 1
        return msg, labels

    def _learn(self, message: BagMessage) -> bool:
        """Labels and the CDR layout (bytes before the doubles) from one rosbags decode."""
        try:
            msg = typestore().deserialize_cdr(message.data, message.msgtype)
            labels = itf.labels_of(msg.layout.dim[0].label) if msg.layout.dim else ()
        except Exception:  # bytes of no message: not the run's layout
            return False
        if not labels or len(msg.data) != len(labels):
            return False
        self.labels = labels
        self.stored = tuple(x for x in labels if self.keep is None or x in self.keep)
        self._pick = [labels.index(x) for x in self.stored]
        self._codec = MultiArrayCodec.of_sample(message.data, len(labels))
        return True

    def _learn_layout(self, messages: list[BagMessage]) -> None:
        """The run's layout: the one most of ``messages`` share (the bytes before their
        doubles), so that a stray publisher's message first does not define it; messages
        whose layout cannot be read in place are tried one by one after those."""
        groups: dict[bytes | None, list[BagMessage]] = {}
        for message in messages:
            at = multiarray_data_offset(message.data)
            key = bytes(message.data[:at]) if at is not None else None
            groups.setdefault(key, []).append(message)
        ordered = sorted(((key, group) for key, group in groups.items() if key is not None),
                         key=lambda item: -len(item[1]))   # stable: first seen first on ties
        candidates = [group[0] for _, group in ordered] + groups.get(None, [])
        for message in candidates:
            if self._learn(message):
                return

    def _append(self, rows: np.ndarray, times: np.ndarray) -> None:
        """Store ``rows`` (every label, in ``labels`` order) but those left out."""
        good = np.ones(len(rows), bool)
        for reason, wrong in impossible_rows(rows, self.labels, self.seq_min):
            self.left_out[reason] += int(wrong.sum())
            good &= ~wrong
        if not good.all():
            rows, times = rows[good], times[good]
        need = self.size + len(rows)
        if need > self._columns.shape[0]:
            capacity = max(need, self._capacity, 2 * self._columns.shape[0], self.BATCH)
            grown = np.empty((capacity, len(self.stored)), order="F")
            if self.size:
                grown[:self.size] = self._columns[:self.size]
            self._columns = grown
            grown_times = np.empty(capacity, np.int64)
            grown_times[:self.size] = self._times[:self.size]
            self._times = grown_times
        self._columns[self.size:need] = rows[:, self._pick]
        self._times[self.size:need] = times
        self.size = need

    def flush(self) -> None:
        messages, self.pending = self.pending, []
        if not messages:
            return
        if not self.labels:
            self._learn_layout(messages)
        slow = messages
        if self._codec is not None:
            same = [m for m in messages if len(m.data) == self._codec.length]
            slow = [m for m in messages if len(m.data) != self._codec.length]
            if same:
                fast, ok = self._codec.rows([m.data for m in same])
                self.decoded += int(ok.sum())
                times = np.fromiter((m.log_time_ns for m in same), np.int64, len(same))
                self._append(fast, times[ok])
                if not ok.all():
                    slow += [m for m, good in zip(same, ok, strict=True) if not good]
        rows, times = [], []
        for message in slow:
            decoded = self._decode(message)
            if decoded is None:
                continue
            msg, labels = decoded
            if not self.labels or labels != self.labels or len(msg.data) != len(labels):
                self.left_out[OTHER_LAYOUT] += 1
                continue
            rows.append(np.asarray(msg.data, float))
            times.append(message.log_time_ns)
        if rows:
            self._append(np.vstack(rows), np.asarray(times, np.int64))

    def check_decoded(self) -> None:
        """ReportError when the topic has messages and none of them decodes (the bag's type
        for the topic is wrong, or its data is not what it says): nothing to leave out from."""
        self.flush()
        if self.left_out[UNDECODABLE] and not self.decoded:
            raise ReportError(f"cannot decode the rig's messages ({self.topic}: "
                              f"{self.left_out[UNDECODABLE]:,} messages, none decodes as "
                              f"{itf.FLOAT64_MULTI_ARRAY}; {self.decode_error})")

    def drop_seq_above(self, highest: float, reason: str) -> None:
        """Leave out the rows stored whose seq is above ``highest`` (counted under
        ``reason``)."""
        self.flush()
        if "seq" not in self.stored or not self.size:
            return
        seq = self._columns[:self.size, self.stored.index("seq")]
        keep = ~(seq > highest)
        if keep.all():
            return
        self.left_out[reason] += int((~keep).sum())
        n = int(keep.sum())
        self._columns[:n] = self._columns[:self.size][keep]
        self._times[:n] = self._times[:self.size][keep]
        self.size = n

    def drop_time_outliers(self, reason: str) -> None:
        """Leave out the rows whose ``time`` lies outside the times of the samples of the seq
        before and after theirs while those two agree (earlier seq, earlier time): a stray
        sample with a plausible seq but another run's time, first of its seq or a repeat
        (counted under ``reason``). A plant reset, where time starts again, is a step whose
        neighbours disagree: kept."""
        self.flush()
        if "seq" not in self.stored or "time" not in self.stored or self.size < 3:
            return
        seq = self._columns[:self.size, self.stored.index("seq")]
        time = self._columns[:self.size, self.stored.index("time")]
        unique, first = np.unique(seq, return_index=True)  # the row result() keeps per seq
        if len(unique) < 3:
            return
        t = time[first]
        where = np.searchsorted(unique, seq)  # each row's place among the seqs
        lo = np.clip(where - 1, 0, len(t) - 1)
        hi = np.clip(where + 1, 0, len(t) - 1)
        inner = (where > 0) & (where < len(t) - 1)
        before, after = t[lo], t[hi]
        wrong = inner & (before <= after) & ((time < before) | (time > after))
        # the first and the last seq against the two seqs next to them
        wrong |= (where == 0) & (t[1] <= t[2]) & (time > t[1])
        wrong |= (where == len(t) - 1) & (t[-3] <= t[-2]) & (time < t[-2])
        if not wrong.any():
            return
        keep = ~wrong
        self.left_out[reason] += int(wrong.sum())
        n = int(keep.sum())
        self._columns[:n] = self._columns[:self.size][keep]
        self._times[:n] = self._times[:self.size][keep]
        self.size = n

    def result(self, key: str | None = "seq") -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """(log times, {label: column}) ordered by ``key`` with repeats of a key dropped (a
        lockstep re-send repeats a seq: the first is kept); arrival order without it. The
        columns are views of the table's store when the key already runs strictly up."""
        self.flush()
        n = self.size
        columns = {label: self._columns[:n, j] for j, label in enumerate(self.stored)}
        times = self._times[:n]
        if key in columns and n > 1 and not np.all(np.diff(columns[key]) > 0):
            _, pick = np.unique(columns[key], return_index=True)
            columns = {label: column[pick] for label, column in columns.items()}
            times = times[pick]
        return times, columns


@dataclass
class SampleGaps:
    """Samples missing inside a run of ``seq`` (not before its first or after its last)."""

    samples: int
    gaps: int
    spans: list[tuple[float, float]] = field(default_factory=list)   # plant time, s

    def as_dict(self) -> dict[str, Any]:
        return {"samples": self.samples, "gaps": self.gaps, "spans": self.spans}


def seq_gaps(seq: np.ndarray, time: np.ndarray | None = None) -> SampleGaps:
    """Gaps in a sorted, unique ``seq``; ``time`` (same length) gives each gap's span as
    the times of the samples on either side."""
    if len(seq) < 2:
        return SampleGaps(0, 0)
    step = np.diff(seq)
    where = np.flatnonzero(step > 1)
    spans = [] if time is None else [(float(time[i]), float(time[i + 1])) for i in where]
    return SampleGaps(int(np.sum(step[where] - 1)), len(where), spans)


def _answer_gaps(answer_seq: np.ndarray, state_seq: np.ndarray | None,
                 state_time: np.ndarray | None) -> SampleGaps:
    """Gaps in the seq of the answers (commands; a safe command's -1 answers no state);
    spans in plant time via the states."""
    answer_seq = answer_seq[answer_seq >= 0]
    gaps = seq_gaps(answer_seq)
    if not gaps.gaps or state_seq is None or state_time is None or not len(state_seq):
        return gaps
    where = np.flatnonzero(np.diff(answer_seq) > 1)
    before = np.clip(np.searchsorted(state_seq, answer_seq[where]), 0, len(state_seq) - 1)
    after = np.clip(np.searchsorted(state_seq, answer_seq[where + 1]), 0, len(state_seq) - 1)
    gaps.spans = [(float(state_time[i]), float(state_time[j])) for i, j in zip(before, after,
                                                                               strict=True)]
    return gaps


def trace_from_tables(state: LabelledTable, command: LabelledTable,
                      status: LabelledTable) -> tuple[dict[str, np.ndarray], dict]:
    """The run's trace (the state's labels, plus controller references and commands by
    seq) and the lost-sample accounting."""
    state.drop_time_outliers("impossible time (outside the times of the samples before and "
                             "after it in seq order)")
    _, trace = state.result()
    if not trace or len(trace.get("seq", trace.get("time", []))) == 0:
        raise ReportError("no labelled state samples")
    lost = {}
    seq = trace.get("seq")
    if seq is not None:
        lost["state"] = seq_gaps(seq, trace.get("time"))
    if "time" in trace:  # an answer names a state: no seq beyond the plant's periods
        highest = 1.0 + float(np.max(trace["time"])) * MAX_RATE
        for table in (status, command):
            table.drop_seq_above(highest, f"impossible seq (answers no state: more periods "
                                          f"than the plant's last time holds at "
                                          f"{MAX_RATE:g} Hz)")
    for table, names, rename in (
            (status, ("slip_speed_ref", "engine_speed_ref", "locked", "no_kill_limit"), {}),
            (command, ("engine_torque", "clutch_torque"),
             {"engine_torque": "engine_torque_cmd", "clutch_torque": "clutch_torque_cmd"})):
        _, answers = table.result()
        n = len(next(iter(trace.values())))
        answer_seq = answers.get("seq")
        if seq is not None and answer_seq is not None and len(answer_seq):
            where = np.searchsorted(seq, answer_seq)
            hit = where < n
            hit[hit] = seq[where[hit]] == answer_seq[hit]
        else:
            where, hit = np.zeros(0, int), np.zeros(0, bool)
        for name in names:
            column = np.full(n, np.nan)
            if name in answers and hit.any():
                column[where[hit]] = answers[name][hit]
            trace[rename.get(name, name)] = column
        if table is command and answer_seq is not None:
            lost["command"] = _answer_gaps(answer_seq, seq, trace.get("time"))
    return trace, lost

