"""Fuzz of the rig's input topics while a realtime rig runs: hostile state messages to the
controller (wrong labels, wrong lengths, NaN, inf and huge values, time and seq jumps) and
hostile commands to the plant (labelled and open-loop). Whatever arrives, both nodes keep
answering within a bound, every command the controller publishes is finite and within its
limits, every state the plant publishes is finite, and nothing dies.

The plant and the controller (``feedback_timeout`` 0: no gap rule to hide a time jump) run
in their own processes on the test's ROS domain; the test publishes from its own node and
tells its own messages from the rig's by their publisher's GID."""

from __future__ import annotations

import math

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from ros_helpers import labelled_array

from clutch_msgs_config import interface as itf
from clutch_msgs_config.config import node_params
from clutch_msgs_config.vehicle import VehicleParams

pytestmark = pytest.mark.ros

ANSWER_WITHIN = 3.0   # s for the rig to show it still runs after a batch, on a busy machine
HOSTILE = [math.nan, math.inf, -math.inf, 1e300, -1e300, 9.99e8, -9.99e8, 1e9, 1e6, 2.0 ** 53,
           -1.0, 0.0, 1e-300, 2001.0, -2001.0]
NOT_YET = itf.STATE_INDEX["slip_rate_at_lock"]   # NaN until the clutch has stuck
VALUES = st.one_of(st.sampled_from(HOSTILE), st.floats(allow_nan=True, allow_infinity=True),
                   st.floats(-300.0, 300.0))


def _labels(draw, labels: tuple[str, ...]) -> list[str]:
    """The rig's labels, or a variation of them: a subset, shuffled, a name twice, an extra
    or an empty name, or other words."""
    kind = draw(st.sampled_from(["same", "same", "subset", "shuffled", "twice", "extra",
                                 "other"]))
    out = list(labels)
    if kind == "subset":
        out = draw(st.lists(st.sampled_from(labels), min_size=0, max_size=len(labels),
                            unique=True))
    elif kind == "shuffled":
        out = draw(st.permutations(labels))
    elif kind == "twice":
        out.insert(draw(st.integers(0, len(out))), draw(st.sampled_from(labels)))
    elif kind == "extra":
        out.insert(draw(st.integers(0, len(out))), draw(st.sampled_from(["", "x", "seq "])))
    elif kind == "other":
        out = draw(st.lists(st.text(max_size=8), max_size=12))
    return list(out)


@st.composite
def hostile_state(draw):
    """A state message for the controller: the rig's sample with hostile parts."""
    labels = _labels(draw, itf.STATE_LABELS)
    base = dict.fromkeys(itf.STATE_LABELS, 0.0)
    base.update(seq=float(draw(st.integers(0, 5000))), time=draw(st.floats(0.0, 5.0)),
                engine_speed=100.0, clutch_speed=40.0, wheel_speed=40.0 / 13.65)
    values = [base.get(label, 0.0) for label in labels]
    for _ in range(draw(st.integers(0, 3))):
        if values:
            values[draw(st.integers(0, len(values) - 1))] = draw(VALUES)
    jump = draw(st.sampled_from(["none", "time", "seq", "both"]))
    if jump in ("time", "both") and "time" in labels:
        values[labels.index("time")] = draw(st.one_of(
            st.sampled_from([9.99e8, -9.99e8, 1e6, 1e9, 1e9 + 1.0, 2.0, -1.0]),
            st.floats(-1e9, 1e9)))
    if jump in ("seq", "both") and "seq" in labels:
        values[labels.index("seq")] = draw(st.one_of(
            st.sampled_from([1e15, 2.0 ** 53, -5.0, 0.0, 1e9, 0.5]), st.floats(-1e9, 1e16)))
    length = draw(st.sampled_from(["exact", "exact", "short", "long"]))
    if length == "short":
        values = values[:draw(st.integers(0, max(len(values) - 1, 0)))]
    elif length == "long":
        values += [draw(VALUES) for _ in range(draw(st.integers(1, 5)))]
    return itf.STATE_TOPIC, labelled_array(labels, values)


@st.composite
def hostile_command(draw):
    """A command for the plant: labelled (any labels, lengths and values) or open-loop."""
    from std_msgs.msg import Float64

    kind = draw(st.sampled_from(["labelled", "labelled", "engine", "clutch"]))
    if kind == "engine":
        return itf.ENGINE_TORQUE_CMD_TOPIC, Float64(data=draw(VALUES))
    if kind == "clutch":
        return itf.CLUTCH_TORQUE_CMD_TOPIC, Float64(data=draw(VALUES))
    labels = _labels(draw, itf.COMMAND_LABELS)
    size = draw(st.integers(0, 6))
    return itf.COMMAND_TOPIC, labelled_array(labels, [draw(VALUES) for _ in range(size)])


class Rig:
    """What the running rig publishes, without the test's own messages: the plant's states,
    the controller's commands."""

    def __init__(self, probe) -> None:
        from std_msgs.msg import Float64, Float64MultiArray

        self.probe = probe
        node = probe.node
        qos = itf.ros_qos(itf.CONTROL_QOS)
        self.pubs = {itf.STATE_TOPIC: node.create_publisher(Float64MultiArray, itf.STATE_TOPIC,
                                                            qos),
                     itf.COMMAND_TOPIC: node.create_publisher(Float64MultiArray,
                                                              itf.COMMAND_TOPIC, qos)}
        for topic in (itf.ENGINE_TORQUE_CMD_TOPIC, itf.CLUTCH_TORQUE_CMD_TOPIC):
            self.pubs[topic] = node.create_publisher(Float64, topic, 10)
        self.own: set[bytes] = set()
        self.states: list[list[float]] = []     # the plant's, data only
        self.commands: list[list[float]] = []   # the controller's
        node.create_subscription(Float64MultiArray, itf.STATE_TOPIC,
                                 lambda m, info: self._on(self.states, m, info), qos)
        node.create_subscription(Float64MultiArray, itf.COMMAND_TOPIC,
                                 lambda m, info: self._on(self.commands, m, info), qos)

    def _on(self, into: list, msg, info) -> None:
        if bytes(info["publisher_gid"]["data"]) not in self.own:
            into.append(list(msg.data))

    def learn_own(self) -> None:
        """The GIDs of the test's publishers (their messages are not the rig's)."""
        name = self.probe.node.get_name()

        def found() -> bool:
            self.own = {bytes(info.endpoint_gid) for topic in self.pubs
                        for info in self.probe.node.get_publishers_info_by_topic(topic)
                        if info.node_name == name}
            return len(self.own) == len(self.pubs)

        assert self.probe.spin_until(found, 10.0), self.own

    def last_seq(self) -> float:
        """The seq of the plant's newest state (-1: none yet)."""
        return max((row[0] for row in self.states[-50:] if row), default=-1.0)


@pytest.fixture
def rig(procs, probe):
    procs.start("plant", "clutch_plant", "plant_node")
    procs.start("controller", "clutch_controller", "controller_node", "--ros-args",
                "-p", "feedback_timeout:=0.0")
    rig = Rig(probe)
    rig.learn_own()
    assert probe.spin_until(lambda: len(rig.commands) > 100 and len(rig.states) > 100, 60.0), (
        procs.log("plant"), procs.log("controller"))
    return rig


def _limits() -> tuple[float, float, float]:
    vehicle = VehicleParams.from_values(node_params("clutch_controller"))
    return vehicle.engine_torque_min, vehicle.engine_torque_max, vehicle.clutch_torque_max


@settings(max_examples=150, deadline=None, derandomize=True,
          suppress_health_check=list(HealthCheck))
@given(batch=st.lists(st.one_of(hostile_state(), hostile_command()), min_size=1, max_size=12))
def test_property_hostile_states_and_commands_leave_the_rig_running(rig, procs, probe, batch):
    engine_min, engine_max, clutch_max = _limits()
    states_before = len(rig.states)
    commands_before = len(rig.commands)
    seq_before = rig.last_seq()
    for topic, msg in batch:
        rig.pubs[topic].publish(msg)
        probe.executor.spin_once(timeout_sec=0.0)

    def running() -> bool:   # the plant stepped on, the controller answered its new states
        new = rig.states[states_before:]
        if not new or max(row[0] for row in new) < seq_before + 20:
            return False
        answered = {row[0] for row in new}
        return any(row and row[0] in answered for row in rig.commands[commands_before:])

    assert probe.spin_until(running, ANSWER_WITHIN), (
        batch, procs.log("plant")[-2000:], procs.log("controller")[-2000:])
    for name in ("plant", "controller"):
        assert procs.started[name].poll() is None, procs.log(name)
    for row in rig.commands[commands_before:]:
        assert len(row) == len(itf.COMMAND_LABELS) and all(map(math.isfinite, row)), row
        assert engine_min <= row[1] <= engine_max and 0.0 <= row[2] <= clutch_max, row
    for row in rig.states[states_before:]:   # NaN only where the contract says "not yet"
        assert len(row) == len(itf.STATE_LABELS), row
        assert all(math.isfinite(v) or (math.isnan(v) and i == NOT_YET)
                   for i, v in enumerate(row)), row
