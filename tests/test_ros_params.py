"""Parameters through the parameter services, as `ros2 param set/dump/load` use them."""

from __future__ import annotations

import subprocess

import pytest
import yaml
from conftest import ProbeNode, Processes, fresh_domain
from ros_helpers import get_param, set_param

from clutch_msgs_config.config import node_params

SLIP_P = node_params("clutch_controller")["slip_pid.p"]  # the default in force

pytestmark = pytest.mark.ros


def _start_controller(procs, probe, *args: str):
    proc = procs.start("controller", "clutch_controller", "controller_node", *args)
    get_param(probe, "clutch_controller", "slip_pid.p")  # its services answer
    return proc


@pytest.fixture(scope="module")
def defaults_probe(tmp_path_factory):
    """A probe on the domain of one controller node started with its defaults, shared by the
    tests whose requests leave its parameters as they found them (refused, unchanged, or
    set back): each checks first that the default gain is still in force."""
    procs = Processes(fresh_domain(), tmp_path_factory.mktemp("defaults"))
    probe = ProbeNode(procs.domain)
    try:
        _start_controller(procs, probe)
        yield probe
    finally:
        probe.close()
        procs.stop_all()


def _as_found(probe):
    """The shared controller, checked to hold its default gain: the probe."""
    assert get_param(probe, "clutch_controller", "slip_pid.p") == SLIP_P
    return probe


def _in_force_lines(procs) -> list[str]:
    return [line for line in procs.log("controller").splitlines()
            if "parameters in force" in line]


def test_an_integer_for_a_double_is_taken_as_that_double(defaults_probe):
    probe = _as_found(defaults_probe)
    try:
        result = set_param(probe, "clutch_controller", "slip_pid.p", 2)  # `ros2 param set .. 2`
        assert result.successful, result.reason
        value = get_param(probe, "clutch_controller", "slip_pid.p")
        assert value == 2.0 and isinstance(value, float)
    finally:
        assert set_param(probe, "clutch_controller", "slip_pid.p", SLIP_P).successful


def test_integers_for_doubles_at_start_are_taken_as_doubles(procs, probe, tmp_path):
    gains = tmp_path / "gains.yaml"
    gains.write_text("clutch_controller:\n  ros__parameters:\n    slip_pid: {d: 1}\n"
                     "    vehicle: {gear_ratios: [4, 2, 1]}\n")
    _start_controller(procs, probe, "--ros-args", "--params-file", str(gains),
                      "-p", "slip_pid.p:=3")
    assert get_param(probe, "clutch_controller", "slip_pid.p") == 3.0
    assert get_param(probe, "clutch_controller", "slip_pid.d") == 1.0
    assert get_param(probe, "clutch_controller", "vehicle.gear_ratios") == [4.0, 2.0, 1.0]


@pytest.mark.parametrize("value, words", [
    ("fast", "takes a number [1/s], not the string 'fast'"),
    (True, "takes a number [1/s], not the boolean true"),
])
def test_a_wrong_type_is_refused_in_words(defaults_probe, value, words):
    probe = _as_found(defaults_probe)
    result = set_param(probe, "clutch_controller", "slip_pid.p", value)
    assert not result.successful
    assert words in result.reason, result.reason
    assert get_param(probe, "clutch_controller", "slip_pid.p") == SLIP_P


def test_an_unknown_name_is_refused_with_a_reason(defaults_probe):
    probe = _as_found(defaults_probe)
    result = set_param(probe, "clutch_controller", "no_such", 1.0)
    assert not result.successful
    assert "unknown parameter 'no_such'" in result.reason, result.reason


def test_an_unknown_name_on_the_command_line_is_refused_at_start(procs):
    # the same words as an unknown key in a parameter file (test_rig_faults) or a set request
    result = subprocess.run(
        [*procs.command("clutch_controller", "controller_node"), "--ros-args",
         "-p", "no_such:=1.0"], env=procs.env, capture_output=True, text=True, timeout=60)
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "unknown parameter 'no_such'" in lines[0], result.stderr
    assert "-p no_such:=1.0" in lines[0]


def test_a_read_only_parameter_set_to_its_current_value_is_accepted(defaults_probe):
    probe = _as_found(defaults_probe)
    same = set_param(probe, "clutch_controller", "vehicle.mass", 1200)
    assert same.successful and "unchanged" in same.reason, same.reason
    other = set_param(probe, "clutch_controller", "vehicle.mass", 1500.0)
    assert not other.successful and "read-only" in other.reason


def _clutch_param(procs, *args: str) -> subprocess.CompletedProcess:
    return procs.run([*procs.command("launch_scripts", "clutch-param"), *args])


def test_a_dump_loads_back_without_a_failure_as_one_change(procs, probe, tmp_path):
    _start_controller(procs, probe)
    dumped = _clutch_param(procs, "dump", "/clutch_controller")
    assert dumped.returncode == 0, dumped.stderr
    dump = tmp_path / "dump.yaml"
    dump.write_text(dumped.stdout)
    section = yaml.safe_load(dumped.stdout)["/clutch_controller"]["ros__parameters"]
    assert {"use_sim_time", "start_type_description_service", "vehicle"} <= set(section)
    section["slip_pid"]["p"] = 2.5  # one real change among ~60 current values
    dump.write_text(yaml.safe_dump({"/clutch_controller": {"ros__parameters": section}}))
    before = len(_in_force_lines(procs))
    loaded = _clutch_param(procs, "load", "/clutch_controller", str(dump))
    assert loaded.returncode == 0 and not loaded.stderr, loaded.stderr
    assert loaded.stdout.count("successful") >= 60
    assert get_param(probe, "clutch_controller", "slip_pid.p") == 2.5
    probe.spin_for(0.3)  # the node's log line is written
    lines = _in_force_lines(procs)[before:]
    assert len(lines) == 1 and "slip_pid.p=2.5" in lines[0], lines


def _load(procs, tmp_path, values: str) -> subprocess.CompletedProcess:
    path = tmp_path / "pair.yaml"
    path.write_text(f"/clutch_controller:\n  ros__parameters:\n    slip_pid: {values}\n")
    return _clutch_param(procs, "load", "/clutch_controller", str(path))


def test_a_load_moving_a_min_max_pair_past_each_other_applies_whole(procs, probe, tmp_path):
    # both above the old maximum 2000: set one by one, the minimum alone would be refused
    _start_controller(procs, probe)
    result = _load(procs, tmp_path, "{u_clamp_min: 2500.0, u_clamp_max: 3000.0}")
    assert result.returncode == 0, result.stderr
    assert get_param(probe, "clutch_controller", "slip_pid.u_clamp_min") == 2500.0
    assert get_param(probe, "clutch_controller", "slip_pid.u_clamp_max") == 3000.0


def test_a_load_breaking_a_rule_changes_nothing(procs, probe, tmp_path):
    _start_controller(procs, probe)
    result = _load(procs, tmp_path, "{u_clamp_min: 2500.0, p: 3.0}")  # min above max 2000
    assert result.returncode == 1
    assert result.stderr.count("must be below slip_pid.u_clamp_max") == 2, result.stderr
    assert get_param(probe, "clutch_controller", "slip_pid.u_clamp_min") == -2000.0
    assert get_param(probe, "clutch_controller", "slip_pid.p") == SLIP_P


def test_clutch_param_meets_bad_input_with_one_line(procs, probe, tmp_path):
    # found by a review: these gave tracebacks, or "list index out of range" with exit 2
    _start_controller(procs, probe)
    not_yaml = _clutch_param(procs, "set", "/clutch_controller", "slip_pid.p", "[1,")
    assert not_yaml.returncode == 1 and "string" in not_yaml.stdout, not_yaml  # ros2 param too
    huge = _clutch_param(procs, "set", "/clutch_controller", "vehicle.gear",
                         "99999999999999999999")
    assert huge.returncode == 1 and "beyond a 64-bit integer" in huge.stderr, huge
    results = [not_yaml, huge]
    for verb in ("get", "describe"):
        unknown = _clutch_param(procs, verb, "/clutch_controller", "slip_pid.pp")
        assert unknown.returncode == 1 and "no parameter slip_pid.pp" in unknown.stderr, unknown
        results.append(unknown)
    for i, text in enumerate(("", "- 1\n- 2\n", "/**: 5\n")):
        path = tmp_path / f"bad{i}.yaml"
        path.write_text(text)
        loaded = _clutch_param(procs, "load", "/clutch_controller", str(path))
        assert loaded.returncode == 2 and "cannot load" in loaded.stderr, (text, loaded)
        results.append(loaded)
    for result in results:
        assert "Traceback" not in result.stdout + result.stderr
    assert get_param(probe, "clutch_controller", "slip_pid.p") == SLIP_P
