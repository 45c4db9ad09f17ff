"""The bridge's bookkeeping between a bench's frames and the rig's topics (no ROS imports).

- ``SampleClock``: the bench's 16-bit ``SampleIndex`` unwrapped into the rig's ``seq`` (a step
  back is a bench restart: ``seq`` starts again at the raw index) and its time,
  ``seq * bench_period`` s: time is the bench's sample count, never the bridge's wall clock.
- ``StateAssembler``: decoded frames in, state rows (``interface.STATE_LABELS`` order) out. A
  sample is RigTorques then RigSpeeds: the row is complete when a RigSpeeds follows a
  RigTorques; RigThermal (10 ms) values are held until the next one. Columns the DBC does not
  carry are NaN (``NOT_CARRIED``), one is derived (``slip_speed``).
- ``BusHealth``: python-can's bus state (polled ``BusABC.state``) and the SocketCAN error
  frames (linux/can/error.h classes), as "active", "warning", "passive" or "bus_off"; the
  bench counts as lost while the bus is error passive or bus-off.
- ``check_command``: a controller command row checked before it becomes a RigCommand.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import can

from clutch_msgs_config import interface as itf

SAMPLE_INDEX_MOD = 1 << 16  # RigTorques.SampleIndex and RigCommand.Command_SampleEcho wrap here
HALF = SAMPLE_INDEX_MOD // 2

# state columns and where the bridge takes them from (docs/can.md, "The bridge node")
FROM_SPEEDS = {"engine_speed": "EngineSpeed", "clutch_speed": "ClutchSpeed",
               "wheel_speed": "WheelSpeed", "clutch_stuck": "ClutchStuck",
               "engine_stalled": "EngineStalled"}
FROM_TORQUES = {"clutch_torque": "ClutchTorque", "wheel_torque": "WheelTorque"}
FROM_THERMAL = {"plate_temperature": "PlateTemperature", "engine_torque": "EngineTorque",
                "clutch_capacity": "ClutchCapacity"}
NOT_CARRIED = ("gearbox_speed", "slip_rate_at_lock", "friction_coefficient")
"""State columns no frame of the DBC carries: NaN in every state the bridge publishes."""


class SampleClock:
    """16-bit bench sample indices -> the rig's ``seq`` (unwrapped) and time (s)."""

    def __init__(self, period: float) -> None:
        self.period = period
        self.seq: int | None = None  # the last unwrapped index
        self.restarts = 0

    def unwrap(self, index: int) -> int:
        """The ``seq`` of raw ``index`` (0..65535): the nearest one to the last seq going
        forward up to half the range; a step back (more than a re-send) is a bench restart
        and starts again at ``index``."""
        if self.seq is None:
            self.seq = index
            return index
        step = (index - self.seq) % SAMPLE_INDEX_MOD
        if step >= HALF:  # backwards: the bench restarted its count
            self.restarts += 1
            self.seq = index
        else:
            self.seq += step
        return self.seq

    def time(self, seq: int) -> float:
        """Bench time (s) of sample ``seq``."""
        return seq * self.period


class StateAssembler:
    """Frames of one bench sample -> one state row (``itf.STATE_LABELS`` order)."""

    def __init__(self, clock: SampleClock) -> None:
        self.clock = clock
        self.pending: Mapping[str, float] | None = None  # the RigTorques awaiting its speeds
        self.thermal = dict.fromkeys(FROM_THERMAL, math.nan)  # held between RigThermal frames
        self.unpaired = 0  # a RigTorques without its RigSpeeds, or a RigSpeeds without one

    def reset(self) -> None:
        """Forget a half-received sample (the bus was lost meanwhile)."""
        self.pending = None

    def take(self, name: str, values: Mapping[str, float],
             commands_stale: bool = False) -> list[float] | None:
        """The state row completed by this decoded frame (None: none yet). ``commands_stale``
        is OR-ed with the bench's own CommandsStale flag (the bridge holding safe)."""
        if name == "RigThermal":
            self.thermal = {label: float(values[sig]) for label, sig in FROM_THERMAL.items()}
            return None
        if name == "RigTorques":
            if self.pending is not None:
                self.unpaired += 1  # the previous sample's RigSpeeds never came
            self.pending = values
            return None
        if name != "RigSpeeds":
            return None
        torques, self.pending = self.pending, None
        if torques is None:
            self.unpaired += 1
            return None
        seq = self.clock.unwrap(int(torques["SampleIndex"]))
        row = dict.fromkeys(itf.STATE_LABELS, math.nan)
        row.update({label: float(values[sig]) for label, sig in FROM_SPEEDS.items()})
        row.update({label: float(torques[sig]) for label, sig in FROM_TORQUES.items()})
        row.update(self.thermal)
        row["seq"] = float(seq)
        row["time"] = self.clock.time(seq)
        row["slip_speed"] = row["engine_speed"] - row["clutch_speed"]
        row["commands_stale"] = float(bool(values["CommandsStale"]) or commands_stale)
        return [row[label] for label in itf.STATE_LABELS]


# SocketCAN error frames (linux/can/error.h): classes in the arbitration id, details in data
CAN_ERR_CRTL = 0x004       # controller problems, data[1]
CAN_ERR_BUSOFF = 0x040
CAN_ERR_RESTARTED = 0x100  # the controller restarted (after bus-off)
CAN_ERR_CRTL_WARNING = 0x04 | 0x08   # RX / TX warning level
CAN_ERR_CRTL_PASSIVE = 0x10 | 0x20   # RX / TX error passive
CAN_ERR_CRTL_ACTIVE = 0x40           # back to error active
LEVELS = ("active", "warning", "passive", "bus_off")
_POLLED = {can.BusState.ACTIVE: "active", can.BusState.PASSIVE: "passive",
           can.BusState.ERROR: "bus_off"}


class BusHealth:
    """The worse of the polled bus state and the one the error frames tell; ``lost`` while
    error passive or bus-off. Counts each entry into passive and bus-off."""

    def __init__(self) -> None:
        self.polled = "active"
        self.framed = "active"
        self.events = {"error_passive_events": 0, "bus_off_events": 0}

    @property
    def level(self) -> str:
        return max(self.polled, self.framed, key=LEVELS.index)

    @property
    def lost(self) -> bool:
        return LEVELS.index(self.level) >= LEVELS.index("passive")

    def _entered(self, before: str) -> None:
        after = self.level
        if after != before and after == "passive":
            self.events["error_passive_events"] += 1
        elif after != before and after == "bus_off":
            self.events["bus_off_events"] += 1

    def poll(self, state: can.BusState) -> None:
        """python-can's ``bus.state`` (an interface without one says ACTIVE)."""
        before = self.level
        self.polled = _POLLED.get(state, "active")
        self._entered(before)

    def error_frame(self, msg: can.Message) -> str:
        """Take an error frame; the level it tells (a frame of other classes keeps it)."""
        before = self.level
        cls = msg.arbitration_id
        detail = msg.data[1] if len(msg.data) > 1 else 0
        if cls & CAN_ERR_BUSOFF:
            self.framed = "bus_off"
        elif cls & CAN_ERR_RESTARTED:
            self.framed = "active"
        elif cls & CAN_ERR_CRTL:
            if detail & CAN_ERR_CRTL_PASSIVE:
                self.framed = "passive"
            elif detail & CAN_ERR_CRTL_WARNING:
                self.framed = "warning"
            elif detail & CAN_ERR_CRTL_ACTIVE:
                self.framed = "active"
        self._entered(before)
        return self.framed


@dataclass(frozen=True)
class Limits:
    """The command range the bridge passes on (N*m): the vehicle's actuator limits."""

    engine_min: float
    engine_max: float
    clutch_max: float


def check_command(data, limits: Limits) -> tuple[tuple[int, float, float] | None, str, str]:
    """(seq, engine torque, clutch torque) of a command row, or None with the counter to count
    it under ("non_finite_commands", "out_of_range_commands", "malformed_commands") and one
    line saying why. A seq of -1 (the controller's safe command) is valid."""
    if len(data) < len(itf.COMMAND_LABELS):
        return None, "malformed_commands", (f"refused a command with {len(data)} values "
                                            f"(expected {', '.join(itf.COMMAND_LABELS)})")
    seq, engine, clutch = (float(v) for v in data[:3])
    if not all(math.isfinite(v) for v in (seq, engine, clutch)):
        return None, "non_finite_commands", (
            f"refused a non-finite command (seq {seq!r}, engine {engine!r} N*m, clutch "
            f"{clutch!r} N*m): safe command sent instead")
    if seq != int(seq) or not -1 <= seq < 2.0**53:
        return None, "malformed_commands", f"refused a command with seq {seq!r}"
    if not (limits.engine_min <= engine <= limits.engine_max
            and 0.0 <= clutch <= limits.clutch_max):
        return None, "out_of_range_commands", (
            f"refused a command out of range (engine {engine:.6g} N*m of "
            f"[{limits.engine_min:g}, {limits.engine_max:g}], clutch {clutch:.6g} N*m of "
            f"[0, {limits.clutch_max:g}]): safe command sent instead")
    return (int(seq), engine, clutch), "", ""
