"""``clutch-export BAG -o FILE.{mf4,asc,blf}``: a recorded run as ASAM MDF4 or a Vector CAN log.

``.mf4`` (asammdf): one channel group per labelled topic (``/clutch_rig/state``,
``/clutch_rig/command``, ``/clutch_rig/controller_status``; the group's acquisition name is
the topic), every label a float64 channel with the unit and meaning of
``interface.STATE_FIELDS`` / ``COMMAND_FIELDS`` / ``CONTROLLER_STATUS_FIELDS``, plus
``log_time`` (s, the bag's log time). The master channel ``time`` is the plant's sample time:
the state's ``time``; a command's is the time of the state it answers (its ``seq``), a safe
command's (seq -1) the time of the last state logged before it. The run's parameters go in as
attachments: ``params.yaml`` of the run folder (when the bag sits in one) and
``bag_parameters.yaml`` (the parameters per node and custom data of the bag's metadata); the
header comment says what the file holds.

``.asc`` / ``.blf`` (python-can's writers): the run as the frames of the rig's DBC
(``codec.RigCodec``): per state sample ``RigThermal`` (every GenMsgCycleTime of it, i.e. every
10th sample at 1 kHz, before the sample's frames), ``RigTorques`` + ``RigSpeeds``, then the
commands answering that sample (``RigCommand``; a safe command is mode 0), each timestamped with
the sample's time. A value the DBC cannot carry is refused by the codec: that sample's (or
command's) frames are left out and counted, never clipped.

Output goes to a hidden temporary file next to ``FILE`` and is renamed onto it at the end:
on any error nothing (half-)written is left. Bad input gets one line on stderr, exit 2.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import sys
import time as wall
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from clutch_bag.bag import BagError, BagReader, parameters_of, typestore
from clutch_msgs_config import interface as itf
from clutch_msgs_config.serialized import MultiArrayCodec

EXIT_BAD_INPUT = 2
EXIT_WRITE_FAILED = 1
TOPICS = (itf.STATE_TOPIC, itf.COMMAND_TOPIC, itf.CONTROLLER_STATUS_TOPIC)
FIELDS = {itf.STATE_TOPIC: itf.STATE_FIELDS, itf.COMMAND_TOPIC: itf.COMMAND_FIELDS,
          itf.CONTROLLER_STATUS_TOPIC: itf.CONTROLLER_STATUS_FIELDS}
PARAMS_ATTACHMENT = "params.yaml"
BAG_PARAMETERS_ATTACHMENT = "bag_parameters.yaml"
FORMATS = (".mf4", ".asc", ".blf")


class ExportError(Exception):
    """Input that cannot be exported; ``str()`` is one line."""


@dataclass
class Table:
    """The rows of one labelled topic: labels, rows (n x labels) and log times (ns)."""

    topic: str
    labels: tuple[str, ...] = ()
    rows: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    log_ns: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    left_out: Counter[str] = field(default_factory=Counter)

    def column(self, label: str) -> np.ndarray:
        return self.rows[:, self.labels.index(label)]

    def __len__(self) -> int:
        return len(self.rows)


@dataclass
class RunData:
    """What a bag holds of a run for export."""

    bag: Path
    tables: dict[str, Table]
    parameters: dict[str, dict[str, Any]]
    custom_data: dict[str, str]
    params_yaml: str | None          # the run folder's params.yaml, when next to the bag
    messages: int                    # messages read of TOPICS


def _labels(raw: bytes, msgtype: str) -> tuple[str, ...] | None:
    try:
        msg = typestore().deserialize_cdr(raw, msgtype)
        labels = itf.labels_of(msg.layout.dim[0].label) if msg.layout.dim else ()
    except Exception:  # bytes of no Float64MultiArray
        return None
    return labels if labels and len(msg.data) == len(labels) else None


def _table(topic: str, raws: list[bytes], times: list[int], msgtype: str) -> Table:
    """Decode one topic's messages: the layout most of them share, the others left out."""
    table = Table(topic)
    if not raws:
        return table
    for raw in raws[:50]:
        labels = _labels(raw, msgtype)
        if labels:
            break
    else:
        table.left_out["no labelled layout"] += len(raws)
        return table
    codec = MultiArrayCodec.of_sample(raw, len(labels))
    table.labels = labels
    rows, ok = (codec.rows([r for r in raws if len(r) == codec.length])
                if codec is not None else (np.zeros((0, len(labels))), np.zeros(0, bool)))
    same = np.fromiter((len(r) == codec.length for r in raws), bool, len(raws)) \
        if codec is not None else np.zeros(len(raws), bool)
    keep = np.zeros(len(raws), bool)
    keep[np.flatnonzero(same)[ok]] = True
    out = np.zeros((len(raws), len(labels)))
    out[keep] = rows
    for i in np.flatnonzero(~keep):   # another byte layout: decode it, same labels only
        if _labels(raws[i], msgtype) == labels:
            msg = typestore().deserialize_cdr(raws[i], msgtype)
            out[i] = np.asarray(msg.data, float)
            keep[i] = True
        else:
            table.left_out["another layout than the run's"] += 1
    table.rows = out[keep]
    table.log_ns = np.asarray(times, np.int64)[keep]
    return table


def read_run(bag: str | Path) -> RunData:
    """The labelled topics, parameters and run folder's params.yaml of a bag (ExportError)."""
    bag = Path(bag)
    if not bag.exists():
        raise ExportError(f"{bag}: no such bag")
    try:
        reader = BagReader(bag, topics=TOPICS)
        raws: dict[str, list[bytes]] = {t: [] for t in TOPICS}
        times: dict[str, list[int]] = {t: [] for t in TOPICS}
        types: dict[str, str] = {}
        for m in reader.messages():
            if m.msgtype != itf.FLOAT64_MULTI_ARRAY:
                continue
            raws[m.topic].append(m.data)
            times[m.topic].append(m.log_time_ns)
            types[m.topic] = m.msgtype
    except BagError as exc:
        raise ExportError(str(exc)) from None
    tables = {t: _table(t, raws[t], times[t], types.get(t, itf.FLOAT64_MULTI_ARRAY))
              for t in TOPICS}
    state = tables[itf.STATE_TOPIC]
    if not len(state):
        raise ExportError(f"{bag}: no labelled {itf.STATE_TOPIC} messages: not a clutch rig "
                          "run")
    if "time" not in state.labels:
        raise ExportError(f"{bag}: its {itf.STATE_TOPIC} has no time column (labels: "
                          f"{', '.join(state.labels)})")
    folder = bag if bag.is_dir() else bag.parent
    params = folder.parent / "params.yaml"
    params_yaml = None
    if params.is_file():
        with contextlib.suppress(OSError, UnicodeDecodeError):
            params_yaml = params.read_text()
    custom = dict(reader.info.custom_data) if reader.info is not None else {}
    return RunData(bag, tables, parameters_of(reader.metadata), custom, params_yaml,
                   sum(len(raws[t]) for t in TOPICS))


def sample_times(run: RunData, table: Table) -> np.ndarray:
    """The plant sample time (s) of each row of ``table``: the state's own ``time``; an
    answer's, the time of the state its ``seq`` names, else (a safe command, seq -1) of the
    last state logged at or before it (the first state's for one before any)."""
    state = run.tables[itf.STATE_TOPIC]
    s_time = state.column("time")
    if table is state:
        return s_time.copy()
    if "time" in table.labels:
        return table.column("time").copy()
    out = np.empty(len(table))
    order = np.argsort(state.log_ns, kind="stable")
    before = np.clip(np.searchsorted(state.log_ns[order], table.log_ns, side="right") - 1,
                     0, len(state) - 1)
    out[:] = s_time[order][before]
    if "seq" in table.labels and "seq" in state.labels:
        s_seq = state.column("seq")
        uniq, first = np.unique(s_seq, return_index=True)
        seq = table.column("seq")
        at = np.clip(np.searchsorted(uniq, seq), 0, max(len(uniq) - 1, 0))
        hit = (seq >= 0) & (uniq[at] == seq) if len(uniq) else np.zeros(len(seq), bool)
        out[hit] = s_time[first[at[hit]]]
    return out


# --------------------------------------------------------------------------- MF4
def _header_comment(run: RunData) -> str:
    from xml.sax.saxutils import escape

    state = run.tables[itf.STATE_TOPIC]
    text = (f"clutch rig run exported from the bag {run.bag.resolve()} by clutch-export: "
            f"{len(state)} state samples, t = {state.column('time')[0]:.6f}-"
            f"{state.column('time')[-1]:.6f} s (plant sample time). Channel groups: "
            f"{', '.join(t for t in TOPICS if len(run.tables[t]))}. Parameters: attachments "
            f"{BAG_PARAMETERS_ATTACHMENT} (the bag's metadata)"
            + (f" and {PARAMS_ATTACHMENT} (the run folder's)" if run.params_yaml else ""))
    props = "".join(f'<e name="{escape(k)}">{escape(v)}</e>'
                    for k, v in sorted(run.custom_data.items()))
    return (f"<HDcomment><TX>{escape(text)}</TX><common_properties>{props}"
            "</common_properties></HDcomment>")


def write_mf4(run: RunData, path: Path) -> int:
    """Write the run as MDF 4.10 to ``path``; the number of messages exported."""
    from asammdf import MDF, Signal

    mdf = MDF(version="4.10")
    mdf.header.comment = _header_comment(run)
    mdf.header.project = "clutch rig"
    mdf.header.subject = run.bag.name
    exported = 0
    for topic in TOPICS:
        table = run.tables[topic]
        if not len(table):
            continue
        t = sample_times(run, table)
        meaning = {f.label: f for f in FIELDS[topic]}
        signals = []
        for j, label in enumerate(table.labels):
            if label == "time":
                continue   # the master channel
            spec = meaning.get(label)
            signals.append(Signal(np.ascontiguousarray(table.rows[:, j]), t, name=label,
                                  unit=spec.unit if spec else "",
                                  comment=spec.meaning if spec else "not in the contract"))
        signals.append(Signal(table.log_ns * 1e-9, t, name="log_time", unit="s",
                              comment="the bag's log time of the message"))
        mdf.append(signals, acq_name=topic, comment=f"{topic}: "
                   f"{len(table)} messages; master time = plant sample time (s)")
        exported += len(table)
    mdf.attach(yaml.safe_dump({"bag": str(run.bag), "custom_data": run.custom_data,
                               "parameters": run.parameters}, sort_keys=True).encode(),
               file_name=BAG_PARAMETERS_ATTACHMENT, comment="parameters per node in force at "
               "the start (the bag's metadata records) and its custom data",
               mime="application/x-yaml")
    if run.params_yaml is not None:
        mdf.attach(run.params_yaml.encode(), file_name=PARAMS_ATTACHMENT,
                   comment="the run folder's params.yaml (ros2 --params-file)",
                   mime="application/x-yaml")
    mdf.save(str(path), overwrite=True)
    mdf.close()
    return exported


# --------------------------------------------------------------------------- CAN
@dataclass
class CanExport:
    frames: int = 0
    messages: int = 0                       # bag messages exported
    refused: Counter[str] = field(default_factory=Counter)   # what -> count


def _flag(value: float) -> bool:
    return bool(value > 0.5)


def can_frames(run: RunData, codec: Any, out: CanExport):
    """The run's frames in order (python-can messages with the sample time), ``out``
    counting what the codec refuses."""
    from clutch_can.codec import BenchSample, Command, FrameError, Thermal

    state = run.tables[itf.STATE_TOPIC]
    need = ("seq", "engine_speed", "clutch_speed", "wheel_speed", "clutch_torque",
            "wheel_torque", "clutch_stuck", "engine_stalled", "commands_stale",
            "plate_temperature", "engine_torque", "clutch_capacity")
    lacking = [n for n in need if n not in state.labels]
    if lacking:
        raise ExportError(f"{run.bag}: its state lacks {', '.join(lacking)}: no CAN frames "
                          "of it")
    cols = {n: state.column(n) for n in need}
    s_time = state.column("time")
    period = float(np.median(np.diff(s_time))) if len(s_time) > 1 else 1e-3
    thermal_every = max(1, round(codec.cycle_times["RigThermal"] / period)) if period > 0 \
        else 1
    command = run.tables[itf.COMMAND_TOPIC]
    attach: dict[int, list[int]] = {}
    if len(command) and {"seq", "engine_torque", "clutch_torque"} <= set(command.labels):
        c_seq = command.column("seq")
        c_eng, c_clu = command.column("engine_torque"), command.column("clutch_torque")
        order = np.argsort(state.log_ns, kind="stable")
        before = np.searchsorted(state.log_ns[order], command.log_ns, side="right") - 1
        s_seq = cols["seq"]
        uniq, first = np.unique(s_seq, return_index=True)
        at = np.clip(np.searchsorted(uniq, c_seq), 0, len(uniq) - 1)
        for k in range(len(command)):
            if c_seq[k] >= 0 and uniq[at[k]] == c_seq[k]:
                i = int(first[at[k]])
            else:
                i = int(order[before[k]]) if before[k] >= 0 else -1
            attach.setdefault(i, []).append(k)
    else:
        c_seq = c_eng = c_clu = np.zeros(0)

    def commands(i: int, t: float):
        for k in attach.get(i, ()):
            safe = c_seq[k] < 0
            try:
                msg = codec.encode_command(Command(
                    0 if safe else 1, float(c_eng[k]), float(c_clu[k]),
                    0 if safe else int(c_seq[k]) % 65536))
            except FrameError as exc:
                out.refused[f"command: {exc.kind}"] += 1
                continue
            msg.timestamp = t
            out.messages += 1
            yield msg

    yield from commands(-1, float(s_time[0]))
    for i in range(len(state)):
        t = float(s_time[i])
        seq = cols["seq"][i]
        if not (np.isfinite(seq) and seq >= 0):
            out.refused["state: seq not a sample index"] += 1
            yield from commands(i, t)
            continue
        seq = int(seq)
        if seq % thermal_every == 0:
            try:
                msg = codec.encode_thermal(Thermal(float(cols["plate_temperature"][i]),
                                                   float(cols["engine_torque"][i]),
                                                   float(cols["clutch_capacity"][i])))
                msg.timestamp = t
                yield msg
            except FrameError as exc:
                out.refused[f"thermal: {exc.kind}"] += 1
        try:
            frames = codec.encode_bench_sample(BenchSample(
                seq % 65536, float(cols["engine_speed"][i]), float(cols["clutch_speed"][i]),
                float(cols["wheel_speed"][i]), float(cols["clutch_torque"][i]),
                float(cols["wheel_torque"][i]), _flag(cols["clutch_stuck"][i]),
                _flag(cols["engine_stalled"][i]), _flag(cols["commands_stale"][i])))
        except FrameError as exc:
            out.refused[f"state: {exc.kind}"] += 1
        else:
            out.messages += 1
            for msg in frames:
                msg.timestamp = t
                yield msg
        yield from commands(i, t)


def write_can(run: RunData, path: Path, suffix: str, dbc: str | None = None) -> CanExport:
    """Write the run as CAN frames to ``path`` (an .asc or .blf by ``suffix``)."""
    import can

    from clutch_can.codec import RigCodec

    codec = RigCodec(dbc)
    writer_class = can.ASCWriter if suffix == ".asc" else can.BLFWriter
    out = CanExport()
    writer = writer_class(str(path))
    try:
        for msg in can_frames(run, codec, out):
            writer.on_message_received(msg)
            out.frames += 1
    finally:
        writer.stop()
    return out


# --------------------------------------------------------------------------- command
def temporary_next_to(target: Path) -> Path:
    """A hidden temporary path beside ``target`` with the same suffix."""
    return target.with_name(f".{target.stem}.{os.getpid()}.partial{target.suffix}")


def write_atomically(target: Path, write: Callable[[Path], Any]) -> Any:
    """``write(tmp)`` then rename ``tmp`` onto ``target``; on any error ``tmp`` goes."""
    tmp = temporary_next_to(target)
    try:
        result = write(tmp)
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise
    return result


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="clutch-export", description="Export a recorded run as ASAM MDF4 (.mf4) or as the "
        "rig's CAN frames in a Vector log (.asc, .blf).")
    parser.add_argument("bag", help="bag folder (or .mcap file)")
    parser.add_argument("-o", "--output", required=True, help="FILE.mf4, FILE.asc or FILE.blf")
    parser.add_argument("--dbc", help="for .asc/.blf: a DBC carrying the rig's frames "
                        "(default: the shipped clutch_rig.dbc)")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    options = build_parser().parse_args(argv)
    target = Path(options.output)
    suffix = target.suffix.lower()
    if suffix not in FORMATS:
        print(f"clutch-export: {target}: unknown format {target.suffix or '(none)'!r} "
              f"({', '.join(FORMATS)})", file=sys.stderr)
        return EXIT_BAD_INPUT
    if not target.parent.is_dir():
        print(f"clutch-export: {target.parent}: no such folder", file=sys.stderr)
        return EXIT_BAD_INPUT
    start = wall.perf_counter()
    try:
        run = read_run(options.bag)
        if suffix == ".mf4":
            exported = write_atomically(target, lambda p: write_mf4(run, p))
            note = ""
        else:
            from clutch_can.dbc import DbcError

            try:
                result = write_atomically(target, lambda p: write_can(run, p, suffix,
                                                                      options.dbc))
            except DbcError as exc:
                raise ExportError(str(exc)) from None
            exported = result.messages
            note = f", {result.frames:,} frames"
            if result.refused:
                note += ("; left out (the DBC cannot carry them): " + ", ".join(
                    f"{n:,} {what}" for what, n in sorted(result.refused.items())))
    except ExportError as exc:
        print(f"clutch-export: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except OSError as exc:
        print(f"clutch-export: {target}: not written: {exc.strerror or exc}", file=sys.stderr)
        return EXIT_WRITE_FAILED
    seconds = wall.perf_counter() - start
    left = {t: dict(tb.left_out) for t, tb in run.tables.items() if tb.left_out}
    print(f"clutch-export: {target}: {exported:,} messages of {run.bag}{note} in "
          f"{seconds:.2f} s ({exported / max(seconds, 1e-9):,.0f} messages/s)"
          + (f"; messages left out: {json.dumps(left)}" if left else ""))
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
