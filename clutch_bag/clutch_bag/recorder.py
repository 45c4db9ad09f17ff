"""Recorder node: records the rig's topics into a rosbag2-compatible MCAP bag folder.

``clutch-record -o runs/launch`` (or ``ros2 run clutch_bag recorder -o ...``) records the
rig's topics, ``/clock``, ``/diagnostics`` and ``/parameter_events`` by default; ``--all``,
``--topics`` and ``--regex`` choose otherwise. The rig's own topics are subscribed at once
with the QoS the interface contract gives their publishers (and recorded with it); other
topics are found as they appear (polled every 0.1 s), subscribed with the publishers'
reliability and durability, and recorded with each publisher's offered QoS as the ROS graph
reports it (Fast DDS does not announce history and depth: they read 'unknown' and 0, as
rosbag2 records them too). Messages are stored as received (serialized CDR, never decoded
and re-encoded). The log time of a message is the recorder's ROS time at reception: sim
time when run with ``-p use_sim_time:=true`` (lockstep rigs). With sim time and ``/clock``
among the recorded topics that time is the last ``/clock`` the recorder took, which is what
its time source would have set: the time source's own ``/clock`` reader is removed (one DDS
message fewer per period; the node's ROS time, its /diagnostics stamps, is set from the
recorded ``/clock`` once a diagnostics period).

Loss accounting: every subscription counts the samples it never got from DDS, as gaps in
each publisher's DDS publication sequence numbers (rmw message info, per publisher GID):
samples the transport dropped (best effort), a reliable writer gave up (its history
overwritten) and samples pushed out of our own reader queue all show there. The counts are
on ``/diagnostics`` (1 Hz) and in the bag (metadata record ``clutch_rig/recorder``). The
plant numbers its states from 0: the first state's seq is the number of states the recorder
missed because it started after the plant; it is logged, in the end-of-run line, on
``/diagnostics`` and in the record ``clutch_rig/recorder_start``, written into the bag at
the first state (so a recorder killed later leaves it too). The
rmw "message lost" event (``SubscriptionEventCallbacks(message_lost=...)``) is not used:
with the EventsExecutor, rmw_fastrtps 9.3.3 (the Kilted wheel) deadlocks between its
``take_event`` and the reader's ``on_sample_lost`` (ros2/rmw_fastrtps#890).

In the one-process rig (``launch_scripts.one_process``) the recorder is a node of the nodes'
process and takes the sample topics straight from their publishers (``take_in_process``:
no DDS reader, log time the last /clock so taken); the rest it takes over DDS as above.

The recorder raises its own scheduling priority where permitted (``--priority``: a nice
value, or ``fifo:N`` for SCHED_FIFO) and says in its log and on ``/diagnostics`` what it got.

Flow control for the plant (``wait_for_recorder``): the recorder reports on
``/clutch_rig/recorder_progress`` how far it has written (the least last seq over the state,
command and controller-status topics), which plant topics it records and which of them have
a publisher matched (the state only once the command and controller-status publishers the
graph shows have matched as well, so the answer to state 0 is recorded; 2 s at most), every
``RECORDER_PROGRESS_EVERY`` states and every 50 ms; the plant starts when both ends of each
of those topics are matched, and a lockstep plant never runs
more than ``record_lead_max`` samples ahead. A sample the transport dropped on its way here
(reliable: repaired at the writer's next heartbeat) thus holds the loop until it is repaired
instead of being overwritten in the writer's history meanwhile.

A write error (disk full, file size limit, I/O error) stops the recording with one line on
stderr ("clutch-record: recording stopped: disk full at t = ...; the bag keeps N messages
..., M received messages lost"), keeps every whole chunk on disk, indexed (see
``clutch_bag.storage.writer``), states the messages lost in the bag's
``clutch_rig/recorder`` record (``stopped``, ``messages_lost_writing``) and exits with
code 3. SIGINT/SIGTERM finish the file and write ``metadata.yaml``; after SIGKILL the
finished chunks are on disk (see ``clutch-bag-reindex``).
"""

from __future__ import annotations

import argparse
import importlib
import math
import os
import re
import struct
import sys
from collections.abc import Callable, Collection
from pathlib import Path
from typing import Any

from rcl_interfaces.srv import GetParameters, ListParameters
from rclpy.clock import Clock, ClockType
from rclpy.duration import Infinite
from rclpy.node import Node
from rclpy.parameter import parameter_value_to_python
from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    LivelinessPolicy,
    QoSProfile,
    ReliabilityPolicy,
)
from rclpy.serialization import deserialize_message
from rclpy.subscription import Subscription
from rclpy.task import Future
from rclpy.time import Time
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from clutch_bag.bag import INFINITE, BagError, BagWriteError, BagWriter, qos_dict
from clutch_msgs_config import interface as itf
from clutch_msgs_config.lifetime import die_with_parent, exit_now
from clutch_msgs_config.realtime import set_fifo, thread_ids
from clutch_msgs_config.ros_params import drop_time_source_reader, publish_diagnostics, run_node
from clutch_msgs_config.serialized import clock_nanoseconds, multiarray_data_offset

RECORDER_NODE = "clutch_recorder"
RECORDER_METADATA = "clutch_rig/recorder"
RECORDER_START_METADATA = "clutch_rig/recorder_start"   # its first state, written at once
DEFAULT_TOPICS = (*itf.rig_topics(), itf.CLOCK_TOPIC, itf.DIAGNOSTICS_TOPIC,
                  itf.PARAMETER_EVENTS_TOPIC)
KNOWN_TOPICS = {
    **{topic: (msgtype, itf.PUBLISH_QOS) for topic, msgtype in itf.TOPIC_TYPES.items()},
    itf.CLOCK_TOPIC: (itf.CLOCK, itf.CLOCK_QOS),
}
SEQ_TOPICS = (itf.STATE_TOPIC, itf.COMMAND_TOPIC, itf.CONTROLLER_STATUS_TOPIC)
SIGNAL_TOPICS = frozenset((*itf.SIGNAL_TOPICS.values(), *itf.FLAG_TOPICS.values()))
ANSWER_MATCH_WAIT = 2.0  # s a graph-visible command/status publisher may hold the start back
SUBSCRIPTION_DEPTH = 1000   # room for a late executor at 1 kHz without losing a sample
DEFAULT_PRIORITY = "-10"    # nice value: ahead of ordinary processes, never starving them
EXIT_RECORDING_STOPPED = 3
DRAIN_LIMIT = 2.0           # s spent at most taking the queued messages at a stop

_POLICY_NAMES = {
    HistoryPolicy: {HistoryPolicy.KEEP_LAST: "keep_last", HistoryPolicy.KEEP_ALL: "keep_all",
                    HistoryPolicy.SYSTEM_DEFAULT: "system_default"},
    ReliabilityPolicy: {ReliabilityPolicy.RELIABLE: "reliable",
                        ReliabilityPolicy.BEST_EFFORT: "best_effort",
                        ReliabilityPolicy.SYSTEM_DEFAULT: "system_default",
                        ReliabilityPolicy.BEST_AVAILABLE: "best_available"},
    DurabilityPolicy: {DurabilityPolicy.VOLATILE: "volatile",
                       DurabilityPolicy.TRANSIENT_LOCAL: "transient_local",
                       DurabilityPolicy.SYSTEM_DEFAULT: "system_default",
                       DurabilityPolicy.BEST_AVAILABLE: "best_available"},
    LivelinessPolicy: {LivelinessPolicy.AUTOMATIC: "automatic",
                       LivelinessPolicy.MANUAL_BY_TOPIC: "manual_by_topic",
                       LivelinessPolicy.SYSTEM_DEFAULT: "system_default",
                       LivelinessPolicy.BEST_AVAILABLE: "best_available"},
}


def message_class(msgtype: str):
    """'std_msgs/msg/Float64' -> the rclpy message class."""
    package, kind, name = msgtype.split("/")
    return getattr(importlib.import_module(f"{package}.{kind}"), name)


def _policy(value) -> str:
    """An rclpy QoS policy as rmw spells it ('unknown' for what the graph does not know)."""
    return _POLICY_NAMES.get(type(value), {}).get(value, "unknown")


def _duration(value) -> dict[str, int]:
    ns = value.nanoseconds
    return dict(INFINITE) if ns >= Infinite.nanoseconds else {"sec": ns // 10**9,
                                                              "nsec": ns % 10**9}


def offered_qos(profile) -> dict:
    """A publisher's QoS as the graph reports it, in rosbag2's v9 form."""
    return qos_dict(history=_policy(profile.history), depth=profile.depth,
                    reliability=_policy(profile.reliability),
                    durability=_policy(profile.durability),
                    deadline=_duration(profile.deadline), lifespan=_duration(profile.lifespan),
                    liveliness=_policy(profile.liveliness),
                    liveliness_lease_duration=_duration(profile.liveliness_lease_duration),
                    avoid_ros_namespace_conventions=profile.avoid_ros_namespace_conventions)


def raise_priority(request: str) -> str:
    """Apply ``request`` ('-10': a nice value; 'fifo:20': SCHED_FIFO priority 20; 'none')
    to every thread of this process (Linux schedules threads: the DDS threads that exist
    already would keep their priority; threads started later inherit it); returns what is
    in force, in words (a refusal is said, not raised)."""
    if request in ("", "none"):
        return "normal priority (not asked to raise it)"
    try:
        if request.startswith("fifo:"):
            said = set_fifo(int(request.partition(":")[2]))
            return said if not said.startswith("refused") else \
                f"normal priority ({request} {said.partition(': normal')[0]})"
        wanted = int(request)
        threads = thread_ids()
        for tid in threads:
            os.setpriority(os.PRIO_PROCESS, tid, wanted)
        return f"nice {os.getpriority(os.PRIO_PROCESS, 0)} ({len(threads)} threads)"
    except ValueError:
        return f"normal priority (--priority {request!r} not understood)"
    except (OSError, AttributeError) as exc:
        return f"normal priority ({request} refused: {getattr(exc, 'strerror', exc)})"


class RecorderNode(Node):
    """Subscribes to the chosen topics and writes what arrives."""

    def __init__(self, output: Path, *, topics: list[str] | None = None,
                 regex: str | None = None, all_topics: bool = False,
                 chunk_size: int = 256 * 1024, compression: str = "zstd",
                 split_size: int = 0, split_duration: float = 0.0,
                 priority: str = DEFAULT_PRIORITY, in_process: Collection[str] = (),
                 context=None) -> None:
        """``in_process``: topics a node of this process will hand over (``take_in_process``):
        their DDS subscriptions wait for it, and discovery (the nodes' parameters over their
        services) starts on the first timer, after the nodes have handed theirs over.
        ``context``: the rclpy context (default: the global one)."""
        super().__init__(RECORDER_NODE, context=context)
        self.priority = raise_priority(priority)
        self.writer = BagWriter(output, chunk_size=chunk_size, compression=compression,
                                split_size=split_size, split_duration=split_duration)
        self.done = Future()
        self.stopped: str | None = None          # why the recording stopped early
        self.lost: dict[str, int] = {}           # DDS samples lost, per topic
        self.topics = set(topics) if topics else (None if (all_topics or regex)
                                                  else set(DEFAULT_TOPICS))
        self.regex = re.compile(regex) if regex else None
        self.subscriptions_by_topic = {}
        self.nodes_seen: set[str] = set()
        self._param_clients = {}
        self._clock_handle = self.get_clock().handle
        # the log time of a message (ns): this node's ROS clock at its arrival
        self.log_time_ns: Callable[[], int] = lambda: self._clock_handle.get_now().nanoseconds
        self._clock_ns = 0  # the last /clock recorded (ns): the log time on sim time
        self._sim_time = (self.get_parameter("use_sim_time").value is True
                          and self._wanted(itf.CLOCK_TOPIC))
        if self._sim_time:
            self.log_time_ns = lambda: self._clock_ns
        self._lost_logged: set[str] = set()
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        from diagnostic_msgs.msg import DiagnosticArray

        self._diag_pub = self.create_publisher(DiagnosticArray, itf.DIAGNOSTICS_TOPIC, 10)
        # messages written on each recorded signal/flag topic (the plant's end waits for them)
        self._signals_written: dict[str, int] = {}
        # topics to be handed over in this process: the bag's topic now, the subscription
        # only for those that are not (take_in_process)
        self._awaiting_hand_over: dict[str, tuple[str, list[dict]]] = {}
        for topic, (msgtype, spec) in KNOWN_TOPICS.items():  # no wait for discovery
            if self._wanted(topic):
                self._subscribe(topic, msgtype, [qos_dict(
                    depth=spec.depth, reliability=spec.reliability,
                    durability=spec.durability)], subscribe=topic not in in_process)
        # progress for the plant's flow control (see the module docstring)
        self.plant_topics = [t for t in itf.PLANT_TOPICS if self._wanted(t)]
        self.progress_pub = self.create_publisher(Float64MultiArray,
                                                  itf.RECORDER_PROGRESS_TOPIC,
                                                  itf.ros_qos(itf.PROGRESS_QOS))
        self.progress_msg = Float64MultiArray()
        self.progress_msg.layout.dim = [MultiArrayDimension(
            label=",".join(itf.RECORDER_PROGRESS_LABELS),
            size=len(itf.RECORDER_PROGRESS_LABELS), stride=len(itf.RECORDER_PROGRESS_LABELS))]
        # the last seq (>= 0) written on each topic whose samples carry one (state, command,
        # controller status): progress is the least of them
        self._seq_written: dict[str, float] = {}
        self._states_unreported = 0
        self._seq_peek: dict[str, tuple[int, int]] = {}  # topic -> (raw length, offset)
        # the first and last state seq written: the plant counts from 0, so a first seq k
        # says the recorder missed states 0..k-1 (started after the plant)
        self.first_state: tuple[int, float] | None = None     # seq, plant time (s)
        self.last_state_seq: int | None = None
        self._answers_unmatched_since: float | None = None
        # topics taken from publishers of this process (take_in_process), not from DDS
        self.in_process: set[str] = set()
        if self._sim_time:  # the recorded /clock sets the time: no time-source reader
            drop_time_source_reader(self, keep=self.subscriptions_by_topic.values())
        self.create_timer(0.1, self._discover, clock=steady)
        self.create_timer(1.0, self._diagnostics, clock=steady)
        self.create_timer(0.05, self._report_progress, clock=steady)
        if not in_process:
            self._discover()
        self.get_logger().info(f"recording into {output} ({self.priority})")

    def _wanted(self, topic: str) -> bool:
        if self.topics is not None and topic not in self.topics:
            return False
        return self.regex is None or bool(self.regex.search(topic))

    def _discover(self) -> None:
        if self.stopped:
            return
        for topic, types in self.get_topic_names_and_types():
            if topic in self.subscriptions_by_topic or not types or not self._wanted(topic):
                continue
            publishers = self.get_publishers_info_by_topic(topic)
            if not publishers:
                continue
            self._subscribe(topic, types[0], [offered_qos(p.qos_profile) for p in publishers])
        for name, namespace in self.get_node_names_and_namespaces():
            full = f"{namespace.rstrip('/')}/{name}"
            if full not in self.nodes_seen and name != RECORDER_NODE:
                self.nodes_seen.add(full)
                self._fetch_parameters(full)

    def _subscribe(self, topic: str, msgtype: str, qos: list[dict], *,
                   subscribe: bool = True) -> None:
        """Add ``topic`` to the bag and subscribe to it (``subscribe`` False: it waits for
        ``take_in_process``, which subscribes if it is not handed over after all)."""
        try:
            cls = message_class(msgtype)
            self.writer.add_topic(topic, msgtype, qos)
        except BagWriteError as exc:
            self._stop(exc)
            return
        except (ImportError, AttributeError, ValueError, BagError) as exc:
            self.get_logger().warning(f"not recording {topic} ({msgtype}): {exc}")
            self.subscriptions_by_topic[topic] = None
            return
        if not subscribe:
            self._awaiting_hand_over[topic] = (msgtype, qos)
            self.subscriptions_by_topic[topic] = None  # (discovery leaves it alone)
            self._count_from_now(topic)
        else:
            self._create_subscription(topic, cls, qos)
        self.get_logger().info(f"recording {topic} [{msgtype}]")

    def _count_from_now(self, topic: str) -> None:
        if topic in SIGNAL_TOPICS:
            self._signals_written.setdefault(topic, 0)
        self.lost.setdefault(topic, 0)

    def _create_subscription(self, topic: str, cls: type, qos: list[dict]) -> None:
        # as rosbag2 does: reliable only when every publisher is, transient_local likewise
        reliable = all(q["reliability"] == "reliable" for q in qos)
        latched = all(q["durability"] == "transient_local" for q in qos)
        sub_qos = QoSProfile(
            depth=SUBSCRIPTION_DEPTH,
            reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
            durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)
        write = self.writer.write
        last_seq: dict[bytes, int] = {}     # publisher GID -> last publication seq
        track = self._on_sample if topic in SEQ_TOPICS else None
        counted = self._signals_written if topic in SIGNAL_TOPICS else None
        sets_clock = self._sim_time and topic == itf.CLOCK_TOPIC

        def on_message(data, info=None, topic: str = topic) -> None:
            if info is None:   # the EventsExecutor hands (message, info) as one tuple
                data, info = data
            seq = info["publication_sequence_number"]
            gid = info["publisher_gid"]["data"]
            previous = last_seq.get(gid)
            if previous is not None and seq > previous + 1:
                self._on_lost(topic, seq - previous - 1)
            last_seq[gid] = seq
            if sets_clock:
                self._clock_ns = clock_nanoseconds(data)
            try:
                write(topic, self.log_time_ns(), data, info["source_timestamp"])
            except BagWriteError as exc:
                self._stop(exc)
                return
            if track is not None:
                track(topic, data)
            elif counted is not None:
                counted[topic] += 1

        subscription = self.create_subscription(cls, topic, on_message, sub_qos, raw=True)
        # rclpy takes a callback with a defaulted second parameter as message-only; ask
        # for the message info (publication sequence numbers) explicitly
        subscription._callback_type = Subscription.CallbackType.WithMessageInfo
        self.subscriptions_by_topic[topic] = subscription
        self._count_from_now(topic)

    def take_in_process(self, topics: list[str], *,
                        sim_time: bool) -> Callable[[str, Any], None]:
        """Take ``topics`` (those it records) from publishers of this process instead of
        DDS: their subscriptions go (nothing arrives twice), they count as matched, and the
        returned ``take(topic, message)`` writes each message as published (serialized bytes,
        or a message it serializes). With ``sim_time`` (the plant publishes /clock in this
        process) every message's log time is the last /clock so taken, what a recorder with
        ``use_sim_time`` reads on a message's arrival over DDS (the plant publishes /clock
        before the other topics of its sample), without a /clock reader of its own; else
        this node's clock."""
        for topic in topics:
            if self._awaiting_hand_over.pop(topic, None) is not None:
                self.in_process.add(topic)
                continue
            sub = self.subscriptions_by_topic.get(topic)
            if sub is None:
                continue  # not recorded
            self.destroy_subscription(sub)
            self.subscriptions_by_topic[topic] = None  # (discovery leaves it alone)
            self.in_process.add(topic)
        for topic, (msgtype, qos) in self._awaiting_hand_over.items():  # not handed over
            self._create_subscription(topic, message_class(msgtype), qos)
        self._awaiting_hand_over.clear()
        sim_time = sim_time or self._sim_time
        if sim_time:
            self.log_time_ns = lambda: self._clock_ns
        log_time_ns = self.log_time_ns
        write = self.writer.write
        clock_topic = itf.CLOCK_TOPIC
        counted = self._signals_written
        in_process = self.in_process
        from time import time_ns

        from rclpy.serialization import serialize_message

        def take(topic: str, message: Any) -> None:
            if topic not in in_process or self.stopped:
                return
            data = message if isinstance(message, bytes) else serialize_message(message)
            if topic == clock_topic and sim_time:
                self._clock_ns = clock_nanoseconds(data)
            try:
                write(topic, log_time_ns(), data, time_ns())
            except BagWriteError as exc:
                self._stop(exc)
                return
            if topic in SEQ_TOPICS:
                self._on_sample(topic, data)
            elif topic in counted:
                counted[topic] += 1

        return take

    def _on_sample(self, topic: str, data: bytes) -> None:
        """A sample with a seq was written: progress for the plant's flow control."""
        seq = self._seq_of(topic, data)
        if seq is not None and seq >= 0:  # a safe command's -1 does not count
            self._seq_written[topic] = seq
        if topic == itf.STATE_TOPIC and seq is not None and seq >= 0:
            if self.first_state is None:
                self._on_first_state(int(seq), data)
            self.last_state_seq = int(seq)
        if topic == itf.STATE_TOPIC:
            self._states_unreported += 1
            if self._states_unreported >= itf.RECORDER_PROGRESS_EVERY:
                self._report_progress()

    def _on_first_state(self, seq: int, raw: bytes) -> None:
        """The first state written: a seq above 0 means the plant ran before the recorder
        got its states (started late); said in the log and, at once, in the bag (the
        record survives a recorder killed later)."""
        msg = deserialize_message(raw, Float64MultiArray)
        labels = itf.labels_of(msg.layout.dim[0].label) if msg.layout.dim else ()
        time = float(msg.data[labels.index("time")]) if "time" in labels else math.nan
        self.first_state = (seq, time)
        record = {"first_seq": str(seq), "first_time": repr(time),
                  "missed_at_start": str(seq)}
        try:
            self.writer.add_metadata(RECORDER_START_METADATA, record)
        except BagWriteError as exc:
            self._stop(exc)
            return
        if seq > 0:
            self.get_logger().warning(f"started late: {self.missed_at_start()}")

    def missed_at_start(self) -> str:
        """'1,006 state samples (seq 0-1005, t < 1.006 s) published before the first it
        got' (empty when it got the first)."""
        if self.first_state is None or self.first_state[0] == 0:
            return ""
        seq, time = self.first_state
        return (f"{seq:,} state sample{'s' if seq != 1 else ''} (seq 0-{seq - 1}, t < "
                f"{time:.3f} s) published before the first it got; the bag lacks them")

    def _seq_of(self, topic: str, raw: bytes) -> float | None:
        """The ``seq`` of a serialized labelled Float64MultiArray, found by its label. The
        byte offset of that double is worked out once per topic and message length (the
        layout does not change) and checked against a full decode; then every message costs
        one ``struct.unpack_from`` instead of a deserialization."""
        peek = self._seq_peek.get(topic)
        if peek is not None and peek[0] == len(raw):
            return struct.unpack_from("<d", raw, peek[1])[0]
        msg = deserialize_message(raw, Float64MultiArray)
        labels = itf.labels_of(msg.layout.dim[0].label) if msg.layout.dim else ()
        if "seq" not in labels or labels.index("seq") >= len(msg.data):
            return None
        seq = float(msg.data[labels.index("seq")])
        offset = multiarray_data_offset(raw)
        if offset is not None:
            offset += 8 * labels.index("seq")
            if struct.unpack_from("<d", raw, offset)[0] == seq:
                self._seq_peek[topic] = (len(raw), offset)
        return seq

    def _answers_matched(self) -> bool:
        """The state counts as matched only once every publisher the graph shows of the
        command and controller-status topics this recorder records has matched its reader
        too, so the answer to state 0 is in the bag (the plant starts on our report). A
        publisher that does not match within ANSWER_MATCH_WAIT (incompatible QoS) stops
        holding the start back."""
        import time as wall

        waiting = False
        for topic in (itf.COMMAND_TOPIC, itf.CONTROLLER_STATUS_TOPIC):
            sub = self.subscriptions_by_topic.get(topic)
            if sub is not None and self.count_publishers(topic) > sub.get_publisher_count():
                waiting = True
        if not waiting:
            self._answers_unmatched_since = None
            return True
        now = wall.monotonic()
        if self._answers_unmatched_since is None:
            self._answers_unmatched_since = now
        return now - self._answers_unmatched_since > ANSWER_MATCH_WAIT

    def _report_progress(self) -> None:
        """Publish how far the bag is written (the least last seq over the state, command
        and status topics) and which plant topics are recorded and matched."""
        if self.stopped:
            return
        matched = [t for t in self.plant_topics
                   if (t in self.in_process or ((sub := self.subscriptions_by_topic.get(t))
                       is not None and sub.get_publisher_count() > 0))
                   and (t != itf.STATE_TOPIC or self._answers_matched())]
        self._states_unreported = 0
        self.progress_msg.data = [min(self._seq_written.values(), default=-1.0),
                                  float(itf.topic_mask(self.plant_topics)),
                                  float(itf.topic_mask(matched)),
                                  float(min(self._signals_written.values(), default=-1))]
        self.progress_pub.publish(self.progress_msg)

    def _on_lost(self, topic: str, count: int) -> None:
        self.lost[topic] = self.lost.get(topic, 0) + count
        if topic not in self._lost_logged:
            self._lost_logged.add(topic)
            self.get_logger().warning(f"{count} samples lost on {topic} (a gap in the DDS "
                                      "publication sequence; counted on /diagnostics and in "
                                      "the bag)")

    def _stop(self, exc: BagWriteError) -> None:
        """A write failed: keep what is on disk, say it in one line, end the node."""
        if self.stopped:
            return
        t = self.log_time_ns() * 1e-9  # the time its messages are stamped with
        for subscription in self.subscriptions_by_topic.values():
            if subscription is not None:
                self.destroy_subscription(subscription)
        self.subscriptions_by_topic = {k: None for k in self.subscriptions_by_topic}
        reason = f"recording stopped: {exc.reason} at t = {t:.3f} s"
        self._finish(reason)
        kept = sum(self.writer.counts_on_disk().values())
        index = "indexed" if self.writer.sealed else \
            "not indexed: run clutch-bag-reindex on it where there is space"
        self.stopped = (f"{reason} ({exc}); the bag keeps {kept:,} messages in whole chunks "
                        f"({index}), {self._lost_writing()}")
        print(f"clutch-record: {self.stopped}", file=sys.stderr, flush=True)
        self.done.set_result(self.stopped)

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
            if result is None or self.stopped:
                return
            self._store_parameters(node, {n: parameter_value_to_python(v) for n, v in
                                          zip(names, result.values, strict=False)})

        lister.call_async(ListParameters.Request()).add_done_callback(got_names)

    def store_parameters(self, node: str, values: dict[str, Any]) -> None:
        """The parameters in force of ``node`` (its full name, '/clutch_plant'), handed over
        by a node of this process (no service call; the one-process rig), written as an
        answer of its parameter services would be; discovery then leaves the node alone."""
        self.nodes_seen.add(node)
        self._store_parameters(node, values)

    def _store_parameters(self, node: str, values: dict[str, Any]) -> None:
        values = {n: (list(v) if not isinstance(v, str | bytes) and hasattr(v, "__len__")
                      else v) for n, v in values.items()}
        try:
            self.writer.add_parameters(node, values)
        except BagWriteError as exc:
            self._stop(exc)
            return
        self.get_logger().info(f"stored {len(values)} parameters of {node}")

    def _diagnostics(self) -> None:
        from diagnostic_msgs.msg import DiagnosticStatus

        status = DiagnosticStatus(name=f"{self.get_name()}: recorder", hardware_id="sim")
        clock = self.get_clock()
        if self._sim_time and clock.ros_time_is_active:  # no time source: the recorded /clock
            clock.set_ros_time_override(Time(nanoseconds=self._clock_ns,
                                             clock_type=ClockType.ROS_TIME))
        lost = sum(self.lost.values())
        if self.stopped:
            status.level, status.message = DiagnosticStatus.ERROR, self.stopped
        elif lost or self.missed_at_start():
            status.level = DiagnosticStatus.WARN
            status.message = f"{lost} samples lost" + (
                f"; started late: {self.missed_at_start()}" if self.missed_at_start() else "")
        else:
            status.level, status.message = DiagnosticStatus.OK, "recording"
        publish_diagnostics(self, self._diag_pub, status, (
            ("messages_written", self.writer.message_count), ("samples_lost", lost),
            ("priority", self.priority), ("bag", self.writer.path),
            *((f"samples_lost:{t}", n) for t, n in sorted(self.lost.items()) if n)))

    def _lost_writing(self) -> str:
        lost = sum(self.writer.lost_counts().values())
        return f"{lost:,} received messages lost (the chunk that did not fit on the disk)"

    def _finish(self, stopped: str | None = None) -> None:
        """Close the bag with the recorder's counts as a metadata record (made when the
        bag's contents are final, so a stop reason states the messages lost writing)."""
        if self.writer.closed:
            return

        def record() -> dict[str, dict[str, str]]:
            out = {f"samples_lost:{t}": str(n) for t, n in sorted(self.lost.items())}
            out.update(messages_received=str(self.writer.message_count),
                       priority=self.priority)
            if self.first_state is not None:
                out.update({f"first_seq:{itf.STATE_TOPIC}": str(self.first_state[0]),
                            f"samples_missed_at_start:{itf.STATE_TOPIC}":
                            str(self.first_state[0]),
                            f"last_seq:{itf.STATE_TOPIC}": str(self.last_state_seq)})
            lost = self.writer.lost_counts()
            if lost or stopped:
                out["messages_lost_writing"] = str(sum(lost.values()))
                out.update({f"messages_lost_writing:{t}": str(n) for t, n in lost.items()})
            if stopped:
                out["stopped"] = f"{stopped}; {self._lost_writing()}"
            return {RECORDER_METADATA: out}

        self.writer.close(metadata=record)

    def drain(self, limit: float = DRAIN_LIMIT) -> int:
        """Take what DDS already holds for us (a backlog behind a stopped rig) before the
        bag closes: spin until a poll finds nothing, at most ``limit`` s. Returns how many
        messages that saved."""
        import time as wall

        from rclpy.executors import SingleThreadedExecutor

        if self.stopped or self.writer.closed:
            return 0
        before = self.writer.message_count
        executor = SingleThreadedExecutor(context=self.context)
        try:
            executor.add_node(self)
            deadline = wall.monotonic() + limit
            idle = 0
            while idle < 3 and wall.monotonic() < deadline:
                count = self.writer.message_count
                executor.spin_once(timeout_sec=0.01)
                idle = idle + 1 if self.writer.message_count == count else 0
        except Exception as exc:  # a context already shut down: nothing more to take
            self.get_logger().debug(f"no drain: {exc}")
        finally:
            executor.shutdown(timeout_sec=0.1)
        return self.writer.message_count - before

    def close(self) -> None:
        saved = self.drain()
        if saved:
            self.get_logger().info(f"took {saved} messages still queued at the stop")
        self._finish()
        counts = self.writer.counts_on_disk()
        summary = ", ".join(f"{t}: {n}" for t, n in counts.items())
        lost = sum(self.lost.values())
        late = self.missed_at_start()
        self.get_logger().info(
            f"wrote {sum(counts.values())} messages to {self.writer.path} ({summary}); "
            f"{lost} samples lost before they reached it"
            + (f"; started late: {late}" if late else ""))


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
    parser.add_argument("--chunk-size", type=_at_least(int, 1), default=256 * 1024,
                        help="bytes per chunk; a crash loses at most the open one")
    parser.add_argument("-b", "--max-bag-size", type=_at_least(int, 0), default=0,
                        help="start a new .mcap file after this many bytes (0: never)")
    parser.add_argument("-d", "--max-bag-duration", type=_at_least(float, 0.0), default=0.0,
                        help="start a new .mcap file after this many seconds (0: never)")
    parser.add_argument("--priority", default=DEFAULT_PRIORITY,
                        help="process priority: a nice value (default -10), fifo:N for "
                        "SCHED_FIFO priority N, or none; refused ones are logged")
    return parser


def _at_least(kind: type, low: float):
    """An argparse type: a finite ``kind`` >= ``low`` (a negative split size or duration
    would split the bag at every message)."""
    def parse(text: str):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
        if not (math.isfinite(value) and value >= low):
            raise argparse.ArgumentTypeError(f"must be a finite number >= {low}, not {text}")
        return value
    return parse


def recorder_factory(output: Path, made: list[RecorderNode], **options):
    """A node factory for ``ros_params.run_nodes``: a ``RecorderNode(output, **options)``,
    kept in ``made``; a bag it cannot create is a ValueError (a start error in words)."""
    def factory() -> RecorderNode:
        try:
            node = RecorderNode(output, **options)
        except BagWriteError as exc:
            raise ValueError(f"cannot create the bag: {exc}") from None
        made.append(node)
        return node
    return factory


def main(args: list[str] | None = None) -> int:
    die_with_parent(stop_within=DRAIN_LIMIT + 3.0, enabled=args is None)  # bag closed first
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
    nodes: list[RecorderNode] = []
    factory = recorder_factory(output, nodes, topics=options.topics, regex=options.regex,
                               all_topics=options.all, chunk_size=options.chunk_size,
                               compression=options.compression,
                               split_size=options.max_bag_size,
                               split_duration=options.max_bag_duration,
                               priority=options.priority)
    code = run_node(factory, RECORDER_NODE, argv)
    if code == 0 and nodes and nodes[0].stopped:
        code = EXIT_RECORDING_STOPPED
    if args is None:
        exit_now(code)
    return code


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
