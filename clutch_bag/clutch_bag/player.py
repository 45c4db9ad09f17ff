"""Player: republishes a bag on its topics with its original timing (``ros2 bag play``-like).

``clutch-play BAG [--rate 2] [--loop] [--start-offset 0.5] [--topics /clutch_rig/state]
[--remap /clutch_rig/state:=/replay/state] [--clock [HZ]]``

Messages go out as recorded (serialized CDR, not re-encoded) with each topic's recorded QoS
(reliability, durability, depth), spaced by their log times divided by ``--rate``. With
``--clock`` the player publishes the bag's time on ``/clock`` (before each message, or at HZ),
so nodes run with ``use_sim_time:=true`` follow the recording; a recorded ``/clock`` is then
not replayed. Playing only ``/clutch_rig/state`` to a live controller re-runs that
controller against the recorded plant.

``--lockstep`` replays the states as a lockstep plant sends them: each state goes out when
the controller has answered the previous one (its command carries the state's ``seq``),
whatever the recorded timing, so every state is answered exactly once and in order at any
machine load (without it, a controller that falls more than its queue behind the recorded
1 kHz loses states). An unanswered state is sent again after ``--answer-timeout``.
"""

from __future__ import annotations

import argparse
import math
import signal
import sys
import time as wall

from clutch_bag.bag import BagError, BagReader
from clutch_bag.recorder import DEFAULT_PRIORITY, message_class, raise_priority
from clutch_msgs_config import interface as itf
from clutch_msgs_config.lifetime import die_with_parent

PLAYER_NODE = "clutch_player"


def _qos(profiles: list[dict]):
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    first = profiles[0] if profiles else {}
    return QoSProfile(
        depth=max(int(first.get("depth", 10)), 10),
        reliability=(ReliabilityPolicy.BEST_EFFORT if first.get("reliability") == "best_effort"
                     else ReliabilityPolicy.RELIABLE),
        durability=(DurabilityPolicy.TRANSIENT_LOCAL
                    if first.get("durability") == "transient_local"
                    else DurabilityPolicy.VOLATILE))


def _seq_of(msg) -> float | None:
    """The ``seq`` of a labelled Float64MultiArray (state or command), found by its label."""
    labels = itf.labels_of(msg.layout.dim[0].label) if msg.layout.dim else ()
    if "seq" not in labels or labels.index("seq") >= len(msg.data):
        return None
    return msg.data[labels.index("seq")]


def _parse_remaps(items: list[str]) -> dict[str, str]:
    remaps = {}
    for item in items:
        source, sep, target = item.partition(":=")
        if not sep or not source or not target:
            raise ValueError(f"--remap {item!r}: expected FROM:=TO")
        remaps[source] = target
    return remaps


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="clutch-play", description=__doc__.split("\n")[0])
    parser.add_argument("bag")
    parser.add_argument("-r", "--rate", type=float, default=1.0, help="time scale (2: twice "
                        "as fast)")
    parser.add_argument("-l", "--loop", action="store_true")
    parser.add_argument("--start-offset", type=float, default=0.0,
                        help="seconds into the bag to start at")
    parser.add_argument("--topics", nargs="+", help="play only these topics")
    parser.add_argument("--remap", action="append", default=[], metavar="FROM:=TO")
    parser.add_argument("--clock", nargs="?", const=0.0, type=float, metavar="HZ",
                        help="publish /clock (before each message, or at HZ)")
    parser.add_argument("--priority", default=DEFAULT_PRIORITY,
                        help="process priority as for clutch-record (default nice -10: a "
                        "replay that stalls makes a live controller see stale feedback)")
    parser.add_argument("--lockstep", action="store_true",
                        help="send each state when the controller has answered the previous "
                        "one (every state answered, at any load); other topics as recorded")
    parser.add_argument("--answer-timeout", type=float, default=0.5,
                        help="--lockstep: send a state again after this many seconds without "
                        "its answer (default 0.5; 20 tries at most)")
    parser.add_argument("--wait", type=float, default=2.0,
                        help="wait up to this many seconds for every topic to have a "
                        "subscriber before playing")
    return parser


def _topics_of(path: str, wanted: list[str] | None) -> tuple[dict[str, str], dict]:
    """Topic types and QoS of a bag before playing it (metadata.yaml or a counting pass)."""
    reader = BagReader(path, topics=())
    if reader.info is None:
        for _ in reader.messages():
            pass
    topics = {t: m for t, m in reader.topics.items() if m and (wanted is None or t in wanted)}
    return topics, reader.qos


def main(args: list[str] | None = None) -> int:
    die_with_parent(enabled=args is None)
    from rclpy.utilities import remove_ros_args

    argv = list(sys.argv if args is None else args)
    options = build_parser().parse_args(remove_ros_args(argv)[1:])
    for name, value, above_zero in (
            ("--rate", options.rate, True), ("--answer-timeout", options.answer_timeout, True),
            ("--start-offset", options.start_offset, False), ("--clock", options.clock, False),
            ("--wait", options.wait, False)):
        if value is not None and not (math.isfinite(value)
                                      and (value > 0 if above_zero else value >= 0)):
            print(f"clutch-play: {name} must be a finite number {'>' if above_zero else '>='} 0",
                  file=sys.stderr)
            return 2
    try:
        remaps = _parse_remaps(options.remap)
        topics, qos = _topics_of(options.bag, options.topics)
    except (BagError, ValueError) as exc:
        print(f"clutch-play: {exc}", file=sys.stderr)
        return 2
    if options.topics:
        unknown = sorted(set(options.topics) - set(topics))
        if unknown:
            print(f"clutch-play: {options.bag} has no topic {unknown[0]}", file=sys.stderr)
            return 2
    if options.clock is not None:
        topics.pop(itf.CLOCK_TOPIC, None)
    classes = {}
    for topic, msgtype in sorted(topics.items()):
        try:
            classes[topic] = message_class(msgtype)
        except (ImportError, AttributeError, ValueError):  # as ros2 bag play: skipped
            print(f"clutch-play: {topic}: type {msgtype!r} is not installed here: not "
                  "played", file=sys.stderr)
    topics = {topic: msgtype for topic, msgtype in topics.items() if topic in classes}
    if options.lockstep and topics.get(itf.STATE_TOPIC) != itf.FLOAT64_MULTI_ARRAY:
        print(f"clutch-play: --lockstep needs {itf.STATE_TOPIC} of "
              f"{itf.FLOAT64_MULTI_ARRAY} in the bag", file=sys.stderr)
        return 2
    if not topics:
        print(f"clutch-play: {options.bag}: nothing to play", file=sys.stderr)
        return 2

    import rclpy
    from rclpy.serialization import deserialize_message
    from rosgraph_msgs.msg import Clock
    from std_msgs.msg import Float64MultiArray

    priority = raise_priority(options.priority)
    rclpy.init(args=argv, signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
    stop = {"now": False}
    signal.signal(signal.SIGINT, lambda *_: stop.update(now=True))
    signal.signal(signal.SIGTERM, lambda *_: stop.update(now=True))
    node = rclpy.create_node(PLAYER_NODE)
    publishers = {}
    for topic in topics:
        publishers[topic] = node.create_publisher(classes[topic],
                                                  remaps.get(topic, topic),
                                                  _qos(qos.get(topic, [])))
    clock_pub = (node.create_publisher(Clock, itf.CLOCK_TOPIC, itf.ros_qos(itf.CLOCK_QOS))
                 if options.clock is not None else None)
    answered: set[float] = set()
    executor = None
    if options.lockstep:  # the controller's answers (a command carries the state's seq)
        from rclpy.executors import SingleThreadedExecutor

        node.create_subscription(Float64MultiArray, itf.COMMAND_TOPIC,
                                 lambda m: answered.add(_seq_of(m)),
                                 itf.ros_qos(itf.CONTROL_QOS))
        executor = SingleThreadedExecutor()
        executor.add_node(node)
    unanswered = 0
    deadline = wall.monotonic() + options.wait  # let discovery match the subscribers
    while wall.monotonic() < deadline and not stop["now"] and not all(
            p.get_subscription_count() > 0 for p in publishers.values()):
        wall.sleep(0.01)
    published = 0
    reader = None
    try:
        while not stop["now"]:
            reader = BagReader(options.bag, topics=list(topics))
            t0 = start_ns = None
            last_clock = -1.0
            for message in reader.messages():
                if stop["now"]:
                    break
                if start_ns is None:
                    start_ns = message.log_time_ns + int(options.start_offset * 1e9)
                if message.log_time_ns < start_ns:
                    continue
                if t0 is None:
                    t0 = wall.monotonic()
                due = t0 + (message.log_time_ns - start_ns) * 1e-9 / options.rate
                delay = due - wall.monotonic()
                if delay > 0:
                    wall.sleep(delay)
                if clock_pub is not None:
                    now = wall.monotonic()
                    if options.clock == 0 or now - last_clock >= 1.0 / options.clock:
                        msg = Clock()
                        msg.clock.sec, msg.clock.nanosec = divmod(message.log_time_ns,
                                                                  1_000_000_000)
                        clock_pub.publish(msg)
                        last_clock = now
                if executor is not None and message.topic == itf.STATE_TOPIC:
                    try:
                        seq = _seq_of(deserialize_message(message.data, Float64MultiArray))
                    except Exception:  # bytes that are no state: played as recorded
                        publishers[message.topic].publish(message.data)
                        published += 1
                        continue
                    tries = 0
                    while seq not in answered and tries < 20 and not stop["now"]:
                        publishers[message.topic].publish(message.data)
                        published += tries == 0
                        tries += 1
                        until = wall.monotonic() + options.answer_timeout
                        while (seq not in answered and not stop["now"]
                               and wall.monotonic() < until):
                            executor.spin_once(timeout_sec=0.01)
                    unanswered += seq not in answered
                    # the other topics keep their recorded spacing from here on
                    t0 = wall.monotonic() - (message.log_time_ns - start_ns) * 1e-9 \
                        / options.rate
                    continue
                publishers[message.topic].publish(message.data)
                published += 1
            if not options.loop or t0 is None:  # a loop that plays nothing ends
                break
    except BagError as exc:
        print(f"clutch-play: {exc}", file=sys.stderr)
        return 2
    finally:
        wall.sleep(0.2)  # let reliable messages leave before the node goes
        node.destroy_node()
        rclpy.try_shutdown()
    if reader is not None and (reader.truncated or reader.damage):
        print(f"clutch-play: {options.bag} is {'damaged' if reader.damage else 'truncated'}; "
              f"played what is whole ({'; '.join(reader.problems)})", file=sys.stderr)
    print(f"{PLAYER_NODE}: published {published} messages ({priority})", file=sys.stderr)
    if unanswered:
        print(f"{PLAYER_NODE}: {unanswered} states were never answered", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
