"""A sweep's per-point values: the scenario and the files are resolved once
(``Scenario.resolver``), each point then checks only its own settings. The values and the
refusals are those of ``node_params`` run whole for that point; a bad value anywhere in an
axis is refused, naming that value, before anything runs."""

from __future__ import annotations

import pytest

from clutch_msgs_config.config import (
    ConfigError,
    Setting,
    collect_settings,
    default_param_files,
    load_scenario,
    node_params,
)
from clutch_msgs_config.interface import CONTROLLER_NODE, PLANT_NODE
from clutch_sim import sweep as sweep_module
from clutch_sim.sweep import SweepError, parse_axis, sweep


def _whole_check_refusal(scenario: str, node: str, name: str, value: object) -> str:
    """The refusal of ``node_params`` run whole (files, scenario, the setting) for one value."""
    overrides = {**getattr(load_scenario(scenario), "plant" if node == PLANT_NODE
                           else "controller"), name: value}
    with pytest.raises(ConfigError) as refused:
        node_params(node, default_param_files(), overrides)
    return str(refused.value)


@pytest.mark.parametrize("spec, bad, node, name", [
    ("vehicle.mass=1200,1300,-5,1400", -5.0, PLANT_NODE, "vehicle.mass"),       # a range
    ("vehicle.gear=1,2,9,3", 9, PLANT_NODE, "vehicle.gear"),                     # a cross rule
    ("clutch_controller:slip_pid.i_clamp_min=-5,5000,-3", 5000.0, CONTROLLER_NODE,
     "slip_pid.i_clamp_min"),                                                    # clamp order
])
def test_a_bad_value_in_the_middle_of_an_axis_is_refused_with_its_line(monkeypatch, spec, bad,
                                                                       node, name):
    ran = []
    monkeypatch.setattr(sweep_module, "simulate_batch", lambda *a, **k: ran.append(a))
    with pytest.raises(SweepError) as refused:
        sweep([parse_axis(spec)], duration=0.5)
    message = str(refused.value)
    assert message == f"{name}={bad}: {_whole_check_refusal('standard_launch', node, name, bad)}"
    assert not ran, "refused before anything runs"


def test_each_point_gets_the_values_of_a_whole_check():
    scenario = load_scenario("hill_start")
    files = default_param_files()
    resolver = scenario.resolver(files)
    points = [{"vehicle.mass": 1100.0, "vehicle.gear": 2},
              {"vehicle.mass": 1500, "slip_pid.p": 2},          # ints where doubles are declared
              {"vehicle.gear_ratios": [4.0, 2.5], "vehicle.gear": 2}, {}]
    for point in points:
        sets = collect_settings(Setting(None, k, v, f"--param {k}={v}") for k, v in point.items())
        got = resolver.resolve_collected(sets)
        for node, own in ((PLANT_NODE, scenario.plant), (CONTROLLER_NODE, scenario.controller)):
            want = node_params(node, files, {**own, **sets[node]})
            assert repr(got[node]) == repr(want), (node, point)
    # lists of their own per point, as a whole check gives them
    first = resolver.resolve_collected(collect_settings([]))[PLANT_NODE]
    first["vehicle.gear_ratios"].append(1.0)
    assert resolver.resolve_collected(collect_settings([]))[PLANT_NODE] == \
        node_params(PLANT_NODE, files, scenario.plant)


def test_a_base_the_axis_mends_is_swept(tmp_path):
    """A parameter file with a gear the vehicle lacks is refused alone, yet every point of an
    axis over the gear sets a valid one: each point is checked with its own gear."""
    bad = tmp_path / "gear7.yaml"
    bad.write_text("/**:\n  ros__parameters:\n    vehicle:\n      gear: 7\n")
    files = [*default_param_files(), bad]
    with pytest.raises(ConfigError, match="gear 7 does not exist"):
        load_scenario("standard_launch").resolve(files)
    points, metrics = sweep([parse_axis("vehicle.gear=1,2")], duration=0.3, files=files)
    assert [p[next(iter(p))] for p in points] == [1, 2] and len(metrics) == 2
