"""ROS-side test helpers: a whole rig run through ``clutch-rig``, the test playing the plant,
a state listener, and parameter get/set through a node's parameter services."""

from __future__ import annotations

import time
from array import array

from clutch_analysis.report import analyse
from clutch_msgs_config import interface as itf


def run_rig(procs, tmp_path, *extra: str, timeout: float = 120.0):
    """A ``clutch-rig`` run on the test's domain, recorded under ``tmp_path/runs``: the
    finished process and the report of its bag."""
    result = procs.run([*procs.command("launch_scripts", "clutch-rig"), "--runs-dir",
                        str(tmp_path / "runs"), "--domain-id", str(procs.domain), *extra],
                       timeout=timeout)
    assert result.returncode == 0, result.stdout + result.stderr
    bag = next((tmp_path / "runs").glob("*/bag"))
    return result, analyse(bag)


def labelled_array(labels, values):
    """A Float64MultiArray labelled with ``labels`` (one dimension) holding ``values``."""
    from std_msgs.msg import Float64MultiArray, MultiArrayDimension

    msg = Float64MultiArray()
    msg.layout.dim = [MultiArrayDimension(label=",".join(labels), size=len(values),
                                          stride=len(values))]
    msg.data = array("d", values)
    return msg


def state_message(seq: int, time: float, engine: float, clutch: float, wheel: float):
    """A plant state sample (rad/s, s): the given speeds, the rest 0."""
    values = dict.fromkeys(itf.STATE_LABELS, 0.0)
    values.update(seq=float(seq), time=time, engine_speed=engine, clutch_speed=clutch,
                  wheel_speed=wheel, slip_speed=engine - clutch)
    return labelled_array(itf.STATE_LABELS, [values[k] for k in itf.STATE_LABELS])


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
            self.pub.publish(state_message(seq, seq * 1e-3, *speeds))
            self.probe.spin_until(lambda: seq in self.answers, 0.2)
        assert seq in self.answers, f"no answer to state {seq}"
        return self.answers[seq]


def set_param(probe, node: str, name: str, value):
    """Set ``name`` on ``node`` through its set_parameters service: the node's result."""
    from rcl_interfaces.msg import Parameter
    from rcl_interfaces.srv import SetParameters

    from launch_scripts.param import parameter_value

    request = SetParameters.Request(parameters=[Parameter(name=name, value=parameter_value(value))])
    return probe.call(SetParameters, f"/{node}/set_parameters", request).results[0]


def get_param(probe, node: str, name: str):
    """The value of ``name`` in force on ``node``, through its get_parameters service."""
    from rcl_interfaces.srv import GetParameters
    from rclpy.parameter import parameter_value_to_python

    response = probe.call(GetParameters, f"/{node}/get_parameters",
                          GetParameters.Request(names=[name]))
    return parameter_value_to_python(response.values[0])


class StateListener:
    """Every /state row the probe hears (a dict by label, and when it arrived) and every
    /diagnostics message."""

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
