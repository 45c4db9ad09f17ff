"""The plant and the controller nodes in ONE process on ONE EventsExecutor.

``ros2 run launch_scripts one_process_rig --ros-args --params-file rig.yaml`` (what
``clutch-rig --one-process`` and ``rig.launch.py one_process:=true`` start) hosts the
``clutch_plant`` and ``clutch_controller`` nodes side by side. As rclcpp's intra-process
communication does, the state and the command go straight from one node to the other
(queued, handled by the process loop between DDS events: no serialization, no DDS
round trip), and they are still published on their topics, so a recorder, Foxglove or
``ros2 topic echo`` see the same graph and messages as with two processes. The parameter
file's node-specific sections give each node its own values (the controller's
``use_sim_time``); the ``process.*`` real-time settings of the plant apply to the process.
The process ends when the plant reaches its ``stop_time``.

``one_process_rig --record BAG`` (``clutch-rig --one-process``, ``rig.launch.py
one_process:=true``) adds the recorder (``clutch_bag.recorder.RecorderNode``) as a third node
on the same executor, as rosbag2's composable recorder runs in a component container. The
plant's and the controller's sample topics (state, /clock, signals, flags, command,
controller status) reach it straight from their publishers (``record_in_process``: the
serialized bytes the node publishes, written at once, log time the last /clock in lockstep
as a recorder on sim time reads it); they still go out on DDS for every other reader. The
rest (the latched vehicle, /diagnostics, /parameter_events) it takes over DDS as the recorder
process does; the two nodes' parameters in force at the start it gets from the nodes
themselves (no service round trip on the shared executor). Same bag (topics, QoS,
metadata records) and the same flow control: the plant
waits for its progress reports on ``/clutch_rig/recorder_progress`` (still over DDS, every
50 states) and stays at most ``record_lead_max`` samples ahead. What this saves: the
recorder's process and start-up, a DDS reader and an executor take per recorded message.
What it does not: rclpy has no intra-process communication, so every message is still
published through its DDS writer, and the recorder's work now runs on the nodes' one thread
(no second core). No DDS sample is lost on the way, so the bag's loss counts of those topics
stay 0. The process keeps the plant's priority (the recorder does not raise its own). A
write error (disk full) ends the process with the recorder's exit code 3 and its one line
on stderr.
"""

from __future__ import annotations

import argparse
import sys
from array import array
from collections import deque
from collections.abc import Callable
from pathlib import Path

from clutch_msgs_config import interface as itf
from clutch_msgs_config.interface import CONTROLLER_NODE, PLANT_NODE
from clutch_msgs_config.lifetime import die_with_parent, exit_now
from clutch_msgs_config.ros_params import run_nodes

PROCESS_NAME = "one_process_rig"


class Snapshot:
    """A labelled Float64MultiArray sample handed from node to node: ``layout`` and
    ``data`` (what the nodes' callbacks read of a message)."""

    __slots__ = ("data", "layout")

    def __init__(self, layout, data: array) -> None:
        self.layout = layout
        self.data = data


class InProcessLink:
    """State and command between two nodes of one process, as rclcpp intra-process: each
    published message is copied into a queue the process loop delivers (never a nested call:
    a lockstep loop would otherwise recurse once per sample); the DDS subscriptions between
    the two nodes are removed, so nothing arrives twice."""

    def __init__(self, plant, controller) -> None:
        self.queue: deque[tuple[Callable, object]] = deque()
        plant.destroy_subscription(plant.command_sub)
        controller.destroy_subscription(controller.state_sub)
        plant.local_controller = self._poster(controller.on_state)
        controller.local_plant = self._poster(plant.on_command)
        plant.controller_seen = True  # it is here: no greeting over DDS needed
        controller.on_vehicle(plant.vehicle_msg)  # before any state: planned from sample 0
        controller.handed_over = plant.recorded_to_end
        if plant.running and plant.lockstep:  # started before the link: state 0 again
            plant.publish_state()

    def _poster(self, deliver: Callable) -> Callable:
        def post(msg) -> None:
            # the sample as it is now: the publishers never change a layout after creation
            # and give every sample a new data array (PackedMultiArray.fill), so holding
            # both is a copy, and a far cheaper one than copying the rclpy message
            self.queue.append((deliver, Snapshot(msg.layout, msg.data)))
        return post

    def run_pending(self, limit: int = 64) -> int:
        """Deliver up to ``limit`` queued messages; how many were delivered."""
        done = 0
        while self.queue and done < limit:
            deliver, msg = self.queue.popleft()
            deliver(msg)
            done += 1
        return done


class RecordedPublisher:
    """A publisher of this process whose messages the recorder of this process takes as
    they are published (no DDS reader between them); they still go out on DDS for every
    other reader. It counts that recorder among its subscribers (the plant's start waits
    for a recorder matched at both ends)."""

    def __init__(self, publisher, topic: str, take: Callable[[str, object], None]) -> None:
        self.publisher = publisher
        self.topic = topic
        self.take = take

    def publish(self, msg) -> None:
        self.publisher.publish(msg)
        self.take(self.topic, msg)

    def get_subscription_count(self) -> int:
        return self.publisher.get_subscription_count() + 1

    def __getattr__(self, name: str):
        return getattr(self.publisher, name)


# the sample topics a node publishes through one publisher attribute: topic -> (node, name)
# (the plant's signals and flags are its tables signal_pubs and flag_pubs)
SAMPLE_PUBLISHERS = {itf.STATE_TOPIC: ("plant", "state_pub"),
                     itf.COMMAND_TOPIC: ("controller", "command_pub"),
                     itf.CONTROLLER_STATUS_TOPIC: ("controller", "status_pub"),
                     itf.CLOCK_TOPIC: ("plant", "clock_pub")}


def sample_topics() -> list[str]:
    """The topics a recorder of this process may take from the nodes' publishers (those the
    plant and the controller publish every sample)."""
    return [*SAMPLE_PUBLISHERS, *itf.SIGNAL_TOPICS.values(), *itf.FLAG_TOPICS.values()]


def record_in_process(plant, controller, recorder) -> list[str]:
    """Hand the recorder every message the plant and the controller publish on the rig's
    sample topics (state, /clock, signals, flags, command, controller status) straight from
    their publishers, and their parameters in force; the topics so taken (those the recorder
    records)."""
    nodes = {"plant": plant, "controller": controller}
    publishers = {topic: (nodes[role], name) for topic, (role, name) in SAMPLE_PUBLISHERS.items()
                  if getattr(nodes[role], name) is not None}  # no /clock in real time
    take = recorder.take_in_process(
        [*publishers, *(itf.SIGNAL_TOPICS[n] for n in plant.signal_pubs),
         *(itf.FLAG_TOPICS[n] for n in plant.flag_pubs)], sim_time=plant.lockstep)
    for topic, (node, name) in publishers.items():
        if topic in recorder.in_process:
            setattr(node, name, RecordedPublisher(getattr(node, name), topic, take))
    for table, topics in ((plant.signal_pubs, itf.SIGNAL_TOPICS),
                          (plant.flag_pubs, itf.FLAG_TOPICS)):
        for name, publisher in table.items():
            if topics[name] in recorder.in_process:
                table[name] = RecordedPublisher(publisher, topics[name], take)
    for node in (plant, controller):  # their parameters at the start, without a service call
        names = node.list_parameters([], 0).names
        recorder.store_parameters(node.get_fully_qualified_name(),
                                  {p.name: p.value for p in node.get_parameters(names)})
    return sorted(recorder.in_process)


def connect(nodes: list) -> InProcessLink:
    """Link the plant and the controller (the first two nodes) and, when a recorder is the
    third, hand it their sample topics (``record_in_process``)."""
    plant, controller = nodes[:2]
    if len(nodes) > 2:  # before the link: its first state goes to the recorder too
        record_in_process(plant, controller, nodes[2])
    return InProcessLink(plant, controller)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog=PROCESS_NAME, description=__doc__.split("\n")[0])
    parser.add_argument("--record", metavar="BAG", type=Path,
                        help="also record the rig's topics into this new bag folder (the "
                        "recorder as a node of this process)")
    return parser


def main(args: list[str] | None = None) -> int:
    die_with_parent(enabled=args is None)
    from rclpy.utilities import remove_ros_args

    from clutch_controller.controller_node import ControllerNode
    from clutch_plant.plant_node import PlantNode

    argv = list(sys.argv if args is None else args)
    options = build_parser().parse_args(remove_ros_args(argv)[1:])
    factories: list[tuple[Callable, str]] = [(PlantNode, PLANT_NODE),
                                             (ControllerNode, CONTROLLER_NODE)]
    recorders: list = []
    if options.record is not None:
        from clutch_bag.recorder import EXIT_RECORDING_STOPPED, RECORDER_NODE, recorder_factory

        if options.record.exists():
            print(f"{PROCESS_NAME}: {options.record} exists already, not overwriting",
                  file=sys.stderr)
            return 2
        # the process's priority is the plant's (process.*): the recorder leaves it alone
        factories.append((recorder_factory(options.record, recorders, priority="none",
                                           in_process=sample_topics()),
                          RECORDER_NODE))
    code = run_nodes(factories, PROCESS_NAME, argv, connect=connect)
    if code == 0 and recorders and recorders[0].stopped:
        code = EXIT_RECORDING_STOPPED
    if args is None:
        exit_now(code)
    return code


if __name__ == "__main__":  # pragma: no cover
    main()
