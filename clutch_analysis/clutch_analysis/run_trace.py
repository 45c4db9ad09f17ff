"""A run's trace from the labelled topics of its bag: columns, joined by ``seq``, and the
samples lost in transit.

Labelled Float64MultiArray messages are decoded in batches straight from their CDR bytes into
column arrays (``LabelledTable``): the first message is decoded by rosbags, which gives the
labels and the bytes before the doubles; every later message whose bytes before the doubles
equal those is read as doubles in place, any other goes through rosbags. The run is never
held as messages. ``trace_from_tables`` joins the controller's answers to the plant's states
by ``seq`` and counts the gaps of ``seq`` (``SampleGaps``).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from clutch_bag.bag import BagMessage, typestore
from clutch_msgs_config import interface as itf
from clutch_msgs_config.serialized import MultiArrayCodec


class ReportError(Exception):
    """A bag that holds no run of the rig."""


class LabelledTable:
    """Rows of one labelled Float64MultiArray topic, decoded in batches into columns.

    ``keep`` limits the labels stored (all by default); ``capacity`` (rows, e.g. the bag's
    message count for the topic) sizes the column store once, so a long run is held once,
    in whole-run arrays, never in pieces that would have to be joined."""

    BATCH = 8192

    def __init__(self, topic: str, *, keep: Iterable[str] | None = None,
                 capacity: int = 0) -> None:
        self.topic = topic
        self.keep = tuple(keep) if keep is not None else None
        self.labels: tuple[str, ...] = ()       # every label of the messages
        self.stored: tuple[str, ...] = ()       # the labels kept, in column order
        self.pending: list[BagMessage] = []
        self.skipped = 0                        # messages whose layout differs from the first
        self.size = 0
        self._capacity = capacity
        self._columns = np.zeros((0, 0), order="F")
        self._times = np.zeros(0, np.int64)
        self._pick: list[int] = []
        self._codec: MultiArrayCodec | None = None   # reads the messages in place

    def add(self, message: BagMessage) -> None:
        self.pending.append(message)
        if len(self.pending) >= self.BATCH:
            self.flush()

    def _learn(self, message: BagMessage) -> None:
        """Labels and the CDR layout (bytes before the doubles) from one rosbags decode."""
        msg = typestore().deserialize_cdr(message.data, message.msgtype)
        labels = itf.labels_of(msg.layout.dim[0].label) if msg.layout.dim else ()
        if not labels or len(msg.data) != len(labels):
            return
        self.labels = labels
        self.stored = tuple(x for x in labels if self.keep is None or x in self.keep)
        self._pick = [labels.index(x) for x in self.stored]
        self._codec = MultiArrayCodec.of_sample(message.data, len(labels))

    def _append(self, rows: np.ndarray, times: np.ndarray) -> None:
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
            self._learn(messages[0])
            if not self.labels:
                self.skipped += len(messages)
                return
        slow = messages
        if self._codec is not None:
            same = [m for m in messages if len(m.data) == self._codec.length]
            slow = [m for m in messages if len(m.data) != self._codec.length]
            if same:
                fast, ok = self._codec.rows([m.data for m in same])
                times = np.fromiter((m.log_time_ns for m in same), np.int64, len(same))
                self._append(fast, times[ok])
                if not ok.all():
                    slow += [m for m, good in zip(same, ok, strict=True) if not good]
        rows, times = [], []
        for message in slow:
            msg = typestore().deserialize_cdr(message.data, message.msgtype)
            labels = itf.labels_of(msg.layout.dim[0].label) if msg.layout.dim else ()
            if labels != self.labels or len(msg.data) != len(labels):
                self.skipped += 1
                continue
            rows.append(np.asarray(msg.data, float))
            times.append(message.log_time_ns)
        if rows:
            self._append(np.vstack(rows), np.asarray(times, np.int64))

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
    """Gaps in the seq of the answers (commands); spans in plant time via the states."""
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
    _, trace = state.result()
    if not trace or len(trace.get("seq", trace.get("time", []))) == 0:
        raise ReportError("no labelled state samples")
    lost = {}
    seq = trace.get("seq")
    if seq is not None:
        lost["state"] = seq_gaps(seq, trace.get("time"))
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

