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
"""

from __future__ import annotations

from array import array
from collections import deque
from collections.abc import Callable

from clutch_msgs_config.interface import CONTROLLER_NODE, PLANT_NODE
from clutch_msgs_config.lifetime import die_with_parent
from clutch_msgs_config.ros_params import exit_now, run_nodes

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


def connect(nodes: list) -> InProcessLink:
    plant, controller = nodes
    return InProcessLink(plant, controller)


def main(args: list[str] | None = None) -> int:
    die_with_parent(enabled=args is None)
    from clutch_controller.controller_node import ControllerNode
    from clutch_plant.plant_node import PlantNode

    code = run_nodes([(PlantNode, PLANT_NODE), (ControllerNode, CONTROLLER_NODE)],
                     PROCESS_NAME, args, connect=connect)
    if args is None:
        exit_now(code)
    return code


if __name__ == "__main__":  # pragma: no cover
    main()
