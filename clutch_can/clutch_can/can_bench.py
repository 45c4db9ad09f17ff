"""``clutch-can-bench``: the rig emulator and the CAN bridge node in one process.

``clutch-can-bench --ros-args --params-file rig.yaml`` (what ``clutch-rig --can virtual``
starts instead of the plant node) hosts the ``clutch_can_bridge`` node
(``clutch_can.bridge_node``, its ``clutch_can_bridge`` section of the file) and, in a thread,
the rig emulator (``clutch_can.emulator``) on the bridge's bus: python-can's ``virtual`` bus
connects the buses of one process only, so the two share the process, nothing else. The
emulator simulates the plant the file's ``clutch_plant`` section describes (the values the
plant node would take), so the run is the plant node's run with CAN between plant and ROS:

    controller -> /clutch_rig/command -> bridge -> RigCommand -> emulator (driveline kernel)
    emulator -> RigTorques + RigSpeeds (+ RigThermal) -> bridge -> /clutch_rig/state -> ...

Time is the bench's: sample k's time is k x the control period (the emulator's sample index,
16 bits on the bus, unwrapped by the bridge, which publishes it as the state's time and, with
``publish_clock``, as /clock just before the state). In lockstep the emulator steps only on
the command that echoes its current sample, so the run is deterministic; in realtime it steps
on its own steady clock with the latest valid command.

The ``clutch_can_bench`` node (a thin shell, no parameters of its own) applies the plant
node's start and stop rules around the emulator: it starts the bench (sample 0 goes out) only
once ``wait_for_subscribers`` readers (the controller, which must have greeted, and the
recorder) listen to the bridge's state and, with ``wait_for_recorder``, the recorder has
matched every topic of the bridge's it records; in lockstep it holds the bench at most
``record_lead_max`` samples ahead of what the recorder has written; at ``stop_time`` the
process ends once the recorder has the last state (``STOP_WAIT`` s at most). Its
/diagnostics (1 Hz) carry the emulator's counters.
"""

from __future__ import annotations

import sys
import time as wall

import can
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.task import Future
from std_msgs.msg import Float64MultiArray

from clutch_can.bridge_node import BRIDGE_NODE, BridgeNode
from clutch_can.emulator import RigEmulator
from clutch_msgs_config import interface as itf
from clutch_msgs_config.config import ConfigError, node_params
from clutch_msgs_config.lifetime import die_with_parent
from clutch_msgs_config.ros_params import (
    exit_now,
    params_files_from_args,
    publish_diagnostics,
    run_nodes,
)

BENCH_NODE = "clutch_can_bench"
PROCESS_NAME = "clutch_can_bench"
STOP_WAIT = 2.0   # s the bench waits at its stop time for the recorder's last report
START_POLL = 0.02  # s between looks at the start conditions


class BenchNode(Node):
    """The emulator's ROS shell: start, recorder flow control, stop, /diagnostics."""

    def __init__(self, bridge: BridgeNode, values: dict, **node_kwargs) -> None:
        super().__init__(BENCH_NODE, **node_kwargs)
        self.bridge = bridge
        self.values = values
        self.done = Future()
        b = bridge.gate.values
        try:
            self.bus = can.Bus(interface=b["can.interface"], channel=b["can.channel"],
                               bitrate=b["can.bitrate"])
        except (can.CanError, OSError, ValueError, ImportError) as error:
            raise ConfigError(f"the emulator cannot open the CAN bus: "
                              f"{str(error).splitlines()[0]}") from None
        try:
            self.emulator = RigEmulator(values, self.bus, log=self.get_logger().info,
                                        hold=self._hold if values["wait_for_recorder"] else None)
            if abs(self.emulator.settings.period - float(b["bench_period"])) > 1e-12:
                raise ConfigError(f"{BRIDGE_NODE}:bench_period {b['bench_period']} s differs "
                                  "from the plant's control period "
                                  f"{self.emulator.settings.period} s")
        except (ConfigError, ValueError):
            self.bus.shutdown()
            raise
        self.recorder_seq = -1.0
        self.recorder_signals = -1.0
        self.recorder: itf.RecorderProgress | None = None  # its last report
        self.controller_seen = False
        self.stopping: float | None = None
        self.run_started: float | None = None
        self.run_cpu = 0.0
        self.steady = Clock(clock_type=ClockType.STEADY_TIME)
        if values["wait_for_recorder"]:
            self.create_subscription(Float64MultiArray, itf.RECORDER_PROGRESS_TOPIC,
                                     self._on_recorder_progress,
                                     itf.ros_qos(itf.PROGRESS_QOS))
        self._greeting_sub = (
            self.create_subscription(Float64MultiArray, itf.COMMAND_TOPIC, self._on_command,
                                     itf.ros_qos(itf.CONTROL_QOS))
            if values["wait_for_subscribers"] else None)
        self.diag_pub = self.create_publisher(DiagnosticArray, itf.DIAGNOSTICS_TOPIC, 10)
        self._timer = self.create_timer(START_POLL, self._poll, clock=self.steady)
        self.create_timer(1.0, self._diagnose, clock=self.steady)
        self.get_logger().info(
            f"rig emulator up: {values['time_mode']}, {values['control_rate']:.0f} Hz, on "
            f"{b['can.interface']} channel {b['can.channel']!r}")

    # ------------------------------------------------------------------ start
    def _bridge_publishers(self) -> dict[int, object]:
        """The bridge's sample publishers by their index in ``itf.PLANT_TOPICS``."""
        return {itf.PLANT_TOPICS.index(p.topic_name): p for p in self.bridge.publishers
                if p.topic_name in itf.PLANT_TOPICS}

    def _recorder_ready(self) -> bool:
        """Every bridge topic the recorder records is matched at both ends."""
        return self.recorder is not None and self.recorder.all_matched(
            {i: pub.get_subscription_count() for i, pub in self._bridge_publishers().items()})

    def _ready(self) -> bool:
        wanted = self.values["wait_for_subscribers"]
        state = self.bridge.state_pub
        return not (state.get_subscription_count() < wanted
                    or (wanted and not self.controller_seen)
                    or (self.values["wait_for_recorder"] and not self._recorder_ready()))

    def _on_command(self, _msg) -> None:
        """A controller's command (its greeting): it is there and has found the bridge."""
        self.controller_seen = True

    def _on_recorder_progress(self, msg: Float64MultiArray) -> None:
        progress = itf.read_recorder_progress(msg.data)
        if progress is None:
            return  # not a recorder's report
        self.recorder_seq = progress.sample_seq
        self.recorder_signals = progress.signals_written
        self.recorder = progress

    def _hold(self, index: int) -> bool:
        """Lockstep: sample ``index`` would lead the recorder by too much (emulator thread)."""
        return index - self.recorder_seq > self.values["record_lead_max"]

    # ------------------------------------------------------------------ run and stop
    def _poll(self) -> None:
        emulator = self.emulator
        if self.controller_seen and self._greeting_sub is not None:
            self.destroy_subscription(self._greeting_sub)  # one look is enough
            self._greeting_sub = None
        if self.run_started is None:
            if self._ready():
                self.run_started = wall.monotonic()
                self.run_cpu = wall.process_time()
                self.get_logger().info(
                    f"bench started ({self.bridge.state_pub.get_subscription_count()} "
                    "subscriber(s) on the state topic)")
                emulator.start()
            return
        if emulator.error is not None:
            self.get_logger().error(f"the rig emulator failed: {emulator.error!r}")
            self.done.set_result(False)
            return
        if emulator.finished.is_set() and self.stopping is None:
            self.stopping = wall.monotonic()
            wall_s = self.stopping - self.run_started
            cpu_us = (wall.process_time() - self.run_cpu) / max(emulator.index, 1) * 1e6
            self.get_logger().info(
                f"stop_time {self.values['stop_time']} s reached: {emulator.index} periods in "
                f"{wall_s:.2f} s wall ({emulator.time / max(wall_s, 1e-9):.2f}x real time, "
                f"{cpu_us:.0f} us CPU of this process per period); {emulator.summary()}")
            self._diagnose()
        if self.stopping is not None and not self.done.done():
            if not self.values["wait_for_recorder"] or self._recorder_has_all():
                self.done.set_result(True)
            elif wall.monotonic() - self.stopping >= STOP_WAIT:
                self.get_logger().warning(
                    f"the recorder wrote state {self.recorder_seq:.0f} of {emulator.index} "
                    f"within {STOP_WAIT} s; stopping anyway")
                self.done.set_result(True)

    def _recorder_has_all(self) -> bool:
        return self.recorder_seq >= self.emulator.index

    def _diagnose(self) -> None:
        e = self.emulator
        status = DiagnosticStatus(name=f"{self.get_name()}: rig emulator", hardware_id="sim")
        if e.driveline.stalled[0]:
            status.level, status.message = DiagnosticStatus.ERROR, "engine stalled"
        elif e.stale:
            status.level, status.message = DiagnosticStatus.WARN, "commands stale: safe state"
        elif e.counters["refused"]:
            status.level, status.message = DiagnosticStatus.WARN, "command frames refused"
        else:
            status.level, status.message = DiagnosticStatus.OK, (
                "running" if self.run_started is not None else "waiting to start")
        publish_diagnostics(self, self.diag_pub, status, (
            ("sim_time_s", f"{e.time:.3f}"), ("periods", e.index),
            ("commands_stale", e.stale), *e.counters.items()))

    def close(self) -> None:
        """Stop the emulator's thread and close its bus."""
        self.emulator.stop()
        self.bus.shutdown()


def main(args: list[str] | None = None) -> int:
    die_with_parent(enabled=args is None)
    argv = list(sys.argv if args is None else args)
    try:
        # the plant node's values from the same files (None: the shipped defaults)
        values = dict(node_params(itf.PLANT_NODE, params_files_from_args(argv) or None))
    except ConfigError as exc:
        print(f"{PROCESS_NAME}: configuration error: {exc}", file=sys.stderr)
        code = 2
    else:
        made: list = []

        def bridge() -> BridgeNode:
            made.append(BridgeNode())
            return made[0]

        def bench() -> BenchNode:
            made.append(BenchNode(made[0], values))
            return made[1]

        code = run_nodes([(bridge, BRIDGE_NODE), (bench, BENCH_NODE)], PROCESS_NAME, args)
        if code == 0 and len(made) == 2 and made[1].emulator.error is not None:
            code = 1  # the emulator failed (its line is in the log): not a finished run
    if args is None:
        exit_now(code)
    return code


if __name__ == "__main__":  # pragma: no cover
    main()
