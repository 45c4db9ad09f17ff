"""With use_sim_time the controller's ROS time is the plant's sample time, taken from the
states (no /clock subscription): its /diagnostics carry the sample time."""

from __future__ import annotations

from array import array

from diagnostic_msgs.msg import DiagnosticArray
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from clutch_msgs_config import interface as itf


def _state(seq: int, t: float) -> Float64MultiArray:
    values = [0.0] * len(itf.STATE_LABELS)
    values[itf.STATE_INDEX["seq"]] = float(seq)
    values[itf.STATE_INDEX["time"]] = t
    values[itf.STATE_INDEX["engine_speed"]] = 100.0
    values[itf.STATE_INDEX["plate_temperature"]] = 20.0
    msg = Float64MultiArray()
    msg.layout.dim = [MultiArrayDimension(label=",".join(itf.STATE_LABELS),
                                          size=len(itf.STATE_LABELS),
                                          stride=len(itf.STATE_LABELS))]
    msg.data = array("d", values)
    return msg


def test_sim_time_controller_stamps_with_the_states_sample_time(procs, probe):
    procs.start("controller", "clutch_controller", "controller_node", "--ros-args", "-p",
                "use_sim_time:=true")
    node = probe.node
    stamps: list[float] = []

    def on_diagnostics(msg: DiagnosticArray) -> None:
        if any(s.name.startswith(itf.CONTROLLER_NODE) for s in msg.status):
            stamps.append(msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9)

    node.create_subscription(DiagnosticArray, itf.DIAGNOSTICS_TOPIC, on_diagnostics, 10)
    pub = node.create_publisher(Float64MultiArray, itf.STATE_TOPIC,
                                itf.ros_qos(itf.PUBLISH_QOS))
    assert probe.spin_until(lambda: pub.get_subscription_count() > 0, 30), \
        procs.log("controller")
    # rclpy's TimeSource subscribes to /clock while the node is built and the node drops
    # that subscription at once: the graph may show it for a moment, never for long
    assert probe.spin_until(lambda: node.count_subscribers(itf.CLOCK_TOPIC) == 0, 10), \
        node.count_subscribers(itf.CLOCK_TOPIC)
    start, sent = 5000.0, [0]

    def send() -> None:
        pub.publish(_state(sent[0], start + 0.01 * sent[0]))
        sent[0] += 1

    node.create_timer(0.01, send)  # 100 states/s, 0.01 s of sample time each
    # stamps before the first state were wall or zero time; from the first in sample time
    # on (states arrive: the 1 Hz diagnostics may come before the first one did) every one
    # is the newest sample's time
    assert probe.spin_until(lambda: any(s >= start for s in stamps), 20), (
        stamps, procs.log("controller"))
    first = next(i for i, s in enumerate(stamps) if s >= start)
    assert probe.spin_until(lambda: len(stamps) >= first + 3, 20), procs.log("controller")
    last_time = start + 0.01 * (sent[0] - 1)
    for stamp in stamps[first:]:
        assert start <= stamp <= last_time + 1e-6, (stamp, start, last_time)
