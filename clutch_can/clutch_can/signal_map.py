"""Which bench signal carries which rig signal: the default (the rig's DBC) and a YAML map.

A map file names, per rig signal, the bench's ``Message.Signal`` (a DBC message and one of
its signals; in an .mf4 the channel of that name, or of the signal's name alone), optionally
with ``scale``/``offset`` (rig value = bench value * scale + offset) and the bench's
``unit`` (checked against the DBC's unit of the signal when both are given)::

    engine_speed: EngineECU.EngSpeed_rpm            # a bare Message.Signal
    clutch_speed: {signal: TCU.InputShaftSpeed, scale: 0.104719755, unit: rpm}
    wheel_torque: null                              # the bench has none: NaN
    command.engine_torque: Dyno.TorqueDemand        # command fields: "command." prefix

Keys are the rig's state labels (``interface.STATE_FIELDS``: seq = the bench's sample
counter, time is the frames' timestamps and cannot be mapped, slip_speed is derived) and the
command's ``command.seq`` (the sample the command answers), ``command.mode`` (0 safe, 1 run,
2 reset; anything but 1 is recorded as the rig's safe command, seq -1),
``command.engine_torque``, ``command.clutch_torque``. A key the map leaves out keeps its
default (the rig's DBC name) when the DBC has that signal. No ROS imports.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from clutch_msgs_config import interface as itf
from clutch_msgs_config.config import ConfigError, read_yaml_file

COMMAND_PREFIX = "command."
# rig signal -> Message.Signal of the rig's own DBC (clutch_rig.dbc)
DEFAULT_MAP: dict[str, str] = {
    "seq": "RigTorques.SampleIndex",
    "engine_speed": "RigSpeeds.EngineSpeed",
    "clutch_speed": "RigSpeeds.ClutchSpeed",
    "wheel_speed": "RigSpeeds.WheelSpeed",
    "clutch_stuck": "RigSpeeds.ClutchStuck",
    "engine_stalled": "RigSpeeds.EngineStalled",
    "commands_stale": "RigSpeeds.CommandsStale",
    "clutch_torque": "RigTorques.ClutchTorque",
    "wheel_torque": "RigTorques.WheelTorque",
    "plate_temperature": "RigThermal.PlateTemperature",
    "engine_torque": "RigThermal.EngineTorque",
    "clutch_capacity": "RigThermal.ClutchCapacity",
    "command.seq": "RigCommand.Command_SampleEcho",
    "command.mode": "RigCommand.Command_Mode",
    "command.engine_torque": "RigCommand.EngineTorqueRequest",
    "command.clutch_torque": "RigCommand.ClutchTorqueRequest",
}
# the state fields the report cannot do without (clutch-report's metrics read them)
REQUIRED = ("engine_speed", "clutch_speed", "wheel_speed", "clutch_torque")
NOT_MAPPABLE = ("time", "slip_speed")   # the frames' timestamps; engine - clutch speed
STATE_KEYS = tuple(label for label in itf.STATE_LABELS if label not in NOT_MAPPABLE)
COMMAND_KEYS = ("command.seq", "command.mode", "command.engine_torque",
                "command.clutch_torque")
KEYS = STATE_KEYS + COMMAND_KEYS
UNITS = {**{f.label: f.unit for f in itf.STATE_FIELDS},
         "command.seq": "1", "command.mode": "1",
         **{COMMAND_PREFIX + f.label: f.unit for f in itf.COMMAND_FIELDS}}


class SignalMapError(Exception):
    """A map file that does not read, or names what the DBC lacks; ``str()`` is one line."""


@dataclass(frozen=True)
class MapEntry:
    """Where one rig signal comes from: a bench message and signal, and the conversion."""

    key: str
    message: str
    signal: str
    scale: float = 1.0
    offset: float = 0.0
    unit: str = ""
    from_map: bool = False     # given by the map file (not the default)

    @property
    def name(self) -> str:
        return f"{self.message}.{self.signal}"

    def convert(self, value: Any) -> Any:
        """The rig's value of a bench value (scalar or numpy array)."""
        return value * self.scale + self.offset if (self.scale, self.offset) != (1.0, 0.0) \
            else value


def _split(key: str, text: Any, where: str) -> tuple[str, str]:
    if not isinstance(text, str) or text.count(".") < 1 or text.startswith(".") \
            or text.endswith("."):
        raise SignalMapError(f"{where}: {key}: {text!r} is not Message.Signal")
    message, signal = text.split(".", 1)
    return message, signal


def _number(value: Any, key: str, name: str, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) \
            or not math.isfinite(value):
        raise SignalMapError(f"{where}: {key}: {name} {value!r} is not a finite number")
    return float(value)


def parse_map(doc: Any, where: str = "map") -> dict[str, MapEntry | None]:
    """The entries of a map document (see the module doc): key -> entry, None for a key the
    bench does not have. SignalMapError (one line) for anything else."""
    if doc is None:
        return {}
    if not isinstance(doc, Mapping):
        raise SignalMapError(f"{where}: not a map of rig signal -> Message.Signal")
    out: dict[str, MapEntry | None] = {}
    for key, value in doc.items():
        if key in NOT_MAPPABLE:
            raise SignalMapError(f"{where}: {key} cannot be mapped ("
                                 + ("the frames' timestamps are the sample time)"
                                    if key == "time" else "it is engine - clutch speed)"))
        if key not in KEYS:
            raise SignalMapError(f"{where}: {key!r} is no rig signal (known: "
                                 f"{', '.join(KEYS)})")
        if value is None:
            out[key] = None
            continue
        extra: dict[str, Any] = {}
        if isinstance(value, Mapping):
            unknown = sorted(set(value) - {"signal", "scale", "offset", "unit"})
            if unknown:
                raise SignalMapError(f"{where}: {key}: unknown fields {unknown} (signal, "
                                     "scale, offset, unit)")
            extra = {name: _number(value[name], key, name, where)
                     for name in ("scale", "offset") if name in value}
            if "unit" in value:
                extra["unit"] = str(value["unit"])
            value = value.get("signal")
        message, signal = _split(key, value, where)
        out[key] = MapEntry(key, message, signal, from_map=True, **extra)
    return out


def load_map(path: str | Path | None) -> dict[str, MapEntry | None]:
    """The entries of a map file (None: no map, {})."""
    if path is None:
        return {}
    try:  # UTF-8, bounded size, depth and aliases, as a parameter file
        doc = read_yaml_file(path)
    except ConfigError as exc:
        raise SignalMapError(str(exc)) from None
    return parse_map(doc, str(path))


def default_entries() -> dict[str, MapEntry]:
    """The rig's own DBC names for every key."""
    return {key: MapEntry(key, *text.split(".", 1)) for key, text in DEFAULT_MAP.items()}


def resolve(given: Mapping[str, MapEntry | None], has: Any, where: str = "DBC"
            ) -> tuple[dict[str, MapEntry], list[str]]:
    """The entries in force (the map's, else the defaults) that ``has(message, signal)``
    finds, and the keys none is found for. A signal the map names that ``has`` does not find
    is a SignalMapError (the map is wrong for this DBC/log)."""
    defaults = default_entries()
    entries: dict[str, MapEntry] = {}
    missing: list[str] = []
    for key in KEYS:
        entry = given[key] if key in given else defaults.get(key)
        if entry is None:
            missing.append(key)
            continue
        if not has(entry.message, entry.signal):
            if entry.from_map:
                raise SignalMapError(f"the map names {entry.name} for {key}, which the "
                                     f"{where} lacks")
            missing.append(key)
            continue
        entries[key] = entry
    return entries, missing
