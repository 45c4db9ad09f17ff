"""Controller node: turns the plant's state into engine- and clutch-torque commands.

Subscribes to ``/clutch_rig/state``; for every new sample (its ``seq``) it runs the
decoupling controller once and publishes ``/clutch_rig/command`` (answering that ``seq``, the
lockstep handshake) and ``/clutch_rig/controller_status``. A repeated ``seq`` (a lockstep
re-send) gets the same command again without stepping the loops. Time is the plant's sample
time, so runs are deterministic in lockstep and need no clock of the controller's own. With
``use_sim_time`` the node's ROS time (its /diagnostics and parameter-event stamps) is set from
each state's sample time, which is the time of the plant's /clock for that sample: the node
does not subscribe to /clock (one DDS message fewer per period).

Every gain, limit and reference is a parameter; changes through the parameter services
(``ros2 param set``) act at the next sample. Safe reactions:
- feedback stale for ``feedback_timeout`` (steady clock) or missing: the clutch is commanded
  open and the engine torque to what holds its reference speed without load; the loops are
  not stepped meanwhile (no wind-up) and the engagement restarts from the measured slip when
  feedback returns (also when the plant restarts, or reports its own safe state);
- a sample with non-finite speeds is refused (counted) and the last command is repeated;
- a sample more than ``MAX_SAMPLE_GAP`` (1 s) of plant time after the last one starts a new
  engagement from the measured slip whatever ``feedback_timeout`` is (the work per sample
  stays bounded), as a sample back in time does (a plant restart).
Each kind of log line is written at most once per ``throttled_log.LOG_EVERY`` (2 s); the
lines left out are counted on /diagnostics (``log_lines_suppressed``) and the next line of
the kind says how many there were.
With ``open_loop.enabled`` the node answers every sample with fixed torques instead (the
paper's open-loop Karnopp runs), keeping the lockstep handshake.

The plant's vehicle (``/clutch_rig/vehicle``, latched) is compared with this node's own
``vehicle.*`` values. When they differ, one warning names each differing parameter with both
values, /diagnostics says the same while it lasts, and ``vehicle_mismatch`` decides: adopt
(the model is the plant's vehicle, ``model_error.*`` still applied on top, from the next
sample; an engagement under way and not locked restarts from the measured slip) or refuse
(clutch open, engine held, /diagnostics ERROR, until the vehicles agree). The greeting that
starts a waiting plant is held until the plant's vehicle has arrived (``VEHICLE_WAIT`` s at
most after the plant's state writer was found), so a lockstep run plans with the right vehicle
from its first sample. A vehicle message that is not one (``interface.read_vehicle_message``)
is refused with one log line and counted; when the vehicles agree nothing changes.
"""

from __future__ import annotations

import math
import time as wall
from collections.abc import Callable

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.time import Time
from std_msgs.msg import Float64MultiArray, String

from clutch_controller.belief import believed_vehicle
from clutch_controller.decoupling import (
    MAX_SAMPLE_GAP,
    MAX_SPEED,
    DecouplingController,
    Settings,
)
from clutch_controller.pid import Gains
from clutch_msgs_config import interface as itf
from clutch_msgs_config.lifetime import die_with_parent
from clutch_msgs_config.publishers import ReadersOnlyPublisher
from clutch_msgs_config.realtime import collect_if_disabled
from clutch_msgs_config.ros_params import (
    drop_time_source_reader,
    node_main,
    parameter_gate,
    publish_diagnostics,
)
from clutch_msgs_config.serialized import PackedMultiArray
from clutch_msgs_config.throttled_log import ThrottledLog
from clutch_msgs_config.vehicle import VehicleParams

SAFE_COMMAND_PERIOD = 0.01  # s between safe commands while feedback is stale
MAX_SAMPLE_TIME = 1e9       # s: a sample time beyond is a glitch (ROS time ends in 2262)
VEHICLE_WAIT = 1.0  # s the greeting waits for the plant's vehicle once its state writer is found


class ControllerNode(Node):
    """The decoupling controller of SPEC §3 as a ROS 2 node."""

    def __init__(self) -> None:
        # the parameter gate serves the parameter services (one change per request)
        super().__init__(itf.CONTROLLER_NODE, start_parameter_services=False)
        self.gate = parameter_gate(self, itf.CONTROLLER_NODE, self._on_params)
        values = dict(self.gate.values)
        self.own_vehicle = VehicleParams.from_values(values)
        self.vehicle = self.own_vehicle  # the vehicle the model is of (the plant's: adopted)
        self.controller = DecouplingController(
            believed_vehicle(self.vehicle, values), Settings.from_values(values),
            Gains.from_values(values, "engine_pid"), Gains.from_values(values, "slip_pid"))
        self.counters = {"samples": 0, "refused_samples": 0, "resent": 0, "stale_events": 0,
                         "restarts": 0, "frozen_events": 0, "engine_below_min": 0,
                         "non_finite_commands": 0, "log_lines_suppressed": 0,
                         "vehicle_mismatches": 0, "refused_vehicle_messages": 0}
        # the plant's vehicle: its last message's text, node and values, and the differences
        # from this node's own (name, plant's value, own value); empty: they agree
        self._vehicle_text: str | None = None
        self.plant_vehicle: tuple[str, dict] | None = None
        self.vehicle_differences: list[tuple[str, object, object]] = []
        self._plant_found: float | None = None  # monotonic time the state writer was found
        self._below_seq: float | None = None
        self._below_reason = 0  # last NO_KILL_REASONS code seen (0: never below)
        self._last_speeds: tuple[float, float, float] | None = None
        self._speeds_changed = 0.0  # sample time (s) the speeds last changed
        self._frozen_reported = False
        # a flood of bad input cannot flood the log (the lines left out are counted)
        self._log = ThrottledLog(self.get_logger(), self.counters, self._log_suppressed)
        self._index: dict[str, int] | None = None
        self._index_label = ""
        self.last_seq: float | None = None
        self.last_time: float | None = None
        self.last_feedback = None  # monotonic time of the last good sample
        self.feedback_stale = False
        self.restart_pending = False
        self.plant_safe = False  # the last sample said commands_stale
        # command and status published as bytes serialized once per layout
        # (clutch_msgs_config.serialized)
        self.command_packer = PackedMultiArray(itf.COMMAND_LABELS)
        self.status_packer = PackedMultiArray(itf.CONTROLLER_STATUS_LABELS)

        qos = itf.ros_qos(itf.CONTROL_QOS)
        published = itf.ros_qos(itf.PUBLISH_QOS)
        # the sample publishers send only while a reader is matched (publishers.py)
        self.command_pub = ReadersOnlyPublisher(self.create_publisher(
            Float64MultiArray, itf.COMMAND_TOPIC, published))
        self.status_pub = ReadersOnlyPublisher(self.create_publisher(
            Float64MultiArray, itf.CONTROLLER_STATUS_TOPIC, published))
        self.diag_pub = self.create_publisher(DiagnosticArray, itf.DIAGNOSTICS_TOPIC, 10)
        self.state_sub = self.create_subscription(Float64MultiArray, itf.STATE_TOPIC,
                                                  self.on_state, qos)
        self.vehicle_sub = self.create_subscription(String, itf.VEHICLE_TOPIC, self.on_vehicle,
                                                    itf.ros_qos(itf.VEHICLE_QOS))
        # use_sim_time: the ROS time is the plant's sample time taken from each state (the
        # plant publishes /clock k with the same time just before state k), not from rclpy's
        # /clock subscription: one DDS message fewer to take per period on the critical path
        self._ros_clock = self.get_clock()
        drop_time_source_reader(self)
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(SAFE_COMMAND_PERIOD, self._watchdog, clock=steady)
        self.create_timer(1.0, self._diagnose, clock=steady)
        self._diag_last = (wall.monotonic(), 0)
        self.process_status: dict[str, str] = {}  # real-time settings (run_node fills it)
        # one process (launch_scripts.one_process): commands also go straight to the plant
        self.local_plant: Callable[[Float64MultiArray], None] | None = None
        # one process: True once the recorder has reported everything written (no acks due)
        self.handed_over: Callable[[], bool] | None = None
        self.get_logger().info(
            f"controller up: J_1 = {self.vehicle.reflected_inertia:.3f} kg m^2 (gear "
            f"{self.vehicle.gear}), slip gamma = {values['slip_reference.gamma']} 1/s")

    def _log_suppressed(self) -> None:
        self.counters["log_lines_suppressed"] += 1

    # ------------------------------------------------------------------ parameters
    def _on_params(self, changed: dict) -> None:
        values = self.gate.values
        engine = Gains.from_values(values, "engine_pid")
        slip = Gains.from_values(values, "slip_pid")
        self.controller.set_gains(engine, slip)
        was_enabled = bool(self.controller.settings.enabled)
        self.controller.settings = Settings.from_values(values)
        if bool(values["enabled"]) and not was_enabled:
            self.restart_pending = True  # a new engagement from the measured slip
        if "vehicle_mismatch" in changed:
            self._plan_vehicle()

    # ------------------------------------------------------------------ the plant's vehicle
    def on_vehicle(self, msg: String) -> None:
        """The plant's vehicle (``interface.read_vehicle_message``), from DDS or from the
        one-process rig: compared with this node's own, the model follows
        ``vehicle_mismatch``."""
        text = getattr(msg, "data", None)
        if text == self._vehicle_text:
            return  # the same message again (one process: delivered twice)
        try:
            node, plant = itf.read_vehicle_message(text)
        except ValueError as error:
            self.counters["refused_vehicle_messages"] += 1
            self._log("refused_vehicle_messages",
                      f"refused a message on {itf.VEHICLE_TOPIC}: {str(error)[:300]}")
            return
        self._vehicle_text = text
        self.plant_vehicle = (node, plant)
        own = itf.vehicle_values(self.gate.values)
        before = self.vehicle_differences
        self.vehicle_differences = [(name, plant[name], own[name]) for name in itf.VEHICLE_NAMES
                                    if plant[name] != own[name]]
        if self.vehicle_differences:
            self.counters["vehicle_mismatches"] += 1
            self._log("vehicle_mismatches", f"{self._mismatch_text()}; "
                      f"vehicle_mismatch {self.gate.values['vehicle_mismatch']}: "
                      + self._reaction_text())
        elif before:
            self._log("vehicle_agrees", f"the vehicle of {node} agrees with this node's "
                      f"(identity {itf.vehicle_identity(own)})", warn=False)
        self._plan_vehicle()

    def _mismatch_text(self) -> str:
        """The differing vehicle parameters, the plant's value and this node's."""
        node = self.plant_vehicle[0] if self.plant_vehicle else "the plant"
        return f"the vehicle of {node} differs from this controller's: " + ", ".join(
            f"{name} {plant!r} (plant) vs {own!r} (controller)"
            for name, plant, own in self.vehicle_differences)

    def _reaction_text(self) -> str:
        if self.gate.values["vehicle_mismatch"] == "refuse":
            return "refusing to engage (clutch open, engine held) until the vehicles agree"
        return "planning with the plant's vehicle (model_error.* on top)"

    def _refusing(self) -> bool:
        return bool(self.vehicle_differences) and self.gate.values["vehicle_mismatch"] == \
            "refuse"

    def _plan_vehicle(self) -> None:
        """The model of the vehicle the controller plans with: the plant's when the vehicles
        differ and ``vehicle_mismatch`` is adopt, else its own (``model_error.*`` on top of
        either); a change restarts an engagement under way and not locked."""
        adopt = self.vehicle_differences and self.gate.values["vehicle_mismatch"] == "adopt"
        vehicle = (VehicleParams.from_values(self.plant_vehicle[1]) if adopt
                   else self.own_vehicle)
        if self._refusing():
            self.controller.reset()
            self.restart_pending = True
        if vehicle == self.vehicle:
            return
        self.vehicle = vehicle
        self.controller.set_vehicle(believed_vehicle(vehicle, self.gate.values))
        if self.controller.last is not None and not self.controller.locked[0]:
            self.restart_pending = True

    # ------------------------------------------------------------------ feedback
    def _indices(self, msg: Float64MultiArray) -> dict[str, int] | None:
        label = msg.layout.dim[0].label if msg.layout.dim else ""
        if label != self._index_label:
            labels = itf.labels_of(label)
            missing = [n for n in ("seq", "time", "engine_speed", "clutch_speed", "wheel_speed")
                       if n not in labels]
            if missing or len(set(labels)) != len(labels):  # a name twice: which is it?
                return None
            self._index = {name: i for i, name in enumerate(labels)}
            self._index_label = label
        return self._index

    def on_state(self, msg: Float64MultiArray) -> None:
        """A plant's labelled state sample, from DDS or from the one-process rig."""
        index = self._indices(msg)
        data = msg.data
        if index is None or len(data) <= max(index.values()):
            self.counters["refused_samples"] += 1
            self._log("refused_samples", "refused a state message without the rig's labels")
            return
        seq, time = data[index["seq"]], data[index["time"]]
        speeds = (data[index["engine_speed"]], data[index["clutch_speed"]],
                  data[index["wheel_speed"]])
        if not (all(math.isfinite(v) for v in (seq, time, *speeds))
                and abs(time) <= MAX_SAMPLE_TIME and all(abs(v) <= MAX_SPEED for v in speeds)):
            self.counters["refused_samples"] += 1
            self._log("refused_samples", "refused a state sample with non-finite or "
                      f"impossible values (a speed beyond {MAX_SPEED:g} rad/s, a time beyond "
                      f"{MAX_SAMPLE_TIME:g} s)")
            if self.controller.last is not None:
                self._publish(self.last_seq if self.last_seq is not None else -1.0)
            return
        if time >= 0.0 and self._ros_clock.ros_time_is_active:  # ROS time = sample time
            self._ros_clock.set_ros_time_override(
                Time(nanoseconds=round(time * 1e9), clock_type=ClockType.ROS_TIME))
        now = wall.monotonic()
        if self._refusing():  # answer every sample (lockstep handshake) with the hold
            self.last_feedback, self.feedback_stale = now, False
            self.last_seq, self.last_time = seq, time
            self._publish_hold(seq)
            return
        applying = ("clutch_capacity" in index and data[index["clutch_capacity"]] > 1.0
                    and abs(speeds[0] - speeds[1]) > 1.0)
        if self._frozen(speeds, applying, time):
            return  # the watchdog commands safe torques until the speeds move again
        if seq == self.last_seq and self.controller.last is not None:
            self.counters["resent"] += 1
            self._publish(seq)
            return
        plant_safe = "commands_stale" in index and data[index["commands_stale"]] > 0.5
        restarted = self.last_time is not None and (time < self.last_time or seq < self.last_seq)
        # the plant ran on without us (realtime) if its time moved by more than the timeout;
        # a lockstep plant waits, so a wall-clock gap alone is no reason to restart. Beyond
        # MAX_SAMPLE_GAP nothing the loops know holds (timeout 0 too): a jump, not a gap
        step = time - self.last_time if self.last_time is not None else 0.0
        timeout = self.gate.values["feedback_timeout"]
        jumped = step > MAX_SAMPLE_GAP
        gap = jumped or 0.0 < timeout < step
        # a new engagement starts at every sample while the plant holds its safe state, but
        # it is one event: counted and logged when the safe state begins
        event = restarted or self.restart_pending or gap or (plant_safe and not self.plant_safe)
        self.plant_safe = plant_safe
        if event or plant_safe:
            if event and self.last_time is not None:
                self.counters["restarts"] += 1
                reason = ("plant restarted" if restarted
                          else f"the plant's time jumped by {step:.6g} s" if jumped
                          else "feedback back after a gap" if gap
                          else "plant in its safe state" if plant_safe else "re-enabled")
                self._log("restarts", f"new engagement from the measured slip ({reason})",
                          warn=False)
            self.controller.reset()
            self.restart_pending = False
        if self.feedback_stale:
            self.feedback_stale = False
        self.last_feedback = now
        self.last_seq, self.last_time = seq, time
        self.counters["samples"] += 1
        self.controller.step(time, *speeds)
        self._publish(seq)

    def _open_loop(self) -> tuple[float, float] | None:
        values = self.gate.values
        if not values["open_loop.enabled"]:
            return None
        return values["open_loop.engine_torque"], values["open_loop.clutch_torque"]

    def _frozen(self, speeds: tuple[float, float, float], applying: bool, now: float) -> bool:
        """True while the speeds stay bit-identical although the plant reports clutch torque
        on a slipping clutch (physically impossible: a dead sensor). A steady state with the
        clutch open, as a simulator can hold it exactly, is not taken for one. ``now`` is the
        sample time: a lockstep plant that re-sends a state after a pause of the machine
        sends the same speeds at the same time, which is no frozen sensor."""
        timeout = self.gate.values["frozen_feedback_timeout"]
        if speeds != self._last_speeds:
            self._last_speeds = speeds
            self._speeds_changed = now
            if self._frozen_reported:
                self._frozen_reported = False
                self.restart_pending = True
                self._log("feedback_moves", "feedback moves again", warn=False)
            return False
        if self._frozen_reported:
            return True
        if not applying:
            self._speeds_changed = now
            return False
        if timeout <= 0 or now - self._speeds_changed < timeout:
            return False
        self._frozen_reported = True
        self.counters["frozen_events"] += 1
        self._log("frozen_events", f"speeds unchanged for {timeout} s with the clutch "
                  "slipping under torque: frozen sensor? treating the feedback as stale")
        return True

    def _publish(self, seq: float) -> None:
        cmd = self.controller.last
        fixed = self._open_loop()
        engine, clutch = fixed if fixed is not None else (float(cmd.engine_torque[0]),
                                                          float(cmd.clutch_torque[0]))
        if not (math.isfinite(engine) and math.isfinite(clutch)):
            # the law's state is spoilt (it should not be: the samples are checked): a new
            # engagement from the next sample, the safe command now
            self.counters["non_finite_commands"] += 1
            self._log("non_finite_commands", "the law computed a non-finite command: "
                      "clutch open, a new engagement from the next sample")
            self.controller.reset()
            self.restart_pending = True
            self._publish_safe(seq)  # the sample's seq: a lockstep plant steps on it
            return
        self._send_command((seq, engine, clutch))
        no_kill = int(cmd.no_kill_limit[0])
        self.status_pub.publish(self.status_packer.pack((
            seq, self.last_time if self.last_time is not None else 0.0,
            float(cmd.slip_speed_ref[0]), float(cmd.engine_speed_ref[0]), float(cmd.v1[0]),
            float(cmd.v2[0]), float(cmd.locked[0]), float(self.feedback_stale),
            float(cmd.engine_disturbance[0]), float(cmd.clutch_disturbance[0]),
            float(no_kill))))
        if no_kill and seq != self._below_seq:  # each sample once (lockstep re-sends repeat)
            self._below_seq = seq
            self.counters["engine_below_min"] += 1
            self._below_reason = no_kill
            self._log("engine_below_min", "engine below engine_speed_min: "
                      + itf.NO_KILL_REASONS[no_kill])

    # ------------------------------------------------------------------ safety
    def _watchdog(self) -> None:
        timeout = self.gate.values["feedback_timeout"]
        if self.last_feedback is None:
            # never had feedback: nothing to command yet (the plant holds safe); once this
            # node's state reader has found a plant, a safe command (seq -1) tells the plant
            # that the controller is there at both ends (a plant with wait_for_subscribers
            # starts on it, so no first state goes to a reader that has not matched yet)
            if self.local_plant is None and self.state_sub.get_publisher_count() > 0:
                now = wall.monotonic()
                if self._plant_found is None:
                    self._plant_found = now
                if (self.plant_vehicle is not None or self.counters["refused_vehicle_messages"]
                        or now - self._plant_found >= VEHICLE_WAIT):
                    self._publish_safe()
            return
        late = timeout > 0 and wall.monotonic() - self.last_feedback > timeout
        if not (late or self._frozen_reported):
            return
        if not self.feedback_stale:
            self.feedback_stale = True
            self.counters["stale_events"] += 1
            self._log("stale_events", "feedback stale (late or frozen): commanding the "
                      "clutch open")
        self._publish_safe()

    def _publish_hold(self, seq: float) -> None:
        """Refusing a vehicle that differs: the safe command answering ``seq`` and a status
        row of no engagement."""
        self._publish_safe(seq)
        reference = float(self.gate.values["engine_speed_reference"])
        self.status_pub.publish(self.status_packer.pack((
            seq, self.last_time, 0.0, reference, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)))

    def _publish_safe(self, seq: float = -1.0) -> None:
        """Clutch open, engine torque that holds its reference speed unloaded; seq -1: no
        sample to answer."""
        hold = self.vehicle.engine_damping * float(self.gate.values["engine_speed_reference"])
        self._send_command((seq, hold, 0.0))

    def _send_command(self, values: tuple[float, float, float]) -> None:
        """Publish the command (seq, engine_torque, clutch_torque)."""
        self.command_pub.publish(self.command_packer.pack(values))
        if self.local_plant is not None:  # one process: straight to the plant as well
            self.local_plant(self.command_packer.fill(values))

    def close(self) -> None:
        """Before the node goes while the plant is still there (one process: both end at
        the plant's stop time): let the readers (plant, recorder) acknowledge the last
        commands and status samples, 1 s at most. Stopped long after the plant has gone,
        there is nothing left to hand over (and a departed reader would never ack)."""
        from rclpy.duration import Duration

        if self.last_feedback is None or self.feedback_stale or (
                self.handed_over is not None and self.handed_over()):
            return
        deadline = wall.monotonic() + 1.0
        for pub in (self.command_pub, self.status_pub):
            pub.wait_for_all_acked(Duration(seconds=max(0.0, deadline - wall.monotonic())))

    def _diagnose(self) -> None:
        now = wall.monotonic()
        last_time, last_count = self._diag_last
        rate = (self.counters["samples"] - last_count) / max(now - last_time, 1e-9)
        self._diag_last = (now, self.counters["samples"])
        collect_if_disabled()
        status = DiagnosticStatus(name=f"{self.get_name()}: decoupling", hardware_id="sim")
        below_now = (self.controller.last is not None
                     and int(self.controller.last.no_kill_limit[0]) != 0)
        if self._refusing():
            status.level = DiagnosticStatus.ERROR
            status.message = f"{self._mismatch_text()}; {self._reaction_text()}"
        elif self.feedback_stale:
            status.level, status.message = DiagnosticStatus.WARN, "feedback stale: clutch open"
        elif below_now:
            status.level = DiagnosticStatus.WARN
            status.message = ("engine below engine_speed_min: "
                              + itf.NO_KILL_REASONS[int(self.controller.last.no_kill_limit[0])])
        elif self.vehicle_differences:
            status.level = DiagnosticStatus.WARN
            status.message = f"{self._mismatch_text()}; {self._reaction_text()}"
        elif self.last_feedback is None:
            status.level, status.message = DiagnosticStatus.WARN, "no feedback yet"
        else:
            status.level, status.message = DiagnosticStatus.OK, "running"
        locked = bool(self.controller.locked[0])
        publish_diagnostics(self, self.diag_pub, status, (
            ("loop_rate_hz", f"{rate:.1f}"), ("locked", locked),
            ("stall_guard_active", bool(self.controller.stall_guard[0])),
            ("law", self.controller.settings.law),
            ("engine_below_min_reason", itf.NO_KILL_REASONS[self._below_reason]
             if self._below_reason else "never below"),
            ("feedback_stale", self.feedback_stale),
            ("vehicle", self._vehicle_status()),
            ("refused_parameter_sets", self.gate.refused),
            ("pid_rejected_inputs",
             self.controller.engine_pid.rejected + self.controller.slip_pid.rejected),
            *self.counters.items(), *((f"rt_{k}", v) for k, v in self.process_status.items())))


    def _vehicle_status(self) -> str:
        """The /diagnostics value on the plant's vehicle."""
        own = itf.vehicle_identity(self.gate.values)
        if self.plant_vehicle is None:
            return f"own {own}; the plant's not received"
        if not self.vehicle_differences:
            return f"agrees with {self.plant_vehicle[0]} ({own})"
        theirs = itf.vehicle_identity(self.plant_vehicle[1])
        differing = ", ".join(f"{n} {p!r} vs {o!r}" for n, p, o in self.vehicle_differences)
        return f"own {own}, plant {theirs}: {differing}"


def main(args: list[str] | None = None) -> int:
    die_with_parent(enabled=args is None)
    return node_main(ControllerNode, itf.CONTROLLER_NODE, args)


if __name__ == "__main__":  # pragma: no cover
    main()
