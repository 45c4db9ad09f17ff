"""Parameter schema and YAML configuration: clear errors naming file and key."""

from __future__ import annotations

import pytest

from clutch_msgs_config.config import (
    ConfigError,
    default_param_files,
    load_scenario,
    node_params,
    paper_files,
    scenario_names,
)
from clutch_msgs_config.params import SCHEMAS, ParameterError, validate_overrides


def test_paper_preset_has_the_papers_gains():
    values = node_params("clutch_controller", paper_files())
    assert values["law"] == "decoupling"
    assert (values["engine_pid.p"], values["engine_pid.i"], values["engine_pid.d"]) == (
        0.875, 0.012, 0.017)
    assert (values["slip_pid.p"], values["slip_pid.i"], values["slip_pid.d"]) == (
        1.52, 0.0085, 0.018)
    assert values["slip_reference.gamma"] == 5.0
    assert values["slip_reference.shape"] == "exponential"


def test_default_files_select_the_observer_law_as_the_schema_does():
    # a node started without parameter files (ros2 run) runs what controller.yaml says
    assert node_params("clutch_controller") == node_params("clutch_controller", [])
    assert node_params("clutch_controller")["law"] == "disturbance_observer"


def test_every_spec_has_description_and_valid_default():
    for schema, specs in SCHEMAS.items():
        validate_overrides(schema, {})
        for spec in specs:
            assert spec.description, f"{schema}: {spec.name} has no description"


@pytest.mark.parametrize("overrides, words", [
    ({"slip_pid.p": -1.0}, "below its minimum"),
    ({"slip_pid.p": float("nan")}, "finite"),
    ({"slip_pid.p": "fast"}, "must be a number"),
    ({"slip_pid.antiwindup_strategy": "magic"}, "must be one of"),
    ({"engine_pid.u_clamp_min": 10.0, "engine_pid.u_clamp_max": 5.0}, "must be below"),
    ({"no_such": 1.0}, "unknown parameter"),
])
def test_bad_values_are_refused_with_a_reason(overrides, words):
    with pytest.raises(ParameterError, match=words):
        validate_overrides("clutch_controller", overrides)


def test_integration_step_must_divide_the_period():
    with pytest.raises(ParameterError, match="divide the control period"):
        validate_overrides("clutch_plant", {"integration_step": 3e-4})


def test_malformed_yaml_names_file_and_line(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("clutch_controller:\n  ros__parameters:\n    slip_pid: {p: [1,\n")
    with pytest.raises(ConfigError, match=r"bad\.yaml.*line"):
        node_params("clutch_controller", [bad])


def test_unknown_key_names_file_and_key(tmp_path):
    bad = tmp_path / "gains.yaml"
    bad.write_text("clutch_controller:\n  ros__parameters:\n    slip_pid: {q: 1.0}\n")
    with pytest.raises(ConfigError, match=r"gains\.yaml.*slip_pid\.q"):
        node_params("clutch_controller", [bad])


def test_out_of_range_value_names_file_and_key(tmp_path):
    bad = tmp_path / "vehicle.yaml"
    bad.write_text("/**:\n  ros__parameters:\n    vehicle: {mass: -5.0}\n")
    with pytest.raises(ConfigError, match=r"vehicle\.yaml.*vehicle\.mass"):
        node_params("clutch_plant", [bad])


def test_missing_file_is_named(tmp_path):
    with pytest.raises(ConfigError, match="no such file"):
        node_params("clutch_plant", [tmp_path / "nope.yaml"])


def test_shipped_scenarios_load():
    names = scenario_names()
    assert {"standard_launch", "gamma_2", "gamma_5", "gamma_8", "open_loop_engage",
            "open_loop_stall"} <= set(names)
    for name in names:
        load_scenario(name)


def test_bad_scenario_names_key(tmp_path):
    bad = tmp_path / "s.yaml"
    bad.write_text("name: s\nduration: 2\ncontroller: {slip_reference: {gamma: -1}}\n")
    with pytest.raises(ConfigError, match=r"s\.yaml.*gamma"):
        load_scenario(bad)
    typo = tmp_path / "t.yaml"
    typo.write_text("name: t\ndurration: 2\n")
    with pytest.raises(ConfigError, match="unknown key 'durration'"):
        load_scenario(typo)


def test_a_stribeck_curve_steeper_than_the_step_is_refused():
    with pytest.raises(ParameterError, match="stribeck_speed"):
        validate_overrides("clutch_plant", {"clutch.stribeck_speed": 0.5})
    assert validate_overrides("clutch_plant", {"clutch.stribeck_speed": 1.0})


def test_numbers_in_exponent_form_are_numbers_as_rcl_reads_them(tmp_path):
    # PyYAML (YAML 1.1) reads a plain 1e3 as a string; rcl, which reads the file for the
    # node, as the double 1000.0 (found by a review: such a file was refused at start)
    path = tmp_path / "sci.yaml"
    path.write_text("clutch_controller:\n  ros__parameters:\n"
                    "    slip_pid: {p: 25e-1, d: 1E0}\n    vehicle: {mass: 1.2e3}\n")
    values = node_params("clutch_controller", [*default_param_files(), path])
    assert (values["slip_pid.p"], values["slip_pid.d"], values["vehicle.mass"]) == (
        2.5, 1.0, 1200.0)
    quoted = tmp_path / "quoted.yaml"
    quoted.write_text("clutch_controller:\n  ros__parameters:\n    slip_pid: {p: '1e3'}\n")
    with pytest.raises(ConfigError, match=r"slip_pid\.p"):  # a quoted one is a string
        node_params("clutch_controller", [*default_param_files(), quoted])


@pytest.mark.parametrize(("section", "applies", "strict"), [
    ("/**/clutch_controller", True, True), ("/*/clutch_controller", False, False),
    ("/*", True, False), ("/**", True, False), ("clutch_controller", True, True),
    ("/rig1/clutch_controller", False, False), ("/clutch_plant", False, False),
])
def test_sections_name_the_node_as_rcl_matches_them(tmp_path, section, applies, strict):
    # found by a review: '/**/clutch_controller' (rcl applies it) was not read at all, so
    # an unknown key in it started the node silently
    path = tmp_path / "wild.yaml"
    path.write_text(f"{section}:\n  ros__parameters:\n    slip_pid: {{p: 2.5}}\n")
    values = node_params("clutch_controller", [*default_param_files(), path])
    assert (values["slip_pid.p"] == 2.5) is applies
    path.write_text(f"{section}:\n  ros__parameters:\n    slip_pid: {{pp: 2.5}}\n")
    if strict:
        with pytest.raises(ConfigError, match="unknown parameter"):
            node_params("clutch_controller", [*default_param_files(), path])
    else:
        node_params("clutch_controller", [*default_param_files(), path])
