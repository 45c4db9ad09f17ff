"""The clutch rig: plant, controller and (optionally) the recorder, ending by itself.

    ros2 launch launch_scripts rig.launch.py [scenario:=standard_launch]
        [mode:=lockstep|realtime] [duration:=3.0] [record:=true|false] [bag:=runs/launch]
        [params_file:=gains.yaml[,more.yaml]] [set:="clutch_controller:slip_pid.p=2.0 ..."]
        [one_process:=false|true] [foxglove:=false|true] [foxglove_port:=8765]
        [can:=virtual]

``ros2 launch launch_scripts rig.launch.py --show-args`` describes every argument.
The parameters are resolved by the project's own code (``launch_scripts.rig.plan_rig``, the
same as ``clutch-rig``): the shipped parameter files, then ``params_file`` (in order), then
the scenario, then ``mode``, ``duration`` and ``set``, which win over every file; a name
means what it means in every tool (docs/offline.md, "One name, one meaning"). The result
is ONE node-specific parameter file given to both nodes, so no section of a file can outrank
a launch argument. When the plant reaches ``duration`` it exits, and the launch stops the
controller and the recorder (the bag is finalized) and ends. In lockstep the plant publishes
/clock and the other nodes use sim time. Discovery stays on this host unless
ROS_AUTOMATIC_DISCOVERY_RANGE says otherwise.

The nodes are children of the launch process and end with it however it ends (SIGKILL too):
each one's main asks Linux for SIGTERM when its parent goes
(``clutch_msgs_config.lifetime.die_with_parent``), and this file names the launch process in
their environment so that a node whose launch is gone before that call ends at once.
"""

import os

from launch import LaunchDescription
from launch.actions import (
    DeclareLaunchArgument,
    EmitEvent,
    LogInfo,
    OpaqueFunction,
    RegisterEventHandler,
    SetEnvironmentVariable,
    TimerAction,
)
from launch.event_handlers import OnProcessExit
from launch.events import Shutdown
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from clutch_msgs_config.config import dds_environment
from clutch_msgs_config.lifetime import PARENT_ENV

DDS_VARIABLES = ("ROS_AUTOMATIC_DISCOVERY_RANGE", "FASTDDS_DEFAULT_PROFILES_FILE",
                 "FASTRTPS_DEFAULT_PROFILES_FILE")

DRAIN = 0.5  # s between the plant's exit and the shutdown: the last messages reach the bag

ARGUMENTS = (
    ("scenario", "standard_launch", None,
     "scenario: a name from clutch_msgs_config/config/scenarios or a path to a scenario YAML"),
    ("mode", "lockstep", ["lockstep", "realtime"],
     "lockstep: deterministic, faster than real time, the plant publishes /clock; "
     "realtime: the plant steps on the wall clock at control_rate"),
    ("duration", "", None,
     "simulated seconds after which the plant stops and the launch ends "
     "(empty: the scenario's duration; 0: run until Ctrl-C)"),
    ("record", "true", ["true", "false"], "record the run to an MCAP bag (the folder `bag`)"),
    ("bag", "runs/launch", None, "bag folder the recorder creates (it must not exist yet)"),
    ("params_file", "", None,
     "extra ROS 2 parameter file(s) over the shipped ones, e.g. your gains; several: "
     "comma-separated, later ones win; the scenario and the arguments still win over them"),
    ("set", "", None,
     "single parameters that win over everything, as clutch-rig --set: [NODE:]NAME=VALUE "
     "items separated by spaces, e.g. \"clutch_controller:slip_pid.p=2.0 vehicle.gear=2\"; "
     "vehicle.* is one value for both nodes however written (docs/offline.md, \"One name, "
     "one meaning\")"),
    ("one_process", "false", ["true", "false"],
     "true: the plant, the controller and (record:=true) the recorder in one process on one "
     "executor (faster lockstep; launch_scripts one_process_rig --record)"),
    ("foxglove", "false", ["true", "false"], "serve the run live to Foxglove "
     "(clutch_foxglove foxglove_node, ws://127.0.0.1:foxglove_port)"),
    ("foxglove_port", "8765", None, "port of the Foxglove WebSocket server"),
    ("can", "", None, "virtual: the plant behind CAN, the CAN bridge and the rig emulator on "
     "python-can's virtual bus in one process (clutch_can clutch-can-bench, as clutch-rig "
     "--can virtual; docs/can.md); empty: the plant node"),
)


def _rig(context):
    from launch_scripts.rig import (
        plan_from_launch_arguments,
        recorder_priority,
        rig_processes,
        write_launch_parameters,
    )

    value = {name: LaunchConfiguration(name).perform(context) for name, *_ in ARGUMENTS}
    plan = plan_from_launch_arguments(
        scenario=value["scenario"], mode=value["mode"], duration=value["duration"],
        record=value["record"], params_file=value["params_file"], sets=value["set"],
        one_process=value["one_process"], foxglove=value["foxglove"],
        foxglove_port=value["foxglove_port"], can=value["can"])
    parameters = write_launch_parameters(plan)
    sim_time = str(plan.sim_time).lower()
    actions = [LogInfo(msg=f"clutch rig: {plan.describe()}; parameters in {parameters}")]
    # the same processes as clutch-rig starts (rig_processes): record:=false, no recorder
    for process in rig_processes(plan):
        node = {"package": process.package, "executable": process.executable,
                "output": "screen"}
        if process.node is not None:
            node["name"] = process.node
        if process.role == "recorder":
            recorder = ["-o", value["bag"], *recorder_priority(plan.mode)]  # as clutch-rig
            actions.append(Node(**node, arguments=recorder,
                                ros_arguments=["-p", f"use_sim_time:={sim_time}"]))
        elif process.role == "foxglove":
            actions += [LogInfo(msg=f"clutch rig: live in Foxglove at "
                                    f"ws://127.0.0.1:{plan.foxglove_port}"),
                        Node(**node, ros_arguments=["-p", f"port:={plan.foxglove_port}",
                                                    "-p", f"use_sim_time:={sim_time}"])]
        else:  # the plant (one process: with the recorder as its third node), the controller
            record = ["--record", value["bag"]] if (
                process.role == "plant" and plan.in_process_recorder) else []
            actions.append(Node(**node, arguments=record, parameters=[parameters]))
            if process.role == "plant":
                plant = actions[-1]

    def _after_plant(event, exit_context):
        if exit_context.is_shutdown:
            return None  # Ctrl-C: the launch is stopping everything already
        why = ("the plant reached its duration" if event.returncode == 0
               else f"the plant exited with code {event.returncode}")
        return [LogInfo(msg=f"clutch rig: {why}; stopping the rig"),
                TimerAction(period=DRAIN, actions=[EmitEvent(event=Shutdown(reason=why))])]

    actions.append(RegisterEventHandler(OnProcessExit(target_action=plant,
                                                      on_exit=_after_plant)))
    return actions


def generate_launch_description():
    return LaunchDescription([
        *(DeclareLaunchArgument(name, default_value=default, choices=choices,
                                description=description)
          for name, default, choices, description in ARGUMENTS),
        *(SetEnvironmentVariable(name, value) for name, value in
          dds_environment({k: v for k, v in os.environ.items()
                           if k in DDS_VARIABLES}).items()),
        # the nodes' parent is this process (ros2 launch): they end with it
        SetEnvironmentVariable(PARENT_ENV, str(os.getpid())),
        OpaqueFunction(function=_rig),
    ])
