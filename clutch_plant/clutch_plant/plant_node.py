"""Plant node: simulates the driveline and publishes it like a rig's sensors.

Publishes ``/clutch_rig/state`` (labelled Float64MultiArray, every control period), the
per-signal Float64/Bool topics, ``/clock`` in lockstep and ``/diagnostics`` at 1 Hz, and
once at start, before it waits for anyone, its vehicle on ``/clutch_rig/vehicle`` (latched:
the engaged gear, its ratio, every ``vehicle.*`` value and their identity); takes
``/clutch_rig/command`` (labelled Float64MultiArray) and the open-loop per-signal commands.

Time modes (parameter ``time_mode``, read-only):
- ``realtime``: the plant steps once per control period of the steady clock; late periods
  are caught up (counted) so simulated time keeps pace with the wall clock. The node's
  process loop (``ros_params.run_nodes``) waits in the executor until ``next_deadline()``
  and then calls ``on_deadline()``: one wake-up, no timer thread between the deadline and
  the step.
- ``lockstep``: the plant publishes ``/clock`` and state k, waits for the command answering
  k (its ``seq``), then steps; an unanswered state is sent again after ``lockstep_timeout``.

With ``wait_for_recorder`` the simulation starts only when a recorder has reported (on
``/clutch_rig/recorder_progress``) that it has matched every plant topic it records and
each of those topics has its subscribers matched on the plant's side too, so a bag starts
with sample 0 on every topic. In lockstep the plant then also stays at most
``record_lead_max`` samples ahead of the last sample the recorder has written (flow control:
a reliable writer keeps only the last 1000 samples for a slow reader, so a recorder that
fell further behind would lose samples); in realtime it never waits for the recorder.

Bad commands never reach the integrator: non-finite values are refused (the last good command
stays), values beyond the actuator limits are clamped; both are counted and logged at most
once every 2 s. In realtime, commands older than ``command_timeout`` make the plant open the
clutch (capacity ramps to 0 at ``safe_clutch_ramp``) and hold the engine at ``idle_speed``.
An open-loop command of one signal keeps the other signal's last value (an engine not
commanded yet stays on the idle governor). ``~/reset`` (std_srvs/Trigger) restarts the
simulation from its initial state, clearing a latched stall.
"""

from __future__ import annotations

import math
import time as wall
from collections.abc import Callable
from dataclasses import replace
from operator import attrgetter

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.clock import Clock, ClockType
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.task import Future
from rosgraph_msgs.msg import Clock as ClockMsg
from std_msgs.msg import Bool, Float64, Float64MultiArray, String
from std_srvs.srv import Trigger

from clutch_msgs_config import interface as itf
from clutch_msgs_config.lifetime import die_with_parent
from clutch_msgs_config.publishers import ReadersOnlyPublisher
from clutch_msgs_config.realtime import LatencyStats, collect_if_disabled
from clutch_msgs_config.ros_params import node_main, parameter_gate, publish_diagnostics
from clutch_msgs_config.serialized import PackedMultiArray, packed_clock, packed_float64
from clutch_msgs_config.vehicle import VehicleParams
from clutch_plant.driveline import SAMPLE_FIELDS, Driveline, Sample
from clutch_plant.faults import FaultInjector, FaultSettings
from clutch_plant.two_plate import TwoPlate, TwoPlateParams

ACK_WAIT = 2.0   # s a stopping plant waits for reliable readers to acknowledge its samples

LOG_EVERY = 2.0        # s between repeated warnings of one kind
MAX_CATCH_UP = 50      # periods stepped in one tick before the plant gives up catching up
STOP_WAIT = 2.0        # s the plant waits at its stop time for the recorder's last report
_SAMPLE_COLUMNS = attrgetter(*(f.label for f in SAMPLE_FIELDS))
_NODE_COLUMNS = tuple((i, f.label) for i, f in enumerate(itf.STATE_FIELDS) if f.source == "node")


def state_row(sample: Sample, **own: float) -> list[float]:
    """The state message's doubles (``itf.STATE_LABELS`` order): the sample's fields and
    the node's own columns (``seq``, ``commands_stale``) given by name."""
    values = [float(v) for v in _SAMPLE_COLUMNS(sample)]
    for index, label in _NODE_COLUMNS:
        values.insert(index, float(own[label]))
    return values


class PlantNode(Node):
    """The driveline of SPEC §2 as a ROS 2 node."""

    def __init__(self) -> None:
        # the parameter gate serves the parameter services (one change per request)
        super().__init__(itf.PLANT_NODE, start_parameter_services=False)
        self.gate = parameter_gate(self, itf.PLANT_NODE, self._on_params)
        values = dict(self.gate.values)
        self.values = self.gate.values
        self.vehicle = VehicleParams.from_values(values)
        self.period = 1.0 / values["control_rate"]
        self.driveline = self._make_model()
        if values["model"] != "basic_two_plate":
            Driveline(self.vehicle).step(0.0, 0.0)  # compile (or load) the kernel first
        self.lockstep = values["time_mode"] == "lockstep"
        self.faults = FaultInjector(FaultSettings.from_values(values), self.period)
        self._last_measured: tuple[int, Sample | None] = (-1, None)  # (seq, sample)
        self.done = Future()
        self.steady = Clock(clock_type=ClockType.STEADY_TIME)

        # commands held between updates (N*m) and the bookkeeping of their quality; an
        # engine never commanded (or not since the safe state) stays on the idle governor
        self.engine_cmd: float | None = None
        self.clutch_cmd = 0.0
        self.applied_clutch = 0.0
        self.commanded = False
        self.last_command_time = self._now()
        # wall time up to which the plant could take commands: the end of its previous tick
        # (a plant that stood still could not receive the commands waiting for it)
        self.receive_until: float | None = None
        self._tick_end: float | None = None
        self.hold_speed = values["initial_engine_speed"]  # governor target, rad/s
        self.stale = False
        self.counters = {"rejected": 0, "clamped": 0, "out_of_step": 0, "late_periods": 0,
                         "stale_events": 0, "resent": 0, "dropped": 0, "answered": 0,
                         "answered_in_time": 0, "recorder_waits": 0}
        self.latency = LatencyStats()  # realtime: wake-up latency of the periodic tick
        self.process_status: dict[str, str] = {}  # real-time settings (run_node fills it)
        self._last_log: dict[str, float] = {}

        control_qos = itf.ros_qos(itf.CONTROL_QOS)
        # the sample publishers send only while a reader is matched (publishers.py)
        self.state_pub = ReadersOnlyPublisher(self.create_publisher(
            Float64MultiArray, itf.STATE_TOPIC, itf.ros_qos(itf.PUBLISH_QOS)))
        # the state published as bytes serialized once per layout (clutch_msgs_config.serialized)
        self.state_packer = PackedMultiArray(itf.STATE_LABELS)
        self.state_msg = self.state_packer.message
        self.signal_pubs = {}
        self.flag_pubs = {}
        rate = values["signal_rate"]
        self.signal_every = max(1, round(values["control_rate"] / rate)) if rate > 0 else 1
        if values["publish_signals"]:
            signal_qos = itf.ros_qos(itf.SIGNAL_QOS)
            self.signal_pubs = {name: ReadersOnlyPublisher(self.create_publisher(
                Float64, topic, signal_qos)) for name, topic in itf.SIGNAL_TOPICS.items()}
            self.flag_pubs = {name: ReadersOnlyPublisher(self.create_publisher(
                Bool, topic, signal_qos)) for name, topic in itf.FLAG_TOPICS.items()}
        self.clock_pub = (ReadersOnlyPublisher(self.create_publisher(
            ClockMsg, itf.CLOCK_TOPIC, itf.ros_qos(itf.CLOCK_QOS))) if self.lockstep else None)
        # /clock and the Float64 signals go out as bytes too (clutch_msgs_config.serialized)
        self.clock_packer = packed_clock()
        self.float64_packer = packed_float64()
        # flow control against the recorder: the last state seq it wrote, and which plant
        # topics it records and has matched (bit masks over itf.PLANT_TOPICS; None: no
        # recorder has reported yet)
        self.recorder_seq = -1.0
        self.recorder_signals = -1.0  # messages the recorder wrote per signal topic (-1: none)
        self.signals_published = 0    # samples whose signal topics this plant published
        self.recorder: itf.RecorderProgress | None = None  # its last report
        self.held = False  # lockstep: answered, but waiting for the recorder to catch up
        self.controller_seen = False  # a command arrived before the start
        # one process (launch_scripts.one_process): states also go straight to the controller
        self.local_controller: Callable[[Float64MultiArray], None] | None = None
        if values["wait_for_recorder"]:
            self.create_subscription(Float64MultiArray, itf.RECORDER_PROGRESS_TOPIC,
                                     self._on_recorder_progress,
                                     itf.ros_qos(itf.PROGRESS_QOS))
        self.diag_pub = self.create_publisher(DiagnosticArray, itf.DIAGNOSTICS_TOPIC, 10)
        # the vehicle a controller's model must agree with, kept for late readers
        self.vehicle_msg = String(data=itf.vehicle_message(self.get_name(), values))
        self.vehicle_pub = self.create_publisher(String, itf.VEHICLE_TOPIC,
                                                 itf.ros_qos(itf.VEHICLE_QOS))
        self.vehicle_pub.publish(self.vehicle_msg)

        self.command_sub = self.create_subscription(Float64MultiArray, itf.COMMAND_TOPIC,
                                                    self.on_command, control_qos)
        self.create_subscription(Float64, itf.ENGINE_TORQUE_CMD_TOPIC,
                                 lambda m: self._on_single(engine=m.data), control_qos)
        self.create_subscription(Float64, itf.CLUTCH_TORQUE_CMD_TOPIC,
                                 lambda m: self._on_single(clutch=m.data), control_qos)

        self.seq = 0
        self.ticks_done = 0
        self.started: float | None = None  # realtime: wall time of period 0 (first tick)
        self.running = False
        self.run_started: float | None = None
        self.stopping: float | None = None  # wall time stop_time was reached
        self.run_cpu = 0.0
        self.last_sent = self._now()
        self._start_timer = self.create_timer(0.02, self._maybe_start, clock=self.steady)
        self.create_timer(1.0, self._diagnose, clock=self.steady)
        self.create_service(Trigger, f"~/{itf.PLANT_RESET_SERVICE}", self._on_reset)
        self._diag_last = (self._now(), 0)
        self.get_logger().info(
            f"plant up: {values['model']}, {values['time_mode']}, "
            f"{values['control_rate']:.0f} Hz, gear "
            f"{self.vehicle.gear} (i = {self.vehicle.ratio:.2f}), J_1 = "
            f"{self.vehicle.reflected_inertia:.3f} kg m^2, vehicle identity "
            f"{itf.vehicle_identity(values)}")
        self._maybe_start()

    def _sample_publishers(self) -> dict[int, object]:
        """The plant's sample publishers by their index in ``itf.PLANT_TOPICS``."""
        by_topic = {itf.STATE_TOPIC: self.state_pub, itf.CLOCK_TOPIC: self.clock_pub}
        by_topic.update({itf.SIGNAL_TOPICS[n]: p for n, p in self.signal_pubs.items()})
        by_topic.update({itf.FLAG_TOPICS[n]: p for n, p in self.flag_pubs.items()})
        return {i: by_topic[t] for i, t in enumerate(itf.PLANT_TOPICS)
                if by_topic.get(t) is not None}

    def _recorder_ready(self) -> bool:
        """Every topic this plant publishes and the recorder records is matched at both
        ends: the recorder's subscription has found this publisher (its report) and this
        publisher has found a subscriber."""
        return self.recorder is not None and self.recorder.all_matched(
            {i: pub.get_subscription_count() for i, pub in self._sample_publishers().items()})

    def _on_recorder_progress(self, msg: Float64MultiArray) -> None:
        progress = itf.read_recorder_progress(msg.data)
        if progress is None:
            if len(msg.data) < len(itf.RECORDER_PROGRESS_LABELS):
                return
            self.counters["rejected"] += 1  # not a recorder's report: waits go on as before
            self._warn("rejected", f"refused a recorder progress report {list(msg.data)!r}")
            return
        self.recorder_seq = progress.sample_seq
        self.recorder_signals = progress.signals_written
        self.recorder = progress
        if self.stopping is not None:
            self._finish()
        elif not self.running:
            self._maybe_start()
        elif self.held and not self._must_wait():
            self.held = False
            self._advance(1)

    def _must_wait(self) -> bool:
        """Lockstep with a recorder: the next sample would lead it by too much."""
        return (self.lockstep and self.values["wait_for_recorder"]
                and self.seq + 1 - self.recorder_seq > self.values["record_lead_max"])

    def _maybe_start(self) -> None:
        """Start the simulation once enough subscribers listen to the state topic (and the
        recorder, if one is awaited, has matched every plant topic it records)."""
        if self.running:
            return
        wanted = self.values["wait_for_subscribers"]
        # awaited subscribers include a controller: it must have greeted (its state reader
        # has matched this plant's writer, its commands arrive here)
        if self.state_pub.get_subscription_count() < wanted or (
                wanted and not self.controller_seen) or (
                self.values["wait_for_recorder"] and not self._recorder_ready()):
            return
        self.running = True
        self.run_started = self._now()
        self.run_cpu = wall.process_time()
        self.destroy_timer(self._start_timer)
        self.get_logger().info(f"simulation started ({self.state_pub.get_subscription_count()}"
                               " subscriber(s) on the state topic)")
        if self.lockstep:
            self.create_timer(self.values["lockstep_timeout"] / 4, self._resend,
                              clock=self.steady)
        self.publish_state()

    # ------------------------------------------------------------------ helpers
    def _make_model(self) -> Driveline | TwoPlate:
        values = self.values
        if values["model"] == "basic_two_plate":
            return TwoPlate(TwoPlateParams.from_values(values), control_period=self.period,
                            integration_step=values["integration_step"])
        return Driveline.from_values(values)

    def _now(self) -> float:
        return wall.monotonic()

    def _warn(self, kind: str, text: str) -> None:
        now = self._now()
        if now - self._last_log.get(kind, -math.inf) >= LOG_EVERY:
            self._last_log[kind] = now
            self.get_logger().warning(f"{text} ({self.counters.get(kind, 0)} so far)")

    def _on_params(self, changed: dict) -> None:
        self.values = self.gate.values
        self.faults.update(FaultSettings.from_values(self.values))
        if isinstance(self.driveline, Driveline):  # the live actuator faults
            self.driveline.set_values(self.values)

    # ------------------------------------------------------------------ commands
    def _accept(self, engine: float | None, clutch: float | None) -> bool:
        """Validate and hold new commands; False when refused."""
        for value in (engine, clutch):
            if value is not None and not math.isfinite(value):
                self.counters["rejected"] += 1
                self._warn("rejected", f"refused a non-finite torque command {value!r}")
                return False
        v = self.vehicle
        if engine is not None:
            held = min(max(engine, v.engine_torque_min), v.engine_torque_max)
            if held != engine:
                self.counters["clamped"] += 1
                self._warn("clamped", f"engine torque {engine:.6g} N*m clamped to "
                           f"[{v.engine_torque_min}, {v.engine_torque_max}]")
            self.engine_cmd = held
        if clutch is not None:
            held = min(max(clutch, 0.0), v.clutch_torque_max)
            if held != clutch:
                self.counters["clamped"] += 1
                self._warn("clamped", f"clutch torque {clutch:.6g} N*m clamped to "
                           f"[0, {v.clutch_torque_max}]")
            self.clutch_cmd = held
        self.commanded = True
        self.last_command_time = self._now()
        if self.stale:
            self.stale = False
            self.get_logger().info("fresh commands: leaving the safe state")
        return True

    def on_command(self, msg: Float64MultiArray) -> None:
        """A controller's labelled command, from DDS or from the one-process rig."""
        if not self.running:  # a controller's command before the start: it is there, and
            self.controller_seen = True  # its state reader has found this plant
            self._maybe_start()
            return
        if self.done.done() or self.stopping is not None:
            return
        data = msg.data
        if len(data) < len(itf.COMMAND_LABELS):
            self.counters["rejected"] += 1
            self._warn("rejected", f"refused a command with {len(data)} values "
                       f"(expected {', '.join(itf.COMMAND_LABELS)})")
            return
        seq, engine, clutch = data[0], data[1], data[2]
        if seq < 0 and not self.counters["answered"]:
            return  # the controller's greeting (safe command) before its first answer
        if self.lockstep and seq != self.seq:
            self.counters["out_of_step"] += 1
            return
        if seq == self.seq:
            self.counters["answered_in_time"] += 1
        if 0 <= seq <= self.seq:
            self.counters["answered"] += 1
        accepted = self._accept(engine, clutch)
        if self.lockstep:  # a refused command still answers the handshake: the last good
            if self.held:  # command is held for this period
                return  # (a re-sent answer while the recorder catches up)
            if self._must_wait():
                self.held = True
                self.counters["recorder_waits"] += 1
                return
            self._advance(1)
        elif not accepted:
            return

    def _on_single(self, engine: float | None = None, clutch: float | None = None) -> None:
        """An open-loop command of one signal; the other keeps its last value (an engine
        not commanded yet stays on the idle governor, a clutch not commanded stays open)."""
        self._accept(engine, clutch)

    def _governor(self, target: float) -> float:
        """Engine torque (N*m) of the idle governor holding ``target`` rad/s."""
        v = self.vehicle
        speed = float(self.driveline.engine_speed[0])
        engine = v.engine_damping * speed + self.values["idle_gain"] * (target - speed)
        return min(max(engine, v.engine_torque_min), v.engine_torque_max)

    def _effective(self) -> tuple[float, float]:
        """Commands the integrator gets this period (safe values when stale)."""
        timeout = self.values["command_timeout"]
        # measured up to the end of the previous tick: while the plant's own process stood
        # still (a late tick) the commands waiting in its queue could not be taken
        until = self.receive_until if self.receive_until is not None else self._now()
        age = until - self.last_command_time
        stale = not self.lockstep and timeout > 0 and age > timeout
        if stale and not self.stale and self.commanded:
            self.counters["stale_events"] += 1
            self.get_logger().warning(
                f"commands stale for more than {timeout} s: opening the clutch, engine to idle")
            # held commands end here: a fresh command of one signal does not revive the other
            self.engine_cmd, self.clutch_cmd = None, 0.0
            self.hold_speed = self.values["idle_speed"]
        self.stale = stale and self.commanded
        if not self.commanded or self.stale:
            clutch = max(0.0, self.applied_clutch - self.values["safe_clutch_ramp"]
                         * self.period)
            return self._governor(self.hold_speed), clutch
        engine = self.engine_cmd if self.engine_cmd is not None else self._governor(
            self.hold_speed)
        return engine, self.clutch_cmd

    def _on_reset(self, _request, response):
        """``~/reset`` (std_srvs/Trigger): restart the simulation from its initial state,
        clearing a latched stall without restarting the node."""
        before = self.driveline.sample()
        self.driveline = self._make_model()
        self.faults = FaultInjector(FaultSettings.from_values(self.values), self.period)
        self._last_measured = (-1, None)
        self.engine_cmd, self.clutch_cmd, self.applied_clutch = None, 0.0, 0.0
        self.commanded = self.stale = False
        self.hold_speed = self.values["initial_engine_speed"]
        self.last_command_time = self._now()
        self.receive_until = self._tick_end = None
        self.seq = self.ticks_done = 0
        self.started = None
        self.held = False
        self.stopping = None
        was = "the engine had stalled" if before.engine_stalled else "the engine was running"
        response.success = True
        response.message = (f"restarted from the initial state at t = 0 ({was} at "
                            f"t = {before.time:.3f} s); engine on the idle governor, "
                            "clutch open")
        self.get_logger().info(f"reset: {response.message}")
        if self.running:
            self.publish_state()
        return response

    # ------------------------------------------------------------------ stepping
    def _advance(self, periods: int) -> None:
        for _ in range(periods):
            engine, clutch = self._effective()
            self.applied_clutch = clutch
            self.driveline.step(engine, clutch)
            self.seq += 1
            self.publish_state()
            stop = self.values["stop_time"]
            if stop > 0 and self.driveline.time >= stop - 1e-9:
                if self.stopping is None:
                    self.stopping = self._now()
                    self.get_logger().info(f"stop_time {stop} s reached: {self.run_summary()}")
                    if not self.lockstep:  # as rttest prints it
                        self.get_logger().info("wake-up latency histogram (us): " + ", ".join(
                            f"{label}: {count}" for label, count in self.latency.histogram()))
                    self._diagnose()  # the final counts, for the bag
                    self._finish()
                return

    def next_deadline(self) -> float | None:
        """Realtime: the steady-clock time (s) the next period is due (None: none due)."""
        if self.lockstep or not self.running or self.done.done():
            return None
        if self.started is None:
            return self._now()  # the first tick starts real time
        return self.started + (self.ticks_done + 1) * self.period

    def on_deadline(self) -> None:
        """Called by the process loop at (or after) ``next_deadline()``."""
        self._tick()

    def _tick(self) -> None:
        if self.stopping is not None:
            self._finish()
        if self.done.done() or self.stopping is not None:
            return
        now = self._now()
        self.receive_until, self._tick_end = (self._tick_end if self._tick_end is not None
                                              else now), now
        if self.started is None:  # real time starts at the first tick, not before it
            self.started = now - self.period
        # wake-up latency: from the instant the next period was due to this tick
        self.latency.add(now - (self.started + (self.ticks_done + 1) * self.period))
        due = int((now - self.started) / self.period)
        behind = due - self.ticks_done
        if behind <= 0:
            return
        if behind > 1:
            self.counters["late_periods"] += behind - 1
        if behind > MAX_CATCH_UP:  # a long stall of the machine: resynchronise
            self._warn("late_periods", f"{behind} periods late; resynchronising")
            self.ticks_done = due - 1
            behind = 1
        self.ticks_done += behind
        self._advance(behind)
        self._tick_end = self._now()

    def _resend(self) -> None:
        if self.stopping is not None:
            self._finish()
        if self.done.done() or self.held or self.stopping is not None:
            return
        if self._now() - self.last_sent >= self.values["lockstep_timeout"]:
            self.counters["resent"] += 1
            self.publish_state()

    def _measured(self) -> Sample | None:
        """The sample as the rig's sensors report it (None: this one is dropped); a re-sent
        sample is the one measured before (the sensors measure each sample once)."""
        if self._last_measured[0] == self.seq:
            return self._last_measured[1]
        s = self.driveline.sample()
        if self.faults.settings.active:
            # a lockstep plant must answer every step: it never drops a sample
            measured = self.faults.measure(s.engine_speed, s.clutch_speed, s.wheel_speed,
                                           allow_drop=not self.lockstep)
            if measured is None:
                self.counters["dropped"] += 1
                s = None
            else:
                engine, clutch, wheel = measured[0][:, 0]
                s = replace(s, engine_speed=float(engine), clutch_speed=float(clutch),
                            wheel_speed=float(wheel), slip_speed=float(engine - clutch))
        self._last_measured = (self.seq, s)
        return s

    def publish_state(self) -> None:
        """Publish the current sample (state, signals, clock) as the sensors measure it."""
        s = self._measured()
        if s is None:
            return
        if self.clock_pub is not None:  # before the state: a bag's log time >= sample time
            self.clock_pub.publish(self.clock_packer.pack(
                *divmod(int(round(s.time * 1e9)), 1_000_000_000)))
        # every other topic of a sample goes before its state: a recorder that has written
        # state k has every message of samples <= k (one writer process, one order)
        if self.seq % self.signal_every == 0:
            self.signals_published += bool(self.signal_pubs or self.flag_pubs)
            pack = self.float64_packer.pack
            for name, pub in self.signal_pubs.items():
                pub.publish(pack(getattr(s, name)))
            for name, pub in self.flag_pubs.items():
                pub.publish(Bool(data=getattr(s, name)))
        values = state_row(s, seq=self.seq, commands_stale=self.stale)
        self.state_pub.publish(self.state_packer.pack(values))
        if self.local_controller is not None:  # one process: straight to the controller too
            self.local_controller(self.state_packer.fill(values))
        if self.lockstep:
            self.last_sent = self._now()

    def _finish(self) -> None:
        """Done once the recorder (if one is awaited) has written the last state, so the
        bag ends with it; ``STOP_WAIT`` s at most."""
        if self.done.done():
            return
        if (self.values["wait_for_recorder"] and not self._recorder_has_all()
                and self._now() - self.stopping < STOP_WAIT):
            return  # the next progress report (or the resend timer) calls again
        if self.values["wait_for_recorder"] and not self._recorder_has_all():
            self.get_logger().warning(
                f"the recorder wrote state {self.recorder_seq:.0f} of {self.seq} and "
                f"{self.recorder_signals:.0f} of {self.signals_published} signal samples "
                f"within {STOP_WAIT} s; stopping anyway")
        self.done.set_result(True)

    def recorded_to_end(self) -> bool:
        """The awaited recorder has written every sample up to the last one (its report
        covers state, command and controller status)."""
        return bool(self.values["wait_for_recorder"]) and self._recorder_has_all()

    def _recorder_has_all(self) -> bool:
        """The recorder's last report: every state, command and status up to the last
        sample, and (when it records them) every sample of the signal topics."""
        return self.recorder_seq >= self.seq and (
            self.recorder_signals < 0 or self.recorder_signals >= self.signals_published)

    def run_summary(self) -> str:
        """One line on the run so far: speed, answers, late periods, wake-up latency."""
        wall_s = self._now() - self.run_started if self.run_started is not None else 0.0
        cpu_us = (wall.process_time() - self.run_cpu) / max(self.seq, 1) * 1e6 if (
            self.run_started is not None) else 0.0
        c = self.counters
        text = (f"{self.seq} periods in {wall_s:.2f} s wall "
                f"({self.driveline.time / max(wall_s, 1e-9):.2f}x real time, {cpu_us:.0f} us "
                f"CPU of this process per period); answered "
                f"{c['answered']} (in time {c['answered_in_time']})")
        if self.lockstep:
            return text + f", resent {c['resent']}, recorder waits {c['recorder_waits']}"
        return (text + f", late periods {c['late_periods']}, stale events "
                f"{c['stale_events']}; wake-up latency {self.latency.text()}")

    def _diagnose(self) -> None:
        now = self._now()
        last_time, last_seq = self._diag_last
        rate = (self.seq - last_seq) / max(now - last_time, 1e-9)
        self._diag_last = (now, self.seq)
        collect_if_disabled()
        s = self.driveline.sample()
        wake = self.latency.summary()
        timing = [(f"wakeup_{k}", f"{v:.0f}") for k, v in wake.items() if k != "samples"]
        status = DiagnosticStatus(name=f"{self.get_name()}: driveline", hardware_id="sim")
        if s.engine_stalled:
            status.level, status.message = DiagnosticStatus.ERROR, "engine stalled"
        elif self.stale:
            status.level, status.message = DiagnosticStatus.WARN, "commands stale: safe state"
        else:
            status.level, status.message = DiagnosticStatus.OK, "running"
        publish_diagnostics(self, self.diag_pub, status, (
            ("loop_rate_hz", f"{rate:.1f}"), ("sim_time_s", f"{s.time:.3f}"),
            ("clutch_stuck", s.clutch_stuck), ("engine_stalled", s.engine_stalled),
            ("commands_stale", self.stale), ("periods", self.seq), *self.counters.items(),
            *timing, *((f"rt_{k}", v) for k, v in self.process_status.items())))

    def close(self) -> None:
        """Before the process goes, let reliable subscribers (the recorder) take the samples
        they have not acknowledged yet: at most ACK_WAIT s (a dead reader does not hold us)."""
        if self.recorded_to_end():
            return  # the recorder has reported the last state (so every sample) written;
        #         an acknowledgement would only come with the writers' next heartbeat (~1 s)
        deadline = wall.monotonic() + ACK_WAIT
        for publisher in self._sample_publishers().values():
            left = deadline - wall.monotonic()
            if left <= 0:
                break
            publisher.wait_for_all_acked(Duration(seconds=left))


def main(args: list[str] | None = None) -> int:
    die_with_parent(enabled=args is None)
    return node_main(PlantNode, itf.PLANT_NODE, args)


if __name__ == "__main__":  # pragma: no cover
    main()
