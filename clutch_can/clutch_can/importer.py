"""``clutch-import FILE.{asc,blf,mf4} [--dbc DBC] -o BAG [--map MAP.yaml]``: a bench's log as a
rig bag that ``clutch-report`` analyses like a rig run.

The bag (``clutch_bag.BagWriter``) holds ``/clutch_rig/state`` in the rig's layout (every
label of ``interface.STATE_FIELDS``) and, when the log has commands, ``/clutch_rig/command``;
log times are the samples' times. Where the signals come from: ``signal_map`` (the rig's DBC
names by default, a YAML map for a bench that names them otherwise). A state field the log
does not carry is NaN and named in one line (``slip_speed`` is derived: engine - clutch);
without engine, clutch and wheel speed and clutch torque there is no run (exit 2).

CAN logs (.asc, .blf; python-can's readers, decoded with cantools per ``--dbc``): a sample is
one frame of the message carrying ``engine_speed``, with the latest value of every other
mapped signal; a message of the same (or unknown) cycle time as the sample's that did not
arrive (or was refused) since the last sample makes that sample incomplete: left out,
counted. ``seq`` is the bench's sample counter (``SampleIndex``, unwrapped mod 2^16) or, when
unmapped, the samples counted from 0; ``time`` is the sample frame's timestamp from the log's
first frame. Every frame of a message with an ``E2E_DataID`` attribute is checked (AUTOSAR E2E
profile 2, ``e2e.E2EReceiver``): a bad CRC, a repeated counter or a counter jump refuses it,
counted by outcome; so is a value outside its signal's ``[min|max]``. Frames of ids the DBC
does not know, error and remote frames are counted and skipped; all of it is said in the
output. A command with mode other than run (1) is the rig's safe command (seq -1); a run
command's seq is its ``Command_SampleEcho`` unwrapped against the latest sample.

MF4 (asammdf): the channels by name (the rig's labels, as ``clutch-export`` writes them in the
group named ``/clutch_rig/state``, or the map's / DBC's signal names); time is the master
channel of the group holding ``engine_speed`` (none: exit 2); a channel of another group is
held (zero order) onto that time base. Parameters exported by ``clutch-export``
(``bag_parameters.yaml``) become the bag's parameter records again; ``--params FILE`` (a ros2
params file) gives them for a log without.

Bad input (no such file, a DBC or map that does not fit, a truncated .blf, an .mf4 without a
time channel or the needed channels, an existing BAG): one line on stderr, exit 2; the bag is
written to a hidden folder next to BAG and renamed at the end, so nothing half-written stays.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import shutil
import sys
import time as wall
from collections import Counter
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from clutch_can import signal_map as sm
from clutch_msgs_config import interface as itf
from clutch_msgs_config.config import ConfigError, load_yaml, read_yaml_file

EXIT_BAD_INPUT = 2
FORMATS = (".asc", ".blf", ".mf4")
INDEX_MODULO = 1 << 16
BAG_PARAMETERS_ATTACHMENT = "bag_parameters.yaml"   # what clutch_can.export attaches


class ImportError_(Exception):
    """Input that cannot be imported; ``str()`` is one line."""


@dataclass
class Imported:
    """A log read into the rig's layout."""

    source: Path
    state: np.ndarray                       # rows x STATE_LABELS
    command: np.ndarray                     # rows x COMMAND_LABELS
    command_time: np.ndarray                # s, per command row
    missing: list[str]                      # rig signals the log lacks
    counts: Counter[str] = field(default_factory=Counter)    # what was refused/skipped
    e2e: str = ""                           # what the E2E check covered
    parameters: dict[str, dict[str, Any]] = field(default_factory=dict)
    frames: int = 0                         # frames (or mf4 samples) read
    status: np.ndarray | None = None        # rows x CONTROLLER_STATUS_LABELS (.mf4 only)
    status_time: np.ndarray | None = None   # s, their log times


# --------------------------------------------------------------------------- DBC
def load_dbc(path: str | Path) -> Any:
    """cantools' database of ``path`` (ImportError_ with one line)."""
    import cantools

    path = Path(path)
    if not path.is_file():
        raise ImportError_(f"{path}: no such DBC file")
    try:
        return cantools.database.load_file(str(path), database_format="dbc", strict=True)
    except Exception as exc:  # cantools raises many kinds; each is the file's fault
        raise ImportError_(f"{path}: not a DBC cantools can load: "
                           f"{' '.join(str(exc).split())}") from None


def _dbc_has(db: Any):
    def has(message: str, signal: str) -> bool:
        try:
            return signal in {s.name for s in db.get_message_by_name(message).signals}
        except KeyError:
            return False
    return has


def _attribute(message: Any, name: str) -> Any:
    attrs = message.dbc.attributes if message.dbc is not None else {}
    return attrs[name].value if name in attrs else None


def unwrap(previous: int | None, index: int) -> int:
    """The sample count of a 16-bit ``index`` following ``previous`` (None: the first)."""
    if previous is None:
        return index
    return previous + (index - previous) % INDEX_MODULO


# --------------------------------------------------------------------------- CAN logs
def _reader(path: Path) -> Iterable[Any]:
    import can

    if path.suffix.lower() == ".blf":
        try:
            reader = can.BLFReader(str(path))
        except Exception as exc:  # python-can: a file that is no BLF (or cut in its header)
            raise ImportError_(f"{path}: not a BLF file python-can reads: "
                               f"{' '.join(str(exc).split()) or type(exc).__name__}") from None
        size = path.stat().st_size
        if reader.file_size == 0:
            raise ImportError_(f"{path}: truncated: its header states no file size (the "
                               "logger did not close it)")
        if size < reader.file_size:
            raise ImportError_(f"{path}: truncated: {size:,} of the {reader.file_size:,} "
                               "bytes its header states")
        return reader
    return can.ASCReader(str(path))


def read_can_log(path: Path, db: Any, given: dict[str, sm.MapEntry | None]) -> Imported:
    """Decode a CAN log per ``db`` and the map into the rig's layout (module doc)."""
    from clutch_can.e2e import E2EReceiver

    entries, missing = sm.resolve(given, _dbc_has(db), "DBC")
    lacking = [k for k in sm.REQUIRED if k not in entries]
    if lacking:
        raise ImportError_(f"the DBC lacks the needed signals for "
                           f"{', '.join(lacking)} (" + ", ".join(
                               given[k].name if given.get(k) else sm.DEFAULT_MAP[k]
                               for k in lacking) + "): map them with --map")
    sample_msg = entries["engine_speed"].message
    by_message: dict[str, list[sm.MapEntry]] = {}
    for entry in entries.values():
        by_message.setdefault(entry.message, []).append(entry)
    messages = {name: db.get_message_by_name(name) for name in by_message}
    by_id = {m.frame_id: (name, m) for name, m in messages.items()}
    known_ids = {m.frame_id for m in db.messages}
    receivers: dict[str, Any] = {}
    unprotected = []
    for name, message in messages.items():
        data_id = _attribute(message, "E2E_DataID")
        if isinstance(data_id, int) and 0 <= data_id <= 255:
            receivers[name] = E2EReceiver(data_id)
        else:
            unprotected.append(name)
    cycle = {name: _attribute(m, "GenMsgCycleTime") for name, m in messages.items()}
    fast = {name for name in messages if name != sample_msg and not any(
        e.key.startswith(sm.COMMAND_PREFIX) for e in by_message[name])
        and not (isinstance(cycle[name], int) and isinstance(cycle[sample_msg], int)
                 and cycle[name] > cycle[sample_msg])}
    limits = {e.key: messages[e.message].get_signal_by_name(e.signal) for e in entries.values()}
    state_idx = {label: i for i, label in enumerate(itf.STATE_LABELS)}
    held = dict.fromkeys(sm.KEYS, math.nan)
    arrived: set[str] = set()
    counts: Counter[str] = Counter()
    rows: list[list[float]] = []
    cmds: list[tuple[float, float, float]] = []
    cmd_times: list[float] = []
    t0: float | None = None
    seq: int | None = None
    last_index: int | None = None
    frames = 0
    try:
        for msg in _reader(path):
            frames += 1
            if t0 is None:
                t0 = float(msg.timestamp)
            if msg.is_error_frame:
                counts["error frames"] += 1
                continue
            if msg.is_remote_frame:
                counts["remote frames"] += 1
                continue
            hit = None if msg.is_extended_id else by_id.get(msg.arbitration_id)
            if hit is None:
                known = msg.arbitration_id in known_ids and not msg.is_extended_id
                counts["frames of messages not mapped" if known
                       else "unknown frames (ids not in the DBC)"] += 1
                continue
            name, message = hit
            data = bytes(msg.data)
            if len(data) != message.length:
                counts[f"{name}: wrong length"] += 1
                continue
            receiver = receivers.get(name)
            if receiver is not None:
                outcome = receiver.check(data)
                if not outcome.accepted:
                    counts[f"{name}: E2E {outcome.value}"] += 1
                    continue
            try:
                values = message.decode(data, decode_choices=False, scaling=True)
            except Exception:  # cantools: bytes that do not unpack
                counts[f"{name}: does not decode"] += 1
                continue
            bad = [e.signal for e in by_message[name]
                   if not _in_range(values[e.signal], limits[e.key])]
            if bad:
                counts[f"{name}: out of range"] += 1
                continue
            for e in by_message[name]:
                held[e.key] = float(e.convert(values[e.signal]))
            t = float(msg.timestamp) - t0
            if any(e.key.startswith(sm.COMMAND_PREFIX) for e in by_message[name]):
                cmds.append(_command(held, seq, last_index))
                cmd_times.append(t)
                continue
            if name != sample_msg:
                arrived.add(name)
                continue
            if fast - arrived:
                counts["incomplete samples (" + ", ".join(sorted(fast - arrived))
                       + " missing or refused)"] += 1
                arrived.clear()
                continue
            arrived.clear()
            if "seq" in entries:
                index = int(held["seq"])
                seq = unwrap(seq, index)
                last_index = index
            else:
                seq = 0 if seq is None else seq + 1
            row = [math.nan] * len(itf.STATE_LABELS)
            for key in sm.STATE_KEYS:
                if key in entries:
                    row[state_idx[key]] = held[key]
            row[state_idx["seq"]] = float(seq)
            row[state_idx["time"]] = t
            row[state_idx["slip_speed"]] = held["engine_speed"] - held["clutch_speed"]
            rows.append(row)
    except ImportError_:
        raise
    except Exception as exc:  # python-can on a damaged log line or object
        raise ImportError_(f"{path}: unreadable after {frames:,} frames: "
                           f"{' '.join(str(exc).split()) or type(exc).__name__}") from None
    e2e = (f"E2E checked on {', '.join(sorted(receivers)) or 'no message'}"
           + (f"; not E2E-protected in the DBC (not checked): {', '.join(sorted(unprotected))}"
              if unprotected else ""))
    return Imported(path, np.asarray(rows, float).reshape(-1, len(itf.STATE_LABELS)),
                    np.asarray(cmds, float).reshape(-1, 3), np.asarray(cmd_times, float),
                    missing, counts, e2e, frames=frames)


def _in_range(value: Any, signal: Any) -> bool:
    if not isinstance(value, int | float):
        return False
    lo, hi = signal.minimum, signal.maximum
    tol = abs(signal.scale) * 1e-6
    return (lo is None or value >= lo - tol) and (hi is None or value <= hi + tol)


def _command(held: dict[str, float], seq: int | None, last_index: int | None
             ) -> tuple[float, float, float]:
    """(seq, engine torque, clutch torque) of the command just decoded."""
    mode = held.get("command.mode", 1.0)
    if not math.isnan(mode) and int(mode) != 1:
        answer = -1.0
    elif seq is None:
        answer = -1.0      # before any sample: the controller's greeting
    elif math.isnan(held.get("command.seq", math.nan)):
        answer = float(seq)
    else:
        echo = int(held["command.seq"])
        index = last_index if last_index is not None else seq % INDEX_MODULO
        answer = float(seq - (index - echo) % INDEX_MODULO)
    return answer, held["command.engine_torque"], held["command.clutch_torque"]


# --------------------------------------------------------------------------- MF4
def read_mf4(path: Path, given: dict[str, sm.MapEntry | None], db: Any | None) -> Imported:
    """The rig's layout from an .mf4's channels (module doc)."""
    try:
        from asammdf import MDF

        mdf = MDF(str(path))
    except Exception as exc:  # asammdf raises many kinds on a file that is no MDF
        raise ImportError_(f"{path}: not an MDF file asammdf reads: "
                           f"{' '.join(str(exc).split()) or type(exc).__name__}") from None
    try:
        return _read_mdf(path, mdf, given, db)
    finally:
        mdf.close()


def _group_of(mdf: Any, topic: str) -> int | None:
    for i, group in enumerate(mdf.groups):
        if group.channel_group.acq_name == topic:
            return i
    return None


def _master(mdf: Any, group: int) -> int | None:
    """Index of the group's time master channel (None: it has none)."""
    for j, channel in enumerate(mdf.groups[group].channels):
        if channel.channel_type in (2, 3) and channel.sync_type == 1:
            return j
    return None


def _find(mdf: Any, names: Sequence[str], group: int | None) -> tuple[int, int] | None:
    """(group, index) of the first of ``names`` found (in ``group`` first)."""
    for name in names:
        where = mdf.channels_db.get(name, ())
        if group is not None:
            inside = [w for w in where if w[0] == group]
            if inside:
                return inside[0]
        if where and group is None:
            return where[0]
    for name in names:
        where = [w for w in mdf.channels_db.get(name, ()) if
                 _master(mdf, w[0]) != w[1]]
        if where:
            return where[0]
    return None


def _candidates(key: str, given: dict[str, sm.MapEntry | None]) -> list[str]:
    if key in given:
        entry = given[key]
        return [] if entry is None else [entry.signal, entry.name]
    label = key.removeprefix(sm.COMMAND_PREFIX)
    default = sm.DEFAULT_MAP.get(key, "")
    return [label, default.split(".", 1)[-1], default] if default else [label]


def _read_mdf(path: Path, mdf: Any, given: dict[str, sm.MapEntry | None], db: Any | None
              ) -> Imported:
    state_group = _group_of(mdf, itf.STATE_TOPIC)
    command_group = _group_of(mdf, itf.COMMAND_TOPIC)
    found: dict[str, tuple[int, int]] = {}
    for key in sm.KEYS:
        is_cmd = key.startswith(sm.COMMAND_PREFIX)
        own = command_group if is_cmd else state_group
        names = _candidates(key, given)
        if is_cmd and own is None and key not in given:
            names = names[1:]    # a plain label (engine_torque) is the state's, not the command's
        where = _find(mdf, names, own)
        if where is not None and is_cmd and own is None and where[0] == state_group:
            where = None
        if where is None and key in given and given[key] is not None:
            raise ImportError_(f"{path}: the map names {given[key].name} for {key}, which the "
                               "file has no channel of")
        if where is not None:
            found[key] = where
    lacking = [k for k in sm.REQUIRED if k not in found]
    if lacking:
        raise ImportError_(f"{path}: no channels for the needed signals "
                           f"{', '.join(lacking)} (looked for "
                           + "; ".join(f"{k}: {' or '.join(_candidates(k, given))}"
                                       for k in lacking) + ")")
    group = found["engine_speed"][0]
    master = _master(mdf, group)
    if master is None:
        raise ImportError_(f"{path}: no time channel (the group of engine_speed has no time "
                           "master channel)")
    time = np.asarray(mdf.get_master(group), float)
    if len(time) < 2 or not np.all(np.isfinite(time)):
        raise ImportError_(f"{path}: the time channel holds {len(time)} samples"
                           + ("" if len(time) < 2 else ", not all finite"))
    entries = {**sm.default_entries(), **{k: v for k, v in given.items() if v is not None}}

    def values(key: str, base: np.ndarray, base_group: int) -> np.ndarray:
        g, j = found[key]
        signal = mdf.get(group=g, index=j, raw=False)
        samples = np.asarray(signal.samples, float)
        entry = entries.get(key)
        if entry is not None and key in given:
            samples = entry.convert(samples)
        if g == base_group and len(samples) == len(base):
            return samples
        at = np.searchsorted(np.asarray(signal.timestamps, float), base, side="right") - 1
        out = np.full(len(base), np.nan)
        ok = at >= 0
        out[ok] = samples[at[ok]]
        return out

    state = np.full((len(time), len(itf.STATE_LABELS)), np.nan)
    idx = {label: i for i, label in enumerate(itf.STATE_LABELS)}
    for key in sm.STATE_KEYS:
        if key in found:
            state[:, idx[key]] = values(key, time, group)
    state[:, idx["time"]] = time
    if "seq" in found:
        raw = state[:, idx["seq"]]
        if np.nanmax(raw, initial=0) < INDEX_MODULO and found["seq"][0] != state_group:
            seq = np.cumsum(np.concatenate([[raw[0]], np.mod(np.diff(raw), INDEX_MODULO)]))
            state[:, idx["seq"]] = seq
    else:
        state[:, idx["seq"]] = np.arange(len(time), dtype=float)
    state[:, idx["slip_speed"]] = state[:, idx["engine_speed"]] - state[:, idx["clutch_speed"]]
    missing = [k for k in sm.KEYS if k not in found
               and not (k == "command.mode" and command_group is not None)]   # seq says it
    command = np.zeros((0, 3))
    command_time = np.zeros(0)
    if "command.engine_torque" in found and "command.clutch_torque" in found:
        cgroup = found["command.engine_torque"][0]
        if _master(mdf, cgroup) is not None:
            ctime = np.asarray(mdf.get_master(cgroup), float)
            if command_group is not None and "log_time" in mdf.channels_db:
                lt = [w for w in mdf.channels_db["log_time"] if w[0] == cgroup]
                if lt:
                    ctime = np.asarray(mdf.get(group=lt[0][0], index=lt[0][1]).samples, float)
            eng = values("command.engine_torque", ctime, cgroup)
            clu = values("command.clutch_torque", ctime, cgroup)
            if "command.seq" in found and command_group is not None:
                seq = values("command.seq", ctime, cgroup)
            else:
                seq = _mf4_answers(found, values, ctime, cgroup, state, idx)
            command = np.column_stack([seq, eng, clu])
            command_time = ctime
    log_time = None
    if state_group is not None and "log_time" in mdf.channels_db:
        lt = [w for w in mdf.channels_db["log_time"] if w[0] == state_group]
        if lt and state_group == group:
            log_time = np.asarray(mdf.get(group=lt[0][0], index=lt[0][1]).samples, float)
    parameters = _attached_parameters(mdf)
    status = _status_rows(mdf)
    imported = Imported(path, state, command, command_time, missing,
                        e2e="E2E: not checked (an .mf4 holds decoded values, not frames)",
                        parameters=parameters, frames=len(time))
    imported.state_log_time = log_time   # type: ignore[attr-defined]
    if status is not None:
        imported.status, imported.status_time = status
    return imported


def _status_rows(mdf: Any) -> tuple[np.ndarray, np.ndarray] | None:
    """(rows x CONTROLLER_STATUS_LABELS, log times in s) of the controller status group
    ``clutch-export`` writes (None: the file has none, or not every label)."""
    group = _group_of(mdf, itf.CONTROLLER_STATUS_TOPIC)
    if group is None or _master(mdf, group) is None:
        return None
    names = {c.name: j for j, c in enumerate(mdf.groups[group].channels)}
    time = np.asarray(mdf.get_master(group), float)
    columns = []
    for label in itf.CONTROLLER_STATUS_LABELS:
        if label == "time":
            columns.append(time)
        elif label in names:
            columns.append(np.asarray(mdf.get(group=group, index=names[label]).samples, float))
        else:
            return None
    log = (np.asarray(mdf.get(group=group, index=names["log_time"]).samples, float)
           if "log_time" in names else time)
    return np.column_stack(columns), log


def _mf4_answers(found, values, ctime, cgroup, state, idx) -> np.ndarray:
    """The seq each command of a bench's .mf4 answers: safe (-1) unless mode is run; the
    echo unwrapped against the latest sample, else the latest sample's seq."""
    s_time, s_seq = state[:, idx["time"]], state[:, idx["seq"]]
    at = np.clip(np.searchsorted(s_time, ctime, side="right") - 1, 0, len(s_time) - 1)
    latest = s_seq[at]
    seq = latest.copy()
    if "command.seq" in found:
        echo = values("command.seq", ctime, cgroup)
        seq = latest - np.mod(np.mod(latest, INDEX_MODULO) - echo, INDEX_MODULO)
    if "command.mode" in found:
        mode = values("command.mode", ctime, cgroup)
        seq[mode != 1] = -1.0
    seq[ctime < s_time[0]] = -1.0
    return seq


def _attached_parameters(mdf: Any) -> dict[str, dict[str, Any]]:
    for i, attachment in enumerate(mdf.attachments):
        if str(attachment.file_name) == BAG_PARAMETERS_ATTACHMENT:
            with contextlib.suppress(Exception):
                data = mdf.extract_attachment(i)[0]
                doc = load_yaml(bytes(data).decode())  # bounded work, as a parameter file
                params = doc.get("parameters") if isinstance(doc, dict) else None
                if isinstance(params, dict):
                    return {str(k): dict(v) for k, v in params.items() if isinstance(v, dict)}
    return {}


def params_file_parameters(path: str | Path) -> dict[str, dict[str, Any]]:
    """Parameters per node of a ros2 params file (names flattened with dots)."""
    path = Path(path)
    try:  # UTF-8, bounded size, depth and aliases, as the nodes read it
        doc = read_yaml_file(path)
    except ConfigError as exc:
        raise ImportError_(f"not a readable params file: {exc}") from None
    out: dict[str, dict[str, Any]] = {}
    if not isinstance(doc, dict):
        raise ImportError_(f"{path}: not a ros2 params file (node: ros__parameters: ...)")
    for node, section in doc.items():
        params = section.get("ros__parameters") if isinstance(section, dict) else None
        if isinstance(params, dict):
            flat: dict[str, Any] = {}
            _flatten(params, "", flat)
            out[str(node).strip("/")] = flat
    return out


def _flatten(tree: dict[str, Any], prefix: str, out: dict[str, Any]) -> None:
    for key, value in tree.items():
        if isinstance(value, dict):
            _flatten(value, f"{prefix}{key}.", out)
        else:
            out[f"{prefix}{key}"] = value


# --------------------------------------------------------------------------- the bag
def write_bag(imported: Imported, target: Path, source_note: str) -> dict[str, int]:
    """Write the imported run as a bag at ``target`` (through a hidden folder renamed at the
    end); messages per topic."""
    from clutch_bag.bag import BagWriter, qos_dict, typestore
    from clutch_msgs_config.serialized import MultiArrayCodec

    tmp = target.with_name(f".{target.name}.{os.getpid()}.partial")
    shutil.rmtree(tmp, ignore_errors=True)
    store = typestore()

    def codec_of(labels: Sequence[str]) -> MultiArrayCodec:
        cls = store.types
        dim = cls["std_msgs/msg/MultiArrayDimension"](label=",".join(labels), size=len(labels),
                                                      stride=len(labels))
        layout = cls["std_msgs/msg/MultiArrayLayout"](dim=[dim], data_offset=0)
        probe = cls["std_msgs/msg/Float64MultiArray"](
            layout=layout, data=np.arange(len(labels), dtype=np.float64) + 0.25)
        raw = bytes(store.serialize_cdr(probe, itf.FLOAT64_MULTI_ARRAY))
        codec = MultiArrayCodec.of_sample(raw, len(labels))
        if codec is None:
            raise ImportError_("the type store's CDR of a Float64MultiArray is not as expected")
        return codec

    counts = {itf.STATE_TOPIC: 0, itf.COMMAND_TOPIC: 0}
    status = imported.status if imported.status is not None else np.zeros((0, 0))
    try:
        with BagWriter(tmp, file_stem=target.name,
                       custom_data={"imported_from": str(imported.source),
                                    "imported_by": "clutch-import", "map": source_note}) as bag:
            bag.add_topic(itf.STATE_TOPIC, itf.FLOAT64_MULTI_ARRAY, [qos_dict(depth=1000)])
            if len(imported.command):
                bag.add_topic(itf.COMMAND_TOPIC, itf.FLOAT64_MULTI_ARRAY,
                              [qos_dict(depth=1000)])
            if len(status):
                bag.add_topic(itf.CONTROLLER_STATUS_TOPIC, itf.FLOAT64_MULTI_ARRAY,
                              [qos_dict(depth=1000)])
                counts[itf.CONTROLLER_STATUS_TOPIC] = 0
            for node, values in imported.parameters.items():
                bag.add_parameters(node, values)
            state_codec = codec_of(itf.STATE_LABELS)
            command_codec = codec_of(itf.COMMAND_LABELS)
            s_time = imported.state[:, itf.STATE_INDEX["time"]]
            s_log = getattr(imported, "state_log_time", None)
            s_ns = _ns(s_log if s_log is not None and len(s_log) == len(s_time) else s_time)
            c_ns = _ns(imported.command_time)
            st_ns = _ns(imported.status_time) if len(status) else np.zeros(0, np.int64)
            status_codec = codec_of(itf.CONTROLLER_STATUS_LABELS) if len(status) else None
            parts = ((itf.STATE_TOPIC, imported.state, state_codec, s_ns),
                     (itf.COMMAND_TOPIC, imported.command, command_codec, c_ns),
                     (itf.CONTROLLER_STATUS_TOPIC, status, status_codec, st_ns))
            which = np.concatenate([np.full(len(p[3]), i) for i, p in enumerate(parts)])
            index = np.concatenate([np.arange(len(p[3])) for p in parts])
            order = np.argsort(np.concatenate([p[3] for p in parts]), kind="stable")
            for k in order:
                topic, rows, codec, ns = parts[which[k]]
                i = index[k]
                bag.write(topic, int(ns[i]), codec.pack(rows[i].tolist()))
                counts[topic] += 1
        if bag.error is not None:
            raise bag.error
        os.replace(tmp, target)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return counts


def _ns(seconds: np.ndarray) -> np.ndarray:
    return np.maximum(np.round(np.asarray(seconds, float) * 1e9), 0).astype(np.int64)


# --------------------------------------------------------------------------- command
def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="clutch-import", description="Turn a bench's log (.asc, .blf, .mf4) into a rig "
        "bag that clutch-report analyses.")
    parser.add_argument("log", help="FILE.asc, FILE.blf or FILE.mf4")
    parser.add_argument("--dbc", help="the bench's DBC (needed for .asc/.blf; for .mf4 only "
                        "to check the map)")
    parser.add_argument("-o", "--output", required=True, help="the bag folder to write "
                        "(must not exist)")
    parser.add_argument("--map", help="YAML signal map: rig signal -> bench Message.Signal "
                        "(docs/can.md, 'Export and import')")
    parser.add_argument("--params", help="a ros2 params file whose parameters go into the "
                        "bag (the run's params.yaml)")
    return parser


def run_import(options: argparse.Namespace) -> tuple[Imported, dict[str, int]]:
    source = Path(options.log)
    target = Path(options.output)
    suffix = source.suffix.lower()
    if suffix not in FORMATS:
        raise ImportError_(f"{source}: unknown format {source.suffix or '(none)'!r} "
                           f"({', '.join(FORMATS)})")
    if not source.is_file():
        raise ImportError_(f"{source}: no such file")
    if target.exists():
        raise ImportError_(f"{target}: exists already, not overwriting")
    if not target.parent.is_dir():
        raise ImportError_(f"{target.parent}: no such folder")
    try:
        given = sm.load_map(options.map)
    except sm.SignalMapError as exc:
        raise ImportError_(str(exc)) from None
    db = load_dbc(options.dbc) if options.dbc else None
    try:
        if suffix == ".mf4":
            if db is not None:
                sm.resolve(given, _dbc_has(db), f"DBC {options.dbc}")
            imported = read_mf4(source, given, db)
        else:
            if db is None:
                raise ImportError_(f"{source}: a CAN log needs --dbc (the bench's DBC)")
            imported = read_can_log(source, db, given)
    except sm.SignalMapError as exc:
        raise ImportError_(f"{exc} ({options.dbc})") from None
    if len(imported.state) < 2:
        raise ImportError_(f"{source}: {len(imported.state)} complete samples: no run "
                           "(what was refused: " + (", ".join(
                               f"{n:,} {w}" for w, n in sorted(imported.counts.items()))
                               or "nothing") + ")")
    if options.params:
        imported.parameters = params_file_parameters(options.params)
    note = str(options.map) if options.map else "default (the rig's DBC names)"
    counts = write_bag(imported, target, note)
    return imported, counts


def main(argv: Sequence[str] | None = None) -> int:
    options = build_parser().parse_args(argv)
    start = wall.perf_counter()
    try:
        imported, counts = run_import(options)
    except ImportError_ as exc:
        print(f"clutch-import: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except OSError as exc:
        print(f"clutch-import: {options.output}: not written: {exc.strerror or exc}",
              file=sys.stderr)
        return 1
    except Exception as exc:  # clutch_bag's BagError / BagWriteError: one line
        if type(exc).__name__ not in ("BagError", "BagWriteError"):
            raise
        print(f"clutch-import: {options.output}: not written: {exc}", file=sys.stderr)
        return 1
    seconds = wall.perf_counter() - start
    messages = sum(counts.values())
    status = counts.get(itf.CONTROLLER_STATUS_TOPIC)
    print(f"clutch-import: {options.output}: {counts[itf.STATE_TOPIC]:,} states, "
          f"{counts[itf.COMMAND_TOPIC]:,} commands"
          + (f", {status:,} controller status" if status is not None else "")
          + f" from {imported.frames:,} "
          f"{'samples' if imported.source.suffix.lower() == '.mf4' else 'frames'} of "
          f"{imported.source} in {seconds:.2f} s ({messages / max(seconds, 1e-9):,.0f} "
          "messages/s)")
    if imported.missing:
        state_missing = [k for k in imported.missing if not k.startswith(sm.COMMAND_PREFIX)]
        print("clutch-import: not in the log: " + ", ".join(imported.missing)
              + (f" (the state's {', '.join(state_missing)}: NaN)" if state_missing else ""))
    print(f"clutch-import: {imported.e2e}")
    if imported.counts:
        print("clutch-import: refused or skipped: " + ", ".join(
            f"{n:,} {what}" for what, n in sorted(imported.counts.items())))
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
