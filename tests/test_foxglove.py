"""Foxglove live view: a real WebSocket client speaking the Foxglove protocol against
``clutch-foxglove`` serving a running rig (plant and controller in their own processes)."""

from __future__ import annotations

import contextlib
import itertools
import json
import re
import struct
import threading
import time
from collections.abc import Callable

import numpy as np
import pytest
from conftest import ProbeNode, Processes, fresh_domain

from clutch_bag.bag import typestore
from clutch_msgs_config import interface as itf
from clutch_msgs_config.config import node_params
from clutch_msgs_config.params import FOXGLOVE

pytestmark = pytest.mark.ros

SUBPROTOCOL = "foxglove.sdk.v1"   # what foxglove-sdk's server speaks
MESSAGE_DATA = 0x01               # binary opcode: subscription id u32, log time u64, payload
TIME = 0x02                       # binary opcode: server time u64 (ns)
GAIN = "/clutch_controller.slip_pid.p"
GAIN_DEFAULT = node_params("clutch_controller")["slip_pid.p"]


class FoxgloveClient:
    """The client side of the Foxglove WebSocket protocol, on the `websockets` library.

    foxglove-sdk (0.30.3, and its main branch in 2026-08) queues a channel's advertisement
    before it enters the client's channel map, so a subscription sent back at once can be
    refused with "Unknown channel ID" (seen once in a fresh-clone CI run on 2 loaded cores).
    Such a subscription is sent again, as a robust client would."""

    def __init__(self, url: str) -> None:
        from websockets.sync.client import connect

        self.stack = contextlib.ExitStack()
        self.ws = self.stack.enter_context(
            connect(url, subprotocols=[SUBPROTOCOL], max_size=None, open_timeout=10,
                    close_timeout=2))
        self.channels: dict[str, dict] = {}
        self.json: list[dict] = []
        self.data: list[tuple[int, int, bytes]] = []
        self.times: list[int] = []
        self.pending: dict[int, dict] = {}   # channel id -> subscription not yet served
        self.retries = 0

    def subscribe(self, *subscriptions: dict) -> None:
        """Subscribe ({"id": ..., "channelId": ...}), again if the server did not know it."""
        self.pending.update({s["channelId"]: s for s in subscriptions})
        self.send(op="subscribe", subscriptions=list(subscriptions))

    def receive(self, until: Callable[[], bool], timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while not until() and time.monotonic() < deadline:
            try:
                frame = self.ws.recv(timeout=max(0.01, deadline - time.monotonic()))
            except TimeoutError:
                break
            if isinstance(frame, bytes):
                if frame[0] == MESSAGE_DATA:
                    _, sub, log_time = struct.unpack_from("<BIQ", frame)
                    self.data.append((sub, log_time, frame[13:]))
                    self.pending = {c: s for c, s in self.pending.items() if s["id"] != sub}
                elif frame[0] == TIME:
                    self.times.append(struct.unpack_from("<Q", frame, 1)[0])
                continue
            message = json.loads(frame)
            self.json.append(message)
            unknown = re.fullmatch(r"Unknown channel ID: (\d+)", message.get("message", ""))
            if message["op"] == "status" and unknown and int(unknown[1]) in self.pending:
                self.retries += 1
                time.sleep(0.05)
                self.send(op="subscribe", subscriptions=[self.pending[int(unknown[1])]])
            if message["op"] == "advertise":
                self.channels.update({c["topic"]: c for c in message["channels"]})
        return until()

    def send(self, **message) -> None:
        self.ws.send(json.dumps(message))

    def op(self, name: str, **fields) -> list[dict]:
        return [m for m in self.json if m["op"] == name
                and all(m.get(k) == v for k, v in fields.items())]

    def close(self) -> None:
        self.stack.close()


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    """Plant and controller (realtime) and the bridge on any free port, own ROS domain."""
    procs = Processes(fresh_domain(), tmp_path_factory.mktemp("foxglove"))
    procs.start("plant", "clutch_plant", "plant_node")
    procs.start("controller", "clutch_controller", "controller_node")
    # a 1 kHz realtime rig on the 2 cores the suite shares: a stall of the machine can hold
    # a node's answer past the default 1 s (the hung-node test keeps that)
    procs.start("bridge", "clutch_foxglove", "foxglove_node", "--ros-args", "-p", "port:=0",
                "-p", "set_timeout:=10.0")
    deadline = time.monotonic() + 60
    url = None
    while url is None and time.monotonic() < deadline:
        found = re.search(r"serving (ws://[\d.]+:\d+)", procs.log("bridge"))
        url = found.group(1) if found else None
        assert procs.started["bridge"].poll() is None, procs.log("bridge")
        time.sleep(0.1)
    assert url, procs.log("bridge")
    # both nodes up (a loaded machine may take seconds to start one) before a client looks
    while time.monotonic() < deadline and not (
            "plant up" in procs.log("plant") and "controller up" in procs.log("controller")):
        time.sleep(0.1)
    assert "controller up" in procs.log("controller"), _logs(procs)
    probe = ProbeNode(procs.domain, "foxglove_probe")
    yield procs, url, probe
    probe.close()
    procs.stop_all()


RIG_TOPICS = {itf.STATE_TOPIC, itf.COMMAND_TOPIC, itf.CONTROLLER_STATUS_TOPIC,
              itf.DIAGNOSTICS_TOPIC, *itf.SIGNAL_TOPICS.values(), *itf.FLAG_TOPICS.values()}


def _logs(procs: Processes) -> str:
    return "\n".join(f"--- {name}\n{procs.log(name)[-3000:]}" for name in procs.started)


@pytest.fixture
def client(rig):
    procs, url, _ = rig
    c = FoxgloveClient(url)
    # the bridge looks at the ROS graph once a second; discovery of two processes' ~20
    # endpoints takes seconds on a loaded machine: wait for every channel of the rig
    if not c.receive(lambda: set(c.channels) >= RIG_TOPICS, 60):
        pytest.fail(f"channels missing after 60 s: {sorted(RIG_TOPICS - set(c.channels))}\n"
                    f"{_logs(procs)}")
    yield c
    c.close()


def _get_parameter(probe: ProbeNode, node: str, name: str):
    from rcl_interfaces.srv import GetParameters
    from rclpy.parameter import parameter_value_to_python

    response = probe.call(GetParameters, f"/{node}/get_parameters",
                          GetParameters.Request(names=[name]))
    return parameter_value_to_python(response.values[0])


def _set_parameter(probe: ProbeNode, node: str, name: str, value):
    from rcl_interfaces.msg import Parameter as ParameterMsg
    from rcl_interfaces.srv import SetParameters
    from rclpy.parameter import Parameter

    message: ParameterMsg = Parameter(name, value=value).to_parameter_msg()
    return probe.call(SetParameters, f"/{node}/set_parameters",
                      SetParameters.Request(parameters=[message])).results[0]


def test_server_info_says_parameters_and_binds_to_localhost(rig, client):
    _, url, _ = rig
    info = client.op("serverInfo")
    assert info and info[0]["name"] == "clutch_rig"
    assert "parameters" in info[0]["capabilities"]
    assert url.startswith("ws://127.0.0.1:")  # the default address: this host only
    state = client.channels[itf.STATE_TOPIC]
    assert (state["encoding"], state["schemaEncoding"]) == ("cdr", "ros2msg")
    assert state["schemaName"] == itf.FLOAT64_MULTI_ARRAY
    assert "float64[] data" in state["schema"]
    assert set(client.channels) >= RIG_TOPICS  # every topic of the rig is a channel


def test_engine_speed_and_state_arrive_as_the_plant_publishes_them(rig, client):
    from std_msgs.msg import Float64MultiArray

    _, _, probe = rig
    seen: dict[int, np.ndarray] = {}   # seq -> state row, straight from DDS
    probe.node.create_subscription(
        Float64MultiArray, itf.STATE_TOPIC,
        lambda m: seen.setdefault(int(m.data[0]), np.array(m.data)),
        itf.ros_qos(itf.PUBLISH_QOS))
    assert probe.spin_until(lambda: len(seen) > 50, 30)
    stop = threading.Event()
    spinner = threading.Thread(target=probe.spin_until, args=(stop.is_set, 60))
    spinner.start()
    try:
        engine_id = client.channels[itf.SIGNAL_TOPICS["engine_speed"]]["id"]
        state_id = client.channels[itf.STATE_TOPIC]["id"]
        client.subscribe({"id": 1, "channelId": engine_id}, {"id": 2, "channelId": state_id})
        assert client.receive(lambda: sum(d[0] == 1 for d in client.data) >= 30, 30)
        client.send(op="unsubscribe", subscriptionIds=[1, 2])
        store = typestore()
        newest = max(int(store.deserialize_cdr(p, itf.FLOAT64_MULTI_ARRAY).data[0])
                     for s, _, p in client.data if s == 2)
        _poll(lambda: newest in seen, 10)  # the probe catches up with the last samples
    finally:
        stop.set()
        spinner.join()
    speeds = [store.deserialize_cdr(p, itf.FLOAT64).data for s, _, p in client.data if s == 1]
    states = [store.deserialize_cdr(p, itf.FLOAT64_MULTI_ARRAY) for s, _, p in client.data
              if s == 2]
    assert len(states) > 100  # the state topic at its 1 kHz
    column = itf.STATE_INDEX["engine_speed"]
    for state in states:  # every state message: the plant's sample, bit for bit
        assert itf.labels_of(state.layout.dim[0].label) == itf.STATE_LABELS
        row = seen.get(int(state.data[0]))
        if row is not None:
            np.testing.assert_array_equal(state.data, row)
    assert sum(int(s.data[0]) in seen for s in states) > 0.9 * len(states)
    # each engine-speed message carries the engine speed of one of the plant's samples
    plant_speeds = {row[column] for row in seen.values()}
    assert sum(v in plant_speeds for v in speeds) >= 0.9 * len(speeds)


def test_getting_parameters_reads_both_nodes(client):
    # the bridge reads each node's parameters once it sees the node's services (it looks
    # every second): ask until both nodes are in the answer
    values: dict = {}
    for attempt in itertools.count():
        asked = f"all-{attempt}"
        client.send(op="getParameters", parameterNames=[], id=asked)
        assert client.receive(lambda a=asked: client.op("parameterValues", id=a), 15), \
            client.json
        values = {p["name"]: p["value"] for p in client.op("parameterValues", id=asked)[0][
            "parameters"]}
        if {GAIN, "/clutch_plant.vehicle.gear"} <= set(values) or attempt == 100:
            break
        time.sleep(0.3)
    assert values[GAIN] == pytest.approx(GAIN_DEFAULT)
    assert values["/clutch_plant.vehicle.gear"] == 1
    assert values["/clutch_plant.time_mode"] == "realtime"


def test_setting_a_gain_reaches_the_controller(rig, client):
    _, _, probe = rig
    client.send(op="setParameters", id="set-2",
                parameters=[{"name": GAIN, "value": 2.0, "type": "float64"}])
    assert client.receive(lambda: client.op("parameterValues", id="set-2"), 15), client.json
    answer = client.op("parameterValues", id="set-2")[0]["parameters"]
    assert answer == [{"name": GAIN, "value": 2.0, "type": "float64"}]
    assert _get_parameter(probe, itf.CONTROLLER_NODE, "slip_pid.p") == 2.0
    client.receive(lambda: False, 0.5)  # a status may come after the answer
    assert not client.op("status")


def test_a_negative_gain_is_refused_with_the_nodes_reason(rig, client):
    _, _, probe = rig
    before = _get_parameter(probe, itf.CONTROLLER_NODE, "slip_pid.p")
    client.send(op="setParameters", id="set-neg",
                parameters=[{"name": GAIN, "value": -1.0, "type": "float64"}])
    assert client.receive(lambda: client.op("parameterValues", id="set-neg"), 15), client.json
    assert client.op("parameterValues", id="set-neg")[0]["parameters"][0]["value"] == before
    assert _get_parameter(probe, itf.CONTROLLER_NODE, "slip_pid.p") == before
    # the reason is the node's own, as `ros2 param set` shows it
    direct = _set_parameter(probe, itf.CONTROLLER_NODE, "slip_pid.p", -1.0)
    assert not direct.successful and direct.reason
    # the SDK may send the status after the answer: wait for it, and a little for a second
    assert client.receive(lambda: any(m["level"] == 2 for m in client.op("status")), 10)
    client.receive(lambda: False, 0.5)
    errors = [m for m in client.op("status") if m["level"] == 2]
    assert len(errors) == 1 and direct.reason in errors[0]["message"]
    assert GAIN in errors[0]["message"]


def test_a_port_in_use_ends_with_one_line_and_exit_code_2(procs):
    import socket

    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        proc = procs.start("bridge", "clutch_foxglove", "foxglove_node", "--ros-args", "-p",
                           f"port:={port}")
        assert proc.wait(60) == 2
    log = procs.log("bridge")
    assert f"cannot serve on 127.0.0.1:{port}" in log and "Traceback" not in log, log


def test_rig_launcher_serves_the_run_with_foxglove(procs, tmp_path):
    import socket

    with socket.socket() as free:
        free.bind(("127.0.0.1", 0))
        port = free.getsockname()[1]
    result = procs.run([*procs.command("launch_scripts", "clutch-rig"), "--runs-dir",
                        str(tmp_path), "--domain-id", str(procs.domain), "--duration", "0.5",
                        "--foxglove", "--foxglove-port", str(port)], timeout=120)
    assert result.returncode == 0, result.stdout + result.stderr
    assert f"live in Foxglove at ws://127.0.0.1:{port}" in result.stdout
    log = next(tmp_path.glob("*/foxglove.log")).read_text()
    assert f"serving ws://127.0.0.1:{port}" in log, log


def test_a_restarted_node_is_read_afresh(procs):
    procs.start("controller", "clutch_controller", "controller_node")
    # a 1 kHz realtime rig on the 2 cores the suite shares: a stall of the machine can hold
    # a node's answer past the default 1 s (the hung-node test keeps that)
    procs.start("bridge", "clutch_foxglove", "foxglove_node", "--ros-args", "-p", "port:=0",
                "-p", "set_timeout:=10.0")
    deadline = time.monotonic() + 60
    while not re.search(r"serving ws://", procs.log("bridge")) and time.monotonic() < deadline:
        time.sleep(0.1)
    url = re.search(r"serving (ws://[\d.]+:\d+)", procs.log("bridge")).group(1)
    client = FoxgloveClient(url)

    def gain_reads(value: float) -> bool:
        client.send(op="getParameters", parameterNames=[GAIN], id="g")
        client.receive(lambda: client.op("parameterValues", id="g"), 2)
        answers = client.op("parameterValues", id="g")
        client.json = [m for m in client.json if m.get("id") != "g"]
        return bool(answers) and answers[-1]["parameters"] == [
            {"name": GAIN, "value": value, "type": "float64"}]

    try:
        assert _poll(lambda: gain_reads(GAIN_DEFAULT), 30)
        procs.stop("controller")
        procs.start("controller", "clutch_controller", "controller_node", "--ros-args", "-p",
                    "slip_pid.p:=2.5")
        assert _poll(lambda: gain_reads(2.5), 30)
    finally:
        client.close()


def _poll(condition: Callable[[], bool], timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(0.2)
    return condition()


def test_under_sim_time_messages_carry_the_plants_clock(procs):
    """Lockstep: the plant publishes /clock; the bridge (use_sim_time) stamps messages with it
    and sends it as the server time (Foxglove's `time` capability)."""
    procs.start("plant", "clutch_plant", "plant_node", "--ros-args", "-p",
                "time_mode:=lockstep")
    procs.start("controller", "clutch_controller", "controller_node", "--ros-args", "-p",
                "use_sim_time:=true")
    procs.start("bridge", "clutch_foxglove", "foxglove_node", "--ros-args", "-p", "port:=0",
                "-p", "use_sim_time:=true")
    assert _poll(lambda: "serving ws://" in procs.log("bridge"), 60), procs.log("bridge")
    url = re.search(r"serving (ws://[\d.]+:\d+)", procs.log("bridge")).group(1)
    client = FoxgloveClient(url)
    try:
        assert client.receive(lambda: itf.STATE_TOPIC in client.channels, 30), (
            sorted(client.channels), procs.log("bridge"))
        assert "time" in client.op("serverInfo")[0]["capabilities"]
        client.subscribe({"id": 1, "channelId": client.channels[itf.STATE_TOPIC]["id"]})
        assert client.receive(lambda: len(client.data) >= 200 and len(client.times) >= 5,
                              30), (len(client.data), client.times[-3:], procs.log("plant"),
                                    procs.log("controller"), procs.log("bridge"))
        client.send(op="unsubscribe", subscriptionIds=[1])
    finally:
        client.close()
    store = typestore()
    lags = [log_time * 1e-9 - store.deserialize_cdr(p, itf.FLOAT64_MULTI_ARRAY).data[
        itf.STATE_INDEX["time"]] for _, log_time, p in client.data]
    # stamped with ROS time = the plant's sim time at reception, not the wall clock (1.8e9 s
    # away): as a rule within a period before the sample (/clock k and state k are separate
    # topics) or some periods after it (the lockstep loop runs ahead of the bridge; the
    # state's queue of 100 bounds that). rclpy's own /clock reader is best effort, depth 1:
    # under load it can miss ticks and trail the states (a CI run saw one stamped 48 ms early)
    period = 1e-3
    assert max(abs(lag) for lag in lags) < 1.0, (min(lags), max(lags))
    assert -period - 1e-9 <= float(np.median(lags)) < 0.5, float(np.median(lags))
    assert client.times == sorted(client.times) and client.times[-1] < 3600e9  # sim, not wall


def test_a_gain_set_before_the_bridge_read_the_node_leaves_it_read_in_full(procs):
    """A value set through the bridge before it has read the node (it reads a node at its
    next look at the graph, up to a second after the node appears): the node is still read
    in full afterwards (a cache of the one value set once stayed so)."""
    client = FoxgloveClient(_bridge_alone(procs))
    try:
        procs.start("controller", "clutch_controller", "controller_node")
        assert _poll(lambda: "controller up" in procs.log("controller"), 60)
        asked = _set_once_served(client, 2.5)
        assert client.op("parameterValues", id=asked)[0]["parameters"] == [
            {"name": GAIN, "value": 2.5, "type": "float64"}]
        names: set[str] = set()
        for attempt in range(50):
            client.send(op="getParameters", parameterNames=[], id=f"get-{attempt}")
            assert client.receive(
                lambda a=attempt: client.op("parameterValues", id=f"get-{a}"), 15)
            names = {p["name"] for p in client.op("parameterValues", id=f"get-{attempt}")[0][
                "parameters"]}
            if len(names) > 1:
                break
            time.sleep(0.2)
        prefix = f"/{itf.CONTROLLER_NODE}."
        assert {p.removeprefix(prefix) for p in names} >= set(
            node_params("clutch_controller")), sorted(names)
    finally:
        client.close()


def test_an_integer_for_a_double_stays_a_double(rig, client):
    # `ros2 param set ... 3` (no type hint): the node takes it as 3.0, and so does the bridge
    _, _, probe = rig
    try:
        client.send(op="setParameters", id="set-int",
                    parameters=[{"name": GAIN, "value": 3}])
        assert client.receive(lambda: client.op("parameterValues", id="set-int"), 15)
        assert client.op("parameterValues", id="set-int")[0]["parameters"] == [
            {"name": GAIN, "value": 3.0, "type": "float64"}]
        assert _get_parameter(probe, itf.CONTROLLER_NODE, "slip_pid.p") == 3.0
        client.send(op="getParameters", parameterNames=[GAIN], id="get-int")
        assert client.receive(lambda: client.op("parameterValues", id="get-int"), 15)
        assert client.op("parameterValues", id="get-int")[0]["parameters"][0]["type"] == \
            "float64"
    finally:
        _set_parameter(probe, itf.CONTROLLER_NODE, "slip_pid.p", GAIN_DEFAULT)


def _bridge_alone(procs) -> str:
    procs.start("bridge", "clutch_foxglove", "foxglove_node", "--ros-args", "-p", "port:=0")
    assert _poll(lambda: "serving ws://" in procs.log("bridge"), 60), procs.log("bridge")
    return re.search(r"serving (ws://[\d.]+:\d+)", procs.log("bridge"))[1]


def _set_once_served(client: FoxgloveClient, value: float) -> str:
    """Set GAIN to ``value`` through the bridge again and again until the bridge has the
    node's set service (the answer carries the parameter); the id of the last request."""
    asked = ""
    for attempt in range(200):
        asked = f"set-{value}-{attempt}"
        client.send(op="setParameters", id=asked,
                    parameters=[{"name": GAIN, "value": value, "type": "float64"}])
        assert client.receive(lambda a=asked: client.op("parameterValues", id=a), 15)
        if client.op("parameterValues", id=asked)[0]["parameters"]:
            break
        time.sleep(0.05)
    return asked


@contextlib.contextmanager
def _bridge_with_probe(procs):
    """The bridge alone on the test's domain, a probe node and a client of the bridge:
    (probe, client), both closed after."""
    url = _bridge_alone(procs)
    probe = ProbeNode(procs.domain, "foxglove_probe")
    client = FoxgloveClient(url)
    try:
        yield probe, client
    finally:
        client.close()
        probe.close()


def _publish_and_receive(probe, client, publisher, messages, subscription: int,
                         timeout: float = 30.0) -> list:
    """Publish ``messages`` one per 50 ms, round and round, until the client gets data on
    ``subscription`` or ``timeout`` s pass (the bridge subscribes to a publisher that came
    back only once discovery shows it): the payloads received."""
    def received() -> list:
        return [p for s, _, p in client.data if s == subscription]

    deadline = time.monotonic() + timeout
    for message in itertools.cycle(messages):
        publisher.publish(message)
        client.receive(lambda: False, 0.05)
        if received() or time.monotonic() > deadline:
            break
    client.receive(lambda: False, 0.2)  # what was still on its way
    return received()


def _without(probe, topic: str) -> bool:
    return probe.spin_until(
        lambda: topic not in dict(probe.node.get_topic_names_and_types()), 20)


def test_a_topic_back_with_another_type_gets_a_channel_of_that_type(procs):
    from std_msgs.msg import Float64, String

    topic = "/clutch_rig/retyped"
    url = _bridge_alone(procs)
    probe = ProbeNode(procs.domain, "foxglove_probe")
    try:
        publisher = probe.node.create_publisher(Float64, topic, 10)
        first = FoxgloveClient(url)
        assert first.receive(lambda: topic in first.channels, 30)
        assert first.channels[topic]["schemaName"] == "std_msgs/msg/Float64"
        probe.node.destroy_publisher(publisher)
        assert _without(probe, topic)
        publisher = probe.node.create_publisher(String, topic, 10)
        assert first.receive(lambda: first.op("unadvertise"), 30)  # the Float64 channel goes
        assert first.receive(lambda: first.channels[topic]["schemaName"] ==
                             "std_msgs/msg/String", 30), first.channels[topic]
        first.close()
        second = FoxgloveClient(url)
        assert second.receive(lambda: topic in second.channels, 30)
        assert [c["schemaName"] for m in second.op("advertise") for c in m["channels"]
                if c["topic"] == topic] == ["std_msgs/msg/String"]
        second.subscribe({"id": 7, "channelId": second.channels[topic]["id"]})
        second.receive(lambda: False, 1.0)
        got = _publish_and_receive(probe, second, publisher,
                                   [String(data=f"hello {i}") for i in range(40)], 7)
        second.close()
        assert got and typestore().deserialize_cdr(got[-1], "std_msgs/msg/String").data \
            .startswith("hello")
    finally:
        probe.close()


def test_a_channel_watched_while_its_publisher_was_away_flows_when_it_is_back(procs):
    from std_msgs.msg import Float64

    topic = "/clutch_rig/restarted"
    with _bridge_with_probe(procs) as (probe, client):
        publisher = probe.node.create_publisher(Float64, topic, 10)
        assert client.receive(lambda: topic in client.channels, 30)
        probe.node.destroy_publisher(publisher)  # the publishing node stops ...
        assert _without(probe, topic)
        client.subscribe({"id": 3, "channelId": client.channels[topic]["id"]})  # a panel
        client.receive(lambda: False, 1.5)
        publisher = probe.node.create_publisher(Float64, topic, 10)  # ... and comes back
        got = _publish_and_receive(probe, client, publisher,
                                   [Float64(data=float(i)) for i in range(100)], 3)
        assert got, (client.op("status"), procs.log("bridge"))


def test_a_best_effort_publisher_that_comes_after_the_subscription_is_heard(procs):
    # a topic with only a subscriber when the client subscribes (a command topic before its
    # publisher starts): the bridge subscribes once there is a publisher, with its QoS
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from std_msgs.msg import Float64

    topic = "/clutch_rig/sensor"
    with _bridge_with_probe(procs) as (probe, client):
        probe.node.create_subscription(Float64, topic, lambda m: None, 10)
        assert client.receive(lambda: topic in client.channels, 30)
        client.subscribe({"id": 4, "channelId": client.channels[topic]["id"]})
        client.receive(lambda: False, 1.0)
        publisher = probe.node.create_publisher(
            Float64, topic, QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT))
        got = _publish_and_receive(probe, client, publisher,
                                   [Float64(data=float(i)) for i in range(100)], 4)
        assert got


def test_a_set_to_a_node_that_does_not_answer_is_refused_after_a_second(procs):
    # a hung controller (SIGSTOP): the bridge waits its set_timeout (1 s), not the read's 5 s
    # (its waiting thread also carries the client's data), and says what it knows
    import signal

    set_timeout = next(s.default for s in FOXGLOVE if s.name == "set_timeout")

    procs.start("controller", "clutch_controller", "controller_node")
    url = _bridge_alone(procs)
    assert _poll(lambda: "controller up" in procs.log("controller"), 60)
    client = FoxgloveClient(url)
    controller = procs.started["controller"]
    try:
        asked = _set_once_served(client, 2.0)
        assert client.op("parameterValues", id=asked)[0]["parameters"]
        errors_before = len(client.op("status"))
        controller.send_signal(signal.SIGSTOP)
        client.send(op="setParameters", id="hung",
                    parameters=[{"name": GAIN, "value": 3.0, "type": "float64"}])
        words = f"did not answer within {set_timeout:g} s"

        def said() -> bool:  # the status and the answer may come in either order
            return any(words in m["message"] for m in client.op("status")[errors_before:])

        assert client.receive(lambda: client.op("parameterValues", id="hung") and said(), 15), (
            client.op("status")[errors_before:], client.op("parameterValues", id="hung"))
    finally:
        controller.send_signal(signal.SIGCONT)
        client.close()


def test_parameters_of_one_node_set_together_are_checked_together(rig, client):
    # a lower and an upper clamp moved past each other in one request: set one by one the
    # first would be refused against the other's old value
    _, _, probe = rig
    low, high = "slip_pid.i_clamp_min", "slip_pid.i_clamp_max"
    defaults = node_params("clutch_controller")
    new_low, new_high = defaults[high] + 100.0, defaults[high] + 200.0
    node = f"/{itf.CONTROLLER_NODE}."
    try:
        client.send(op="setParameters", id="both", parameters=[
            {"name": node + low, "value": new_low, "type": "float64"},
            {"name": node + high, "value": new_high, "type": "float64"}])
        assert client.receive(lambda: client.op("parameterValues", id="both"), 15)
        client.receive(lambda: False, 0.5)  # a status may come after the answer
        assert not client.op("status"), client.op("status")
        assert _get_parameter(probe, itf.CONTROLLER_NODE, low) == new_low
        assert _get_parameter(probe, itf.CONTROLLER_NODE, high) == new_high
        # together inconsistent: neither is taken, each is refused with the node's reason
        client.send(op="setParameters", id="crossed", parameters=[
            {"name": node + low, "value": new_high + 50.0, "type": "float64"},
            {"name": node + high, "value": new_high + 10.0, "type": "float64"}])
        assert client.receive(lambda: client.op("parameterValues", id="crossed"), 15)
        assert client.receive(lambda: len(client.op("status")) >= 2, 5), client.op("status")
        assert all("must be below" in m["message"] for m in client.op("status"))
        assert _get_parameter(probe, itf.CONTROLLER_NODE, low) == new_low
        assert _get_parameter(probe, itf.CONTROLLER_NODE, high) == new_high
    finally:
        _set_parameter(probe, itf.CONTROLLER_NODE, low, defaults[low])
        _set_parameter(probe, itf.CONTROLLER_NODE, high, defaults[high])


# ------------------------------------------------------------ keeping up, and saying so
OLD_SUBPROTOCOL = "foxglove.websocket.v1"   # @foxglove/ws-protocol's default
SERVICE_CALL_REQUEST = 0x02                  # client binary opcode
SERVICE_CALL_RESPONSE = 0x03                 # server binary opcode
LOST = re.compile(r"(\d+) of (\d+) /clutch_rig/state samples lost")


def _busy_loops(count: int) -> list:
    import subprocess
    import sys

    return [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(count)]


def _end(loops: list) -> None:
    for loop in loops:
        loop.kill()
        loop.wait(5)


def _state_seqs(client: FoxgloveClient, subscription: int) -> list[int]:
    store = typestore()
    return [int(store.deserialize_cdr(p, itf.FLOAT64_MULTI_ARRAY).data[0])
            for s, _, p in client.data if s == subscription]


def _lost_said(client: FoxgloveClient) -> int:
    """The bridge's latest count of lost states, from its warning statuses (0: none)."""
    said = [LOST.search(m["message"]) for m in client.op("status")]
    return max((int(m[1]) for m in said if m), default=0)


def test_the_live_view_keeps_up_under_load_and_counts_every_state_it_loses(procs):
    """A 1 kHz plant and the bridge, each in its own process, with one busy loop per core:
    >= 99 % of the states reach a client. Then the bridge is stopped for 2.5 s (longer than
    the 1 s of history DDS keeps for it): the states lost are counted, and the count the
    bridge shows the client (a warning status) equals the client's gaps in seq."""
    import os
    import signal

    procs.start("plant", "clutch_plant", "plant_node")
    url = _bridge_alone(procs)
    client = FoxgloveClient(url)
    loops: list = []
    try:
        assert client.receive(lambda: itf.STATE_TOPIC in client.channels, 30), _logs(procs)
        client.subscribe({"id": 1, "channelId": client.channels[itf.STATE_TOPIC]["id"]})
        assert client.receive(lambda: len(client.data) >= 200, 30), _logs(procs)
        loops = _busy_loops(os.cpu_count() or 2)
        client.data.clear()
        client.receive(lambda: False, 4.0)
        _end(loops)
        loaded = _state_seqs(client, 1)
        share = len(loaded) / (loaded[-1] - loaded[0] + 1)
        assert share >= 0.99, (share, len(loaded))
        bridge = procs.started["bridge"]
        bridge.send_signal(signal.SIGSTOP)
        time.sleep(2.5)
        bridge.send_signal(signal.SIGCONT)
        assert client.receive(lambda: _lost_said(client) > 0, 15), (
            client.op("status"), procs.log("bridge"))
        client.receive(lambda: False, 2.5)  # the next report covers what came after
        seqs = _state_seqs(client, 1)
        gaps = sum(b - a - 1 for a, b in itertools.pairwise(seqs) if b > a + 1)
        assert gaps > 0  # the stop lost states beyond the history ...
        assert _lost_said(client) == gaps, (client.op("status")[-3:], gaps)  # ... all counted
    finally:
        _end(loops)
        client.close()
    log = procs.log("bridge")
    assert f"{gaps} of " in log and "samples lost" in log, log  # and in the bridge's log


def test_the_bridge_reports_its_losses_on_diagnostics(rig, client):
    store = typestore()
    client.subscribe({"id": 5, "channelId": client.channels[itf.DIAGNOSTICS_TOPIC]["id"]})

    def live_view() -> list:
        found = []
        for s, _, p in client.data:
            if s == 5:
                message = store.deserialize_cdr(p, "diagnostic_msgs/msg/DiagnosticArray")
                found += [x for x in message.status if x.name == "clutch_foxglove: live view"]
        return found

    assert client.receive(lambda: live_view(), 10), _logs(rig[0])
    client.send(op="unsubscribe", subscriptionIds=[5])
    status = live_view()[-1]
    values = {kv.key: kv.value for kv in status.values}
    assert {"received", "lost", "gaps", "delivered_share"} <= set(values)
    assert values["topic"] == itf.STATE_TOPIC
    assert (status.level == 0) == (values["lost"] == "0")


def test_the_old_subprotocol_is_refused_by_the_sdk_and_the_readme_says_so(rig):
    """foxglove-sdk negotiates only foxglove.sdk.v1(.1): a client offering only the older
    foxglove.websocket.v1 gets HTTP 400. The README says so (and says it again if the SDK
    ever accepts it: then this test fails and the sentence goes)."""
    from pathlib import Path

    from websockets.exceptions import InvalidStatus
    from websockets.sync.client import connect

    _, url, _ = rig
    with pytest.raises(InvalidStatus) as refused:
        connect(url, subprotocols=[OLD_SUBPROTOCOL], open_timeout=10).close()
    assert refused.value.response.status_code == 400
    with connect(url, subprotocols=[OLD_SUBPROTOCOL, SUBPROTOCOL], open_timeout=10) as ws:
        assert ws.subprotocol == SUBPROTOCOL  # offering both works (Foxglove and Lichtblick)
    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text(encoding="utf-8")
    said = [line for line in readme.splitlines() if OLD_SUBPROTOCOL in line]
    assert said and "foxglove-sdk" in " ".join(said), "README: one sentence on the refusal"


def _call_service(client: FoxgloveClient, service: dict, call_id: int, payload: bytes) -> None:
    encoding = b"cdr"
    client.ws.send(struct.pack("<BIII", SERVICE_CALL_REQUEST, service["id"], call_id,
                               len(encoding)) + encoding + payload)


def test_the_plants_reset_is_called_from_a_client(rig, client):
    procs, _, _ = rig
    assert "services" in client.op("serverInfo")[0]["capabilities"]
    name = f"/{itf.PLANT_NODE}/{itf.PLANT_RESET_SERVICE}"

    def advertised() -> dict | None:
        return next((s for m in client.op("advertiseServices") for s in m["services"]
                     if s["name"] == name), None)

    assert client.receive(lambda: advertised() is not None, 30), client.op("advertiseServices")
    service = advertised()
    assert service["type"] == itf.TRIGGER
    responses: list[bytes] = []
    original = client.ws.recv

    def recv(timeout=None):  # keep the service responses the client's loop skips
        frame = original(timeout=timeout)
        if isinstance(frame, bytes) and frame[0] == SERVICE_CALL_RESPONSE:
            responses.append(frame)
        return frame

    client.ws.recv = recv
    _call_service(client, service, 7, b"\x00\x01\x00\x00")  # an empty Trigger request
    assert client.receive(lambda: responses or client.op("serviceCallFailure"), 15), (
        client.op("serviceCallFailure"), procs.log("bridge"))
    client.ws.recv = original
    assert responses, client.op("serviceCallFailure")
    _, service_id, call_id, length = struct.unpack_from("<BIII", responses[0])
    assert (service_id, call_id) == (service["id"], 7)
    assert responses[0][13:13 + length] == b"cdr"
    payload = responses[0][13 + length:]  # std_srvs/Trigger_Response: bool, then a string
    success = payload[4]
    (size,) = struct.unpack_from("<I", payload, 8)
    message = payload[12:12 + size - 1].decode()
    assert success == 1 and message.startswith("restarted from the initial state"), message
    assert procs.wait_for_log("plant", "reset: restarted from the initial state", 10)


def test_help_prints_and_exits_without_serving(procs):
    result = procs.run([*procs.command("clutch_foxglove", "clutch-foxglove"), "--help"],
                       timeout=30)
    assert result.returncode == 0, result.stdout + result.stderr
    assert result.stdout.startswith("usage: clutch-foxglove")
    assert "port" in result.stdout and "serving" not in result.stdout + result.stderr


def test_a_parameter_subscription_gets_values_and_no_listener_error(rig, client):
    procs, _, _ = rig
    client.send(op="subscribeParameterUpdates", parameterNames=[GAIN])
    assert client.receive(lambda: any(
        p["name"] == GAIN for m in client.op("parameterValues") for p in m["parameters"]),
        15), (client.json[-5:], procs.log("bridge")[-2000:])
    client.send(op="unsubscribeParameterUpdates", parameterNames=[GAIN])
    client.receive(lambda: False, 0.5)
    log = procs.log("bridge")
    assert "AttributeError" not in log and "Traceback" not in log, log[-3000:]
