"""The rig's interface contract: topic names, message types, QoS and units (std_msgs only).

This module is the one source of truth for what travels between the plant, the controller,
the recorder and the player. It has no ROS imports, so offline tools can use it too; the QoS
profiles are described as plain values and turned into rclpy objects by ``ros_qos()``.

Feedback and command are each one labelled ``std_msgs/Float64MultiArray`` so a control step
sees one consistent snapshot (per-signal topics can arrive out of step with each other).
The plant also publishes each signal as its own ``std_msgs/Float64`` / ``std_msgs/Bool`` for
PlotJuggler, Foxglove and ``ros2 topic echo``, and it accepts per-signal torque commands for
open-loop work from ``ros2 topic pub``. Once at start the plant publishes its vehicle
(``/clutch_rig/vehicle``, JSON in a ``std_msgs/String``) so a controller can check that its
model is of the same vehicle.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, NamedTuple

from clutch_msgs_config.params import VEHICLE, check_consistency
from clutch_msgs_config.schema import check_value, coerce

NAMESPACE = "/clutch_rig"

# --- the plant's feedback snapshot: Float64MultiArray, layout.dim[0].label = ",".join(labels)
STATE_TOPIC = f"{NAMESPACE}/state"


class Signal(NamedTuple):
    """One column of a labelled array: its label, unit (``bool``: 0.0/1.0), meaning and
    source. The state's columns come from a vector of the plant's compiled kernel
    (``state``, ``output``, ``status``: ``clutch_plant.driveline`` lays those vectors out
    from these columns), the sample's clock (``time``), other columns (``derived``) or the
    node itself (``node``); the controller status's from the controller's command row
    (``command``) or the node."""

    label: str
    unit: str
    meaning: str
    source: str = ""


STATE_FIELDS: tuple[Signal, ...] = (
    Signal("seq", "1", "sample counter of the plant, starts at 0", "node"),
    Signal("time", "s", "plant (simulation) time of the sample", "time"),
    Signal("engine_speed", "rad/s", "engine speed omega_e", "state"),
    Signal("clutch_speed", "rad/s", "clutch disc speed omega_c", "state"),
    Signal("gearbox_speed", "rad/s", "gearbox input shaft speed omega_g", "state"),
    Signal("wheel_speed", "rad/s", "wheel speed omega_w", "state"),
    Signal("slip_speed", "rad/s", "omega_e - omega_c", "derived"),
    Signal("clutch_torque", "N*m", "torque transmitted by the clutch T_cl", "output"),
    Signal("wheel_torque", "N*m", "driveshaft torque at the wheels T_w", "output"),
    Signal("engine_torque", "N*m", "engine torque produced T_e (after its lag, errors and "
           "limits)", "output"),
    Signal("clutch_capacity", "N*m", "clutch capacity T_cap the actuator applies (after its "
           "dynamics, offset and limits; at the believed friction mu_k)", "output"),
    Signal("clutch_stuck", "bool", "1.0 while the clutch is stuck (Karnopp stick state)",
           "status"),
    Signal("engine_stalled", "bool", "1.0 once the engine has stalled (latched)", "status"),
    Signal("commands_stale", "bool", "1.0 while the plant's command watchdog holds safe "
           "torques", "node"),
    Signal("plate_temperature", "degC", "lumped clutch plate temperature", "state"),
    Signal("slip_rate_at_lock", "rad/s^2", "d(slip)/dt of the plant's last slipping "
           "integration step before the clutch most recently stuck (NaN until it has stuck)",
           "status"),
    Signal("friction_coefficient", "1", "actual clutch friction coefficient at the present "
           "slip and plate temperature (the static one while stuck)", "output"),
)
STATE_LABELS: tuple[str, ...] = tuple(f.label for f in STATE_FIELDS)
STATE_INDEX: dict[str, int] = {name: i for i, name in enumerate(STATE_LABELS)}


def state_labels_from(source: str) -> tuple[str, ...]:
    """The state's labels the plant takes from ``source`` (a ``Signal.source``), in order."""
    return tuple(f.label for f in STATE_FIELDS if f.source == source)


# --- the controller's command: Float64MultiArray with labels COMMAND_LABELS
COMMAND_TOPIC = f"{NAMESPACE}/command"
COMMAND_FIELDS: tuple[Signal, ...] = (
    Signal("seq", "1", "seq of the state sample this command answers (lockstep handshake); "
           "-1: a safe command (stale feedback, or the controller's greeting before its first "
           "state)"),
    Signal("engine_torque", "N*m", "engine torque demand T_e"),
    Signal("clutch_torque", "N*m", "clutch torque capacity demand T_cap >= 0"),
)
COMMAND_LABELS: tuple[str, ...] = tuple(f.label for f in COMMAND_FIELDS)

# --- per-signal topics (Float64 unless noted), published by the plant with every sample
SIGNAL_TOPICS: dict[str, str] = {
    "engine_speed": f"{NAMESPACE}/engine_speed",
    "clutch_speed": f"{NAMESPACE}/clutch_speed",
    "gearbox_speed": f"{NAMESPACE}/gearbox_speed",
    "wheel_speed": f"{NAMESPACE}/wheel_speed",
    "clutch_torque": f"{NAMESPACE}/clutch_torque",
    "wheel_torque": f"{NAMESPACE}/wheel_torque",
    "plate_temperature": f"{NAMESPACE}/plate_temperature",
}
FLAG_TOPICS: dict[str, str] = {  # std_msgs/Bool
    "clutch_stuck": f"{NAMESPACE}/clutch_stuck",
    "engine_stalled": f"{NAMESPACE}/engine_stalled",
}
# open-loop per-signal commands accepted by the plant (std_msgs/Float64, N*m)
ENGINE_TORQUE_CMD_TOPIC = f"{NAMESPACE}/engine_torque_cmd"
CLUTCH_TORQUE_CMD_TOPIC = f"{NAMESPACE}/clutch_torque_cmd"
# std_srvs/srv/Trigger on the plant node (``/clutch_plant/reset``): restart the simulation
# from its initial state (clears a latched stall without restarting the node)
PLANT_RESET_SERVICE = "reset"
TRIGGER = "std_srvs/srv/Trigger"

# --- controller outputs beside the command, for analysis (Float64MultiArray, labelled)
CONTROLLER_STATUS_TOPIC = f"{NAMESPACE}/controller_status"
CONTROLLER_STATUS_FIELDS: tuple[Signal, ...] = (
    Signal("seq", "1", "seq of the state sample the step answered", "node"),
    Signal("time", "s", "time of that sample", "node"),
    Signal("slip_speed_ref", "rad/s", "slip reference", "command"),
    Signal("engine_speed_ref", "rad/s", "engine speed reference", "command"),
    Signal("v1", "rad/s^2", "engine-loop virtual input", "command"),
    Signal("v2", "rad/s^2", "slip-loop virtual input (0 after lock-up)", "command"),
    Signal("locked", "bool", "1.0 once the controller has declared lock-up", "command"),
    Signal("feedback_stale", "bool", "1.0 while the controller commands safe torques on stale "
           "feedback", "node"),
    Signal("engine_disturbance", "N*m", "the observer law's engine-side torque error "
           "estimate", "command"),
    Signal("clutch_disturbance", "N*m", "its clutch-side one (0 with the paper's law)",
           "command"),
    Signal("no_kill_limit", "1", "code into NO_KILL_REASONS: why the engine is below its "
           "minimum", "command"),
)
CONTROLLER_STATUS_LABELS: tuple[str, ...] = tuple(f.label for f in CONTROLLER_STATUS_FIELDS)
# why the engine runs below engine_speed_min while engaging (controller status no_kill_limit)
NO_KILL_REASONS: tuple[str, ...] = (
    "",  # not below
    "engine torque command at its maximum: the engine cannot carry the clutch torque and "
    "hold its minimum",
    "clutch commanded open and the engine still below: it makes less torque than commanded "
    "and the engine loop has not made that up",
    "no-kill guard backing the clutch off (as fast as clutch_rate and the actuator allow)",
    "no-kill guard off (stall_guard_horizon = 0)",
)

# --- the recorder's progress (Float64MultiArray, labelled), for the plant's flow control: a
# recorder publishes it once it has matched every plant topic it records, then every
# RECORDER_PROGRESS_EVERY state samples it has written and at least every 0.1 s
RECORDER_PROGRESS_TOPIC = f"{NAMESPACE}/recorder_progress"
RECORDER_PROGRESS_LABELS: tuple[str, ...] = (
    "sample_seq",       # the least last seq written over state, command and controller
                        # status (-1: none yet): every sample up to it is in the bag
    "recorded_topics",  # bit i set: the recorder records PLANT_TOPICS[i]
    "matched_topics",   # bit i set: its subscription to PLANT_TOPICS[i] has a publisher
    "signals_written",  # the least number of messages written over the signal and flag
                        # topics it records (-1: it records none): topics are delivered
                        # apart, so state k written does not mean the signals before it are
)
RECORDER_PROGRESS_EVERY = 50


class RecorderProgress(NamedTuple):
    """One recorder progress report (``RECORDER_PROGRESS_LABELS``)."""

    sample_seq: float       # every sample up to it is in the bag (-1: none yet)
    recorded: int           # bit i: the recorder records PLANT_TOPICS[i]
    matched: int            # bit i: its subscription to PLANT_TOPICS[i] has a publisher
    signals_written: float  # least messages written over the signal topics (-1: none)

    def all_matched(self, subscribers: Mapping[int, int]) -> bool:
        """Every plant topic it records is matched at both ends: its subscription has found
        the publisher (``matched``) and the publisher, ``subscribers[i]`` for PLANT_TOPICS[i]
        (the topics the caller publishes), has found a subscriber."""
        return all(self.matched >> i & 1 and count > 0
                   for i, count in subscribers.items() if self.recorded >> i & 1)


def read_recorder_progress(data) -> RecorderProgress | None:
    """A recorder's progress report from a message's data; None when it is not one (too
    short, a non-finite seq, masks that are no whole numbers a double holds)."""
    if len(data) < len(RECORDER_PROGRESS_LABELS):
        return None
    seq, recorded, matched, signals = data[0], data[1], data[2], data[3]
    if not (math.isfinite(seq) and all(math.isfinite(v) and 0.0 <= v < 2.0**53
                                       for v in (recorded, matched))):
        return None
    return RecorderProgress(seq, int(recorded), int(matched), signals)

# --- the plant's vehicle (std_msgs/String, JSON), published once at start, latched
# (VEHICLE_QOS: transient_local, so a controller started later still gets it): what a
# controller's model must agree with. ``vehicle_message`` writes it, ``read_vehicle_message``
# checks and reads it; ``ros2 topic echo /clutch_rig/vehicle`` shows it.
VEHICLE_TOPIC = f"{NAMESPACE}/vehicle"
VEHICLE_FIELDS: tuple[Signal, ...] = (
    Signal("node", "", "name of the plant node that publishes it"),
    Signal("gear", "1", "the engaged gear (vehicle.gear)"),
    Signal("ratio", "1", "total ratio of the engaged gear, gear_ratios[gear - 1] * final_drive"),
    Signal("identity", "", "first 12 hex digits of the SHA-256 of the canonical JSON of the "
           "vehicle values (sorted names, no spaces): equal identities, equal vehicles"),
    Signal("vehicle", "", "every vehicle.* parameter of the plant by its full name (SI units)"),
)
VEHICLE_MESSAGE_MAX = 16384  # characters: a longer vehicle message is refused unread
VEHICLE_NAMES: tuple[str, ...] = tuple(s.name for s in VEHICLE)
_VEHICLE_SPECS = {s.name: s for s in VEHICLE}


def vehicle_values(values: Mapping[str, Any]) -> dict[str, Any]:
    """The ``vehicle.*`` entries of parameter values, typed as declared (a double array as a
    list of doubles); a missing name takes its default."""
    return {name: coerce(spec, values.get(name, spec.default))
            for name, spec in _VEHICLE_SPECS.items()}


def vehicle_identity(values: Mapping[str, Any]) -> str:
    """12 hex digits naming the vehicle of ``values`` (its ``vehicle.*`` entries)."""
    canonical = json.dumps(vehicle_values(values), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(canonical.encode()).hexdigest()[:12]


def vehicle_message(node: str, values: Mapping[str, Any]) -> str:
    """The vehicle topic's JSON text for the plant ``node`` with parameter ``values``."""
    vehicle = vehicle_values(values)
    gear = vehicle["vehicle.gear"]
    ratio = vehicle["vehicle.gear_ratios"][gear - 1] * vehicle["vehicle.final_drive"]
    return json.dumps({"node": node, "gear": gear, "ratio": ratio,
                       "identity": vehicle_identity(vehicle), "vehicle": vehicle})


def _refuse_constant(name: str) -> float:
    raise ValueError(f"{name} is not a number JSON allows")


def read_vehicle_message(text: Any) -> tuple[str, dict[str, Any]]:
    """(node, vehicle values) of a vehicle topic's text; ValueError saying why it is not one
    (not JSON, a name missing or unknown, a value of the wrong type, out of range or not
    finite, an identity that does not match the values)."""
    if not isinstance(text, str) or len(text) > VEHICLE_MESSAGE_MAX:
        raise ValueError(f"not a text of at most {VEHICLE_MESSAGE_MAX} characters")
    try:
        doc = json.loads(text, parse_constant=_refuse_constant)
    except RecursionError:
        raise ValueError("nested too deeply") from None
    except ValueError as error:  # json.JSONDecodeError is one
        raise ValueError(f"not JSON ({error})") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("vehicle"), dict):
        raise ValueError('not an object with a "vehicle" object')
    node, identity, given = doc.get("node"), doc.get("identity"), doc["vehicle"]
    if not (isinstance(node, str) and 0 < len(node) <= 256 and isinstance(identity, str)):
        raise ValueError('"node" and "identity" must be short texts')
    unknown = sorted(str(n)[:64] for n in given if n not in _VEHICLE_SPECS)
    missing = [n for n in VEHICLE_NAMES if n not in given]
    if unknown or missing:
        raise ValueError(f"unknown names {unknown}, missing names {missing}")
    for name, value in given.items():
        if isinstance(value, float) and not math.isfinite(value):  # (a huge literal: inf)
            raise ValueError(f"{name}: {value} is not finite")
        reason = check_value(_VEHICLE_SPECS[name], value)
        if reason:
            raise ValueError(reason)
    vehicle = vehicle_values(given)
    reason = check_consistency(vehicle)
    if reason:
        raise ValueError(reason)
    if identity != vehicle_identity(vehicle):
        raise ValueError(f"identity {identity[:64]!r} is not the one of its values "
                         f"({vehicle_identity(vehicle)})")
    return node, vehicle


CLOCK_TOPIC = "/clock"
DIAGNOSTICS_TOPIC = "/diagnostics"
PARAMETER_EVENTS_TOPIC = "/parameter_events"

FLOAT64 = "std_msgs/msg/Float64"
FLOAT64_MULTI_ARRAY = "std_msgs/msg/Float64MultiArray"
BOOL = "std_msgs/msg/Bool"
STRING = "std_msgs/msg/String"
VEHICLE_TYPE = STRING
CLOCK = "rosgraph_msgs/msg/Clock"

# Default node names (a launch file may remap them).
PLANT_NODE = "clutch_plant"
CONTROLLER_NODE = "clutch_controller"


@dataclass(frozen=True)
class QosSpec:
    """A QoS profile as plain values (``reliability`` is 'reliable' or 'best_effort')."""

    depth: int
    reliability: str = "reliable"
    durability: str = "volatile"


# Publishers keep 1000 samples (1 s at 1 kHz): a reliable writer holds what a slow reader (the
# recorder on a busy machine) has not acknowledged yet, so nothing is lost while it catches
# up. Control subscriptions keep 100: a queue of one drops samples at 1 kHz, the VM stalls
# for milliseconds now and then (SPEC §6), and a replayed or lockstep run should lose no
# sample to such a stall; 0.1 s of backlog is answered in a few ms.
PUBLISH_QOS = QosSpec(depth=1000)
CONTROL_QOS = QosSpec(depth=100)
SIGNAL_QOS = PUBLISH_QOS
# /clock is reliable with the same history as the samples: a recorder gets every tick (a
# best-effort /clock loses ticks under load), and rclpy's own best-effort /clock
# subscriptions (use_sim_time) still match a reliable writer.
CLOCK_QOS = PUBLISH_QOS

TOPIC_TYPES: dict[str, str] = {
    STATE_TOPIC: FLOAT64_MULTI_ARRAY,
    COMMAND_TOPIC: FLOAT64_MULTI_ARRAY,
    CONTROLLER_STATUS_TOPIC: FLOAT64_MULTI_ARRAY,
    ENGINE_TORQUE_CMD_TOPIC: FLOAT64,
    CLUTCH_TORQUE_CMD_TOPIC: FLOAT64,
    **{topic: FLOAT64 for topic in SIGNAL_TOPICS.values()},
    **{topic: BOOL for topic in FLAG_TOPICS.values()},
}


# every topic the plant publishes samples on (a recorder of the rig records them all)
PLANT_TOPICS: tuple[str, ...] = (STATE_TOPIC, *SIGNAL_TOPICS.values(), *FLAG_TOPICS.values(),
                                 CLOCK_TOPIC)
PROGRESS_QOS = QosSpec(depth=10)
# the vehicle: one message, kept by the plant's writer for every reader that matches later
VEHICLE_QOS = QosSpec(depth=1, durability="transient_local")


def topic_mask(topics) -> int:
    """Bit i set for each PLANT_TOPICS[i] in ``topics`` (the recorder's progress fields)."""
    chosen = set(topics)
    return sum(1 << i for i, topic in enumerate(PLANT_TOPICS) if topic in chosen)


def rig_topics() -> list[str]:
    """Every topic of the rig itself (without /clock, /diagnostics, /parameter_events and
    the latched vehicle topic, which a recorder of samples does not take)."""
    return list(TOPIC_TYPES)


def labels_of(layout_label: str) -> tuple[str, ...]:
    """Split the comma-joined label of a Float64MultiArray's first dimension, one name per
    column: an empty part stays (as ""), so the names after it keep their columns."""
    if not layout_label.strip():
        return ()
    return tuple(part.strip() for part in layout_label.split(","))


def ros_qos(spec: QosSpec):  # pragma: no cover - thin rclpy adapter
    """Turn a QosSpec into an ``rclpy.qos.QoSProfile`` (imports rclpy lazily)."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=spec.depth,
        reliability=(
            ReliabilityPolicy.RELIABLE
            if spec.reliability == "reliable"
            else ReliabilityPolicy.BEST_EFFORT
        ),
        durability=(
            DurabilityPolicy.TRANSIENT_LOCAL
            if spec.durability == "transient_local"
            else DurabilityPolicy.VOLATILE
        ),
    )
