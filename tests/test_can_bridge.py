"""The CAN bridge node on python-can's virtual bus: the bridge runs in this process (its own
rclpy context on the test's domain, spun in a thread), the test plays the bench on the same
virtual channel (frames from the codec) and the controller through a probe node.

python-can's virtual bus has no bus state of its own (``state`` is always ACTIVE and cannot be
set), so bus-off and error passive reach the bridge here as what SocketCAN delivers for them:
error frames (linux/can/error.h classes) carried unchanged by the virtual bus. The polled
``bus.state`` path is tested on ``BusHealth`` with python-can's own ``BusState`` values."""

from __future__ import annotations

import math
import threading
import time
import uuid

import can
import cantools
import pytest
from cantools.autosar.end_to_end import compute_profile2_crc
from ros_helpers import labelled_array, set_param

from clutch_can.bench_state import BusHealth, SampleClock
from clutch_can.codec import BenchSample, RigCodec, Thermal
from clutch_can.dbc import shipped_dbc_path
from clutch_msgs_config import interface as itf

pytestmark = pytest.mark.ros

DB = cantools.database.load_file(str(shipped_dbc_path()))
COMMAND = DB.get_message_by_name("RigCommand")
COMMAND_DATA_ID = 16  # BA_ "E2E_DataID" BO_ 256 in the DBC


def half_step(step: float) -> float:
    """The largest rounding error of a signal of resolution ``step`` (and float slop)."""
    return step / 2 + 1e-9


def sample(index: int, engine: float = 100.0, clutch: float = 40.0, **flags) -> BenchSample:
    return BenchSample(sample_index=index, engine_speed=engine, clutch_speed=clutch,
                       wheel_speed=clutch / 13.65, clutch_torque=35.5, wheel_torque=-120.3,
                       clutch_stuck=flags.get("stuck", False), engine_stalled=False,
                       commands_stale=flags.get("stale", False))


class Rig:
    """The bridge in this process, the bench's bus and the probe's topics."""

    def __init__(self, probe, **overrides) -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.parameter import Parameter
        from std_msgs.msg import Float64MultiArray, String

        from clutch_can.bridge_node import BridgeNode

        channel = f"g-{uuid.uuid4().hex[:8]}"
        self.bench = can.Bus(interface="virtual", channel=channel)
        self.codec = RigCodec()
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=probe.context.get_domain_id())
        params = {"can.interface": "virtual", "can.channel": channel, **overrides}
        self.node = BridgeNode(context=self.context, parameter_overrides=[
            Parameter(k, value=v) for k, v in params.items()])
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._stop = threading.Event()
        self._spinner = threading.Thread(target=self._spin, daemon=True)
        self._spinner.start()

        self.probe = probe
        self.states: list[dict[str, float]] = []
        self.diagnostics: list = []
        self.vehicle: list[str] = []
        node = probe.node
        node.create_subscription(Float64MultiArray, itf.STATE_TOPIC, self._on_state,
                                 itf.ros_qos(itf.CONTROL_QOS))
        node.create_subscription(DiagnosticArray, itf.DIAGNOSTICS_TOPIC,
                                 self.diagnostics.append, 10)
        node.create_subscription(String, itf.VEHICLE_TOPIC, lambda m: self.vehicle.append(m.data),
                                 itf.ros_qos(itf.VEHICLE_QOS))
        self.command_pub = node.create_publisher(Float64MultiArray, itf.COMMAND_TOPIC,
                                                 itf.ros_qos(itf.PUBLISH_QOS))
        assert probe.spin_until(lambda: self.node.state_pub.get_subscription_count() > 0
                                and self.command_pub.get_subscription_count() > 0, 15.0)

    def _spin(self) -> None:
        while not self._stop.is_set():
            self.executor.spin_once(timeout_sec=0.02)

    def _on_state(self, msg) -> None:
        self.states.append(dict(zip(itf.labels_of(msg.layout.dim[0].label), msg.data,
                                    strict=True)))

    def close(self) -> None:
        self._stop.set()
        self._spinner.join(5.0)
        self.executor.shutdown()
        self.node.close()
        self.node.destroy_node()
        self.context.shutdown()
        self.bench.shutdown()

    # ------------------------------------------------------------------ the bench's side
    def send(self, *frames: can.Message) -> None:
        for frame in frames:
            self.bench.send(frame)

    def send_sample(self, s: BenchSample) -> None:
        self.send(*self.codec.encode_bench_sample(s))

    def commands(self, seconds: float) -> list[tuple[float, dict]]:
        """RigCommand frames the bench receives within ``seconds``, decoded by cantools alone
        (their E2E CRC checked here too): (arrival time, signals)."""
        found, deadline = [], time.monotonic() + seconds
        while (left := deadline - time.monotonic()) > 0:
            msg = self.bench.recv(timeout=left)
            if msg is None or msg.arbitration_id != COMMAND.frame_id:
                continue
            data = bytes(msg.data)
            signals = COMMAND.decode(data, decode_choices=False)
            counter = data[1] & 0xF
            assert data[0] == compute_profile2_crc(data, (COMMAND_DATA_ID + counter) % 256)
            found.append((time.monotonic(), signals))
        return found

    def command(self, seq: float, engine: float, clutch: float) -> None:
        self.command_pub.publish(labelled_array(itf.COMMAND_LABELS, [seq, engine, clutch]))

    # ------------------------------------------------------------------ the ROS side
    def wait_states(self, n: int, timeout: float = 10.0) -> bool:
        return self.probe.spin_until(lambda: len(self.states) >= n, timeout)

    def diagnosis(self, check, timeout: float = 6.0):
        """The first /diagnostics status after now for which ``check(status, values)``."""
        start = len(self.diagnostics)
        found = []

        def seen() -> bool:
            for array in self.diagnostics[start:]:
                for status in array.status:
                    values = {kv.key: kv.value for kv in status.values}
                    if status.name.startswith("clutch_can_bridge") and check(status, values):
                        found.append((status, values))
                        return True
            return False

        assert self.probe.spin_until(seen, timeout), [
            (s.message, {kv.key: kv.value for kv in s.values})
            for a in self.diagnostics[start:] for s in a.status]
        return found[0]


@pytest.fixture
def rig(probe):
    made = []

    def make(**overrides) -> Rig:
        made.append(Rig(probe, **overrides))
        return made[-1]

    yield make
    for r in made:
        r.close()


def test_bench_samples_become_states_with_unwrapped_seq_time_and_values(rig):
    r = rig()
    r.send(r.codec.encode_thermal(Thermal(plate_temperature=86.5, engine_torque=42.25,
                                          clutch_capacity=55.0)))
    indices = (65534, 65535, 0, 1)
    for k, index in enumerate(indices):
        r.send_sample(sample(index, engine=100.0 + k * 0.33, stuck=(k == 3), stale=(k == 2)))
    assert r.wait_states(4), r.states
    assert [s["seq"] for s in r.states] == [65534, 65535, 65536, 65537]  # wrap unwrapped
    for k, s in enumerate(r.states):
        assert s["time"] == pytest.approx(s["seq"] * 0.001, abs=1e-12)
        assert s["engine_speed"] == pytest.approx(100.0 + k * 0.33, abs=half_step(0.02))
        assert s["clutch_speed"] == pytest.approx(40.0, abs=half_step(0.02))
        assert s["wheel_speed"] == pytest.approx(40.0 / 13.65, abs=half_step(0.005))
        assert s["slip_speed"] == pytest.approx(s["engine_speed"] - s["clutch_speed"])
        assert s["clutch_torque"] == pytest.approx(35.5, abs=half_step(0.02))
        assert s["wheel_torque"] == pytest.approx(-120.3, abs=half_step(0.1))
        # RigThermal's values held between its 10 ms frames
        assert s["plate_temperature"] == pytest.approx(86.5, abs=half_step(0.01))
        assert s["engine_torque"] == pytest.approx(42.25, abs=half_step(0.01))
        assert s["clutch_capacity"] == pytest.approx(55.0, abs=half_step(0.01))
        for column in ("gearbox_speed", "slip_rate_at_lock", "friction_coefficient"):
            assert math.isnan(s[column])  # not on the bus
        assert s["engine_stalled"] == 0.0
    assert [s["clutch_stuck"] for s in r.states] == [0.0, 0.0, 0.0, 1.0]
    assert [s["commands_stale"] for s in r.states] == [0.0, 0.0, 1.0, 0.0]
    # the bench's vehicle, latched, as the plant publishes it
    assert r.probe.spin_until(lambda: r.vehicle, 5.0)
    node, vehicle = itf.read_vehicle_message(r.vehicle[0])
    assert node == "clutch_can_bridge"
    assert itf.vehicle_identity(vehicle) == itf.vehicle_identity(r.node.gate.values)


def test_commands_become_rig_command_frames_and_bad_ones_the_safe_command(rig):
    r = rig(command_timeout=0.0)  # no cycle of safe commands: only the answers
    r.send_sample(sample(7))
    assert r.wait_states(1)
    r.command(65536 + 7, 12.5, 80.25)  # answers the state of seq 65543: echo 7
    frames = r.commands(1.0)
    assert len(frames) == 1, frames
    signals = frames[0][1]
    assert signals["Command_Mode"] == 1
    assert signals["EngineTorqueRequest"] == pytest.approx(12.5)
    assert signals["ClutchTorqueRequest"] == pytest.approx(80.25)
    assert signals["Command_SampleEcho"] == 7
    for bad in ((8, math.nan, 10.0), (8, 10.0, math.inf), (8, 1e4, 10.0), (8, 10.0, -5.0),
                (math.nan, 10.0, 10.0)):
        r.command(*bad)
        frames = r.commands(0.5)
        assert [f[1]["Command_Mode"] for f in frames] == [0], (bad, frames)
        safe = frames[0][1]
        assert (safe["EngineTorqueRequest"], safe["ClutchTorqueRequest"]) == (0.0, 0.0)
        assert safe["Command_SampleEcho"] == 7  # the last bench sample
    _, values = r.diagnosis(lambda s, v: int(v["non_finite_commands"]) == 3)
    assert int(values["out_of_range_commands"]) == 2
    assert int(values["commands_sent"]) == 1 and int(values["safe_commands_sent"]) == 5


def test_no_commands_or_disabled_give_the_safe_command_at_the_bench_cycle(rig, probe):
    r = rig(command_timeout=0.05)
    r.send_sample(sample(3))
    frames = [f for f in r.commands(0.5) if f[1]["Command_SampleEcho"] == 3]
    assert {f[1]["Command_Mode"] for f in frames} == {0}
    assert len(frames) >= 50  # 1 ms cycle, a loaded machine allowed for
    assert {(f[1]["EngineTorqueRequest"], f[1]["ClutchTorqueRequest"]) for f in frames} == {
        (0.0, 0.0)}
    r.diagnosis(lambda s, v: "safe command" in s.message and int(v["stale_events"]) >= 1)
    # commands back: passed on, no safe frames between them
    frames = []
    for _ in range(20):
        r.command(3, 20.0, 5.0)
        frames += r.commands(0.01)
    modes = [f[1]["Command_Mode"] for f in frames]
    assert 1 in modes and set(modes[modes.index(1):]) == {1}, modes
    assert set_param(probe, "clutch_can_bridge", "enabled", False).successful
    r.commands(0.05)
    r.command(3, 20.0, 5.0)
    frames = r.commands(0.3)
    assert len(frames) >= 30 and {f[1]["Command_Mode"] for f in frames} == {0}


def test_e2e_faults_are_refused_and_counted(rig):
    r = rig(command_timeout=0.0)
    r.send_sample(sample(10))
    assert r.wait_states(1)
    # a repeated counter: the same RigTorques frame again (its RigSpeeds then has no pair)
    torques, speeds = r.codec.encode_bench_sample(sample(11))
    r.send(torques, torques, speeds)
    assert r.wait_states(2)
    # a flipped CRC bit in a RigSpeeds: that sample is not published
    torques, speeds = r.codec.encode_bench_sample(sample(12))
    data = bytearray(speeds.data)
    data[0] ^= 0x04
    r.send(torques, can.Message(arbitration_id=speeds.arbitration_id, data=bytes(data),
                                is_extended_id=False))
    # a counter jump: sample 13's frames never sent, 14's jump by two
    r.codec.encode_bench_sample(sample(13))
    r.send_sample(sample(14))
    r.send_sample(sample(15))  # in sequence again after the resync
    r.send(can.Message(arbitration_id=0x7FF, data=bytes(8), is_extended_id=False))
    assert r.wait_states(3)
    r.probe.spin_for(0.3)
    assert [s["seq"] for s in r.states] == [10, 11, 15]
    _, values = r.diagnosis(lambda s, v: int(v["e2e_counter_jump"]) >= 2)
    assert int(values["e2e_counter_repeated"]) == 1
    assert int(values["e2e_crc"]) == 1
    assert int(values["e2e_counter_jump"]) == 2  # RigTorques and RigSpeeds of sample 14
    assert int(values["unknown_frames"]) == 1
    assert int(values["unpaired_frames"]) >= 1


def test_a_silent_bench_warns_and_nothing_is_published(rig):
    r = rig(feedback_timeout=0.1)
    r.send_sample(sample(1))
    assert r.wait_states(1)
    _, values = r.diagnosis(lambda s, v: s.message.startswith("bench silent"))
    assert int(values["bench_silent_events"]) >= 1
    assert len(r.states) == 1  # nothing it did not receive
    # frames again: no longer silent
    start, index = len(r.diagnostics), 2
    deadline = time.monotonic() + 6.0
    while time.monotonic() < deadline and not any(
            "bench silent" not in s.message for a in r.diagnostics[start + 1:]
            for s in a.status):
        r.send_sample(sample(index))
        index += 1
        r.probe.spin_for(0.01)
    assert any("bench silent" not in s.message for a in r.diagnostics[start + 1:]
               for s in a.status)
    assert [s["seq"] for s in r.states] == list(range(1, index))


@pytest.mark.parametrize("error_class, detail, words, event", [
    (0x040, 0x00, "bus-off: bench lost", "bus_off_events"),          # CAN_ERR_BUSOFF
    (0x004, 0x10, "bus error passive: bench lost", "error_passive_events"),  # CRTL, RX passive
])
def test_bus_errors_lose_the_bench_until_the_bus_is_back(rig, error_class, detail, words, event):
    r = rig(command_timeout=0.0)
    r.send_sample(sample(1))
    assert r.wait_states(1)
    r.send(can.Message(is_error_frame=True, arbitration_id=error_class,
                       data=bytes([0, detail, 0, 0, 0, 0, 0, 0]), is_extended_id=False))
    status, values = r.diagnosis(lambda s, v: int(v[event]) == 1)
    assert status.level == status.ERROR and status.message.startswith(words), status.message
    r.send_sample(sample(2))
    r.command(1, 20.0, 5.0)  # the bench is lost: the safe command, not this one
    frames = r.commands(0.3)
    assert frames and {f[1]["Command_Mode"] for f in frames} == {0}
    assert len(r.states) == 1
    _, values = r.diagnosis(lambda s, v: int(v["dropped_while_lost"]) >= 2)
    assert int(values["error_frames"]) == 1
    # the controller restarted after bus-off / back to error active
    back = (0x100, 0x00) if error_class == 0x040 else (0x004, 0x40)
    r.send(can.Message(is_error_frame=True, arbitration_id=back[0],
                       data=bytes([0, back[1], 0, 0, 0, 0, 0, 0]), is_extended_id=False))
    r.probe.spin_for(0.1)
    r.send_sample(sample(3))
    assert r.wait_states(2)
    assert r.states[-1]["seq"] == 3
    r.diagnosis(lambda s, v: v["bus_state"] == "active" and s.level != s.ERROR)


def test_polled_bus_states_and_the_sample_clock():
    health = BusHealth()
    health.poll(can.BusState.ACTIVE)
    assert not health.lost
    health.poll(can.BusState.PASSIVE)
    assert health.lost and health.level == "passive"
    health.poll(can.BusState.ERROR)
    assert health.level == "bus_off" and health.events == {"error_passive_events": 1,
                                                           "bus_off_events": 1}
    health.poll(can.BusState.ACTIVE)
    assert not health.lost
    clock = SampleClock(0.002)
    assert [clock.unwrap(i) for i in (65535, 0, 0, 5, 3)] == [65535, 65536, 65536, 65541, 3]
    assert clock.restarts == 1 and clock.time(65541) == pytest.approx(131.082)


def test_a_bad_dbc_ends_the_start_with_one_line(procs, tmp_path):
    bad = tmp_path / "bench.dbc"
    bad.write_text('VERSION ""\n\nBU_: Bench\n\nBO_ 272 RigSpeeds: 8 Bench\n'
                   ' SG_ EngineSpeed : 16|16@1+ (0.02,0) [0|1310.7] "rad/s" Vector__XXX\n')
    result = procs.run([*procs.command("clutch_can", "can_bridge"), "--ros-args", "-p",
                        "can.interface:=virtual", "-p", f"can.dbc:={bad}"], timeout=60)
    assert result.returncode == 2, result.stdout + result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "can.dbc" in lines[0], result.stderr
