"""Hostile parameter requests, as any local process can send them: raw rcl_interfaces
``SetParameters`` / ``SetParametersAtomically`` requests to a node's services (what
``ros2 param set`` sends) and ``clutch-param`` loads. A request is refused with a reason or
applied; the node always answers and keeps running; a refused parameter changes nothing."""

from __future__ import annotations

import struct
import subprocess

import pytest
import yaml
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters, SetParametersAtomically
from ros_helpers import get_param, set_param

pytestmark = pytest.mark.ros

NODES = {  # node -> (package, executable, a live double of its schema, start arguments)
    "clutch_controller": ("clutch_controller", "controller_node", "slip_pid.p", ()),
    "clutch_plant": ("clutch_plant", "plant_node", "faults.drop_rate",
                     ("--ros-args", "-p", "time_mode:=lockstep")),  # idle without a controller
}


def _start(procs, probe, node: str):
    package, executable, name, args = NODES[node]
    proc = procs.start(node, package, executable, *args)
    get_param(probe, node, name)  # its services answer
    return proc


def _double(value: float) -> ParameterValue:
    return ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=value)


def _set(probe, node: str, *parameters: tuple[str, ParameterValue]):
    request = SetParameters.Request(parameters=[Parameter(name=n, value=v)
                                                for n, v in parameters])
    return list(probe.call(SetParameters, f"/{node}/set_parameters", request).results)


def _set_atomically(probe, node: str, *parameters: tuple[str, ParameterValue]):
    request = SetParametersAtomically.Request(parameters=[Parameter(name=n, value=v)
                                                          for n, v in parameters])
    return probe.call(SetParametersAtomically, f"/{node}/set_parameters_atomically",
                      request).result


@pytest.mark.parametrize("node", list(NODES))
def test_a_value_whose_type_is_no_parameter_type_is_refused(procs, probe, node):
    proc = _start(procs, probe, node)
    name = NODES[node][2]
    before = get_param(probe, node, name)
    for code in (99, 10, 255):
        bogus = ParameterValue(type=code, double_value=0.5, integer_value=1)
        result = _set(probe, node, (name, bogus))[0]
        assert not result.successful and f"type {code}" in result.reason, result.reason
        atomic = _set_atomically(probe, node, (name, _double(0.25)), ("use_sim_time", bogus))
        assert not atomic.successful and f"type {code}" in atomic.reason, atomic.reason
    mixed = _set(probe, node, (name, ParameterValue(type=99)), ("use_sim_time", ParameterValue(
        type=ParameterType.PARAMETER_BOOL, bool_value=False)))
    assert [r.successful for r in mixed] == [False, True], mixed  # the good one still applies
    assert proc.poll() is None, procs.log(node)
    assert get_param(probe, node, name) == before  # nothing of the refused ones changed
    assert _set(probe, node, (name, _double(0.125)))[0].successful  # and it still answers
    assert get_param(probe, node, name) == 0.125


@pytest.mark.parametrize("node", list(NODES))
def test_a_name_twice_in_one_request_is_refused_and_changes_nothing(procs, probe, node):
    _start(procs, probe, node)
    name = NODES[node][2]
    before = get_param(probe, node, name)
    true, false = (ParameterValue(type=ParameterType.PARAMETER_BOOL, bool_value=v)
                   for v in (True, False))
    results = _set(probe, node, ("use_sim_time", true), ("use_sim_time", false))
    assert [r.successful for r in results] == [False, False], results
    assert all("twice" in r.reason for r in results), results
    assert get_param(probe, node, "use_sim_time") is False
    results = _set(probe, node, (name, _double(0.25)), (name, _double(0.5)),
                   ("use_sim_time", true))
    assert [r.successful for r in results] == [False, False, True], results
    assert get_param(probe, node, name) == before
    assert get_param(probe, node, "use_sim_time") is True
    atomic = _set_atomically(probe, node, ("use_sim_time", false), (name, _double(0.25)),
                             (name, _double(0.25)))
    assert not atomic.successful and "twice" in atomic.reason, atomic.reason
    assert get_param(probe, node, name) == before
    assert get_param(probe, node, "use_sim_time") is True


def _clutch_param(procs, *args: str) -> subprocess.CompletedProcess:
    return procs.run([*procs.command("launch_scripts", "clutch-param"), *args])


@pytest.mark.parametrize("text, key", [
    ("slip_pid: {p: 18446744073709551616}", "slip_pid.p"),
    ("slip_pid: {p: 1.5}\n    vehicle: {gear_ratios: [3, 18446744073709551616]}",
     "vehicle.gear_ratios"),
    ("slip_pid: {p: -9223372036854775809}", "slip_pid.p"),
])
def test_clutch_param_load_refuses_an_integer_beyond_64_bits(procs, probe, tmp_path, text, key):
    _start(procs, probe, "clutch_controller")
    before = get_param(probe, "clutch_controller", "slip_pid.p")
    path = tmp_path / "big.yaml"
    path.write_text(f"/clutch_controller:\n  ros__parameters:\n    {text}\n")
    result = _clutch_param(procs, "load", "/clutch_controller", str(path))
    assert result.returncode == 2, result
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and key in lines[0] and "beyond a 64-bit integer" in lines[0], (
        result.stderr)
    assert "Traceback" not in result.stdout + result.stderr
    assert get_param(probe, "clutch_controller", "slip_pid.p") == before


def _bits(value: float) -> bytes:
    return struct.pack("<d", value)


def test_a_dump_with_doubles_in_exponent_form_loads_back_unchanged(procs, probe, tmp_path):
    _start(procs, probe, "clutch_controller")
    node = "/clutch_controller"
    live = {"stall_guard_horizon": "1.0e-05",  # as the campaign set it
            "slip_pid.d": "5.0e-324",            # the smallest double
            "slip_pid.i": "1.0e-300", "slip_pid.i_clamp_min": "-0.0",
            "engine_pid.u_clamp_max": "999999.99999999988"}
    result = _clutch_param(procs, "set", node, "stall_guard_horizon", live["stall_guard_horizon"])
    assert result.returncode == 0, result
    for name, text in live.items():  # the others straight through the service
        assert set_param(probe, "clutch_controller", name, float(text)).successful, name
    dumped = _clutch_param(procs, "dump", node)
    assert dumped.returncode == 0, dumped.stderr
    before = yaml.safe_load(dumped.stdout)[node]["ros__parameters"]
    dump = tmp_path / "dump.yaml"
    dump.write_text(dumped.stdout)
    loaded = _clutch_param(procs, "load", node, str(dump))
    assert loaded.returncode == 0 and not loaded.stderr, loaded.stderr
    for name, text in live.items():
        value = get_param(probe, "clutch_controller", name)
        assert _bits(value) == _bits(float(text)), (name, value)
    again = _clutch_param(procs, "dump", node)
    assert yaml.safe_load(again.stdout)[node]["ros__parameters"] == before
    # a file written by hand with rcl's plain exponents loads as doubles too
    hand = tmp_path / "hand.yaml"
    hand.write_text(f"{node}:\n  ros__parameters:\n    stall_guard_horizon: 2e-05\n"
                    "    slip_pid: {p: 25e-1}\n")
    loaded = _clutch_param(procs, "load", node, str(hand))
    assert loaded.returncode == 0, loaded.stderr
    assert get_param(probe, "clutch_controller", "stall_guard_horizon") == 2e-05
    assert get_param(probe, "clutch_controller", "slip_pid.p") == 2.5
