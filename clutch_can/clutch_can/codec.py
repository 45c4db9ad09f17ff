"""The rig's frames: encode and decode commands and bench samples per the DBC, E2E-protected.

``RigCodec(dbc_path=None)`` loads and checks a DBC (``dbc.load_rig_dbc``; None: the shipped
one). The controller side encodes ``Command`` (``encode_command``) and decodes the bench's
frames (``decode_bench`` -> ``("RigSpeeds" | "RigTorques" | "RigThermal", values)``); the
bench side encodes a ``BenchSample`` as ``[RigTorques, RigSpeeds]`` and a ``Thermal`` and
decodes commands (``decode_command``). Units: rad/s, N*m, degC.

Encoding: every value is checked first: finite, an integer where the signal is an index or
mode, and on a step of the signal inside the DBC's ``[min|max]`` and the rig's own limits
(``RIG_LIMITS``: no negative capacity, a mode 0..2). A value is rounded to the nearest step
(error <= half a step; a value less than half a step beyond a bound rounds onto it); anything
else is ``FrameError("range")``, nothing is clipped and no counter advances. Sample indices
wrap mod 65536 (the DBC's 16-bit ``SampleIndex``/``Command_SampleEcho``); negative ones are
refused. Each message has its own E2E sender counter (``e2e.E2ESender``).

Decoding refuses, as ``FrameError`` kinds, in this order: ``error_frame`` (an error frame),
``decode`` (a remote or CAN FD frame), ``unknown_id`` (an id this side does not receive,
an extended id), ``length`` (DLC or data not 8 bytes), ``crc`` (E2E CRC), ``counter_repeated``
and ``counter_jump`` (E2E alive counter; a jump resyncs the state to the frame's counter, see
``e2e``), ``decode`` (cantools cannot unpack it), ``range`` (a raw value outside the DBC's
``[min|max]`` or the rig's limits). ``decode_bench``'s values are keyed by signal name,
without the E2E signals: flags as bool, indices and the mode as int, the rest as float.
``e2e_counts[message][outcome]`` counts every E2E outcome (``e2e.Outcome`` values).

Cost (``python -m clutch_can.codec``, best of 5 rounds, shipped DBC, E2E included; this 2-core
VM under a load average of ~7 from other sessions): 40-65 us to encode a command, 95-155 us
to encode a bench sample (two frames), 35-50 us to decode a frame. About half of it is the
CRC (``compute_profile2_crc``: 13-24 us). A bridge at 1 kHz (one command out, 2.1 frames in
per ms) spends ~0.15 ms per ms in the codec.
"""

from __future__ import annotations

import math
import numbers
import operator
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import can

from clutch_can.dbc import DbcError, RigDbc, load_rig_dbc
from clutch_can.e2e import E2EReceiver, E2ESender, Outcome

__all__ = ["BenchSample", "Command", "DbcError", "FrameError", "RigCodec", "Thermal"]

KINDS = frozenset({"crc", "counter_repeated", "counter_jump", "range", "length", "unknown_id",
                   "error_frame", "decode"})
INDEX_MODULO = 1 << 16
# The rig's own limits on top of a DBC's [min|max] (a bench DBC may allow more).
RIG_LIMITS: dict[str, tuple[float, float]] = {
    "Command_Mode": (0, 2),                      # 0 safe, 1 run, 2 reset
    "ClutchTorqueRequest": (0.0, math.inf),      # N*m, a capacity is never negative
    "ClutchCapacity": (0.0, math.inf),           # N*m
    "EngineSpeed": (0.0, math.inf),              # rad/s, the engine does not run backwards
    "PlateTemperature": (-273.15, math.inf),     # degC
}


class FrameError(Exception):
    """A frame or value refused; ``kind`` is one of ``KINDS``, ``str()`` one line."""

    def __init__(self, kind: str, message: str) -> None:
        if kind not in KINDS:
            raise ValueError(f"unknown FrameError kind {kind!r}")
        self.kind = kind
        self.message = " ".join(message.split())
        super().__init__(f"{kind}: {self.message}")


@dataclass(slots=True)
class Command:
    """The controller's command: mode 0 safe, 1 run, 2 reset; torques in N*m; the sample
    index (mod 65536) of the bench sample it answers."""

    mode: int
    engine_torque: float
    clutch_torque: float
    sample_echo: int


@dataclass(slots=True)
class BenchSample:
    """One bench sample: index (wraps mod 65536 on the bus), speeds in rad/s, torques in N*m,
    the bench's flags."""

    sample_index: int
    engine_speed: float
    clutch_speed: float
    wheel_speed: float
    clutch_torque: float
    wheel_torque: float
    clutch_stuck: bool
    engine_stalled: bool
    commands_stale: bool


@dataclass(slots=True)
class Thermal:
    """The bench's slow values: plate temperature in degC, torques in N*m."""

    plate_temperature: float
    engine_torque: float
    clutch_capacity: float


# message -> ((field of the dataclass, signal name), ...), E2E signals apart
FIELDS: dict[str, tuple[tuple[str, str], ...]] = {
    "RigCommand": (("mode", "Command_Mode"), ("engine_torque", "EngineTorqueRequest"),
                   ("clutch_torque", "ClutchTorqueRequest"),
                   ("sample_echo", "Command_SampleEcho")),
    "RigTorques": (("sample_index", "SampleIndex"), ("clutch_torque", "ClutchTorque"),
                   ("wheel_torque", "WheelTorque")),
    "RigSpeeds": (("clutch_stuck", "ClutchStuck"), ("engine_stalled", "EngineStalled"),
                  ("commands_stale", "CommandsStale"), ("engine_speed", "EngineSpeed"),
                  ("clutch_speed", "ClutchSpeed"), ("wheel_speed", "WheelSpeed")),
    "RigThermal": (("plate_temperature", "PlateTemperature"), ("engine_torque", "EngineTorque"),
                   ("clutch_capacity", "ClutchCapacity")),
}
BENCH_MESSAGES = ("RigSpeeds", "RigTorques", "RigThermal")


@dataclass(frozen=True, slots=True)
class _Slot:
    """One payload signal: how a value becomes a raw integer and back."""

    field: str
    signal: str
    kind: str          # flag, mode, index, physical
    scale: float
    offset: float
    raw_lo: int
    raw_hi: int
    unit: str


def _slot(rig: RigDbc, message: str, field: str, signal_name: str) -> _Slot:
    rm = rig.messages[message]
    signal = rm.message.get_signal_by_name(signal_name)
    kind = next(n.kind for n in rm.need.signals if n.name == signal_name)
    bits_lo = -(1 << (signal.length - 1)) if signal.is_signed else 0
    bits_hi = (1 << (signal.length - (1 if signal.is_signed else 0))) - 1
    lo, hi = RIG_LIMITS.get(signal_name, (-math.inf, math.inf))
    if signal.minimum is not None:
        lo = max(lo, signal.minimum)
    if signal.maximum is not None:
        hi = min(hi, signal.maximum)
    scale, offset = float(signal.scale), float(signal.offset)
    raw_lo, raw_hi = bits_lo, bits_hi
    if math.isfinite(lo):
        raw_lo = max(raw_lo, math.ceil((lo - offset) / scale - 1e-6))
    if math.isfinite(hi):
        raw_hi = min(raw_hi, math.floor((hi - offset) / scale + 1e-6))
    if kind == "index":  # raw counters: the whole 16 bits, mod 65536
        raw_lo, raw_hi = 0, INDEX_MODULO - 1
    if raw_lo > raw_hi:
        raise DbcError(f"{rig.path}: signal {signal_name} has no value inside the rig's limits")
    return _Slot(field, signal_name, kind, scale, offset, raw_lo, raw_hi, signal.unit or "")


class _Frame:
    """One message of the DBC: its cantools message, slots and E2E state."""

    def __init__(self, rig: RigDbc, name: str) -> None:
        rm = rig.messages[name]
        self.name = name
        self.message = rm.message
        self.frame_id = rm.frame_id
        self.slots = tuple(_slot(rig, name, f, s) for f, s in FIELDS[name])
        prefix = rm.need.signals[0].name.removesuffix("_CRC")
        self.e2e_signals = (f"{prefix}_CRC", f"{prefix}_Counter")
        self.sender = E2ESender(rm.data_id)
        self.receiver = E2EReceiver(rm.data_id)
        self.counts: Counter[str] = Counter()

    def raws(self, obj: object) -> dict[str, int]:
        """The raw integers of ``obj``'s fields, checked (FrameError "range")."""
        raws = {self.e2e_signals[0]: 0, self.e2e_signals[1]: 0}
        for slot in self.slots:
            value = getattr(obj, slot.field)
            raws[slot.signal] = self._raw(slot, value)
        return raws

    def _raw(self, slot: _Slot, value: object) -> int:
        where = f"{self.name}.{slot.signal}"
        if slot.kind == "physical":
            if not isinstance(value, numbers.Real) or isinstance(value, bool):
                raise FrameError("range", f"{where} = {value!r} is not a number")
            x = float(value)
            if not math.isfinite(x):
                raise FrameError("range", f"{where} = {x} is not finite")
            raw = round((x - slot.offset) / slot.scale)
        elif slot.kind == "flag":
            if value not in (0, 1) or isinstance(value, float):
                raise FrameError("range", f"{where} = {value!r} is not a flag (bool)")
            raw = int(bool(value))
        else:
            try:
                raw = operator.index(value)  # type: ignore[arg-type]
            except TypeError:
                raise FrameError("range", f"{where} = {value!r} is not an integer") from None
            if slot.kind == "index":
                if raw < 0:
                    raise FrameError("range", f"{where} = {raw} is negative")
                raw %= INDEX_MODULO
        if not slot.raw_lo <= raw <= slot.raw_hi:
            lo = slot.raw_lo * slot.scale + slot.offset
            hi = slot.raw_hi * slot.scale + slot.offset
            raise FrameError("range", f"{where} = {value!r} {slot.unit} is outside "
                             f"[{lo:g}, {hi:g}]")
        return raw

    def encode(self, obj: object) -> can.Message:
        payload = self.message.encode(self.raws(obj), scaling=False, strict=False)
        frame = self.sender.protect(payload)
        return can.Message(arbitration_id=self.frame_id, data=frame, is_extended_id=False,
                           dlc=8)

    def decode(self, data: bytes) -> dict[str, float | int | bool]:
        """The checked payload values of a frame already known to be this message's."""
        outcome = self.receiver.check(data)
        self.counts[outcome.value] += 1
        if not outcome.accepted:
            counter = data[1] & 0x0F
            if outcome is Outcome.BAD_CRC:
                raise FrameError("crc", f"{self.name}: E2E CRC 0x{data[0]:02X} does not match "
                                 f"(counter {counter})")
            last = self.receiver.last_counter
            if outcome is Outcome.REPEATED:
                raise FrameError("counter_repeated", f"{self.name}: alive counter {counter} "
                                 "repeated")
            raise FrameError("counter_jump", f"{self.name}: alive counter jumped to {last}; "
                             "refused, resynced to it")
        try:
            raws = self.message.decode(data, decode_choices=False, scaling=False)
        except Exception as exc:  # cantools' DecodeError and friends: the frame's fault
            raise FrameError("decode", f"{self.name}: {exc}") from None
        values: dict[str, float | int | bool] = {}
        for slot in self.slots:
            raw = raws[slot.signal]
            if not slot.raw_lo <= raw <= slot.raw_hi:
                raise FrameError("range", f"{self.name}.{slot.signal} raw {raw} is outside "
                                 f"[{slot.raw_lo}, {slot.raw_hi}]")
            if slot.kind == "physical":
                values[slot.signal] = raw * slot.scale + slot.offset
            elif slot.kind == "flag":
                values[slot.signal] = bool(raw)
            else:
                values[slot.signal] = int(raw)
        return values


class RigCodec:
    """Encodes and decodes the rig's four frames per a checked DBC (see the module docstring).

    One instance per side of the bus: it keeps a sender counter and a receive E2E state per
    message."""

    def __init__(self, dbc_path: str | Path | None = None) -> None:
        self.dbc: RigDbc = load_rig_dbc(dbc_path)
        self._frames = {name: _Frame(self.dbc, name) for name in FIELDS}
        self._by_id = {f.frame_id: f for f in self._frames.values()}
        self.frame_ids: dict[str, int] = {n: f.frame_id for n, f in self._frames.items()}
        self.cycle_times: dict[str, float] = {n: m.cycle_time for n, m in
                                              self.dbc.messages.items()}   # s
        self.e2e_counts: dict[str, Counter[str]] = {n: f.counts for n, f in
                                                    self._frames.items()}

    # ---- encode
    def encode_command(self, cmd: Command) -> can.Message:
        """The controller's RigCommand frame (FrameError "range" on a bad value)."""
        return self._frames["RigCommand"].encode(cmd)

    def encode_bench_sample(self, sample: BenchSample) -> list[can.Message]:
        """``[RigTorques, RigSpeeds]`` of one bench sample; both values are checked before
        either frame is made, so a bad value sends neither and advances no counter."""
        torques, speeds = self._frames["RigTorques"], self._frames["RigSpeeds"]
        raw_t, raw_s = torques.raws(sample), speeds.raws(sample)
        out = []
        for frame, raws in ((torques, raw_t), (speeds, raw_s)):
            payload = frame.message.encode(raws, scaling=False, strict=False)
            out.append(can.Message(arbitration_id=frame.frame_id,
                                   data=frame.sender.protect(payload), is_extended_id=False,
                                   dlc=8))
        return out

    def encode_thermal(self, thermal: Thermal) -> can.Message:
        """The bench's RigThermal frame."""
        return self._frames["RigThermal"].encode(thermal)

    # ---- decode
    def _frame_of(self, msg: can.Message, accepted: tuple[str, ...]) -> tuple[_Frame, bytes]:
        if msg.is_error_frame:
            raise FrameError("error_frame", f"error frame (id 0x{msg.arbitration_id:X})")
        if msg.is_remote_frame:
            raise FrameError("decode", f"remote frame id 0x{msg.arbitration_id:X}: the rig "
                             "sends data frames only")
        if msg.is_fd:
            raise FrameError("decode", f"CAN FD frame id 0x{msg.arbitration_id:X}: the rig "
                             "is classic CAN")
        frame = None if msg.is_extended_id else self._by_id.get(msg.arbitration_id)
        if frame is None or frame.name not in accepted:
            ext = " (extended)" if msg.is_extended_id else ""
            raise FrameError("unknown_id", f"frame id 0x{msg.arbitration_id:X}{ext} is not "
                             f"one of {', '.join(accepted)}")
        data = bytes(msg.data)
        if msg.dlc != 8 or len(data) != 8:
            raise FrameError("length", f"{frame.name} has {len(data)} data bytes (DLC "
                             f"{msg.dlc}), needs 8")
        return frame, data

    def decode_command(self, msg: can.Message) -> Command:
        """The bench side: a RigCommand frame as a Command; FrameError otherwise."""
        frame, data = self._frame_of(msg, ("RigCommand",))
        v = frame.decode(data)
        return Command(int(v["Command_Mode"]), float(v["EngineTorqueRequest"]),
                       float(v["ClutchTorqueRequest"]), int(v["Command_SampleEcho"]))

    def decode_bench(self, msg: can.Message) -> tuple[str, dict[str, float | int | bool]]:
        """The controller side: a bench frame's name and physical values by signal name."""
        frame, data = self._frame_of(msg, BENCH_MESSAGES)
        return frame.name, frame.decode(data)

    def reset_receive_state(self) -> None:
        """Forget every message's last counter (the next good frames are INITIAL)."""
        for frame in self._frames.values():
            frame.receiver.reset()


def _benchmark(n: int = 2000, rounds: int = 5) -> dict[str, float]:  # pragma: no cover
    """Microseconds per encode and decode on the shipped DBC, the best of ``rounds`` rounds
    of ``n`` (the least disturbed by other processes)."""
    import time

    best: dict[str, float] = {}

    def keep(key: str, t0: float, count: int) -> None:
        us = (time.perf_counter() - t0) / count * 1e6
        best[key] = min(best.get(key, math.inf), us)

    for _ in range(rounds):
        ctrl, bench = RigCodec(), RigCodec()
        sample = BenchSample(0, 150.0, 80.0, 20.0, 120.0, 1500.0, False, False, False)
        t0 = time.perf_counter()
        cmds = [ctrl.encode_command(Command(1, 100.0, 120.0, i)) for i in range(n)]
        keep("encode_command", t0, n)
        t0 = time.perf_counter()
        for c in cmds:
            bench.decode_command(c)
        keep("decode_command", t0, n)
        frames: list[can.Message] = []
        t0 = time.perf_counter()
        for i in range(n):
            sample.sample_index = i
            frames += bench.encode_bench_sample(sample)
        keep("encode_bench_sample (2 frames)", t0, n)
        t0 = time.perf_counter()
        for f in frames:
            ctrl.decode_bench(f)
        keep("decode_bench (per frame)", t0, len(frames))
    return best


if __name__ == "__main__":  # pragma: no cover
    for key, us in _benchmark().items():
        print(f"{key}: {us:.1f} us")
