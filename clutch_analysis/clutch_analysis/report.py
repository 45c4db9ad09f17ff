"""Offline report of recorded runs: launch metrics, gains in force, lost samples and plots.

``clutch-report BAG [BAG ...] [-o DIR] [--json FILE]`` prints a readable summary of each bag
(SPEC §4 metrics, the gains in force at start and every recorded change, samples lost in
gaps of ``seq``, damaged chunks, a clock that never advanced), writes the same as JSON and
draws PNG figures like the paper's: speeds, slip against its reference, and the two torque
commands, with lost samples shaded. Two or more bags are drawn on the same axes and
tabulated side by side (before/after a gain change).

The bag is streamed (``BagReader``): labelled Float64MultiArray messages are decoded in
batches straight from their CDR bytes into column arrays (every message's layout bytes are
checked against the first one, decoded by rosbags; any other goes through rosbags), so the
run is never held as messages. Outputs go to ``-o DIR`` (default: the first bag's folder;
when that cannot be written, e.g. a read-only bag, to ``./<bag>_report``). A bad bag gets
one line on stderr and exit code 2; outputs that cannot be written (a full disk, a missing
plotting library) get one line and exit code 1.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import sys
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from clutch_analysis import progress
from clutch_analysis.metrics import LaunchMetrics, format_metrics, index_runs, launch_metrics
from clutch_bag.bag import (
    BagError,
    BagMessage,
    BagReader,
    parameters_of,
    typestore,
    write_error_reason,
)
from clutch_msgs_config import interface as itf
from clutch_msgs_config.console import quiet_on_closed_stdout
from clutch_msgs_config.vehicle import VehicleParams

REPORT_TOPICS = (itf.STATE_TOPIC, itf.COMMAND_TOPIC, itf.CONTROLLER_STATUS_TOPIC,
                 itf.PARAMETER_EVENTS_TOPIC)
REPORT_TYPES = {  # what each topic's messages must be to be read
    itf.STATE_TOPIC: itf.FLOAT64_MULTI_ARRAY, itf.COMMAND_TOPIC: itf.FLOAT64_MULTI_ARRAY,
    itf.CONTROLLER_STATUS_TOPIC: itf.FLOAT64_MULTI_ARRAY,
    itf.PARAMETER_EVENTS_TOPIC: "rcl_interfaces/msg/ParameterEvent"}
PROGRESS_MIN = 100_000  # messages of a topic above which decoding shows a bar (~1 s)
GAIN_PREFIXES = ("engine_pid.", "slip_pid.", "slip_reference.", "engine_speed_",
                 "clutch_rate_max", "lock_slip_threshold")
RECORDER_METADATA = "clutch_rig/recorder"   # the recorder's own counts (DDS sample loss)
EXIT_BAD_BAG = 2
EXIT_OUTPUT_FAILED = 1
KEEP = {  # the labels the trace takes from the controller's topics (the state keeps all)
    itf.COMMAND_TOPIC: ("seq", "engine_torque", "clutch_torque"),
    itf.CONTROLLER_STATUS_TOPIC: ("seq", "slip_speed_ref", "engine_speed_ref", "locked",
                                  "no_kill_limit"),
}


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
        self._prefix: np.ndarray | None = None
        self._length = 0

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
        data_at = len(message.data) - 8 * len(labels)
        fast = np.frombuffer(message.data, "<f8", count=len(labels), offset=data_at)
        if np.array_equal(fast.view(np.uint64), np.asarray(msg.data, "<f8").view(np.uint64)):
            self._prefix = np.frombuffer(message.data, np.uint8, count=data_at)
            self._length = len(message.data)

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
        if self._prefix is not None:
            same = [m for m in messages if len(m.data) == self._length]
            slow = [m for m in messages if len(m.data) != self._length]
            if same:
                raw = np.frombuffer(b"".join(m.data for m in same), np.uint8).reshape(
                    len(same), self._length)
                k = len(self._prefix)
                ok = (raw[:, :k] == self._prefix).all(axis=1)
                times = np.fromiter((m.log_time_ns for m in same), np.int64, len(same))
                self._append(np.ascontiguousarray(raw[ok, k:]).view("<f8"), times[ok])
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


def _spells(flag: np.ndarray, time: np.ndarray) -> list[tuple[float, float]]:
    """[first, last] ``time`` of each run of consecutive True in ``flag``."""
    where = np.flatnonzero(flag)
    if not len(where):
        return []
    return [(float(time[a]), float(time[b])) for a, b in zip(*index_runs(where), strict=True)]


def safe_reactions(state_log: np.ndarray, trace: Mapping[str, np.ndarray],
                   command: LabelledTable) -> dict[str, list[tuple[float, float]]]:
    """The rig's safe reactions during the run, as [first, last] plant times (s):

    - ``plant``: spells of the plant's command watchdog (state ``commands_stale``: commands
      older than its ``command_timeout``; clutch opened, engine to idle);
    - ``controller``: spells of safe commands (``seq`` -1: feedback older than the
      controller's ``feedback_timeout``; clutch commanded open, a new engagement after),
      counted after the controller's first answer and before the plant's last sample (its
      greeting before and its watchdog after the plant's stop are not reactions during the
      run; under sim time the watchdog after the stop is logged at the last sample's time).

    ``state_log`` are the state samples' log times (ns) in the trace's order; a controller
    spell's times are those of the last state logged before its safe commands."""
    out: dict[str, list[tuple[float, float]]] = {}
    time = np.asarray(trace["time"], dtype=float)
    stale = trace.get("commands_stale")
    if stale is not None and len(stale) == len(time):
        out["plant"] = _spells(np.nan_to_num(np.asarray(stale, dtype=float)) > 0.5, time)
    log, columns = command.result(None)  # arrival order: repeated -1 kept
    seq = columns.get("seq")
    if seq is not None and len(seq) and len(state_log) == len(time) and len(time):
        answered = seq >= 0
        first = log[answered].min() if answered.any() else None
        safe = (seq < 0) & (log > first) & (log < state_log[-1]) if first is not None \
            else np.zeros(len(seq), bool)
        order = np.argsort(state_log, kind="stable")
        before = np.clip(np.searchsorted(state_log[order], log, side="right") - 1, 0,
                         len(time) - 1)
        out["controller"] = _spells(safe, time[order][before])
    return out


def safe_reaction_lines(reactions: Mapping[str, list[tuple[float, float]]], *,
                        lockstep: bool = False) -> list[str]:
    """One line per kind of safe reaction that happened (empty when none did); a lockstep
    plant waits for its answers and refuses a safe command (seq -1)."""
    what = {"plant": "the plant held its safe state (commands older than its "
                     "command_timeout: clutch opened, engine to idle)",
            "controller": "the controller commanded its safe torques (feedback older than "
                          "its feedback_timeout: clutch open" + (
                              "; the lockstep plant waited and refused them)" if lockstep
                              else ")")}
    lines = []
    for kind, spells in reactions.items():
        if spells:
            at = ", ".join(f"{a:.3f}" + (f"-{b:.3f}" if b > a else "") for a, b in spells[:5])
            more = f" and {len(spells) - 5} more" if len(spells) > 5 else ""
            lines.append(f"{what[kind]} {len(spells)} time{'s' if len(spells) != 1 else ''}"
                         f", at t = {at} s{more}")
    return lines


def _same_value(a: Any, b: Any) -> bool:
    if isinstance(a, list | tuple) and isinstance(b, list | tuple):
        return len(a) == len(b) and all(_same_value(x, y) for x, y in zip(a, b, strict=True))
    return type(a) is type(b) and a == b  # 1 is no 1.0: a type change is a change


def parameter_changes(messages: Iterable[BagMessage],
                      at_start: Mapping[str, Mapping[str, Any]] | None = None
                      ) -> list[dict[str, Any]]:
    """Parameter changes recorded on /parameter_events: time, node, name, value.

    A changed parameter is a change. A declared one (``new_parameters``: a node starting,
    or starting again) is a change only when its value differs from the value known for it
    (``at_start``, the recorder's reading of each node, then the events before it): the
    declarations of a node that started after the recorder are not changes of the run."""
    known = {node.strip("/"): dict(values) for node, values in (at_start or {}).items()}
    changes = []
    for message in messages:
        event = typestore().deserialize_cdr(message.data, message.msgtype)
        node = known.setdefault(event.node.strip("/"), {})
        for declared, params in ((True, event.new_parameters),
                                 (False, event.changed_parameters)):
            for param in params:
                v = param.value
                value = {1: v.bool_value, 2: v.integer_value, 3: v.double_value,
                         4: v.string_value}.get(v.type)
                if v.type == 8:
                    value = [float(x) for x in v.double_array_value]
                if declared and param.name in node and _same_value(node[param.name], value):
                    continue
                node[param.name] = value
                changes.append({"log_time": message.log_time_ns * 1e-9, "node": event.node,
                                "name": param.name, "value": value})
    return [c for c in changes if c["name"] != "use_sim_time"]


@dataclass
class RunReport:
    bag: Path
    truncated: bool
    problems: list[str]
    counts: dict[str, int]
    metrics: LaunchMetrics
    gains: dict[str, Any]
    changes: list[dict[str, Any]]
    trace: dict[str, np.ndarray]
    lost: dict[str, SampleGaps] = field(default_factory=dict)      # 'state', 'command'
    warnings: list[str] = field(default_factory=list)
    recorder: dict[str, Any] = field(default_factory=dict)         # the recorder's counts
    safe_reactions: dict[str, list[tuple[float, float]]] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        return {"bag": str(self.bag), "truncated": self.truncated, "problems": self.problems,
                "warnings": self.warnings, "message_counts": self.counts,
                "lost_samples": {k: v.as_dict() for k, v in self.lost.items()},
                "recorder": self.recorder, "safe_reactions": self.safe_reactions,
                "metrics": self.metrics.as_dict(),
                "gains": self.gains, "parameter_changes": self.changes}


def _clock_warnings(reader: BagReader, trace: dict[str, np.ndarray]) -> list[str]:
    """A bag whose log clock or plant time never advanced (sim time without /clock, ...)."""
    out = []
    total = sum(reader.counts.values())
    time = trace.get("time")
    plant_span = float(time[-1] - time[0]) if time is not None and len(time) > 1 else 0.0
    if total > 1 and reader.start_ns is not None and reader.end_ns is not None:
        log_span = (reader.end_ns - reader.start_ns) * 1e-9
        if log_span <= 0:
            out.append(f"the bag's clock never advanced: {total:,} messages all logged at "
                       f"t = {reader.start_ns * 1e-9:.3f} s (a node with use_sim_time "
                       "waiting on a /clock nothing published?); log times are meaningless")
        elif plant_span > 0.1 and log_span < 0.01 * plant_span:
            out.append(f"the bag's clock advanced {log_span:.4f} s while the plant's time "
                       f"advanced {plant_span:.3f} s: log times are meaningless")
    if time is not None and len(time) > 1 and not np.all(np.diff(time) > 0):
        stuck = int(np.sum(np.diff(time) <= 0))
        out.append(f"the plant's time did not advance in {stuck:,} of {len(time) - 1:,} "
                   "steps between samples; the metrics are not trustworthy")
    return out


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


def analyse(path: str | Path) -> RunReport:
    """Stream one bag and judge its run (BagError / ReportError when it cannot)."""
    reader = BagReader(path, topics=REPORT_TOPICS)
    expected = reader.expected_counts()
    tables = {topic: LabelledTable(topic, keep=KEEP.get(topic),
                                   capacity=expected.get(topic, 0))
              for topic in (itf.STATE_TOPIC, itf.COMMAND_TOPIC, itf.CONTROLLER_STATUS_TOPIC)}
    events: list[BagMessage] = []
    total = sum(expected.get(topic, 0) for topic in REPORT_TOPICS)
    stream = reader.messages()
    if total > PROGRESS_MIN:
        stream = progress.track(stream, desc=f"reading {reader.path.name}", unit="msg",
                                total=total)
    foreign: dict[str, str] = {}  # topic -> the type its messages have instead
    try:
        for message in stream:
            if message.msgtype != REPORT_TYPES[message.topic]:
                foreign.setdefault(message.topic, message.msgtype or "unknown")
                continue
            table = tables.get(message.topic)
            if table is not None:
                table.add(message)
            else:
                events.append(message)
        trace, lost = trace_from_tables(tables[itf.STATE_TOPIC], tables[itf.COMMAND_TOPIC],
                                        tables[itf.CONTROLLER_STATUS_TOPIC])
        changes = parameter_changes(events, parameters_of(reader.metadata))
        reactions = safe_reactions(tables[itf.STATE_TOPIC].result()[0], trace,
                                   tables[itf.COMMAND_TOPIC])
    except ReportError:
        raise ReportError(f"{reader.path}: no {itf.STATE_TOPIC} messages"
                          + (f" of {REPORT_TYPES[itf.STATE_TOPIC]}" if foreign else "")
                          + f": not a clutch rig run (topics: "
                          f"{', '.join(sorted(reader.topics)) or 'none'})") from None
    except BagError:
        raise
    except Exception as exc:  # a rig topic's messages that do not decode as their type
        raise ReportError(f"{reader.path}: cannot decode the rig's messages "
                          f"({type(exc).__name__}: {exc})") from None
    params = parameters_of(reader.metadata)
    plant = next((v for k, v in params.items() if k.endswith(itf.PLANT_NODE)), {})
    warnings = _clock_warnings(reader, trace) + safe_reaction_lines(
        reactions, lockstep=plant.get("time_mode") == "lockstep")
    controller = next((v for k, v in params.items() if k.endswith(itf.CONTROLLER_NODE)), {})
    vehicle = VehicleParams.from_values(plant or controller)
    try:
        with np.errstate(all="ignore"):
            metrics = launch_metrics(trace, vehicle, engine_speed_min=float(
                controller.get("engine_speed_min", 90.0)))
    except (ValueError, ArithmeticError) as exc:
        why = "; ".join(warnings) or str(exc)
        raise ReportError(f"{reader.path}: cannot judge the run: {why}") from None
    below = no_kill_note(trace, metrics)
    if below:
        warnings.append(below)
    gains = {k: v for k, v in controller.items() if k.startswith(GAIN_PREFIXES)}
    problems = list(reader.problems)
    problems += [f"{topic} carries {kind}, not {REPORT_TYPES[topic]}: left out"
                 for topic, kind in sorted(foreign.items())]
    skipped = sum(t.skipped for t in tables.values())
    if skipped:
        problems.append(f"{skipped} labelled messages with another layout than the first "
                        "were left out")
    recorder = {k: _number(v) for k, v in reader.metadata.get(RECORDER_METADATA, {}).items()}
    return RunReport(bag=Path(path), truncated=reader.truncated, problems=problems,
                     counts=dict(reader.counts), metrics=metrics, gains=gains,
                     changes=[c for c in changes
                              if c["node"].endswith(itf.CONTROLLER_NODE)], trace=trace,
                     lost=lost, warnings=warnings, recorder=recorder,
                     safe_reactions=reactions)


def no_kill_note(trace: dict[str, np.ndarray], metrics: LaunchMetrics) -> str | None:
    """One line on a run whose engine fell below the no-kill bound: for how long and why, as
    the controller said (its status ``no_kill_limit``); None when it did not."""
    if metrics.stall_margin >= 0:
        return None
    codes = np.nan_to_num(np.asarray(trace.get("no_kill_limit", ()), dtype=float)).astype(int)
    codes = codes[(codes > 0) & (codes < len(itf.NO_KILL_REASONS))]
    dt = float(np.median(np.diff(trace["time"]))) if len(trace["time"]) > 1 else 0.0
    why = (itf.NO_KILL_REASONS[int(np.bincount(codes).argmax())] if codes.size
           else "the controller did not say (no no_kill_limit on its status)")
    return (f"engine below engine_speed_min (min {metrics.engine_speed_min:.1f} rad/s"
            + (f", {codes.size * dt:.2f} s" if codes.size else "") + f"): {why}")


def _number(text: str) -> Any:
    with contextlib.suppress(ValueError):
        return json.loads(text)
    return text


def format_report(report: RunReport) -> str:
    lines = [f"bag {report.bag}" + ("  [TRUNCATED: read up to its last whole chunk]"
                                    if report.truncated else "")]
    lines += [f"  WARNING: {w}" for w in report.warnings]
    lines += [f"  note: {p}" for p in report.problems]
    for name, gaps in report.lost.items():
        if gaps.samples:
            lines.append(f"  LOST {gaps.samples:,} {name} samples in {gaps.gaps:,} gap"
                         f"{'s' if gaps.gaps != 1 else ''} of seq")
    if report.recorder.get("stopped"):
        lines.append(f"  WARNING: the recorder says: {report.recorder['stopped']}")
    for key, value in report.recorder.items():
        if key.startswith("samples_lost:") and isinstance(value, int) and value:
            lines.append(f"  LOST {value:,} {key.partition(':')[2]} samples before the "
                         "recorder (gaps in DDS publication sequence numbers)")
    lines.append(format_metrics(report.metrics, "  launch metrics"))
    if report.gains:
        lines.append("  gains in force at start")
        for prefix in ("engine_pid", "slip_pid"):
            g = {k.split(".", 1)[1]: v for k, v in report.gains.items()
                 if k.startswith(prefix + ".")}
            if g:
                lines.append(f"    {prefix:<11} p {g.get('p')}  i {g.get('i')}  d {g.get('d')}"
                             f"  anti-windup {g.get('antiwindup_strategy')}")
        lines.append(f"    gamma       {report.gains.get('slip_reference.gamma')} 1/s")
    for c in report.changes:
        lines.append(f"  changed at {c['log_time']:.3f} s: {c['name']} = {c['value']}")
    return "\n".join(lines)


def format_comparison(reports: Sequence[RunReport]) -> str:
    """Metrics of several runs side by side."""
    names = [r.bag.name for r in reports]
    width = max(12, *(len(n) for n in names))
    lines = ["metric".ljust(22) + "".join(n.rjust(width + 2) for n in names)]
    for key in reports[0].metrics.as_dict():
        cells = []
        for r in reports:
            value = r.metrics.as_dict()[key]
            cells.append(("n/a" if value is None else f"{value:.4g}" if isinstance(value, float)
                          else str(value)).rjust(width + 2))
        lines.append(key.ljust(22) + "".join(cells))
    return "\n".join(lines)


def _decimated(time: np.ndarray, values: np.ndarray, points: int = 4000
               ) -> tuple[np.ndarray, np.ndarray]:
    """At most ~2 * ``points`` points for a plot: each bucket's min and max (peaks stay)."""
    n = len(time)
    if n <= 2 * points:
        return time, values
    size = n // points
    usable = size * points
    t = time[:usable].reshape(points, size)
    v = values[:usable].reshape(points, size)
    lo, hi = np.nanargmin(np.where(np.isnan(v), np.inf, v), axis=1), \
        np.nanargmax(np.where(np.isnan(v), -np.inf, v), axis=1)
    rows = np.arange(points)
    first = np.minimum(lo, hi)
    second = np.maximum(lo, hi)
    tt = np.column_stack([t[rows, first], t[rows, second]]).ravel()
    vv = np.column_stack([v[rows, first], v[rows, second]]).ravel()
    return np.r_[tt, time[usable:]], np.r_[vv, values[usable:]]


def plot(reports: Sequence[RunReport], out_dir: Path) -> list[Path]:
    """PNG figures (speeds, slip, torques) with every run on the same axes; lost samples
    shaded red. Each file is written whole or not at all (OSError when it cannot be)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    figures = []
    panels = (
        ("speeds", "speed [rad/s]", (("engine_speed", "engine ω_e"),
                                     ("clutch_speed", "clutch ω_c"),
                                     ("wheel_speed", "wheel ω_w"))),
        ("slip", "slip speed [rad/s]", (("slip_speed", "slip ω_sl"),
                                        ("slip_speed_ref", "reference"))),
        ("torques", "torque [N·m]", (("engine_torque_cmd", "engine T_e command"),
                                     ("clutch_torque_cmd", "clutch T_cl command"),
                                     ("clutch_torque", "clutch transmitted"))),
    )
    styles = ("-", "--", ":", "-.")
    for name, ylabel, series in panels:
        fig, ax = plt.subplots(figsize=(8, 4.5))
        shaded = False
        for k, report in enumerate(reports):
            tr = report.trace
            for (key, label), color in zip(series, ("C0", "C1", "C2"), strict=False):
                if key in tr and np.any(np.isfinite(tr[key])):
                    tag = f"{label} ({report.bag.name})" if len(reports) > 1 else label
                    ax.plot(*_decimated(tr["time"], tr[key]), styles[k % 4], color=color,
                            label=tag, lw=1.2)
            if report.metrics.t_lock is not None:
                ax.axvline(report.metrics.t_lock + float(tr["time"][0]), color="grey",
                           ls=styles[k % 4], lw=0.8)
            for gaps in report.lost.values():
                for t0, t1 in gaps.spans:
                    ax.axvspan(t0, t1, color="red", alpha=0.25, lw=0,
                               label=None if shaded else "lost samples")
                    shaded = True
        ax.set_xlabel("time [s]")
        ax.set_ylabel(ylabel)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
        title = {"speeds": "Engine, clutch and wheel speed", "slip": "Slip speed and reference",
                 "torques": "Torque commands"}[name]
        ax.set_title(title + ("  (grey: lock-up)" if reports[0].metrics.t_lock else ""))
        fig.tight_layout()
        path = out_dir / f"{name}.png"
        tmp = out_dir / f".{name}.png.tmp"
        try:
            fig.savefig(tmp, dpi=110, format="png")
            tmp.replace(path)
        except OSError:
            with contextlib.suppress(OSError):
                tmp.unlink()
            raise
        finally:
            plt.close(fig)
        figures.append(path)
    return figures


def write_json(path: Path, reports: Sequence[RunReport]) -> None:
    """report.json, written whole or not at all (OSError when it cannot be)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        tmp.write_text(json.dumps([r.as_dict() for r in reports], indent=2))
        tmp.replace(path)
    except OSError:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise


def _write_page(reports: Sequence[RunReport], out_dir: Path) -> Path:
    """report.html (comparison.html for several runs), written whole or not at all."""
    from clutch_analysis import html_report

    page = out_dir / ("report.html" if len(reports) == 1 else "comparison.html")
    tmp = out_dir / f".{page.name}.tmp"
    try:
        if len(reports) == 1:
            html_report.write_report(reports[0], tmp)
        else:
            html_report.write_comparison(reports, tmp)
        tmp.replace(page)
    except Exception:  # OSError, or an ImportError of the plotting library half-way
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise
    return page


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="clutch-report",
                                     description="Launch metrics and plots of recorded runs.")
    parser.add_argument("bags", nargs="+", help="bag folders (or .mcap files)")
    parser.add_argument("-o", "--output", help="folder for the PNG figures and report.json "
                        "(default: the first bag's folder, or ./<bag>_report when that "
                        "cannot be written)")
    parser.add_argument("--json", help="write the JSON report here instead")
    parser.add_argument("--no-plots", action="store_true")
    parser.add_argument("--no-html", action="store_true", help="no report.html / "
                        "comparison.html (self-contained pages with interactive plots)")
    return parser


def preload_plotting() -> None:
    """Import and warm up what ``plot`` and the HTML page use (~0.5 s here, much of it lazy
    imports and font loading on the first figure) ahead of time (``report_worker``); a
    missing package is left for the stage that needs it to report."""
    import io

    with contextlib.suppress(ImportError):
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(2, 1))
        ax.plot([0.0, 1.0], [0.0, 1.0], label="warm-up")
        ax.axvspan(0.2, 0.3, alpha=0.2)
        ax.legend()
        fig.savefig(io.BytesIO(), format="png")
        plt.close(fig)
    with contextlib.suppress(ImportError):
        import plotly.graph_objects as go

        fig = go.Figure(go.Scatter(x=[0.0, 1.0], y=[0.0, 1.0], mode="lines"))
        fig.add_vrect(x0=0.2, x1=0.3, opacity=0.15, line_width=0)
        fig.add_vline(x=0.5, annotation_text="warm-up")
        fig.update_layout(title="warm-up", template="plotly_white")
        fig.to_html(full_html=False, include_plotlyjs=False)


def _writable(folder: Path) -> bool:
    return folder.is_dir() and os.access(folder, os.W_OK) and not _read_only(folder)


def _read_only(folder: Path) -> bool:
    try:
        return bool(os.statvfs(folder).f_flag & os.ST_RDONLY)
    except OSError:
        return True


@quiet_on_closed_stdout
def main(args: list[str] | None = None) -> int:
    options = build_parser().parse_args(args)
    reports = []
    for path in options.bags:
        try:
            reports.append(analyse(path))
        except (BagError, ReportError, ValueError) as exc:
            print(f"clutch-report: {exc}", file=sys.stderr)
            return EXIT_BAD_BAG
    for report in reports:
        print(format_report(report))
        for warning in report.warnings:
            print(f"clutch-report: WARNING: {report.bag}: {warning}", file=sys.stderr)
    if len(reports) > 1:
        print("\n" + format_comparison(reports))
    first = reports[0].bag
    if options.output:
        out_dir = Path(options.output)
    else:
        out_dir = first if first.is_dir() else first.parent
        if not _writable(out_dir):
            fallback = Path.cwd() / f"{first.stem if first.is_file() else first.name}_report"
            print(f"clutch-report: {out_dir} is not writable; outputs go to {fallback}",
                  file=sys.stderr)
            out_dir = fallback
    json_path = Path(options.json) if options.json else out_dir / "report.json"
    written = [json_path]
    page = None
    stage = "report.json"
    try:
        write_json(json_path, reports)
        if not options.no_plots:
            stage = "figures"
            written += plot(reports, out_dir)
        if not options.no_html:
            stage = "report.html"
            page = _write_page(reports, out_dir)
    except OSError as exc:
        where = exc.filename or out_dir
        print(f"clutch-report: outputs not written: {where}: {write_error_reason(exc)} "
              f"({exc.strerror or exc}); the report above is complete", file=sys.stderr)
        return EXIT_OUTPUT_FAILED
    except ImportError as exc:  # an install without the package's Python dependencies
        module = (exc.name or str(exc)).split(".")[0]
        print(f"clutch-report: {stage} not written: Python module {module!r} is missing "
              f"(install the dependencies: README, 'On a ROS 2 install'); written: "
              f"{', '.join(str(p) for p in written)}; the report above is complete",
              file=sys.stderr)
        return EXIT_OUTPUT_FAILED
    print(f"\nreport: {json_path}")
    for figure in written[1:]:
        print(f"figure: {figure}")
    if page is not None:
        print(f"page: {page}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
