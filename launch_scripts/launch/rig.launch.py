"""ros2 launch launch_scripts rig.launch.py [mode:=lockstep|realtime] [record:=true]
                                          [bag:=runs/launch]

Plant and controller with the shipped parameter files (vehicle, plant, controller); in
lockstep the plant publishes /clock and every node uses sim time.
Discovery stays on this host unless ROS_AUTOMATIC_DISCOVERY_RANGE says otherwise.
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, ExecuteProcess, SetEnvironmentVariable
from launch.conditions import IfCondition
from launch.substitutions import LaunchConfiguration, PythonExpression
from launch_ros.actions import Node


def generate_launch_description():
    config = os.path.join(get_package_share_directory("clutch_msgs_config"), "config")
    files = [os.path.join(config, name) for name in
             ("vehicle.yaml", "plant.yaml", "controller.yaml")]
    mode = LaunchConfiguration("mode")
    sim_time = PythonExpression(["'", mode, "' == 'lockstep'"])
    return LaunchDescription([
        DeclareLaunchArgument("mode", default_value="lockstep",
                              choices=["lockstep", "realtime"]),
        DeclareLaunchArgument("record", default_value="true"),
        DeclareLaunchArgument("bag", default_value="runs/launch"),
        SetEnvironmentVariable("ROS_AUTOMATIC_DISCOVERY_RANGE",
                               os.environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")),
        Node(package="clutch_plant", executable="plant_node", name="clutch_plant",
             parameters=[*files, {"time_mode": mode}], output="screen"),
        Node(package="clutch_controller", executable="controller_node",
             name="clutch_controller",
             parameters=[*files, {"use_sim_time": sim_time}], output="screen"),
        ExecuteProcess(
            cmd=["ros2", "run", "clutch_bag", "recorder", "-o", LaunchConfiguration("bag"),
                 "--ros-args", "-p", ["use_sim_time:=", sim_time]],
            condition=IfCondition(LaunchConfiguration("record")), output="screen"),
    ])
