"""Foxglove live view: the rig's topics and the nodes' parameters over the Foxglove WebSocket
protocol (foxglove-sdk).

``clutch-foxglove`` (or ``ros2 run clutch_foxglove foxglove_node``) serves, on
``ws://127.0.0.1:8765`` by default (parameters ``address``, ``port``):

- every topic of the ROS graph named by ``topics`` as a channel with encoding ``cdr`` and
  schema ``ros2msg``: the bridge subscribes to a topic only while a client watches it, takes
  the serialized message from rclpy and passes the CDR bytes through untouched; a message is
  stamped with the node's ROS time at reception (sim time under ``use_sim_time``, and then the
  server also sends that time, Foxglove's ``time`` capability);
- the parameters of ``nodes`` as ``/<node>.<name>`` (Foxglove's ``parameters`` capability):
  values come from the nodes' parameter services and ``/parameter_events``; a set request goes
  to the node's ``set_parameters`` service exactly as ``ros2 param set`` sends it, so the node
  validates it; a refused value stays unchanged and the node's reason comes back as an error
  status message;
- the std_srvs services of those nodes (``/clutch_plant/reset``) as Foxglove services
  (``services`` capability), called through the ROS service;
- what it loses, never silently: the plant's state carries its ``seq``, the bridge counts the
  gaps it sees and reports them to every client as a warning status and on ``/diagnostics``
  (status ``clutch_foxglove: live view``, once a second).

It keeps up by giving each served topic the publishers' history (1000 samples, 1 s of the
1 kHz state) and each client a backlog of ``CLIENT_BACKLOG`` messages, and by stamping
messages with the system clock (not rclpy's Clock object) unless under sim time.
"""

from __future__ import annotations

import importlib
import queue
import sys
import threading
import time as wall
from collections.abc import Iterable, Sequence
from typing import Any

from foxglove.websocket import ServerListener
from rclpy.clock import Clock, ClockType
from rclpy.node import Node

from clutch_foxglove.drops import GapCounter, labelled_seq
from clutch_foxglove.services import CALLABLE_TYPES, ServiceBridge
from clutch_foxglove.services import wait_for as _answer
from clutch_msgs_config import interface as itf
from clutch_msgs_config.config import ConfigError
from clutch_msgs_config.lifetime import die_with_parent
from clutch_msgs_config.params import FOXGLOVE
from clutch_msgs_config.ros_params import declare_schema, node_main, publish_diagnostics

NODE_NAME = "clutch_foxglove"
SERVER_NAME = "clutch_rig"
SERVICE_TIMEOUT = 5.0      # s to wait for a node's parameter service
DISCOVERY_PERIOD = 1.0     # s between looks at the ROS graph (topics, nodes)
REQUEST_PERIOD = 0.02      # s between handling the server's (un)subscribe requests
TIME_PERIOD = 0.05         # s between time messages under sim time
PARAM_SEPARATOR = "."      # /<node>.<parameter>, as the ROS 2 foxglove_bridge names them
REPORT_PERIOD = 1.0        # s between drop reports (/diagnostics, a client status)
# messages the SDK holds for one client before it drops the oldest: ~10 s of every rig
# channel (~3,400 msg/s), so a client that stalls for seconds loses nothing (its default,
# 1024, is 0.3 s of them)
CLIENT_BACKLOG = 32768
LIVE_VIEW_STATUS = "clutch_foxglove: live view"   # its /diagnostics status name
DROPS_STATUS_ID = "clutch_foxglove.drops"         # its Foxglove status id (one, updated)


def served(topic: str, patterns: Sequence[str]) -> bool:
    """Whether ``topic`` is named by ``patterns`` (exact names; ``/a/`` serves ``/a/...``)."""
    return any(topic == p or (p.endswith("/") and topic.startswith(p)) for p in patterns)


def split_name(name: str) -> tuple[str, str]:
    """``/clutch_controller.slip_pid.p`` -> (``/clutch_controller``, ``slip_pid.p``)."""
    node, sep, param = name.partition(PARAM_SEPARATOR)
    if not sep or not node.startswith("/") or not param:
        raise ValueError(f"{name!r} is not /<node>.<parameter>")
    return node, param


def message_class(msgtype: str):
    """The rclpy message class of ``pkg/msg/Name`` (ImportError/AttributeError if unknown)."""
    package, _, name = msgtype.rpartition("/")
    return getattr(importlib.import_module(package.replace("/", ".")), name)


def _native(value: Any) -> Any:
    """A parameter value as plain Python (rclpy hands arrays out as array.array)."""
    if hasattr(value, "tolist"):
        return value.tolist()
    if isinstance(value, tuple):
        return list(value)
    return value


def _to_ros_value(parameter) -> Any:
    """The value a Foxglove client sent, typed as it asked (a float64 hint makes 2 -> 2.0).

    Without a hint the JSON type stands, as ``ros2 param set node name 2`` sends it (the
    rig's nodes take an integer for a double as that double).
    """
    import foxglove

    value = parameter.get_value()
    if parameter.type == foxglove.ParameterType.Float64 and value is not None:
        return float(value)
    if parameter.type == foxglove.ParameterType.Float64Array and value is not None:
        return [float(v) for v in value]
    return value



def _full_name(name: str, namespace: str) -> str:
    """'/ns/name' of a node (the ROS graph gives the two apart)."""
    return ("/" + namespace.strip("/") + "/" + name).replace("//", "/")

class _Listener(ServerListener):
    """Server callbacks (run on the SDK's threads): hand work to the node, answer from it.
    Every callback the SDK may call has a default in ``ServerListener``."""

    def __init__(self, bridge: FoxgloveBridge) -> None:
        self.bridge = bridge

    def on_subscribe(self, client, channel) -> None:
        self.bridge.requests.put(("subscribe", channel.topic, channel.id))

    def on_unsubscribe(self, client, channel) -> None:
        self.bridge.requests.put(("unsubscribe", channel.topic, channel.id))

    def on_get_parameters(self, client, param_names: list[str], request_id=None) -> list:
        return self.bridge.parameters(param_names)

    def on_set_parameters(self, client, parameters: list, request_id=None) -> list:
        return self.bridge.set_parameters(parameters)

    def on_parameters_subscribe(self, param_names: list[str]) -> None:
        # the SDK sends later values to subscribers; the current ones go out from the node's
        # thread (the SDK registers the subscription after this callback returns)
        self.bridge.requests.put(("parameters", ",".join(param_names), 0))

    def on_parameters_unsubscribe(self, param_names: list[str]) -> None:
        return None


class FoxgloveBridge(Node):
    """A Foxglove WebSocket server fed by the ROS graph."""

    def __init__(self) -> None:
        super().__init__(NODE_NAME)
        import foxglove
        from foxglove.websocket import Capability
        from rcl_interfaces.msg import ParameterEvent

        values = declare_schema(self, FOXGLOVE)
        self.patterns = [p.strip() for p in values["topics"].split(",") if p.strip()]
        self.targets = ["/" + n.strip().lstrip("/") for n in values["nodes"].split(",")
                        if n.strip()]
        self.sim_time = bool(self.get_parameter("use_sim_time").value)
        self.set_timeout = float(values["set_timeout"])  # s a client's set waits for a node
        # (verb, topic or comma-separated parameter names, channel id) from the SDK's threads
        self.requests: queue.Queue[tuple[str, str, int]] = queue.Queue()
        self.lock = threading.Lock()
        self.cache: dict[str, dict[str, Any]] = {}         # node -> {parameter: value}
        # node -> GIDs of its /parameter_events writers: new ones mean a restarted node
        self.endpoints: dict[str, frozenset[tuple[int, ...]]] = {}
        self.loading: dict[str, float] = {}                # node -> monotonic start of a read
        self.channels: dict[str, Any] = {}                 # topic -> foxglove.Channel
        self.types: dict[str, str] = {}                    # topic -> its channel's type
        self.watchers: dict[str, int] = {}                 # topic -> subscribed clients
        self.subscriptions_by_topic: dict[str, Any] = {}
        self.param_clients: dict[tuple[str, str], Any] = {}
        self.counters: dict[str, GapCounter] = {}          # numbered topic -> its gaps
        self.reported_lost = 0                             # lost states last reported
        self._make_clients()
        self.fg_context = foxglove.Context()
        capabilities = [Capability.Parameters, Capability.Services] + (
            [Capability.Time] if self.sim_time else [])
        try:
            self.server = foxglove.start_server(
                name=SERVER_NAME, host=values["address"], port=values["port"],
                capabilities=capabilities, server_listener=_Listener(self),
                supported_encodings=["cdr"], context=self.fg_context,
                message_backlog_size=CLIENT_BACKLOG)
        except Exception as exc:  # address in use, not an address of this host ...
            raise ConfigError(f"cannot serve on {values['address']}:{values['port']}: "
                              f"{exc}") from None
        self.url = f"ws://{values['address']}:{self.server.port}"
        print(f"{NODE_NAME}: serving {self.url} (Foxglove: open connection -> Foxglove "
              f"WebSocket -> {self.url})", flush=True)
        self.service_bridge = ServiceBridge(self, self.server)
        from diagnostic_msgs.msg import DiagnosticArray

        self.diag_pub = self.create_publisher(DiagnosticArray, itf.DIAGNOSTICS_TOPIC, 10)
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(REPORT_PERIOD, self._report, clock=steady)
        self.create_subscription(ParameterEvent, itf.PARAMETER_EVENTS_TOPIC,
                                 self._on_parameter_event, 100)
        self.create_timer(DISCOVERY_PERIOD, self._discover, clock=steady)
        self.create_timer(REQUEST_PERIOD, self._handle_requests, clock=steady)
        if self.sim_time:
            self.create_timer(TIME_PERIOD, self._broadcast_time, clock=steady)
        self._discover()

    # ------------------------------------------------------------------ topics
    def _discover(self) -> None:
        for topic, types in self.get_topic_names_and_types():
            if not types or not served(topic, self.patterns):
                continue
            if topic in self.channels and self.types.get(topic) != types[0]:
                # back with another type: the old channel goes (the SDK unadvertises it and
                # drops its clients' subscriptions), a channel of the new type comes
                old = self.channels.pop(topic)
                if old is not None:
                    old.close()
                if topic in self.subscriptions_by_topic:
                    self.destroy_subscription(self.subscriptions_by_topic.pop(topic))
                self.watchers.pop(topic, None)
            if topic not in self.channels:
                self.types[topic] = types[0]
                self._advertise(topic, types[0])
        # watched while it had no publisher (a node restarting): subscribe once it has one
        for topic, count in list(self.watchers.items()):
            if count > 0 and topic not in self.subscriptions_by_topic:
                self._subscribe(topic)
        present = {_full_name(name, ns) for name, ns in self.get_node_names_and_namespaces()}
        writers: dict[str, set[tuple[int, ...]]] = {}
        for info in self.get_publishers_info_by_topic(itf.PARAMETER_EVENTS_TOPIC):
            writers.setdefault(_full_name(info.node_name, info.node_namespace), set()).add(
                tuple(info.endpoint_gid))
        for node in self.targets:
            now = frozenset(writers.get(node, ()))
            # a restarted node is read afresh: gone from the graph, or back under its name
            # with new endpoints before a look at the graph could miss it (~0.6 s)
            if node not in present or (now and self.endpoints.get(node, now) != now):
                with self.lock:
                    self.cache.pop(node, None)
                self.endpoints.pop(node, None)
            if node in present and now:
                self.endpoints[node] = now
            if node in present and node not in self.cache and (
                    wall.monotonic() - self.loading.get(node, -1e9) > SERVICE_TIMEOUT):
                self._load(node)  # not read yet, or the last read got no answer
        self._discover_services(present)

    def _discover_services(self, present: set[str]) -> None:
        """The std_srvs services of the served nodes, as Foxglove services."""
        found: dict[str, str] = {}
        for node in self.targets:
            if node not in present:
                continue
            namespace, _, name = node.rpartition("/")
            try:
                services = self.get_service_names_and_types_by_node(name, namespace or "/")
            except Exception:  # the node left between the two looks at the graph
                continue
            found.update({service: types[0] for service, types in services
                          if types and types[0] in CALLABLE_TYPES})
        self.service_bridge.update(found)

    def _advertise(self, topic: str, msgtype: str) -> None:
        import foxglove

        from clutch_bag.bag import typestore

        try:
            message_class(msgtype)
            msgdef, _ = typestore().generate_msgdef(msgtype, ros_version=2)
        except Exception as exc:  # a type this bridge cannot describe: say so once
            self.get_logger().warning(f"not serving {topic} ({msgtype}): {exc}")
            self.channels[topic] = None
            return
        self.channels[topic] = foxglove.Channel(
            topic, message_encoding="cdr", context=self.fg_context,
            schema=foxglove.Schema(name=msgtype, encoding="ros2msg", data=msgdef.encode()))

    def _handle_requests(self) -> None:
        while True:
            try:
                verb, topic, channel_id = self.requests.get_nowait()
            except queue.Empty:
                return
            if verb == "parameters":
                values = self.parameters(topic.split(","))
                if values:
                    self.server.publish_parameter_values(values)
                continue
            channel = self.channels.get(topic)
            if channel is None or channel.id() != channel_id:
                continue  # a channel closed since (its topic came back with another type)
            count = self.watchers.get(topic, 0) + (1 if verb == "subscribe" else -1)
            self.watchers[topic] = max(0, count)
            if count > 0 and topic not in self.subscriptions_by_topic:
                self._subscribe(topic)
            elif count <= 0 and topic in self.subscriptions_by_topic:
                self.destroy_subscription(self.subscriptions_by_topic.pop(topic))

    def _subscribe(self, topic: str) -> None:
        from rclpy.qos import QoSProfile, ReliabilityPolicy

        channel = self.channels.get(topic)
        types = dict(self.get_topic_names_and_types()).get(topic)
        publishers = self.get_publishers_info_by_topic(topic)
        # no publisher yet: wait for one (its QoS decides; _discover comes back every second)
        if channel is None or not types or not publishers:
            return
        # a best-effort publisher (/clock) only reaches a best-effort subscription
        best_effort = any(p.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT
                          for p in publishers)
        # the publishers' history (the rig publishes with 1000): a bridge starved of CPU
        # for up to a second catches up instead of losing the oldest samples
        depth = max([itf.PUBLISH_QOS.depth, *(p.qos_profile.depth for p in publishers)])
        qos = QoSProfile(depth=depth, reliability=(
            ReliabilityPolicy.BEST_EFFORT if best_effort else ReliabilityPolicy.RELIABLE))
        log = channel.log
        if self.sim_time:
            clock = self.get_clock()

            def stamp() -> int:
                return clock.now().nanoseconds
        else:  # ROS time is the system time: time.time_ns costs a tenth of Clock.now
            stamp = wall.time_ns

        if topic == itf.STATE_TOPIC:
            counter = self.counters.setdefault(topic, GapCounter())
            counter.rebase()
            add = counter.add

            def forward(data: bytes) -> None:
                log(data, log_time=stamp())
                add(labelled_seq(data))
        else:
            def forward(data: bytes) -> None:
                log(data, log_time=stamp())

        self.subscriptions_by_topic[topic] = self.create_subscription(
            message_class(types[0]), topic, forward, qos, raw=True)

    def _report(self) -> None:
        """Once a second: the states received and lost on ``/diagnostics``, and to every
        client a warning status when more were lost since the last report."""
        import foxglove
        from diagnostic_msgs.msg import DiagnosticStatus

        counter = self.counters.get(itf.STATE_TOPIC, GapCounter())
        status = DiagnosticStatus(name=LIVE_VIEW_STATUS, hardware_id=NODE_NAME)
        status.level = DiagnosticStatus.WARN if counter.lost else DiagnosticStatus.OK
        status.message = self.drops_message(counter)
        publish_diagnostics(self, self.diag_pub, status, (
            ("topic", itf.STATE_TOPIC), ("received", counter.received),
            ("lost", counter.lost), ("gaps", counter.gaps),
            ("delivered_share", f"{counter.share:.4f}"),
            ("watched_topics", len(self.subscriptions_by_topic)),
            ("client_backlog", CLIENT_BACKLOG)))
        if counter.lost > self.reported_lost:
            self.reported_lost = counter.lost
            self.get_logger().warning(status.message)
            self.server.publish_status(status.message, foxglove.StatusLevel.Warning,
                                       id=DROPS_STATUS_ID)

    @staticmethod
    def drops_message(counter: GapCounter) -> str:
        """What the live view lost, in words (the status and /diagnostics message)."""
        if not counter.lost:
            return f"live view: all {counter.received} {itf.STATE_TOPIC} samples delivered"
        last = ", ".join(f"{n} before seq {seq}" for seq, n in counter.history[-3:])
        return (f"live view: {counter.lost} of {counter.expected} {itf.STATE_TOPIC} samples "
                f"lost before reaching the bridge, in {counter.gaps} gaps of seq (last: "
                f"{last}); delivered {counter.share:.1%}")

    def _broadcast_time(self) -> None:
        now = self.get_clock().now().nanoseconds
        if now > 0:
            self.server.broadcast_time(now)

    # -------------------------------------------------------------- parameters
    def _make_clients(self) -> None:
        """Parameter-service clients of every served node, made once on the executor's side
        (the server's threads only call them)."""
        from rcl_interfaces import srv

        for node in self.targets:
            for kind, service in (("list_parameters", srv.ListParameters),
                                  ("get_parameters", srv.GetParameters),
                                  ("set_parameters", srv.SetParameters),
                                  ("set_parameters_atomically", srv.SetParametersAtomically)):
                self.param_clients[(node, kind)] = self.create_client(service, f"{node}/{kind}")

    def _client(self, node: str, kind: str):
        return self.param_clients[(node, kind)]

    def _load(self, node: str) -> None:
        """Read every parameter of ``node`` (asynchronously, on the executor)."""
        from rcl_interfaces.srv import GetParameters, ListParameters

        lister = self._client(node, "list_parameters")
        if not lister.service_is_ready():
            return
        self.loading[node] = wall.monotonic()

        def got_names(future) -> None:
            result = future.result()
            if result is None:
                self.loading.pop(node, None)
                return
            names = sorted(result.result.names)
            request = GetParameters.Request(names=names)
            self._client(node, "get_parameters").call_async(request).add_done_callback(
                lambda f: got_values(names, f))

        def got_values(names: list[str], future) -> None:
            from rclpy.parameter import parameter_value_to_python

            self.loading.pop(node, None)
            result = future.result()
            if result is None:
                return
            values = {n: _native(parameter_value_to_python(v))
                      for n, v in zip(names, result.values, strict=True)}
            with self.lock:
                self.cache[node] = values
            self.server.publish_parameter_values(self._as_foxglove(node, values))

        lister.call_async(ListParameters.Request()).add_done_callback(got_names)

    def _on_parameter_event(self, event) -> None:
        from rclpy.parameter import parameter_value_to_python

        if event.node not in self.targets:
            return
        changed = {p.name: _native(parameter_value_to_python(p.value))
                   for p in (*event.new_parameters, *event.changed_parameters)}
        with self.lock:
            known = self.cache.get(event.node)
            if known is None:
                return
            known.update(changed)
            for p in event.deleted_parameters:
                known.pop(p.name, None)
        if changed:
            self.server.publish_parameter_values(self._as_foxglove(event.node, changed))

    @staticmethod
    def _as_foxglove(node: str, values: dict[str, Any]) -> list:
        import foxglove

        out = []
        for name, value in values.items():
            if value is None:
                continue
            if isinstance(value, list) and not value:
                value = []
            out.append(foxglove.Parameter(f"{node}{PARAM_SEPARATOR}{name}", value=value))
        return out

    def parameters(self, names: Iterable[str]) -> list:
        """Current values of ``names`` (all known parameters when empty)."""
        names = list(names)
        with self.lock:
            snapshot = {node: dict(values) for node, values in self.cache.items()}
        out = []
        for node, values in snapshot.items():
            wanted = values if not names else {
                n.partition(PARAM_SEPARATOR)[2]: None for n in names
                if n.startswith(node + PARAM_SEPARATOR)}
            out += self._as_foxglove(node, {k: values[k] for k in wanted if k in values})
        return out

    def set_parameters(self, parameters: list) -> list:
        """Set the parameters through their nodes' services, those of one node together
        (``set_parameters_atomically`` when several: all or none, checked together, so a
        lower and an upper clamp can move past each other); returns the values now in force."""
        answered: list[str] = []
        unread: list = []
        by_node: dict[str, list[tuple[str, str, Any, Any]]] = {}
        for parameter in parameters:
            name, raw = parameter.name, parameter.get_value()
            answered.append(name)
            try:
                node, param = split_name(name)
                if node not in self.targets:
                    raise ValueError(f"{node} is not one of the served nodes "
                                     f"({', '.join(self.targets)})")
                value = _to_ros_value(parameter)
                if value is None:
                    raise ValueError("unsetting a parameter is not supported")
            except (ValueError, TypeError) as exc:
                self._refused(name, raw, exc)
                continue
            by_node.setdefault(node, []).append((name, param, value, raw))
        for node, items in by_node.items():
            try:
                outcome = self._call_set(node, [(param, value) for _, param, value, _ in items])
            except (ValueError, TypeError) as exc:
                for name, _, _, raw in items:
                    self._refused(name, raw, exc)
                continue
            taken = {}
            for (name, param, value, raw), (successful, reason) in zip(items, outcome,
                                                                      strict=True):
                if not successful:
                    self._refused(name, raw, ValueError(reason or "refused"))
                    continue
                with self.lock:
                    known = self.cache.get(node)
                    if known is not None:  # an integer taken for a double is a double
                        as_double = isinstance(known.get(param), float) and isinstance(
                            value, int) and not isinstance(value, bool)
                        known[param] = float(value) if as_double else _native(value)
                if known is None:  # not read yet: a cache of one would stay partial
                    taken[param] = _native(value)
            if taken:  # the answer: the values as the node holds them (3 -> 3.0)
                unread += self._as_foxglove(node, {**taken, **self._read_now(node, taken)})
        answer = self.parameters(answered)  # the node may have been read meanwhile
        have = {p.name for p in answer}
        return answer + [p for p in unread if p.name not in have]

    def _call_set(self, node: str, values: list[tuple[str, Any]]) -> list[tuple[bool, str]]:
        """(successful, reason) of each of ``values`` set on ``node``, waiting
        ``set_timeout``."""
        from rcl_interfaces.srv import SetParameters, SetParametersAtomically
        from rclpy.parameter import Parameter

        messages = [Parameter(param, value=value).to_parameter_msg() for param, value in values]
        atomic = len(messages) > 1
        kind = "set_parameters_atomically" if atomic else "set_parameters"
        client = self._client(node, kind)
        if not client.service_is_ready():
            raise ValueError(f"{node} has no {kind} service (not running?)")
        request = (SetParametersAtomically if atomic else SetParameters).Request(
            parameters=messages)
        response = _answer(client.call_async(request), self.set_timeout)
        if response is None:
            raise ValueError(f"{node}/{kind} did not answer within "
                             f"{self.set_timeout:g} s (it may still take the value)")
        if atomic:
            return [(response.result.successful, response.result.reason)] * len(values)
        return [(r.successful, r.reason) for r in response.results]

    def _read_now(self, node: str, names: Iterable[str]) -> dict[str, Any]:
        """The node's values of ``names`` (waiting ``set_timeout``; {} when it does not
        answer)."""
        from rcl_interfaces.srv import GetParameters
        from rclpy.parameter import parameter_value_to_python

        names = list(names)
        result = _answer(self._client(node, "get_parameters").call_async(
            GetParameters.Request(names=names)), self.set_timeout)
        if result is None or len(result.values) != len(names):
            return {}
        return {n: _native(parameter_value_to_python(v))
                for n, v in zip(names, result.values, strict=True)}

    def _refused(self, name: str, value: Any, exc: Exception) -> None:
        import foxglove

        self.get_logger().warning(f"set {name} = {value!r} refused: {exc}")
        self.server.publish_status(f"{name} = {value!r} refused: {exc}",
                                   foxglove.StatusLevel.Error)

    def close(self) -> None:
        self.server.stop()


def usage() -> str:
    """``clutch-foxglove --help``: what it serves and its parameters."""
    rows = "\n".join(f"  {s.name:<12} default {s.default!r}: {s.description}"
                     for s in FOXGLOVE)
    return (f"usage: clutch-foxglove [--ros-args -p NAME:=VALUE ...]\n\n"
            f"{__doc__.split(chr(10) + chr(10))[0]}\n\nParameters (docs/parameters.md):\n"
            f"{rows}\n")


def main(args: list[str] | None = None) -> int:
    die_with_parent(enabled=args is None)
    argv = list(sys.argv if args is None else args)
    own = argv[1:argv.index("--ros-args")] if "--ros-args" in argv else argv[1:]
    if "-h" in own or "--help" in own:
        print(usage(), end="")
        return 0
    return node_main(FoxgloveBridge, NODE_NAME, args)


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
