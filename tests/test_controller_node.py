"""The controller node over real DDS, the test playing the plant: each command is the
offline law's on the node's default parameters, a gain set from a third process acts at the
next sample, and bad parameter values and bad state messages are refused while it goes on."""

from __future__ import annotations

import math
import time

import pytest
from ros_helpers import PlantStandIn, get_param, labelled_array, set_param

from clutch_controller.decoupling import DecouplingController, Settings
from clutch_controller.pid import Gains
from clutch_msgs_config.config import node_params
from clutch_msgs_config.vehicle import VehicleParams

pytestmark = pytest.mark.ros


def _node_model() -> tuple[dict, DecouplingController]:
    """The controller node's law on its default parameters, offline: what it must send."""
    values = node_params("clutch_controller")
    return values, DecouplingController(VehicleParams.from_values(values),
                                        Settings.from_values(values),
                                        Gains.from_values(values, "engine_pid"),
                                        Gains.from_values(values, "slip_pid"))


def test_gain_set_from_a_third_process_acts_at_the_next_sample(procs, probe):
    procs.start("controller", "clutch_controller", "controller_node")
    plant = PlantStandIn(probe)
    values, model = _node_model()
    speeds = (95.0, 40.0, 40.0 / VehicleParams().ratio)  # 5 rad/s below the engine reference
    for seq in range(200):
        got = plant.exchange(seq, speeds)
        want = model.step(seq * 1e-3, *speeds)
        assert got == pytest.approx((want.engine_torque[0], want.clutch_torque[0]), abs=1e-9)
    result = set_param(probe, "clutch_controller", "engine_pid.p", 6.0)
    assert result.successful, result.reason
    values["engine_pid.p"] = 6.0
    model.set_gains(engine_gains=Gains.from_values(values, "engine_pid"))
    before = model.last.engine_torque[0]
    for seq in range(200, 210):
        got = plant.exchange(seq, speeds)
        want = model.step(seq * 1e-3, *speeds)
        assert got == pytest.approx((want.engine_torque[0], want.clutch_torque[0]), abs=1e-9)
    assert abs(plant.answers[200][0] - before) > 1.0, "the new gain changed the output"


@pytest.mark.parametrize("name, value, words", [
    ("slip_pid.p", -1.0, "below its minimum"),
    ("slip_pid.p", math.nan, "finite"),
    ("slip_pid.p", "fast", "not the string"),       # an integer is taken: test_ros_params
    ("slip_pid.u_clamp_min", 5000.0, "must be below"),
    ("engine_pid.antiwindup_strategy", "magic", "one of"),
    ("vehicle.mass", 1500.0, "read-only"),
])
def test_bad_parameter_values_are_refused_and_old_ones_stay(procs, probe, name, value, words):
    proc = procs.start("controller", "clutch_controller", "controller_node")
    old = get_param(probe, "clutch_controller", name)
    result = set_param(probe, "clutch_controller", name, value)
    assert not result.successful
    assert result.reason and words.lower() in result.reason.lower(), result.reason
    assert get_param(probe, "clutch_controller", name) == old
    assert proc.poll() is None, "the node must keep running"
    ok = set_param(probe, "clutch_controller", "slip_pid.p", 1.6)
    assert ok.successful, ok.reason


def test_bad_state_messages_are_refused_and_the_controller_goes_on(procs, probe):
    # found by a review: duplicate labels and a huge sample time (use_sim_time) killed the
    # node; one 1e10 rad/s sample made every later command NaN; an empty label part shifted
    # the names after it onto the wrong columns
    procs.start("controller", "clutch_controller", "controller_node", "--ros-args",
                "-p", "use_sim_time:=true")
    plant = PlantStandIn(probe)
    _, model = _node_model()
    speeds = (95.0, 40.0, 40.0 / VehicleParams().ratio)
    for seq in range(50):
        plant.exchange(seq, speeds)
        model.step(seq * 1e-3, *speeds)
    names = ["seq", "time", "engine_speed", "clutch_speed", "wheel_speed"]
    bad = [
        labelled_array([*names, "seq"], [50.0, 0.05, *speeds]),            # seq twice, 5 values
        labelled_array(names, [50.0, 1e10, *speeds]),                       # year 2286
        labelled_array(names, [50.0, 0.05, 1e10, speeds[1], speeds[2]]),    # a glitch
        labelled_array(names, [50.0, 0.05, speeds[0], -1e300, speeds[2]]),
    ]
    for msg in bad:
        for _ in range(3):
            plant.pub.publish(msg)
            probe.spin_for(0.05)
    assert procs.started["controller"].poll() is None, procs.log("controller")
    assert 50.0 not in plant.answers, plant.answers.get(50.0)
    # an empty part in the label keeps its column: the names after it stay on theirs
    seq, deadline = 50, time.monotonic() + 10.0
    while seq not in plant.answers and time.monotonic() < deadline:
        plant.pub.publish(labelled_array(["seq", "", *names[1:]],
                                    [float(seq), 999.0, seq * 1e-3, *speeds]))
        probe.spin_until(lambda: seq in plant.answers, 0.2)
    assert seq in plant.answers, procs.log("controller")
    want = model.step(seq * 1e-3, *speeds)
    assert plant.answers[seq] == pytest.approx(
        (want.engine_torque[0], want.clutch_torque[0]), abs=1e-9)
    for seq in range(51, 60):
        got = plant.exchange(seq, speeds)
        want = model.step(seq * 1e-3, *speeds)
        assert got == pytest.approx((want.engine_torque[0], want.clutch_torque[0]), abs=1e-9)
    assert "refused a state" in procs.log("controller")
    assert "Traceback" not in procs.log("controller")
