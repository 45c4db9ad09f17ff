"""The report model: one recorded run judged (``analyse``) into a ``RunReport``.

``analyse(bag)`` streams the bag (``BagReader``) into the run's trace (``run_trace``) and
collects what the views show: the launch metrics (``metrics``), the gains in force at start
and every recorded change of the controller's parameters, the samples lost in gaps of
``seq``, damaged chunks, a clock that never advanced, and the rig's safe reactions during the
run. The views (``report_text``, ``report_plots``, ``html_report``) only read a
``RunReport``; nothing here draws or writes a file.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
from collections import Counter
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from clutch_analysis import progress
from clutch_analysis.metrics import LaunchMetrics, index_runs, launch_metrics
from clutch_analysis.run_trace import LabelledTable, ReportError, SampleGaps, trace_from_tables
from clutch_bag.bag import BagError, BagMessage, BagReader, parameters_of, typestore
from clutch_bag.edges import BagEdges, edges_of_rows
from clutch_msgs_config import interface as itf
from clutch_msgs_config.vehicle import VehicleParams

REPORT_TOPICS = (itf.STATE_TOPIC, itf.COMMAND_TOPIC, itf.CONTROLLER_STATUS_TOPIC,
                 itf.PARAMETER_EVENTS_TOPIC)
REPORT_TYPES = {  # what each topic's messages must be to be read
    itf.STATE_TOPIC: itf.FLOAT64_MULTI_ARRAY, itf.COMMAND_TOPIC: itf.FLOAT64_MULTI_ARRAY,
    itf.CONTROLLER_STATUS_TOPIC: itf.FLOAT64_MULTI_ARRAY,
    itf.PARAMETER_EVENTS_TOPIC: "rcl_interfaces/msg/ParameterEvent"}
PROGRESS_MIN = 100_000  # messages to read above which the report shows a progress bar
GAIN_PREFIXES = ("engine_pid.", "slip_pid.", "slip_reference.", "engine_speed_",
                 "clutch_rate_max", "lock_slip_threshold")
RECORDER_METADATA = "clutch_rig/recorder"   # the recorder's own counts (DDS sample loss)
KEEP = {  # the labels the trace takes from the controller's topics (the state keeps all)
    itf.COMMAND_TOPIC: ("seq", "engine_torque", "clutch_torque"),
    itf.CONTROLLER_STATUS_TOPIC: ("seq", "slip_speed_ref", "engine_speed_ref", "locked",
                                  "no_kill_limit"),
}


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
                      at_start: Mapping[str, Mapping[str, Any]] | None = None,
                      left_out: Counter[str] | None = None) -> list[dict[str, Any]]:
    """Parameter changes recorded on /parameter_events: time, node, name, value.

    A changed parameter is a change. A declared one (``new_parameters``: a node starting,
    or starting again) is a change only when its value differs from the value known for it
    (``at_start``, the recorder's reading of each node, then the events before it): the
    declarations of a node that started after the recorder are not changes of the run.
    An event whose bytes do not decode is left out (counted in ``left_out``)."""
    known = {node.strip("/"): dict(values) for node, values in (at_start or {}).items()}
    changes = []
    for message in messages:
        try:
            event = typestore().deserialize_cdr(message.data, message.msgtype)
            node = known.setdefault(str(event.node).strip("/"), {})
        except Exception:  # any decoder failure: bytes of no event
            if left_out is not None:
                left_out[f"does not decode as {message.msgtype}"] += 1
            continue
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
    # messages of the rig's topics no rig node publishes: topic -> reason -> count
    left_out: dict[str, dict[str, int]] = field(default_factory=dict)
    # the run's states the bag misses at its start, middle and end (plant seq and time)
    edges: BagEdges | None = None
    time_origin: float = 0.0      # plant time (s) of seq 0: where the metrics' times count
    partial: dict[str, str] = field(default_factory=dict)   # metric -> why it is partial

    def as_dict(self) -> dict[str, Any]:
        return {"bag": str(self.bag), "truncated": self.truncated, "problems": self.problems,
                "warnings": self.warnings, "message_counts": self.counts,
                "lost_samples": {k: v.as_dict() for k, v in self.lost.items()},
                "recorder": self.recorder, "safe_reactions": self.safe_reactions,
                "left_out": self.left_out,
                "edges": self.edges.as_dict() if self.edges is not None else None,
                "time_origin": self.time_origin, "partial_metrics": self.partial,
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


def analyse(path: str | Path) -> RunReport:
    """Stream one bag and judge its run (BagError / ReportError when it cannot)."""
    reader = BagReader(path, topics=REPORT_TOPICS)
    expected = reader.expected_counts()
    tables = {topic: LabelledTable(topic, keep=KEEP.get(topic),
                                   capacity=expected.get(topic, 0),
                                   seq_min=0.0 if topic == itf.STATE_TOPIC else -1.0)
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
        for table in tables.values():
            table.flush()
    except BagError:
        raise
    except Exception as exc:  # a rig topic's messages that do not decode as their type
        raise _undecodable(reader, exc) from None
    for table in tables.values():  # a topic none of whose messages decodes
        try:
            table.check_decoded()
        except ReportError as exc:
            raise ReportError(f"{reader.path}: {exc}") from None
    events_left_out: Counter[str] = Counter()
    try:
        trace, lost = trace_from_tables(tables[itf.STATE_TOPIC], tables[itf.COMMAND_TOPIC],
                                        tables[itf.CONTROLLER_STATUS_TOPIC])
        changes = parameter_changes(events, parameters_of(reader.metadata), events_left_out)
        reactions = safe_reactions(tables[itf.STATE_TOPIC].result()[0], trace,
                                   tables[itf.COMMAND_TOPIC])
    except ReportError:
        raise ReportError(f"{reader.path}: no {itf.STATE_TOPIC} messages"
                          + (f" of {REPORT_TYPES[itf.STATE_TOPIC]}" if foreign else "")
                          + f": not a clutch rig run (topics: "
                          f"{', '.join(sorted(reader.topics)) or 'none'})") from None
    except BagError:
        raise
    except Exception as exc:
        raise _undecodable(reader, exc) from None
    params = parameters_of(reader.metadata)
    plant = next((v for k, v in params.items() if k.endswith(itf.PLANT_NODE)), {})
    warnings = _clock_warnings(reader, trace) + safe_reaction_lines(
        reactions, lockstep=plant.get("time_mode") == "lockstep")
    controller = next((v for k, v in params.items() if k.endswith(itf.CONTROLLER_NODE)), {})
    vehicle = VehicleParams.from_values(plant or controller)
    state_log = tables[itf.STATE_TOPIC].result()[0]
    edges = _edges(trace, state_log, reader)
    origin = edges.origin if edges is not None else float(trace["time"][0])
    try:
        with np.errstate(all="ignore"):
            metrics = launch_metrics(trace, vehicle, engine_speed_min=float(
                controller.get("engine_speed_min", 90.0)), time_origin=origin)
    except (ValueError, ArithmeticError) as exc:
        why = "; ".join(warnings) or str(exc)
        raise ReportError(f"{reader.path}: cannot judge the run: {why}") from None
    metrics, partial = partial_metrics(metrics, edges, trace)
    if edges is not None:
        warnings[:0] = edges.lines()
    below = no_kill_note(trace, metrics)
    if below:
        warnings.append(below)
    gains = {k: v for k, v in controller.items() if k.startswith(GAIN_PREFIXES)}
    problems = list(reader.problems)
    problems += [f"{topic} carries {kind}, not {REPORT_TYPES[topic]}: left out"
                 for topic, kind in sorted(foreign.items())]
    left_out = {topic: dict(table.left_out) for topic, table in tables.items()
                if table.left_out}
    if events_left_out:
        left_out[itf.PARAMETER_EVENTS_TOPIC] = dict(events_left_out)
    problems += [f"{topic}: {n:,} message{'s' if n != 1 else ''} left out: {reason}"
                 for topic, reasons in left_out.items() for reason, n in reasons.items()]
    recorder = {k: _number(v) for k, v in reader.metadata.get(RECORDER_METADATA, {}).items()}
    return RunReport(bag=Path(path), truncated=reader.truncated, problems=problems,
                     counts=dict(reader.counts), metrics=metrics, gains=gains,
                     changes=[c for c in changes
                              if c["node"].endswith(itf.CONTROLLER_NODE)], trace=trace,
                     lost=lost, warnings=warnings, recorder=recorder,
                     safe_reactions=reactions, left_out=left_out, edges=edges,
                     time_origin=origin, partial=partial)


def _edges(trace: dict[str, np.ndarray], state_log: np.ndarray,
           reader: BagReader) -> BagEdges | None:
    """What the bag misses of the run, from the trace's seq and plant time."""
    seq, time = trace.get("seq"), trace.get("time")
    if seq is None or time is None or len(seq) != len(state_log) or not len(seq):
        return None
    return edges_of_rows(list(zip(seq.tolist(), time.tolist(), state_log.tolist(),
                                  strict=True)), reader)


START_METRICS = ("engine_speed_min", "stall_margin", "peak_slip_power", "stick_events",
                 "worst_lurch", "peak_jerk", "judder_frequency", "judder_amplitude")


def partial_metrics(metrics: LaunchMetrics, edges: BagEdges | None,
                    trace: Mapping[str, np.ndarray]) -> tuple[LaunchMetrics, dict[str, str]]:
    """The metrics without the values the bag cannot give (None: the energy when the start
    is missing, t_lock when the clutch was stuck from the first sample in the bag) and,
    by name, those computed over part of the run with why."""
    if edges is None:
        return metrics, {}
    partial: dict[str, str] = {}
    changes: dict[str, Any] = {}
    t_lock = metrics.t_lock
    if edges.start is not None:
        why = (f"the first {edges.start.samples:,} samples (t = {edges.start.first_time:.3f}-"
               f"{edges.start.last_time:.3f} s) are not in the bag")
        changes["dissipated_energy"] = None
        partial["dissipated_energy"] = f"n/a: {why}"
        for name in START_METRICS:
            partial[name] = f"partial: {why}"
        if t_lock is not None and t_lock <= edges.first_time - edges.origin + 1e-9:
            changes["t_lock"] = None
            partial["t_lock"] = f"n/a: stuck from the first sample in the bag; {why}"
    if edges.middle is not None and t_lock is not None and "seq" in trace:
        time, seq = trace["time"], trace["seq"]
        k = int(np.searchsorted(time, edges.origin + t_lock - 1e-9))
        if 0 < k < len(seq) and seq[k] - seq[k - 1] > 1:
            partial["t_lock"] = (f"partial: the lock-up lies in a gap of seq (t = "
                                 f"{time[k - 1]:.3f}-{time[k]:.3f} s): at or before this")
    if edges.middle is not None:
        why = (f"{edges.middle.samples:,} samples missing in {edges.middle.gaps:,} gaps "
               f"(t = {edges.middle.first_time:.3f}-{edges.middle.last_time:.3f} s)")
        if t_lock is None or edges.middle.first_time <= t_lock:
            partial.setdefault("dissipated_energy", f"partial (gaps bridged): {why}")
        for name in ("peak_slip_power", "peak_jerk"):
            partial.setdefault(name, f"partial: {why}")
    if edges.end is not None or not edges.end_known:
        why = (f"the bag ends at t = {edges.last_time:.3f} s" + (
            f", {edges.end.samples:,} samples before the run's end (t = "
            f"{edges.end.last_time:.3f} s)" if edges.end is not None else
            ", the run's end is unknown"))
        for name in ("t_lock", "locked", "accel_peak_to_peak", "peak_jerk"):
            partial.setdefault(name, f"partial: {why}")
        if t_lock is None:
            partial.setdefault("dissipated_energy", f"partial: {why}")
    return (dataclasses.replace(metrics, **changes) if changes else metrics), partial


def _undecodable(reader: BagReader, exc: Exception) -> ReportError:
    """The error of a bag whose rig messages do not decode as their type."""
    return ReportError(f"{reader.path}: cannot decode the rig's messages "
                       f"({type(exc).__name__}: {exc})")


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
