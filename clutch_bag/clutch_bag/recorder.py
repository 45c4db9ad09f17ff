"""Recorder node: records the rig's topics into a rosbag2-compatible MCAP bag folder.

``clutch-record -o runs/launch`` (or ``ros2 run clutch_bag recorder -o ...``) records the
rig's topics, ``/clock``, ``/diagnostics`` and ``/parameter_events`` by default; ``--all``,
``--topics`` and ``--regex`` choose otherwise. Topics are found as they appear (polled every
0.1 s) and subscribed with the publishers' reliability; messages are stored as received
(serialized CDR, never decoded and re-encoded). The log time of a message is the recorder's
ROS time at reception: sim time when run with ``-p use_sim_time:=true`` (lockstep rigs).

The parameters of every node found are fetched through its parameter services at start
(and when a node appears later) and stored as metadata records; changes arrive on
``/parameter_events``. SIGINT/SIGTERM finish the file and write ``metadata.yaml``; after
SIGKILL the finished chunks are on disk (see ``clutch-bag-reindex``).
"""

from __future__ import annotations

import argparse
import importlib
import re
import sys
from pathlib import Path

from rcl_interfaces.srv import GetParameters, ListParameters
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.parameter import parameter_value_to_python
from rclpy.qos import QoSProfile, ReliabilityPolicy

from clutch_bag.bag import BagError, BagWriter, qos_dict
from clutch_msgs_config import interface as itf
from clutch_msgs_config.ros_params import run_node

RECORDER_NODE = "clutch_recorder"
DEFAULT_TOPICS = (*itf.rig_topics(), itf.CLOCK_TOPIC, itf.DIAGNOSTICS_TOPIC,
                  itf.PARAMETER_EVENTS_TOPIC)
KNOWN_TOPICS = {
    **{topic: (msgtype, itf.PUBLISH_QOS) for topic, msgtype in itf.TOPIC_TYPES.items()},
    itf.CLOCK_TOPIC: (itf.CLOCK, itf.CLOCK_QOS),
}
SUBSCRIPTION_DEPTH = 1000   # room for a late executor at 1 kHz without losing a sample


def message_class(msgtype: str):
    """'std_msgs/msg/Float64' -> the rclpy message class."""
    package, kind, name = msgtype.split("/")
    return getattr(importlib.import_module(f"{package}.{kind}"), name)


def _reliability(policy) -> str:
    return "best_effort" if policy == ReliabilityPolicy.BEST_EFFORT else "reliable"


class RecorderNode(Node):
    """Subscribes to the chosen topics and writes what arrives."""

    def __init__(self, output: Path, *, topics: list[str] | None = None,
                 regex: str | None = None, all_topics: bool = False,
                 chunk_size: int = 256 * 1024, compression: str = "zstd",
                 split_size: int = 0, split_duration: float = 0.0) -> None:
        super().__init__(RECORDER_NODE)
        self.writer = BagWriter(output, chunk_size=chunk_size, compression=compression,
                                split_size=split_size, split_duration=split_duration)
        self.topics = set(topics) if topics else (None if (all_topics or regex)
                                                  else set(DEFAULT_TOPICS))
        self.regex = re.compile(regex) if regex else None
        self.subscriptions_by_topic = {}
        self.nodes_seen: set[str] = set()
        self._param_clients = {}
        for topic, (msgtype, spec) in KNOWN_TOPICS.items():  # no wait for discovery
            if self._wanted(topic):
                self._subscribe(topic, msgtype, [qos_dict(depth=spec.depth,
                                                          reliability=spec.reliability)])
        self.create_timer(0.1, self._discover, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self._discover()
        self.get_logger().info(f"recording into {output}")

    def _wanted(self, topic: str) -> bool:
        if self.topics is not None and topic not in self.topics:
            return False
        return self.regex is None or bool(self.regex.search(topic))

    def _discover(self) -> None:
        for topic, types in self.get_topic_names_and_types():
            if topic in self.subscriptions_by_topic or not types or not self._wanted(topic):
                continue
            publishers = self.get_publishers_info_by_topic(topic)
            if not publishers:
                continue
            qos = [qos_dict(depth=p.qos_profile.depth,
                            reliability=_reliability(p.qos_profile.reliability),
                            durability="transient_local" if p.qos_profile.durability == 1
                            else "volatile")
                   for p in publishers]
            self._subscribe(topic, types[0], qos)
        for name, namespace in self.get_node_names_and_namespaces():
            full = f"{namespace.rstrip('/')}/{name}"
            if full not in self.nodes_seen and name != RECORDER_NODE:
                self.nodes_seen.add(full)
                self._fetch_parameters(full)

    def _subscribe(self, topic: str, msgtype: str, qos: list[dict]) -> None:
        try:
            cls = message_class(msgtype)
            self.writer.add_topic(topic, msgtype, qos)
        except (ImportError, AttributeError, ValueError, BagError) as exc:
            self.get_logger().warning(f"not recording {topic} ({msgtype}): {exc}")
            self.subscriptions_by_topic[topic] = None
            return
        reliable = all(q["reliability"] == "reliable" for q in qos)
        sub_qos = QoSProfile(depth=SUBSCRIPTION_DEPTH, reliability=(
            ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT))
        self.subscriptions_by_topic[topic] = self.create_subscription(
            cls, topic, lambda data, t=topic: self._on_message(t, data), sub_qos, raw=True)
        self.get_logger().info(f"recording {topic} [{msgtype}]")

    def _fetch_parameters(self, node: str) -> None:
        """Ask ``node`` for all its parameters (without blocking the executor)."""
        clients = self._param_clients.get(node)
        if clients is None:
            clients = (self.create_client(ListParameters, f"{node}/list_parameters"),
                       self.create_client(GetParameters, f"{node}/get_parameters"))
            self._param_clients[node] = clients
        lister, getter = clients
        if not (lister.service_is_ready() and getter.service_is_ready()):
            self.nodes_seen.discard(node)  # try again on the next discovery round
            return

        def got_names(future) -> None:
            result = future.result()
            if result is None:
                return
            names = list(result.result.names)
            request = GetParameters.Request(names=names)
            getter.call_async(request).add_done_callback(
                lambda f: got_values(names, f))

        def got_values(names, future) -> None:
            result = future.result()
            if result is None:
                return
            values = {n: parameter_value_to_python(v)
                      for n, v in zip(names, result.values, strict=False)}
            values = {n: (list(v) if not isinstance(v, str | bytes) and hasattr(v, "__len__")
                          else v) for n, v in values.items()}
            self.writer.add_parameters(node, values)
            self.get_logger().info(f"stored {len(values)} parameters of {node}")

        lister.call_async(ListParameters.Request()).add_done_callback(got_names)

    def _on_message(self, topic: str, data: bytes) -> None:
        self.writer.write(topic, self.get_clock().now().nanoseconds, data)

    def close(self) -> None:
        self.writer.close()
        counts = ", ".join(f"{t.name}: {t.count}" for t in self.writer.topics.values())
        print(f"{RECORDER_NODE}: wrote {self.writer.message_count} messages to "
              f"{self.writer.path} ({counts})", file=sys.stderr)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="clutch-record", description="Record the clutch rig into a rosbag2 MCAP folder.")
    parser.add_argument("-o", "--output", required=True, help="bag folder to create")
    chosen = parser.add_mutually_exclusive_group()
    chosen.add_argument("-a", "--all", action="store_true", help="every topic")
    chosen.add_argument("--topics", nargs="+", help="these topics only")
    parser.add_argument("-e", "--regex", help="topics matching this regular expression")
    parser.add_argument("--compression", default="zstd", choices=("zstd", "lz4", "none"),
                        help="chunk compression (default zstd)")
    parser.add_argument("--chunk-size", type=int, default=256 * 1024,
                        help="bytes per chunk; a crash loses at most the open one")
    parser.add_argument("-b", "--max-bag-size", type=int, default=0,
                        help="start a new .mcap file after this many bytes (0: never)")
    parser.add_argument("-d", "--max-bag-duration", type=float, default=0.0,
                        help="start a new .mcap file after this many seconds (0: never)")
    return parser


def main(args: list[str] | None = None) -> int:
    from rclpy.utilities import remove_ros_args

    argv = list(sys.argv if args is None else args)
    options = build_parser().parse_args(remove_ros_args(argv)[1:])
    if options.regex:
        try:
            re.compile(options.regex)
        except re.error as exc:
            print(f"clutch-record: bad --regex: {exc}", file=sys.stderr)
            return 2
    output = Path(options.output)
    if output.exists():
        print(f"clutch-record: {output} exists already, not overwriting", file=sys.stderr)
        return 2

    def factory() -> RecorderNode:
        return RecorderNode(output, topics=options.topics, regex=options.regex,
                            all_topics=options.all, chunk_size=options.chunk_size,
                            compression=options.compression,
                            split_size=options.max_bag_size,
                            split_duration=options.max_bag_duration)

    code = run_node(factory, RECORDER_NODE, argv)
    if args is None:
        raise SystemExit(code)
    return code


if __name__ == "__main__":  # pragma: no cover
    main()
