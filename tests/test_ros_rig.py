"""The rig over real DDS: nodes in separate processes, parameters through their services."""

from __future__ import annotations

import math
import time
from array import array

import numpy as np
import pytest
from clutch_analysis.report import analyse
from clutch_sim.closed_loop import simulate

from clutch_controller.decoupling import DecouplingController, Settings
from clutch_controller.pid import Gains
from clutch_msgs_config import interface as itf
from clutch_msgs_config.config import node_params
from clutch_msgs_config.vehicle import VehicleParams

pytestmark = pytest.mark.ros


def run_rig(procs, tmp_path, *extra: str, timeout: float = 120.0):
    result = procs.run([*procs.command("launch_scripts", "clutch-rig"), "--runs-dir",
                        str(tmp_path / "runs"), "--domain-id", str(procs.domain), *extra],
                       timeout=timeout)
    assert result.returncode == 0, result.stdout + result.stderr
    bag = next((tmp_path / "runs").glob("*/bag"))
    return result, analyse(bag)


def test_lockstep_run_over_ros_matches_offline(procs, tmp_path):
    result, report = run_rig(procs, tmp_path)
    offline = simulate("standard_launch")
    m, o = report.metrics, offline.metrics
    # the paper's headline, over ROS 2
    assert m.locked and 1.2 <= m.t_lock <= 1.8, result.stdout
    assert m.engine_speed_min >= 90.0 and not m.stalled
    assert m.t_lock == pytest.approx(o.t_lock, rel=0.02)
    # every sample arrived, in order, and the traces agree: same code, same doubles on the
    # wire (CDR float64 is exact), so anything above round-off is a lost or late sample
    assert len(report.trace["time"]) == len(offline.trace["time"])
    np.testing.assert_array_equal(report.trace["time"], offline.trace["time"])
    for name in ("engine_speed", "clutch_speed", "wheel_speed", "clutch_torque"):
        np.testing.assert_allclose(report.trace[name], offline.trace[name], atol=1e-6,
                                   err_msg=name)
    assert "offline simulator" in result.stdout and "t_lock" in result.stdout


def test_open_loop_scenario_over_ros_stalls_like_offline(procs, tmp_path):
    # paper VI.2 with the same command line as offline: the controller node answers every
    # sample with the scenario's fixed torques
    _, report = run_rig(procs, tmp_path, "--scenario", "open_loop_stall")
    offline = simulate("open_loop_stall")
    assert report.metrics.stalled and offline.metrics.stalled
    np.testing.assert_allclose(report.trace["engine_speed"], offline.trace["engine_speed"],
                               atol=1e-6)


def test_basic_two_plate_scenario_over_ros_equals_offline(procs, tmp_path):
    # paper III / VI.1: the plant node runs the two-plate model, the controller node feeds
    # the input torque (open loop); same command line as offline
    _, report = run_rig(procs, tmp_path, "--scenario", "basic_two_plate")
    offline = simulate("basic_two_plate")
    assert report.trace["engine_speed"][-1] == pytest.approx(32.5, abs=0.3)
    for name in ("engine_speed", "clutch_speed"):
        np.testing.assert_allclose(report.trace[name], offline.trace[name], atol=1e-6)


def test_realtime_run_over_ros_engages(procs, tmp_path):
    # a shared machine can stall a process past the 0.1 s watchdogs (the VM loses its CPU:
    # steal time); the rig's safe reaction then opens the clutch, as documented, and the
    # report says when. Such a run is no test of the engagement: up to 3 runs, each one
    # locks or reports a safe reaction, and the first run without one is judged
    for attempt in range(3):
        result, report = run_rig(procs, tmp_path / str(attempt), "--mode", "realtime")
        m = report.metrics
        reactions = [s for spells in report.safe_reactions.values() for s in spells]
        if not reactions:
            break
        assert any("safe" in w for w in report.warnings), report.warnings
    else:
        pytest.fail(f"3 realtime runs all had safe reactions: {report.warnings}")
    logs = "".join(p.read_text() for p in sorted((tmp_path / str(attempt)).glob("*/*/*.log")))
    # the command of sample k lands at k+1 or k+2 (round trip vs the 1 ms period), which
    # moves the lock-up by up to ~0.3 s with the paper's weak slip gains: the bar is "engages,
    # no kill", close to the deterministic run
    assert m.locked and abs(m.t_lock - simulate("standard_launch").metrics.t_lock) < 0.5, (
        result.stdout + logs)
    assert m.engine_speed_min >= 90.0 and not m.stalled
    # at 1 kHz in real time the samples come 1 ms apart (late periods are caught up)
    assert np.median(np.diff(report.trace["time"])) == pytest.approx(1e-3)


def _state(seq: int, engine: float, clutch: float, wheel: float):
    from std_msgs.msg import Float64MultiArray, MultiArrayDimension

    msg = Float64MultiArray()
    msg.layout.dim = [MultiArrayDimension(label=",".join(itf.STATE_LABELS),
                                          size=len(itf.STATE_LABELS),
                                          stride=len(itf.STATE_LABELS))]
    values = dict.fromkeys(itf.STATE_LABELS, 0.0)
    values.update(seq=float(seq), time=seq * 1e-3, engine_speed=engine, clutch_speed=clutch,
                  wheel_speed=wheel, slip_speed=engine - clutch)
    msg.data = array("d", (values[k] for k in itf.STATE_LABELS))
    return msg


class PlantStandIn:
    """The test plays the plant: sends state k, waits for the command answering k."""

    def __init__(self, probe) -> None:
        from std_msgs.msg import Float64MultiArray

        self.probe = probe
        self.answers: dict[float, tuple[float, float]] = {}
        qos = itf.ros_qos(itf.CONTROL_QOS)
        self.pub = probe.node.create_publisher(Float64MultiArray, itf.STATE_TOPIC, qos)
        probe.node.create_subscription(Float64MultiArray, itf.COMMAND_TOPIC, self._on, qos)

    def _on(self, msg) -> None:
        self.answers[msg.data[0]] = (msg.data[1], msg.data[2])

    def exchange(self, seq: int, speeds=(100.0, 40.0, 40.0 / 13.65)) -> tuple[float, float]:
        deadline = time.monotonic() + 10.0
        while seq not in self.answers and time.monotonic() < deadline:
            self.pub.publish(_state(seq, *speeds))
            self.probe.spin_until(lambda: seq in self.answers, 0.2)
        assert seq in self.answers, f"no answer to state {seq}"
        return self.answers[seq]


def set_param(probe, node: str, name: str, value):
    from rcl_interfaces.msg import Parameter
    from rcl_interfaces.srv import SetParameters

    from launch_scripts.param import parameter_value

    request = SetParameters.Request(parameters=[Parameter(name=name, value=parameter_value(value))])
    return probe.call(SetParameters, f"/{node}/set_parameters", request).results[0]


def get_param(probe, node: str, name: str):
    from rcl_interfaces.srv import GetParameters
    from rclpy.parameter import parameter_value_to_python

    response = probe.call(GetParameters, f"/{node}/get_parameters",
                          GetParameters.Request(names=[name]))
    return parameter_value_to_python(response.values[0])


def _node_model() -> tuple[dict, DecouplingController]:
    """The controller node's law on its default parameters, offline: what it must send."""
    values = node_params("clutch_controller")
    return values, DecouplingController(VehicleParams.from_values(values),
                                        Settings.from_values(values),
                                        Gains.from_values(values, "engine_pid"),
                                        Gains.from_values(values, "slip_pid"))


def test_gain_set_from_a_third_process_acts_at_the_next_sample(procs, probe):
    procs.start("controller", "clutch_controller", "controller_node")
    plant = PlantStandIn(probe)
    values, model = _node_model()
    speeds = (95.0, 40.0, 40.0 / VehicleParams().ratio)  # 5 rad/s below the engine reference
    for seq in range(200):
        got = plant.exchange(seq, speeds)
        want = model.step(seq * 1e-3, *speeds)
        assert got == pytest.approx((want.engine_torque[0], want.clutch_torque[0]), abs=1e-9)
    result = set_param(probe, "clutch_controller", "engine_pid.p", 6.0)
    assert result.successful, result.reason
    values["engine_pid.p"] = 6.0
    model.set_gains(engine_gains=Gains.from_values(values, "engine_pid"))
    before = model.last.engine_torque[0]
    for seq in range(200, 210):
        got = plant.exchange(seq, speeds)
        want = model.step(seq * 1e-3, *speeds)
        assert got == pytest.approx((want.engine_torque[0], want.clutch_torque[0]), abs=1e-9)
    assert abs(plant.answers[200][0] - before) > 1.0, "the new gain changed the output"


@pytest.mark.parametrize("name, value, words", [
    ("slip_pid.p", -1.0, "below its minimum"),
    ("slip_pid.p", math.nan, "finite"),
    ("slip_pid.p", "fast", "not the string"),       # an integer is taken: test_ros_params
    ("slip_pid.u_clamp_min", 5000.0, "must be below"),
    ("engine_pid.antiwindup_strategy", "magic", "one of"),
    ("vehicle.mass", 1500.0, "read-only"),
])
def test_bad_parameter_values_are_refused_and_old_ones_stay(procs, probe, name, value, words):
    proc = procs.start("controller", "clutch_controller", "controller_node")
    old = get_param(probe, "clutch_controller", name)
    result = set_param(probe, "clutch_controller", name, value)
    assert not result.successful
    assert result.reason and words.lower() in result.reason.lower(), result.reason
    assert get_param(probe, "clutch_controller", name) == old
    assert proc.poll() is None, "the node must keep running"
    ok = set_param(probe, "clutch_controller", "slip_pid.p", 1.6)
    assert ok.successful, ok.reason


class StateListener:
    def __init__(self, probe) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from std_msgs.msg import Float64MultiArray

        self.rows: list[dict[str, float]] = []
        self.received: list[float] = []  # monotonic time each row arrived here
        self.diagnostics: list = []
        probe.node.create_subscription(Float64MultiArray, itf.STATE_TOPIC, self._on,
                                       itf.ros_qos(itf.CONTROL_QOS))
        probe.node.create_subscription(DiagnosticArray, itf.DIAGNOSTICS_TOPIC,
                                       self.diagnostics.append, 10)

    def _on(self, msg) -> None:
        labels = itf.labels_of(msg.layout.dim[0].label)
        self.rows.append(dict(zip(labels, msg.data, strict=True)))
        self.received.append(time.monotonic())


def test_hostile_commands_never_reach_the_integrator(procs, probe):
    from std_msgs.msg import Float64, Float64MultiArray

    proc = procs.start("plant", "clutch_plant", "plant_node")
    listener = StateListener(probe)
    command = probe.node.create_publisher(Float64MultiArray, itf.COMMAND_TOPIC, 10)
    engine = probe.node.create_publisher(Float64, itf.ENGINE_TORQUE_CMD_TOPIC, 10)
    clutch = probe.node.create_publisher(Float64, itf.CLUTCH_TORQUE_CMD_TOPIC, 10)
    assert probe.spin_until(lambda: len(listener.rows) > 50, 15.0), procs.log("plant")
    hostile = [math.nan, math.inf, -math.inf, 1e12, -1e12, -50.0, 1e300]
    start = len(listener.rows)
    t0 = time.monotonic()
    k = 0
    while time.monotonic() - t0 < 2.0:  # ~2 kHz of garbage, faster than the control rate
        bad = hostile[k % len(hostile)]
        command.publish(Float64MultiArray(data=[float(k), bad, hostile[(k + 3) % 7]]))
        engine.publish(Float64(data=bad))
        clutch.publish(Float64(data=hostile[(k + 1) % 7]))
        k += 1
        probe.executor.spin_once(timeout_sec=0.0005)
    elapsed = time.monotonic() - t0
    probe.spin_for(1.2)  # a diagnostics period
    rows = listener.rows[start:]
    assert proc.poll() is None
    v = VehicleParams()
    for row in rows:
        # slip_rate_at_lock is NaN until the clutch has stuck (interface contract)
        assert all(math.isfinite(x) for name, x in row.items()
                   if name != "slip_rate_at_lock")
        assert v.engine_torque_min <= row["engine_torque"] <= v.engine_torque_max
        assert 0.0 <= row["clutch_capacity"] <= v.clutch_torque_max
    # it kept publishing at its rate (the VM may stall now and then: 80 % is the bar)
    assert len(rows) >= 0.8 * 1000 * elapsed
    values = {kv.key: kv.value for d in listener.diagnostics for s in d.status
              if s.name.startswith("clutch_plant") for kv in s.values}
    assert int(values["rejected"]) > 100 and int(values["clamped"]) > 100
    # (a stall of this process past command_timeout adds a "commands stale" line: one per
    # episode, another matter)
    warnings = [line for line in procs.log("plant").splitlines()
                if "WARN" in line and "commands stale" not in line]
    assert len(warnings) <= 12, "warnings must be throttled, not one per command"


def test_open_loop_clutch_torque_too_large_stalls_over_ros(procs, probe):
    from std_msgs.msg import Float64

    procs.start("plant", "clutch_plant", "plant_node")
    listener = StateListener(probe)
    engine = probe.node.create_publisher(Float64, itf.ENGINE_TORQUE_CMD_TOPIC, 10)
    clutch = probe.node.create_publisher(Float64, itf.CLUTCH_TORQUE_CMD_TOPIC, 10)
    assert probe.spin_until(lambda: len(listener.rows) > 20, 15.0), procs.log("plant")

    def stalled() -> bool:
        engine.publish(Float64(data=60.0))
        clutch.publish(Float64(data=150.0))
        return bool(listener.rows) and listener.rows[-1]["engine_stalled"] > 0.5

    assert probe.spin_until(stalled, 10.0), "the plant should report the stall"
    assert listener.rows[-1]["engine_speed"] < VehicleParams().engine_stall_speed


def _labelled(labels: list[str], values: list[float]):
    from std_msgs.msg import Float64MultiArray, MultiArrayDimension

    msg = Float64MultiArray()
    msg.layout.dim = [MultiArrayDimension(label=",".join(labels), size=len(values),
                                          stride=len(values))]
    msg.data = array("d", values)
    return msg


def test_bad_state_messages_are_refused_and_the_controller_goes_on(procs, probe):
    # found by a review: duplicate labels and a huge sample time (use_sim_time) killed the
    # node; one 1e10 rad/s sample made every later command NaN; an empty label part shifted
    # the names after it onto the wrong columns
    procs.start("controller", "clutch_controller", "controller_node", "--ros-args",
                "-p", "use_sim_time:=true")
    plant = PlantStandIn(probe)
    _, model = _node_model()
    speeds = (95.0, 40.0, 40.0 / VehicleParams().ratio)
    for seq in range(50):
        plant.exchange(seq, speeds)
        model.step(seq * 1e-3, *speeds)
    names = ["seq", "time", "engine_speed", "clutch_speed", "wheel_speed"]
    bad = [
        _labelled([*names, "seq"], [50.0, 0.05, *speeds]),            # seq twice, 5 values
        _labelled(names, [50.0, 1e10, *speeds]),                       # year 2286
        _labelled(names, [50.0, 0.05, 1e10, speeds[1], speeds[2]]),    # a glitch
        _labelled(names, [50.0, 0.05, speeds[0], -1e300, speeds[2]]),
    ]
    for msg in bad:
        for _ in range(3):
            plant.pub.publish(msg)
            probe.spin_for(0.05)
    assert procs.started["controller"].poll() is None, procs.log("controller")
    assert 50.0 not in plant.answers, plant.answers.get(50.0)
    # an empty part in the label keeps its column: the names after it stay on theirs
    seq, deadline = 50, time.monotonic() + 10.0
    while seq not in plant.answers and time.monotonic() < deadline:
        plant.pub.publish(_labelled(["seq", "", *names[1:]],
                                    [float(seq), 999.0, seq * 1e-3, *speeds]))
        probe.spin_until(lambda: seq in plant.answers, 0.2)
    assert seq in plant.answers, procs.log("controller")
    want = model.step(seq * 1e-3, *speeds)
    assert plant.answers[seq] == pytest.approx(
        (want.engine_torque[0], want.clutch_torque[0]), abs=1e-9)
    for seq in range(51, 60):
        got = plant.exchange(seq, speeds)
        want = model.step(seq * 1e-3, *speeds)
        assert got == pytest.approx((want.engine_torque[0], want.clutch_torque[0]), abs=1e-9)
    assert "refused a state" in procs.log("controller")
    assert "Traceback" not in procs.log("controller")
