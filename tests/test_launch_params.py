"""rig.launch.py's parameters: the launch arguments win over every parameter file, and
resolve (one process, Foxglove) or are refused in words through ``plan_from_launch_arguments``.

CI has no `ros2 launch`; the launch file hands its arguments (the strings launch gives) to
``plan_from_launch_arguments`` and passes the file ``write_launch_parameters`` writes to both
nodes. These tests call the same two functions and start real nodes on the file, so rcl's
own parser decides what is in force.
"""

from __future__ import annotations

import pytest
from ros_helpers import get_param

from clutch_msgs_config.config import ConfigError
from launch_scripts.rig import plan_from_launch_arguments, plan_rig, write_launch_parameters


def _launch_file(tmp_path, *, mode="lockstep", duration="", record="true", params_file="",
                 sets="", scenario="standard_launch"):
    plan = plan_from_launch_arguments(scenario=scenario, mode=mode, duration=duration,
                                      record=record, params_file=params_file, sets=sets)
    return write_launch_parameters(plan, tmp_path)


@pytest.mark.ros
def test_the_mode_argument_wins_over_a_node_specific_time_mode(procs, probe, tmp_path):
    # a node-specific `clutch_plant: time_mode: realtime` in a parameter file must not
    # outrank the launch's mode (launch_ros writes its own parameters under /**)
    user = tmp_path / "user.yaml"
    user.write_text("clutch_plant:\n  ros__parameters:\n    time_mode: realtime\n")
    path = _launch_file(tmp_path, mode="lockstep", duration="2.5", params_file=str(user))
    procs.start("plant", "clutch_plant", "plant_node", "--ros-args", "--params-file", str(path))
    assert get_param(probe, "clutch_plant", "time_mode") == "lockstep"
    assert get_param(probe, "clutch_plant", "stop_time") == 2.5
    assert get_param(probe, "clutch_plant", "wait_for_subscribers") == 2  # and the recorder


@pytest.mark.ros
def test_set_wins_over_a_gains_file_which_wins_over_the_defaults(procs, probe, tmp_path):
    gains = tmp_path / "gains.yaml"
    gains.write_text("clutch_controller:\n  ros__parameters:\n    slip_pid: {p: 3.0, d: 0.5}\n")
    path = _launch_file(tmp_path, params_file=str(gains),
                        sets="clutch_controller:slip_pid.p=2.0")
    procs.start("controller", "clutch_controller", "controller_node", "--ros-args",
                "--params-file", str(path))
    assert get_param(probe, "clutch_controller", "slip_pid.p") == 2.0
    assert get_param(probe, "clutch_controller", "slip_pid.d") == 0.5
    assert get_param(probe, "clutch_controller", "use_sim_time") is True  # lockstep


@pytest.mark.ros
def test_the_scenario_wins_over_a_gains_file(procs, probe, tmp_path):
    gains = tmp_path / "gains.yaml"
    gains.write_text("clutch_controller:\n  ros__parameters:\n    slip_reference: {gamma: 2.0}\n")
    path = _launch_file(tmp_path, scenario="gamma_8", mode="realtime", params_file=str(gains))
    procs.start("controller", "clutch_controller", "controller_node", "--ros-args",
                "--params-file", str(path))
    assert get_param(probe, "clutch_controller", "slip_reference.gamma") == 8.0
    assert get_param(probe, "clutch_controller", "use_sim_time") is False  # realtime


@pytest.mark.parametrize("arguments, words", [
    ({"record": "yes"}, "record:=yes: expected true or false"),
    ({"duration": "soon"}, "duration:=soon: expected seconds"),
    ({"duration": "-1"}, "duration -1.0"),
    ({"params_file": "/no/such.yaml"}, "params_file:=/no/such.yaml: no such file"),
    ({"sets": "clutch_controller:slip_pid.p=-3"}, "slip_pid.p"),
    ({"sets": "slip_pid.p"}, "expected [clutch_plant|clutch_controller:]NAME=VALUE"),
    ({"sets": "clutch_plant:slip_pid.p=2"}, "clutch_plant has no parameter 'slip_pid.p'"),
    ({"sets": "clutch_plant:vehicle.gear=2 clutch_controller:vehicle.gear=3"},
     "two values of vehicle.gear"),
    ({"scenario": "no_such"}, "unknown scenario 'no_such'"),
])
def test_bad_launch_arguments_are_refused_before_anything_starts(tmp_path, arguments, words):
    with pytest.raises(ConfigError, match=None) as refused:
        _launch_file(tmp_path, **arguments)
    assert words in str(refused.value)
    assert not list(tmp_path.glob("clutch_rig_params_*")), "no parameter file is written"


def test_launch_arguments_one_process_and_foxglove_resolve_through_plan_rig():
    plan = plan_from_launch_arguments(scenario="", mode="lockstep", duration="1", record="true",
                                      one_process="true", foxglove="true",
                                      foxglove_port="9100")
    assert plan.one_process and plan.foxglove and plan.foxglove_port == 9100
    assert plan.plant["wait_for_recorder"] is True
    default = plan_from_launch_arguments(scenario="", mode="realtime", duration="",
                                         record="false")
    assert not default.one_process and not default.foxglove and default.foxglove_port == 8765
    assert default.plant["wait_for_recorder"] is False
    # real time: both nodes ask for SCHED_FIFO, locked memory and a frozen collector
    for values in (default.plant, default.controller):
        assert values["process.sched_priority"] == 80 and values["process.lock_memory"]


def test_the_launch_argument_can_resolves_as_clutch_rig_can_does():
    launch = plan_from_launch_arguments(scenario="", mode="lockstep", duration="2",
                                        record="true", can="virtual")
    rig = plan_rig("standard_launch", mode="lockstep", duration=2.0, can="virtual")
    assert launch.can == "virtual" and launch.node_parameters() == rig.node_parameters()
    with pytest.raises(ConfigError, match="--can socketcan"):
        plan_from_launch_arguments(scenario="", mode="lockstep", duration="2", record="true",
                                   can="socketcan")


@pytest.mark.parametrize("arguments, words", [
    ({"one_process": "yes"}, "one_process:=yes"),
    ({"foxglove": "1"}, "foxglove:=1"),
    ({"foxglove_port": "http"}, "foxglove_port:=http"),
    ({"foxglove_port": "70000"}, "70000"),
])
def test_bad_launch_arguments_are_refused_in_words(arguments, words):
    with pytest.raises(ConfigError, match=words):
        plan_from_launch_arguments(scenario="", mode="lockstep", duration="", record="true",
                                   **arguments)
