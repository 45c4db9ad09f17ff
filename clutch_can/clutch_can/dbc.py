"""The rig's DBC: where the shipped file is, loading a DBC and checking it can carry the rig.

The shipped ``clutch_rig.dbc`` is package data (``clutch_can/dbc/``, also installed to
``share/clutch_can/dbc``). ``load_rig_dbc`` loads a DBC with cantools (strict: overlapping or
oversized signals are refused) and checks it against ``NEEDS``: every message and signal the
rig uses exists, each message is 8 bytes with an explicit ``E2E_DataID`` attribute (AUTOSAR
E2E profile 2: CRC in byte 0, alive counter in the low nibble of byte 1), each signal has the
right kind (flag, counter, index, physical), its ``[min|max]`` and raw range cover the rig's
values and its scale (resolution) is at least as fine as the loop needs. Anything else is a
``DbcError``: one line naming the file and what is missing or wrong, never a traceback.

``clutch-can-dbc`` prints the shipped path; ``--check FILE`` checks a DBC (``OK`` or the
reason, exit 2); ``--describe`` prints the frames, ids, cycle times, signals and what their
resolution means for the loop.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import cantools
from cantools.database.can import Database, Message

from clutch_msgs_config.params import CONTROLLER, VEHICLE

SHIPPED_DBC = Path(__file__).resolve().parent / "dbc" / "clutch_rig.dbc"
BITRATE = 1_000_000  # bit/s, classic CAN (the DBC's Baudrate attribute)


class DbcError(Exception):
    """A DBC that does not load or cannot carry the rig; ``str()`` is one line with the file."""


def shipped_dbc_path() -> Path:
    """The shipped DBC (package data; the same file is installed to share/clutch_can/dbc)."""
    return SHIPPED_DBC


def _default(specs: Sequence, name: str) -> float:
    return next(s.default for s in specs if s.name == name)


# The rig's values a DBC must carry, from the shipped parameters (clutch_msgs_config.params).
ENGINE_TORQUE_MAX = float(_default(VEHICLE, "vehicle.engine_torque_max"))   # N*m, 150
CLUTCH_TORQUE_MAX = float(_default(VEHICLE, "vehicle.clutch_torque_max"))   # N*m, 400
FIRST_GEAR_TOTAL = float(_default(VEHICLE, "vehicle.gear_ratios")[0]
                         * _default(VEHICLE, "vehicle.final_drive"))       # 13.65
LOCK_SLIP_THRESHOLD = float(_default(CONTROLLER, "lock_slip_threshold"))   # rad/s, 0.15
SPEED_NOISE_MAX = 0.5        # rad/s, sigma, the robustness box's upper speed-noise bound
ENGINE_SPEED_MAX = 650.0     # rad/s, ~6200 rpm: an engine's red line
WHEEL_SPEED_MAX = 150.0      # rad/s, ~160 km/h on a 0.3 m wheel
SPEED_STEP_MAX = LOCK_SLIP_THRESHOLD / 5   # rad/s: a slip of two quantised speeds stays well
#                                            inside the lock threshold


@dataclass(frozen=True)
class SignalNeed:
    """What the rig needs of one signal. ``kind``: ``crc`` (8 bits at bit 0), ``counter``
    (4 bits at bit 8), ``flag`` (1 bit), ``mode`` (>= 2 bits, raw), ``index`` (16 bits,
    raw), ``physical`` (covers ``[low, high]`` with a step of at most ``step``)."""

    name: str
    kind: str
    low: float = 0.0
    high: float = 0.0
    step: float = 1.0
    why: str = ""


@dataclass(frozen=True)
class MessageNeed:
    """A message the rig exchanges: its name, who sends it and its signals."""

    name: str
    sender: str
    signals: tuple[SignalNeed, ...]


def _e2e(prefix: str) -> tuple[SignalNeed, SignalNeed]:
    return SignalNeed(f"{prefix}_CRC", "crc"), SignalNeed(f"{prefix}_Counter", "counter")


_TORQUE_WHY = "engine full load (vehicle.engine_torque_max) with 2x headroom"
NEEDS: tuple[MessageNeed, ...] = (
    MessageNeed("RigCommand", "ClutchController", (
        *_e2e("Command"),
        SignalNeed("Command_Mode", "mode"),
        SignalNeed("EngineTorqueRequest", "physical", -2 * ENGINE_TORQUE_MAX,
                   2 * ENGINE_TORQUE_MAX, 0.1, _TORQUE_WHY),
        SignalNeed("ClutchTorqueRequest", "physical", 0.0, 1.5 * CLUTCH_TORQUE_MAX, 0.1,
                   "clutch capacity limit (vehicle.clutch_torque_max) with 1.5x headroom"),
        SignalNeed("Command_SampleEcho", "index"),
    )),
    MessageNeed("RigSpeeds", "Bench", (
        *_e2e("Speeds"),
        SignalNeed("ClutchStuck", "flag"),
        SignalNeed("EngineStalled", "flag"),
        SignalNeed("CommandsStale", "flag"),
        SignalNeed("EngineSpeed", "physical", 0.0, ENGINE_SPEED_MAX, SPEED_STEP_MAX,
                   "idle to red line, step below lock_slip_threshold / 5"),
        SignalNeed("ClutchSpeed", "physical", -ENGINE_SPEED_MAX, ENGINE_SPEED_MAX,
                   SPEED_STEP_MAX, "either way to red line, step below lock_slip_threshold / 5"),
        SignalNeed("WheelSpeed", "physical", -WHEEL_SPEED_MAX, WHEEL_SPEED_MAX,
                   LOCK_SLIP_THRESHOLD / FIRST_GEAR_TOTAL,
                   "160 km/h either way; the step seen at the gearbox input (x first-gear "
                   "ratio) below lock_slip_threshold"),
    )),
    MessageNeed("RigTorques", "Bench", (
        *_e2e("Torques"),
        SignalNeed("SampleIndex", "index"),
        SignalNeed("ClutchTorque", "physical", -1.5 * CLUTCH_TORQUE_MAX,
                   1.5 * CLUTCH_TORQUE_MAX, 0.1, "clutch capacity limit with 1.5x headroom"),
        SignalNeed("WheelTorque", "physical", -1.5 * ENGINE_TORQUE_MAX * FIRST_GEAR_TOTAL,
                   1.5 * ENGINE_TORQUE_MAX * FIRST_GEAR_TOTAL, 0.5,
                   "engine full load through first gear with 1.5x headroom"),
    )),
    MessageNeed("RigThermal", "Bench", (
        *_e2e("Thermal"),
        SignalNeed("PlateTemperature", "physical", -40.0, 600.0, 0.1,
                   "cold start to organic-facing destruction"),
        SignalNeed("EngineTorque", "physical", -2 * ENGINE_TORQUE_MAX, 2 * ENGINE_TORQUE_MAX,
                   0.1, _TORQUE_WHY),
        SignalNeed("ClutchCapacity", "physical", 0.0, 1.5 * CLUTCH_TORQUE_MAX, 0.1,
                   "clutch capacity limit with 1.5x headroom"),
    )),
)


@dataclass(frozen=True)
class RigMessage:
    """One checked message: cantools' message, its E2E data id and cycle time (s)."""

    name: str
    message: Message
    frame_id: int
    data_id: int
    cycle_time: float
    need: MessageNeed


@dataclass(frozen=True)
class RigDbc:
    """A loaded and checked DBC: the path, cantools' database and the rig's messages."""

    path: Path
    database: Database
    messages: dict[str, RigMessage]


def _raw_range(signal) -> tuple[float, float]:
    if signal.is_signed:
        lo, hi = -(1 << (signal.length - 1)), (1 << (signal.length - 1)) - 1
    else:
        lo, hi = 0, (1 << signal.length) - 1
    a, b = lo * signal.scale + signal.offset, hi * signal.scale + signal.offset
    return min(a, b), max(a, b)


def _signal_reason(signal, need: SignalNeed) -> str | None:
    """Why ``signal`` cannot carry ``need``; None if it can."""
    where = f"signal {need.name}"
    if signal.is_float:
        return f"{where} is a float signal, the rig needs an integer one"
    if signal.byte_order != "little_endian":
        return f"{where} is big-endian (Motorola), the rig's frames are little-endian (Intel)"
    raw_unit = signal.scale == 1 and signal.offset == 0
    if need.kind in ("crc", "counter"):
        start, length = (0, 8) if need.kind == "crc" else (8, 4)
        if (signal.start, signal.length, signal.is_signed, raw_unit) != (start, length, False,
                                                                          True):
            return (f"{where} must be the E2E profile 2 {need.kind}: unsigned {length} bits "
                    f"at bit {start}, scale 1 (is {signal.length} bits at bit {signal.start})")
        return None
    if need.kind in ("flag", "mode", "index"):
        bits = {"flag": (1, 1), "mode": (2, 8), "index": (16, 16)}[need.kind]
        if signal.is_signed or not raw_unit or not bits[0] <= signal.length <= bits[1]:
            want = (f"{bits[0]} bits" if bits[0] == bits[1]
                    else f"{bits[0]}..{bits[1]} bits")
            return (f"{where} must be an unsigned raw {need.kind} of {want}, scale 1 offset 0 "
                    f"(is {'signed ' if signal.is_signed else ''}{signal.length} bits, "
                    f"scale {signal.scale:g} offset {signal.offset:g})")
        return None
    raw_lo, raw_hi = _raw_range(signal)
    lo = raw_lo if signal.minimum is None else max(raw_lo, signal.minimum)
    hi = raw_hi if signal.maximum is None else min(raw_hi, signal.maximum)
    if lo > need.low or hi < need.high:
        return (f"{where} carries [{lo:g}, {hi:g}] {signal.unit or ''}, the rig needs "
                f"[{need.low:g}, {need.high:g}] ({need.why}): too narrow")
    if abs(signal.scale) > need.step * (1 + 1e-9):
        return (f"{where} has a step of {abs(signal.scale):g} {signal.unit or ''}, the rig "
                f"needs at most {need.step:g} ({need.why})")
    return None


def _attribute(message: Message, name: str):
    attrs = message.dbc.attributes if message.dbc is not None else {}
    return attrs[name].value if name in attrs else None


def _one_line(text: object) -> str:
    """``text`` on one line of printable characters (a binary file's bytes shown as ?)."""
    return " ".join("".join(c if c.isprintable() else "?" for c in str(text)).split())


def _load(path: Path) -> Database:
    if not path.exists():
        raise DbcError(f"{path}: no such DBC file")
    if not path.is_file():
        raise DbcError(f"{path}: not a file")
    try:
        db = cantools.database.load_file(str(path), database_format="dbc", strict=True)
    except Exception as exc:  # cantools raises many kinds; each is the file's fault
        raise DbcError(f"{path}: not a DBC cantools can load: {_one_line(exc)}") from None
    if not isinstance(db, Database):
        raise DbcError(f"{path}: not a CAN database")
    return db


def _check_message(path: Path, db: Database, need: MessageNeed) -> RigMessage:
    try:
        message = db.get_message_by_name(need.name)
    except KeyError:
        raise DbcError(f"{path}: message {need.name} is missing") from None
    where = f"{path}: message {need.name}"
    if message.is_extended_frame or message.is_fd:
        raise DbcError(f"{where} must be a classic CAN frame with a standard (11-bit) id")
    if message.length != 8:
        raise DbcError(f"{where} is {message.length} bytes, the rig's frames are 8 bytes")
    data_id = _attribute(message, "E2E_DataID")
    if not isinstance(data_id, int) or not 0 <= data_id <= 255:
        raise DbcError(f"{where} has no E2E_DataID attribute (an integer 0..255)")
    cycle = _attribute(message, "GenMsgCycleTime")
    if not isinstance(cycle, int) or cycle <= 0:
        raise DbcError(f"{where} has no GenMsgCycleTime attribute (ms, > 0)")
    for signal_need in need.signals:
        try:
            signal = message.get_signal_by_name(signal_need.name)
        except KeyError:
            raise DbcError(f"{where}: signal {signal_need.name} is missing") from None
        reason = _signal_reason(signal, signal_need)
        if reason:
            raise DbcError(f"{where}: {reason}")
    return RigMessage(need.name, message, message.frame_id, data_id, cycle / 1000.0, need)


def load_rig_dbc(path: str | Path | None = None) -> RigDbc:
    """Load ``path`` (None: the shipped DBC) and check it carries the rig; ``DbcError``
    (one line: the file and what is missing or wrong) otherwise."""
    path = Path(path) if path is not None else SHIPPED_DBC
    db = _load(path)
    messages = {need.name: _check_message(path, db, need) for need in NEEDS}
    ids: dict[int, str] = {}
    for m in messages.values():
        if m.data_id in ids:
            raise DbcError(f"{path}: messages {ids[m.data_id]} and {m.name} share E2E_DataID "
                           f"{m.data_id} (each frame needs its own)")
        ids[m.data_id] = m.name
    return RigDbc(path, db, messages)


# --------------------------------------------------------------------------- bus load
def frame_bits(data_bytes: int = 8) -> int:
    """Bits on the wire of a classic standard-id data frame, worst-case bit stuffing:
    44 + 8n fixed bits, of which 34 + 8n are stuffed (one stuff bit per 4 after the first)."""
    stuffed = 34 + 8 * data_bytes
    return 44 + 8 * data_bytes + (stuffed - 1) // 4 + 3  # + 3 bits interframe space


def bus_load(rig: RigDbc, bitrate: int = BITRATE) -> float:
    """Share of the bus (0..1) that the rig's frames take at their cycle times."""
    return sum(frame_bits(m.message.length) / m.cycle_time
               for m in rig.messages.values()) / bitrate


def _effect(name: str, step: float) -> str:
    """What a quantisation step means for the loop (sigma of the rounding: step / sqrt 12)."""
    sigma = step / math.sqrt(12)
    if name in ("EngineSpeed", "ClutchSpeed", "WheelSpeed"):
        slip = step * (FIRST_GEAR_TOTAL if name == "WheelSpeed" else 1.0)
        return (f"slip error <= {slip:g} rad/s = {slip / LOCK_SLIP_THRESHOLD:.0%} of "
                f"lock_slip_threshold {LOCK_SLIP_THRESHOLD:g}; rounding sigma {sigma:.4f} "
                f"vs sensor noise sigma up to {SPEED_NOISE_MAX:g}")
    if name in ("EngineTorqueRequest", "ClutchTorqueRequest", "ClutchTorque", "EngineTorque",
                "ClutchCapacity"):
        return (f"error <= {step / 2:g} N*m = {step / 2 / ENGINE_TORQUE_MAX:.4%} of "
                f"engine full load")
    if name == "WheelTorque":
        return f"error <= {step / 2:g} N*m at the wheels (display and metrics only)"
    if name == "PlateTemperature":
        return f"error <= {step / 2:g} degC (fade model is per 10 degC)"
    return ""


def describe(rig: RigDbc, bitrate: int = BITRATE) -> str:
    """A table of the frames, ids, cycle times, signals and their resolution's effect."""
    lines = [f"{rig.path}", f"classic CAN at {bitrate / 1e6:g} Mbit/s, AUTOSAR E2E profile 2 "
             f"on every frame; bus load {bus_load(rig, bitrate):.1%} (worst-case stuffing, "
             f"{frame_bits()} bits per 8-byte frame)", ""]
    for m in rig.messages.values():
        senders = ",".join(m.message.senders)
        lines.append(f"{m.name}  id 0x{m.frame_id:03X} ({m.frame_id})  every "
                     f"{m.cycle_time * 1e3:g} ms  from {senders}  E2E_DataID {m.data_id}")
        for need in m.need.signals:
            s = m.message.get_signal_by_name(need.name)
            lo, hi = _raw_range(s)
            lo = lo if s.minimum is None else s.minimum
            hi = hi if s.maximum is None else s.maximum
            effect = _effect(s.name, abs(s.scale)) if need.kind == "physical" else need.kind
            lines.append(f"  {s.name:<20} bit {s.start:>2} len {s.length:>2} "
                         f"{'signed  ' if s.is_signed else 'unsigned'} scale {s.scale:<6g} "
                         f"offset {s.offset:<4g} [{lo:g}, {hi:g}] {s.unit or '-':<6} {effect}")
        lines.append("")
    return "\n".join(lines).rstrip() + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    """``clutch-can-dbc``: the shipped DBC's path; ``--check FILE``; ``--describe [FILE]``."""
    parser = argparse.ArgumentParser(
        prog="clutch-can-dbc", description="The rig's DBC: print its path, check a DBC "
        "against what the rig needs, or describe the frames and resolutions.")
    group = parser.add_mutually_exclusive_group()
    group.add_argument("--check", metavar="FILE", help="check FILE: prints OK or the reason "
                       "(exit 2)")
    group.add_argument("--describe", metavar="FILE", nargs="?", const="",
                       help="describe FILE (default: the shipped DBC)")
    args = parser.parse_args(argv)
    try:
        if args.check is not None:
            load_rig_dbc(args.check)
            print("OK")
        elif args.describe is not None:
            print(describe(load_rig_dbc(args.describe or None)), end="")
        else:
            print(shipped_dbc_path())
    except DbcError as exc:
        print(f"clutch-can-dbc: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
