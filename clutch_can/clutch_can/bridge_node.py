"""CAN bridge node: the rig's topics on one side, a bench's CAN frames (the rig's DBC) on the
other, so the controller node runs unchanged against a bench.

Bench -> ROS: a reader thread takes every frame from the bus (``bus.recv``) and decodes it
with the codec (``clutch_can.codec.RigCodec.decode_bench``: E2E profile 2 checks, ranges).
A sample is its RigTorques then its RigSpeeds; when the RigSpeeds arrives the state
(``/clutch_rig/state``, the plant's labelled layout) is published from that thread, with
``seq`` the unwrapped 16-bit SampleIndex and ``time`` = ``seq * bench_period`` (time is the
bench's sample count, not a clock of the bridge; ``bench_state`` has the column rules). With
``publish_clock`` a ``/clock`` of that time goes out just before each state (the recorder of a
lockstep run takes its log time from it). The node's vehicle (its own ``vehicle.*``, the
bench's) is published once, latched, on ``/clutch_rig/vehicle`` as the plant does, so the
controller's mismatch check works.

ROS -> bench: each ``/clutch_rig/command`` becomes a RigCommand (mode run, its torques,
``Command_SampleEcho`` = ``seq`` mod 65536), sent at once. A command with ``seq`` -1 (the
controller's greeting or its own safe command) is answered with the safe command. The safe
command is mode safe with both torques 0 and the SampleIndex of the last bench sample as its
echo; it is sent
- instead of a refused command (non-finite, out of the vehicle's or the DBC's range, a bad
  ``seq``: counted, logged at most once every 2 s per kind),
- at the bench cycle (``bench_period``) while no valid command came for ``command_timeout``,
  while ``enabled`` is false and while the bus is lost, until commands come back.

Refused and counted on /diagnostics, never passed on: E2E failures (repeated counter, counter
jump, bad CRC), out-of-range values, frames of a wrong length, unknown frames, error frames,
failed sends. The bus state (python-can's ``bus.state``, polled, and SocketCAN error frames):
error passive or bus-off is /diagnostics ERROR and the bench counts as lost (no state is
published) until the bus is error active again. No valid bench frame for ``feedback_timeout``
is /diagnostics WARN "bench silent": the bridge publishes nothing it did not receive, the
controller's own stale rule acts.
"""

from __future__ import annotations

import math
import threading
import time as wall

import can
from can.interfaces import VALID_INTERFACES
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rosgraph_msgs.msg import Clock as ClockMsg
from std_msgs.msg import Float64MultiArray, String

from clutch_can.bench_state import (
    SAMPLE_INDEX_MOD,
    BusHealth,
    Limits,
    SampleClock,
    StateAssembler,
    check_command,
)
from clutch_can.codec import Command, DbcError, FrameError, RigCodec
from clutch_msgs_config import interface as itf
from clutch_msgs_config.config import ConfigError
from clutch_msgs_config.lifetime import die_with_parent
from clutch_msgs_config.realtime import collect_if_disabled
from clutch_msgs_config.ros_params import node_main, parameter_gate, publish_diagnostics
from clutch_msgs_config.serialized import PackedMultiArray, packed_clock
from clutch_msgs_config.throttled_log import ThrottledLog
from clutch_msgs_config.vehicle import VehicleParams

BRIDGE_NODE = "clutch_can_bridge"
MODE_SAFE, MODE_RUN = 0, 1
POLL_EVERY = 0.05   # s between two polls of python-can's bus state
JOIN_WAIT = 1.0     # s the node waits for its reader thread at close
FRAME_COUNTERS = {"crc": "e2e_crc", "counter_repeated": "e2e_counter_repeated",
                  "counter_jump": "e2e_counter_jump", "range": "out_of_range_frames",
                  "length": "bad_length_frames", "unknown_id": "unknown_frames",
                  "error_frame": "error_frames", "decode": "undecodable_frames"}
BUS_WORDS = {"active": "bus error active", "warning": "bus error warning",
             "passive": "bus error passive", "bus_off": "bus-off"}


class BridgeNode(Node):
    """The bench behind the rig's topics (module docstring); ``node_kwargs`` go to rclpy's
    Node (``context``, ``parameter_overrides``)."""

    def __init__(self, **node_kwargs) -> None:
        super().__init__(BRIDGE_NODE, start_parameter_services=False, **node_kwargs)
        self.gate = parameter_gate(self, BRIDGE_NODE, self._on_params)
        values = self.gate.values
        interface = values["can.interface"]
        if interface not in VALID_INTERFACES:
            raise ConfigError(f"can.interface {interface!r} is not a python-can interface "
                              f"(one of: {', '.join(sorted(VALID_INTERFACES))})")
        try:
            self.codec = RigCodec(values["can.dbc"] or None)
        except DbcError as error:
            raise ConfigError(f"can.dbc: {error}") from None
        vehicle = VehicleParams.from_values(values)
        self.limits = Limits(vehicle.engine_torque_min, vehicle.engine_torque_max,
                             vehicle.clutch_torque_max)
        self.period = float(values["bench_period"])
        self.clock = SampleClock(self.period)
        self.assembler = StateAssembler(self.clock)
        self.health = BusHealth()
        self.counters = {"states": 0, "commands_sent": 0, "safe_commands_sent": 0,
                         "non_finite_commands": 0, "out_of_range_commands": 0,
                         "malformed_commands": 0, **dict.fromkeys(FRAME_COUNTERS.values(), 0),
                         "unpaired_frames": 0, "dropped_while_lost": 0, "send_errors": 0,
                         "receive_errors": 0, "bench_silent_events": 0, "stale_events": 0,
                         "sample_restarts": 0, "log_lines_suppressed": 0}
        self._lock = threading.Lock()       # counters and the send path (codec's counter)
        self._log = ThrottledLog(self.get_logger(), self.counters,
                                 lambda: self._count("log_lines_suppressed"))
        self.process_status: dict[str, str] = {}  # real-time settings (run_node fills it)
        now = wall.monotonic()
        self.started = now
        self.last_command = now      # monotonic time of the last valid command
        self.commanded = False       # a valid command has come
        self.last_frame: float | None = None  # monotonic time of the last valid bench frame
        self.last_index = 0          # the last bench SampleIndex (the safe command's echo)
        self.last_seq: int | None = None
        self.holding: str | None = None  # why the bridge holds the safe command, or None
        self.silent = False
        self._last_safe = -math.inf
        self.frames = 0  # frames the reader took off the bus
        self.reader_cpu = (0.0, 0)  # (CPU s of the reader thread, frames) at its last poll

        self.state_packer = PackedMultiArray(itf.STATE_LABELS)
        self.clock_packer = packed_clock()
        self.state_pub = self.create_publisher(Float64MultiArray, itf.STATE_TOPIC,
                                               itf.ros_qos(itf.PUBLISH_QOS))
        self.clock_pub = (self.create_publisher(ClockMsg, itf.CLOCK_TOPIC,
                                                itf.ros_qos(itf.CLOCK_QOS))
                          if values["publish_clock"] else None)
        self.diag_pub = self.create_publisher(DiagnosticArray, itf.DIAGNOSTICS_TOPIC, 10)
        self.vehicle_pub = self.create_publisher(String, itf.VEHICLE_TOPIC,
                                                 itf.ros_qos(itf.VEHICLE_QOS))
        self.vehicle_pub.publish(String(data=itf.vehicle_message(self.get_name(), values)))
        self.create_subscription(Float64MultiArray, itf.COMMAND_TOPIC, self.on_command,
                                 itf.ros_qos(itf.CONTROL_QOS))
        self.create_timer(1.0, self._diagnose, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self._diag_last = (now, 0)
        self._cpu_last = (0.0, 0)

        try:
            self.bus = can.Bus(interface=interface, channel=values["can.channel"],
                               bitrate=values["can.bitrate"])
        except (can.CanError, OSError, ValueError, ImportError) as error:
            raise ConfigError(f"cannot open the CAN bus ({interface} channel "
                              f"{values['can.channel']!r}): {str(error).splitlines()[0]}"
                              ) from None
        # the watchdogs count from here: the node's set-up above is no silence of the bench
        self.started = self.last_command = wall.monotonic()
        self._stop = threading.Event()
        self._reader = threading.Thread(target=self._read, name="can-reader", daemon=True)
        self._reader.start()
        self.get_logger().info(
            f"bridge up: {interface} channel {values['can.channel']!r} at "
            f"{values['can.bitrate']} bit/s, DBC {values['can.dbc'] or 'shipped'}, bench "
            f"period {self.period * 1e3:g} ms, vehicle identity {itf.vehicle_identity(values)}")

    # ------------------------------------------------------------------ helpers
    def _count(self, kind: str, n: int = 1) -> None:
        with self._lock:
            self.counters[kind] += n

    def _on_params(self, changed: dict) -> None:
        if changed.get("enabled") is False:
            self._log("enabled", "disabled: the safe command at the bench cycle", warn=False)

    # ------------------------------------------------------------------ ROS -> bench
    def _send(self, command: Command) -> bool:
        """Encode and send one RigCommand (False: refused by the codec or the bus)."""
        with self._lock:
            try:
                frame = self.codec.encode_command(command)
                self.bus.send(frame, timeout=self.period)
            except FrameError:
                raise
            except can.CanError as error:
                self.counters["send_errors"] += 1
                reason = str(error).splitlines()[0] if str(error) else type(error).__name__
            else:
                self.counters["safe_commands_sent" if command.mode == MODE_SAFE
                              else "commands_sent"] += 1
                return True
        self._log("send_errors", f"could not send a RigCommand: {reason}")
        return False

    def send_safe(self) -> None:
        """The safe command: mode safe, torques 0, echo the last bench SampleIndex."""
        self._last_safe = wall.monotonic()
        self._send(Command(mode=MODE_SAFE, engine_torque=0.0, clutch_torque=0.0,
                           sample_echo=self.last_index))

    def on_command(self, msg: Float64MultiArray) -> None:
        """A controller's labelled command (seq, engine torque, clutch torque)."""
        checked, kind, reason = check_command(msg.data, self.limits)
        if checked is None:
            self._count(kind)
            self._log(kind, reason)
            self.send_safe()
            return
        seq, engine, clutch = checked
        self.last_command = wall.monotonic()
        self.commanded = True
        if self.holding == "no commands":
            self.holding = None
            self._log("commands_back", "commands back: passing them to the bench", warn=False)
        if self._hold_reason() is not None:
            return  # disabled or the bus is lost: the reader's cycle sends the safe command
        if seq < 0:  # the controller's greeting or its own safe command
            self.send_safe()
            return
        try:
            self._send(Command(mode=MODE_RUN, engine_torque=engine, clutch_torque=clutch,
                               sample_echo=seq % SAMPLE_INDEX_MOD))
        except FrameError as error:  # beyond the DBC's range: never clipped silently
            self._count("out_of_range_commands")
            self._log("out_of_range_commands", f"refused a command: {error}; safe command "
                      "sent instead")
            self.send_safe()

    def _hold_reason(self, now: float | None = None) -> str | None:
        """Why the bench must get the safe command at its cycle now (None: it need not)."""
        values = self.gate.values
        if not values["enabled"]:
            return "disabled"
        if self.health.lost:
            return "bus lost"
        timeout = values["command_timeout"]
        now = wall.monotonic() if now is None else now
        if timeout > 0 and now - self.last_command > timeout:
            return "no commands"
        return None

    def _command_watchdog(self, now: float) -> None:
        reason = self._hold_reason(now)
        if reason == "no commands" and self.holding != reason:
            self._count("stale_events")
            self._log("stale_events", f"no valid command for "
                      f"{self.gate.values['command_timeout']} s: the safe command at the "
                      "bench cycle")
        self.holding = reason
        if reason is not None and now - self._last_safe >= self.period:
            try:
                self.send_safe()
            except FrameError as error:  # the safe command itself: a DBC that cannot say it
                self._log("send_errors", f"could not encode the safe command: {error}")

    # ------------------------------------------------------------------ bench -> ROS
    def _read(self) -> None:
        """The reader thread: frames, the bus state, the silence and command watchdogs."""
        next_poll = 0.0
        while not self._stop.is_set():
            try:
                msg = self.bus.recv(timeout=self.period)
            except (can.CanError, OSError, ValueError) as error:
                if self._stop.is_set():
                    return
                self._count("receive_errors")
                self._log("receive_errors", f"could not receive from the bus: {error}")
                wall.sleep(self.period)
                msg = None
            now = wall.monotonic()
            if now >= next_poll:
                next_poll = now + POLL_EVERY
                self._poll_state()
                self.reader_cpu = (wall.thread_time(), self.frames)  # for /diagnostics
            if msg is not None:
                self.frames += 1
                self._on_frame(msg, now)
            self._check_silence(now)
            self._command_watchdog(now)

    def _poll_state(self) -> None:
        was = self.health.level
        try:
            state = self.bus.state
        except (can.CanError, NotImplementedError, OSError):
            return
        self.health.poll(state)
        self._bus_changed(was, "bus state")

    def _bus_changed(self, was: str, source: str) -> None:
        level = self.health.level
        if level == was:
            return
        if self.health.lost:
            self.assembler.reset()
            self._log("bus", f"{source}: {BUS_WORDS[level]}: bench lost, no state "
                      "published, the safe command at the bench cycle")
        else:
            self._log("bus", f"{source}: {BUS_WORDS[level]}: bench back", warn=False)

    def _on_frame(self, msg: can.Message, now: float) -> None:
        if msg.is_error_frame:
            was = self.health.level
            self.health.error_frame(msg)
            self._count("error_frames")
            self._log("error_frames", f"error frame (class 0x{msg.arbitration_id:x}, data "
                      f"{bytes(msg.data).hex()}) refused")
            self._bus_changed(was, "error frame")
            return
        try:
            name, values = self.codec.decode_bench(msg)
        except FrameError as error:
            kind = FRAME_COUNTERS.get(error.kind, "undecodable_frames")
            self._count(kind)
            self._log(kind, f"refused a frame: {error}")
            return
        self.last_frame = now
        if self.silent:
            self.silent = False
            self._log("bench_back", "bench frames again", warn=False)
        if self.health.lost:
            self._count("dropped_while_lost")
            return
        if name == "RigTorques":
            self.last_index = int(values["SampleIndex"])
        unpaired = self.assembler.unpaired
        restarts = self.clock.restarts
        row = self.assembler.take(name, values, commands_stale=(
            self.holding == "no commands" and self.commanded))
        if self.assembler.unpaired != unpaired:
            self._count("unpaired_frames")
        if self.clock.restarts != restarts:
            self._count("sample_restarts")
            self._log("sample_restarts", f"the bench's SampleIndex stepped back: a bench "
                      f"restart, seq starts again at {int(row[0])}", warn=False)
        if row is None:
            return
        self.last_seq = int(row[0])
        try:
            if self.clock_pub is not None:  # before the state: a bag's log time >= its time
                self.clock_pub.publish(self.clock_packer.pack(
                    *divmod(int(round(row[1] * 1e9)), 1_000_000_000)))
            self.state_pub.publish(self.state_packer.pack(row))
        except Exception:  # the context went down under the reader
            if self._stop.is_set() or not self.context.ok():
                return
            raise
        self._count("states")

    def _check_silence(self, now: float) -> None:
        timeout = self.gate.values["feedback_timeout"]
        since = self.last_frame if self.last_frame is not None else self.started
        if timeout > 0 and not self.silent and now - since > timeout:
            self.silent = True
            self._count("bench_silent_events")
            self._log("bench_silent_events", f"bench silent: no valid bench frame for "
                      f"{timeout} s")

    # ------------------------------------------------------------------ diagnostics
    def _diagnose(self) -> None:
        now = wall.monotonic()
        last_time, last_count = self._diag_last
        with self._lock:
            counters = dict(self.counters)
        rate = (counters["states"] - last_count) / max(now - last_time, 1e-9)
        self._diag_last = (now, counters["states"])
        cpu, frames = self.reader_cpu
        last_cpu, last_frames = self._cpu_last
        self._cpu_last = (cpu, frames)
        per_frame = ((cpu - last_cpu) / (frames - last_frames) * 1e6
                     if frames > last_frames else 0.0)
        collect_if_disabled()
        values = self.gate.values
        status = DiagnosticStatus(name=f"{self.get_name()}: bench on CAN",
                                  hardware_id=f"{values['can.interface']}:"
                                              f"{values['can.channel']}")
        level = self.health.level
        # the worst first: the bus lost (ERROR), the bench silent, the safe command held
        words = [f"{BUS_WORDS[level]}: bench lost"] if self.health.lost else []
        words += ["bench silent"] if self.silent else []
        words += [f"safe command at the bench cycle ({self.holding})"] if (
            self.holding is not None and not self.health.lost) else []
        status.level = (DiagnosticStatus.ERROR if self.health.lost else
                        DiagnosticStatus.WARN if words else DiagnosticStatus.OK)
        status.message = "; ".join(words) or "running"
        publish_diagnostics(self, self.diag_pub, status, (
            ("state_rate_hz", f"{rate:.1f}"), ("bus_state", level), ("frames", self.frames),
            ("reader_cpu_us_per_frame", f"{per_frame:.0f}"),
            ("last_seq", self.last_seq if self.last_seq is not None else "none"),
            ("holding_safe", self.holding or "no"), ("bench_silent", self.silent),
            *self.health.events.items(), *counters.items(),
            ("refused_parameter_sets", self.gate.refused),
            *((f"rt_{k}", v) for k, v in self.process_status.items())))

    def close(self) -> None:
        """Stop the reader thread and release the bus (the bench's own watchdog then holds
        it safe)."""
        stop = getattr(self, "_stop", None)
        if stop is None or stop.is_set():
            return
        stop.set()
        self._reader.join(JOIN_WAIT)
        self.bus.shutdown()


def main(args: list[str] | None = None) -> int:
    die_with_parent(enabled=args is None)
    return node_main(BridgeNode, BRIDGE_NODE, args)


if __name__ == "__main__":  # pragma: no cover
    main()
