"""The offline simulator, clutch-sim and clutch-sweep honour every plant parameter (issue 9
item 4): each acts as in the node, or is declared node-only and says so."""

from __future__ import annotations

import itertools
import json

import numpy as np
import pytest

from clutch_msgs_config.config import load_scenario, node_params, paper_files, preset_file
from clutch_msgs_config.params import PLANT, PROCESS
from clutch_plant.faults import FaultInjector, FaultSettings
from clutch_sim import simulate as clutch_sim
from clutch_sim.closed_loop import (
    NODE_ONLY,
    repeated_launches,
    simulate,
    simulate_batch,
)
from clutch_sim.sweep import parse_axis, sweep

COMPARED = ("engine_speed", "clutch_speed", "wheel_speed", "engine_torque", "clutch_capacity",
            "plate_temperature", "friction_coefficient")
# value to set, and the other parameters it needs before it can act
PER_RIG: dict[str, tuple[object, dict]] = {
    "initial_engine_speed": (110.0, {}),
    "initial_vehicle_speed": (1.0, {}),
    "faults.noise.engine_speed": (0.2, {}),
    "faults.noise.clutch_speed": (0.2, {}),
    "faults.noise.wheel_speed": (0.2, {}),
    "faults.sensor_delay": (0.005, {}),
    "faults.drop_rate": (0.05, {}),
    "faults.frozen": (True, {}),
    "faults.actuator_lag": (0.02, {}),
    "faults.actuator_offset.engine": (2.0, {}),
    "faults.actuator_offset.clutch": (-2.0, {}),
    "faults.engine_torque_error": (0.05, {}),
    "faults.friction_error": (-0.2, {}),
    "faults.seed": (7, {"faults.noise.engine_speed": 0.2}),
    "clutch.mu_kinetic": (0.3, {}),
    "clutch.stribeck_speed": (10.0, {}),
    "clutch.friction_slope": (-0.0003, {}),
    "clutch.fade_coefficient": (-0.001, {}),
    "clutch.reference_temperature": (60.0, {"clutch.fade_coefficient": -0.001}),
    "clutch.thermal_capacity": (1000.0, {}),
    "clutch.thermal_resistance": (0.05, {}),
    "clutch.ambient_temperature": (40.0, {}),
    "clutch.initial_temperature": (60.0, {}),
    "engine.torque_lag": (0.05, {}),
    "clutch.actuator_lag": (0.02, {}),
    "clutch.actuator_rise_rate": (50.0, {}),
    "clutch.actuator_fall_rate": (10.0, {}),
}
# the same for the whole batch (one rate, one step), so one run each
PER_RUN: dict[str, object] = {"control_rate": 500.0, "integration_step": 1.25e-4,
                              "stop_time": 1.0}
TWO_PLATE = {"two_plate.driver_inertia": 1.5, "two_plate.driven_inertia": 1.5,
             "two_plate.viscous": 0.8, "two_plate.coulomb": 0.6}
TWO_PLATE_PLOT_ONLY = {"two_plate.stiffness": "scales the plotted plate torque K*theta only"}
DURATION = 1.8  # s: the standard launch locks at 1.525 s


def test_every_plant_parameter_is_modelled_or_declared_node_only():
    covered = {*PER_RIG, *PER_RUN, *TWO_PLATE, *TWO_PLATE_PLOT_ONLY, *NODE_ONLY, "model"}
    names = {s.name for s in PLANT + PROCESS}  # the plant node's own parameters
    assert names == covered, (f"not covered: {sorted(names - covered)}; "
                              f"unknown: {sorted(covered - names)}")


def _differs(trace, reference, rig: int, base: int) -> bool:
    return any(not np.array_equal(trace[k][rig], reference[k][base]) for k in COMPARED)


def test_each_per_rig_parameter_changes_the_offline_run_in_one_batch():
    # every rig of one batch sets one parameter (on top of its context); each context's own
    # baseline rig is in the batch too: the batch also shows each parameter is a per-rig column
    contexts = sorted({tuple(sorted(c.items())) for _, c in PER_RIG.values()})
    plants = [node_params("clutch_plant", None, dict(c)) for c in contexts]
    base_of = {c: i for i, c in enumerate(contexts)}
    rigs = {}
    for name, (value, context) in PER_RIG.items():
        rigs[name] = len(plants)
        plants.append(node_params("clutch_plant", None, {**context, name: value}))
    controllers = [node_params("clutch_controller")] * len(plants)
    trace = simulate_batch(plants, controllers, DURATION)
    unchanged = [name for name, (_, context) in PER_RIG.items()
                 if not _differs(trace, trace, rigs[name],
                                 base_of[tuple(sorted(context.items()))])]
    assert not unchanged, f"no effect offline: {unchanged}"


@pytest.mark.parametrize("name", list(PER_RUN))
def test_each_per_run_parameter_changes_the_offline_run(name):
    base = simulate(plant_overrides={}, duration=DURATION)
    run = simulate(plant_overrides={name: PER_RUN[name]}, duration=DURATION)
    if name == "stop_time":  # the plant stops there, as the node does
        assert run.trace["time"][-1] == pytest.approx(PER_RUN[name])
        assert base.trace["time"][-1] == pytest.approx(DURATION)
    else:
        assert run.metrics.dissipated_energy != base.metrics.dissipated_energy, name


@pytest.mark.parametrize("name", list(TWO_PLATE))
def test_each_two_plate_parameter_changes_the_two_plate_run(name):
    base = simulate("basic_two_plate", duration=2.0).trace
    run = simulate("basic_two_plate", plant_overrides={name: TWO_PLATE[name]},
                   duration=2.0).trace
    assert not np.array_equal(run["driver_speed"], base["driver_speed"]) or \
        not np.array_equal(run["driven_speed"], base["driven_speed"]), name


def test_node_only_parameters_change_nothing_offline_and_say_so(capsys):
    # issue 9 item 4 asked for this: an accepted parameter never silently does nothing
    sets = ["clutch_plant:command_timeout=0.3", "clutch_plant:lockstep_timeout=2.0",
            "clutch_plant:wait_for_subscribers=2", "clutch_plant:idle_speed=70.0"]
    args = ["--duration", "2.0", "--json"]
    assert clutch_sim.main(args) == 0
    plain = json.loads(capsys.readouterr().out)
    assert clutch_sim.main([*args, *(f"--set={s}" for s in sets)]) == 0
    captured = capsys.readouterr()
    assert json.loads(captured.out) == plain
    notes = captured.err.strip().splitlines()
    assert len(notes) == len(sets) and all("does not change an offline run" in n
                                           for n in notes), captured.err


def test_clutch_sim_honours_the_engine_torque_offset(capsys):
    # the complaint of issue 9 item 4, verbatim, with the paper's controller (whose integral
    # gains leave the standing slip an offset makes; the default controller locks)
    paper = ["--params-file", str(preset_file("paper"))]
    assert clutch_sim.main(["--json", *paper]) == 0
    plain = json.loads(capsys.readouterr().out)
    assert clutch_sim.main(["--json", *paper, "--set",
                            "clutch_plant:faults.actuator_offset.engine=2.0"]) == 0
    offset = json.loads(capsys.readouterr().out)
    assert plain["locked"] and not offset["locked"], (plain, offset)  # a standing slip


def test_sweep_runs_sensor_and_actuator_faults_per_run_as_single_runs():
    axes = [parse_axis("faults.noise.engine_speed=0.0,0.5"),
            parse_axis("faults.actuator_offset.clutch=0.0,2.0")]
    points, metrics = sweep(axes, duration=2.0)
    singles = [simulate(plant_overrides={a.name: p[a] for a in axes}, duration=2.0).metrics
               for p in points]
    assert len({m["dissipated_energy"] for m in metrics}) == 4, "every point differs"
    for m, single in zip(metrics, singles, strict=True):
        want = single.as_dict()
        assert set(m) == set(want)
        for key, value in want.items():  # every metric, as clutch-sim judges the run
            assert m[key] == (pytest.approx(value, rel=1e-9, nan_ok=True)
                              if isinstance(value, float) else value), key


def test_a_noisy_rig_measures_the_same_alone_and_in_a_batch():
    settings = [FaultSettings(noise_engine_speed=0.3, sensor_delay=0.003, drop_rate=0.1,
                              seed=s) for s in (1, 2, 3)]
    batch = FaultInjector(settings, 1e-3, 3)
    alone = FaultInjector(settings[1], 1e-3, 1)
    for k in range(600):
        speeds = (100.0 + 0.01 * k, 50.0 + 0.02 * k, 3.0)
        got, got_alone = batch.measure(*speeds), alone.measure(*speeds)
        if got_alone is None:
            assert got is None or not got[1][1]
            continue
        np.testing.assert_array_equal(got[0][:, 1], got_alone[0][:, 0])
        assert got[1][1] == got_alone[1][0]


def test_repeated_hill_starts_heat_the_plates_and_fade_the_friction():
    # a repeat-restart test on the 12 % grade: the plates keep their heat between launches
    # (the paper's controller: its lock-up slip, where mu_at_lock is read, is the same each
    # time)
    rows = repeated_launches("hill_start", repeats=3, pause=10.0, files=paper_files())
    starts = [r["plate_temperature_start"] for r in rows]
    mus = [r["mu_at_lock"] for r in rows]
    assert all(a < b for a, b in itertools.pairwise(starts)), starts
    assert all(a > b for a, b in itertools.pairwise(mus)), mus
    values = load_scenario("hill_start").params("clutch_plant")
    for r in rows:  # the heat of each launch is its dissipated energy (cooling < 1 %)
        rise = r["plate_temperature_peak"] - r["plate_temperature_start"]
        assert rise * values["clutch.thermal_capacity"] == pytest.approx(
            r["dissipated_energy"], rel=0.02)
