"""One meaning of ``[NODE:]NAME`` in every tool: the same settings give the same experiment in
clutch-sim, clutch-sweep, clutch-rig's plan and the launch file's argument path
(docs/offline.md, "One name, one meaning"); a conflicting or ill-placed setting is one line and
exit code 2 everywhere."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest
from ros_helpers import run_rig

from clutch_msgs_config.config import ConfigError, default_param_files, node_params
from clutch_sim import simulate as clutch_sim
from clutch_sim import sweep as clutch_sweep
from clutch_sim.closed_loop import simulate
from launch_scripts import rig

DURATION = 2.5  # s: the standard launch locks at 1.525 s, with 1800 kg at 1.902, in 2nd at 2.256
PLANT_GEAR_FILE = "clutch_plant:\n  ros__parameters:\n    vehicle: {gear: 2}\n"
# the rig's own plant parameters, which the offline simulator has no use for
RIG_ONLY = ("time_mode", "stop_time", "wait_for_subscribers", "wait_for_recorder")

# form -> (--set items, a parameter file's text or None, the vehicle it means for both nodes)
FORMS = {
    "plant_mass": (["clutch_plant:vehicle.mass=1800"], None, {"vehicle.mass": 1800.0}),
    "plant_gear": (["clutch_plant:vehicle.gear=2"], None, {"vehicle.gear": 2}),
    "controller_gear": (["clutch_controller:vehicle.gear=2"], None, {"vehicle.gear": 2}),
    "bare_gear": (["vehicle.gear=2"], None, {"vehicle.gear": 2}),
    "file_plant_gear": ([], PLANT_GEAR_FILE, {"vehicle.gear": 2}),
}


def _files(tmp_path, text: str | None) -> list[str]:
    if text is None:
        return []
    path = tmp_path / "user.yaml"
    path.write_text(text)
    return [str(path)]


def _offline_part(plant: dict) -> dict:
    return {k: v for k, v in plant.items() if k not in RIG_ONLY}


def _sim_json(capsys, args: list[str]) -> dict:
    assert clutch_sim.main(["--json", *args]) == 0
    return json.loads(capsys.readouterr().out)


def _default_gamma_axis() -> str:
    """An axis at the default value: a sweep needs one, and this one changes nothing."""
    gamma = node_params("clutch_controller")["slip_reference.gamma"]
    return f"clutch_controller:slip_reference.gamma={gamma}"


@pytest.mark.parametrize("form", list(FORMS))
def test_the_same_setting_gives_the_same_experiment_in_every_tool(form, tmp_path, capsys):
    sets, text, vehicle = FORMS[form]
    files = _files(tmp_path, text)
    # the experiment the form means: this vehicle for the plant and the controller's model
    want = simulate(files=[*default_param_files(), *files], plant_overrides=vehicle,
                    controller_overrides=vehicle, duration=DURATION)
    for name, value in vehicle.items():
        assert want.plant_values[name] == want.controller_values[name] == value
    file_args = [a for f in files for a in ("--params-file", f)]
    sim = _sim_json(capsys, ["--duration", str(DURATION), *file_args,
                             *(f"--set={s}" for s in sets)])
    assert sim == json.loads(json.dumps(want.metrics.as_dict())), "clutch-sim"
    # clutch-sweep: single-value axes, its sweep.csv to the last digit
    axes = sets or [_default_gamma_axis()]
    assert clutch_sweep.main([*(a for s in axes for a in ("--param", s)), *file_args,
                              "--duration", str(DURATION), "--out", str(tmp_path)]) == 0
    with open(tmp_path / "sweep.csv", newline="") as stream:
        (row,) = list(csv.DictReader(stream))
    for key, value in sim.items():
        assert row[key] == ("" if value is None else str(value)), (key, row[key], value)
    # clutch-rig's plan and the launch file's path: the same values per node, those of the
    # offline run (the plant's own rig parameters aside)
    plan = rig.plan_rig(sets=sets, params_files=files, duration=DURATION)
    launch = rig.plan_from_launch_arguments(
        scenario="standard_launch", mode="lockstep", duration=str(DURATION), record="true",
        params_file=",".join(files), sets=" ".join(sets))
    assert plan.node_parameters() == launch.node_parameters()
    assert plan.controller == want.controller_values
    assert _offline_part(plan.plant) == _offline_part(want.plant_values)


def test_the_issues_sweep_rows_equal_clutch_sim(tmp_path, capsys):
    # clutch-sweep --param clutch_plant:vehicle.gear=2,3 --duration 6 against clutch-sim
    # --set clutch_plant:vehicle.gear=G --duration 6: one experiment per gear, no stall
    assert clutch_sweep.main(["--param", "clutch_plant:vehicle.gear=2,3", "--duration", "6",
                              "--out", str(tmp_path)]) == 0
    capsys.readouterr()
    with open(tmp_path / "sweep.csv", newline="") as stream:
        rows = {int(r["vehicle.gear"]): r for r in csv.DictReader(stream)}
    for gear, row in rows.items():
        sim = _sim_json(capsys, ["--set", f"clutch_plant:vehicle.gear={gear}", "--duration", "6"])
        assert sim["locked"] and not sim["stalled"] and sim["engine_speed_min"] >= 90.0, gear
        for key, value in sim.items():
            assert row[key] == ("" if value is None else str(value)), (gear, key)


def test_a_later_level_wins_for_both_nodes(tmp_path):
    # a plant section of a file gives 1800 kg; the run's own set 1500 kg, written for the
    # controller, wins over it for the plant too
    files = _files(tmp_path, "clutch_plant:\n  ros__parameters:\n    vehicle: {mass: 1800.0}\n")
    plan = rig.plan_rig(sets=["clutch_controller:vehicle.mass=1500"], params_files=files)
    assert plan.plant["vehicle.mass"] == plan.controller["vehicle.mass"] == 1500.0
    run = simulate(files=[*default_param_files(), *files],
                   controller_overrides={"vehicle.mass": 1500.0}, duration=0.1)
    assert run.plant_values["vehicle.mass"] == run.controller_values["vehicle.mass"] == 1500.0
    # a scenario's controller section names the vehicle of both nodes too
    scenario = tmp_path / "second.yaml"
    scenario.write_text("name: second\nduration: 2.5\ncontroller: {vehicle: {gear: 2}}\n")
    plan = rig.plan_rig(scenario)
    assert plan.plant["vehicle.gear"] == plan.controller["vehicle.gear"] == 2


def test_a_bare_name_goes_to_every_node_that_has_it():
    plan = rig.plan_rig(sets=["process.sched_priority=10", "slip_pid.p=2.5"])
    assert plan.plant["process.sched_priority"] == plan.controller["process.sched_priority"] \
        == 10
    assert plan.controller["slip_pid.p"] == 2.5
    one = rig.plan_rig(sets=["clutch_controller:process.sched_priority=10"])
    assert one.controller["process.sched_priority"] == 10
    assert one.plant["process.sched_priority"] == 0  # NODE:NAME: that node only


CONFLICT_FILE = PLANT_GEAR_FILE + "clutch_controller:\n  ros__parameters:\n    vehicle: {gear: 3}\n"
REFUSED = {
    "two_nodes": (["clutch_plant:vehicle.gear=2", "clutch_controller:vehicle.gear=3"], None,
                  "two values of vehicle.gear"),
    "bare_and_node": (["vehicle.mass=1500", "clutch_controller:vehicle.mass=1800"], None,
                      "two values of vehicle.mass"),
    "file_sections": ([], CONFLICT_FILE, "two values of vehicle.gear"),
    "ill_placed": (["clutch_plant:slip_pid.p=2"], None,
                   "clutch_plant has no parameter 'slip_pid.p' (it is clutch_controller's)"),
    "unknown": (["nope=1"], None, "unknown parameter 'nope'"),
}


@pytest.mark.parametrize("case", list(REFUSED))
def test_a_conflicting_or_ill_placed_setting_is_one_line_in_every_tool(case, tmp_path, capsys):
    sets, text, words = REFUSED[case]
    files = _files(tmp_path, text)
    file_args = [a for f in files for a in ("--params-file", f)]
    runs = {
        "clutch-sim": lambda: clutch_sim.main([*file_args, *(f"--set={s}" for s in sets)]),
        "clutch-sweep": lambda: clutch_sweep.main(
            [*(a for s in sets or [_default_gamma_axis()] for a in ("--param", s)),
             *file_args, "--out", str(tmp_path / "sweep")]),
        "clutch-rig": lambda: rig.main([*file_args, *(f"--set={s}" for s in sets),
                                        "--runs-dir", str(tmp_path / "runs")]),
    }
    for tool, run in runs.items():
        assert run() == 2, tool
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and words in err[0] and err[0].startswith(tool), (tool, err)
        if "two values" in words:  # the deliberate mismatch is named
            assert "model_error.gear" in err[0], err
    assert not (tmp_path / "runs").exists(), "clutch-rig started nothing"
    with pytest.raises(ConfigError, match=None) as refused:
        rig.plan_from_launch_arguments(scenario="", mode="lockstep", duration="", record="true",
                                       params_file=",".join(files), sets=" ".join(sets))
    assert words in str(refused.value)


@pytest.mark.ros
def test_a_setting_for_one_node_moves_the_lockstep_rig_as_offline(procs, tmp_path):
    # written for the controller, the mass is the plant's too over DDS: the rig's trace is the
    # offline run of a 1800 kg car for both nodes (one process: the fastest lockstep rig)
    _, report = run_rig(procs, tmp_path, "--set", "clutch_controller:vehicle.mass=1800",
                        "--duration", "2.5", "--one-process")
    both = {"vehicle.mass": 1800.0}
    offline = simulate(plant_overrides=both, controller_overrides=both, duration=2.5)
    assert offline.metrics.t_lock is not None  # locked: t_lock compared, not two Nones
    assert report.metrics.t_lock == pytest.approx(offline.metrics.t_lock, rel=0.02)
    np.testing.assert_array_equal(report.trace["time"], offline.trace["time"])
    for name in ("engine_speed", "clutch_speed", "wheel_speed", "clutch_torque"):
        np.testing.assert_allclose(report.trace[name], offline.trace[name], atol=1e-6,
                                   err_msg=name)
