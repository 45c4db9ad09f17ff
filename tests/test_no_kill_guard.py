"""The no-kill supervisor on the measured engine speed (clutch_controller.limits
``measured_guard``): it holds the engine at engine_speed_min whatever the controller's model
believes, for both laws, opens a locked clutch the engine cannot carry, and says so when the
engine cannot be held at all. Offline and batched (docs/safety.md gives the measured figures).
"""

from __future__ import annotations

import numpy as np
import pytest

from clutch_controller.decoupling import DecouplingController, Settings
from clutch_controller.layout import NO_KILL_ENGINE_LIMIT
from clutch_controller.pid import Gains
from clutch_msgs_config.config import default_param_files, load_scenario, paper_files
from clutch_msgs_config.interface import CONTROLLER_NODE, PLANT_NODE
from clutch_msgs_config.vehicle import VehicleParams
from clutch_plant.driveline import Driveline
from clutch_sim.closed_loop import simulate_batch
from clutch_sim.robustness import corner_cases

ENGINE_SPEED_MIN = 90.0  # rad/s, the controller's default engine_speed_min
SIGNALS = ("time", "engine_speed", "engine_stalled", "locked")
LAWS = {"disturbance_observer": [], "decoupling": paper_files()}  # parameter files on top


def _batch(files: list, cases: list[tuple[dict, dict]], duration: float,
           scenarios: list[str] | None = None) -> dict:
    """Closed-loop runs of the standard launch (or of each case's scenario in
    ``scenarios``): (plant overrides, controller overrides)."""
    every = [*default_param_files(), *files]
    names = scenarios or ["standard_launch"] * len(cases)
    loaded = {name: load_scenario(name) for name in set(names)}
    runs = list(zip(names, cases, strict=True))
    plant = [loaded[name].params(PLANT_NODE, every, p) for name, (p, _) in runs]
    # the vehicle is both nodes' (the belief's error is model_error.*), the faults the plant's
    control = [loaded[name].params(CONTROLLER_NODE, every, {
        **{k: v for k, v in p.items() if k.startswith("vehicle.")}, **c})
        for name, (p, c) in runs]
    return simulate_batch(plant, control, duration, signals=SIGNALS)


def _mismatch_grid() -> list[tuple[dict, dict]]:
    """Plant gear 1..5 against a believed gear 0 (the right one) .. 5; mass and inertia
    beliefs off, each alone and on every corner of the robustness box."""
    cases = [({"vehicle.gear": gear}, {"model_error.gear": belief})
             for gear in range(1, 6) for belief in range(6)]
    for name, error in (("mass", -0.5), ("mass", 0.5), ("engine_inertia", -0.3),
                        ("engine_inertia", 0.3), ("clutch_inertia", -0.3),
                        ("clutch_inertia", 0.3)):
        belief = {f"model_error.{name}": error}
        cases.append(({}, belief))
        cases += [(corner.plant_overrides(), belief) for corner in corner_cases()]
    return cases


@pytest.mark.parametrize("law", LAWS)
def test_a_first_gear_belief_in_second_and_third_gear_neither_dips_nor_stalls(law):
    cases = [({"vehicle.gear": gear}, {"model_error.gear": 1}) for gear in (2, 3)]
    trace = _batch(LAWS[law], cases, 8.0)
    assert trace["engine_speed"].min() >= ENGINE_SPEED_MIN
    assert not trace["engine_stalled"].any()
    if law == "disturbance_observer":  # the engagement goes on after the rescue and locks
        lock = trace["time"][np.argmax(trace["locked"] > 0.5, axis=1)]
        assert trace["locked"][:, -1].all() and lock[0] < 6.0 and lock[1] < 6.0


@pytest.mark.parametrize("law", LAWS)
def test_no_model_error_of_the_grid_takes_the_engine_below_its_minimum(law):
    cases = _mismatch_grid()
    trace = _batch(LAWS[law], cases, 10.0)
    lowest = trace["engine_speed"].min(axis=1)
    worst = int(np.argmin(lowest))
    assert lowest[worst] >= ENGINE_SPEED_MIN, cases[worst]
    assert not trace["engine_stalled"].any()


# beliefs that took the engine below its minimum on lagged corners of the box (both actuators
# 50 ms late) before the supervisor allowed for the lag: (scenario, plant gear, belief)
LAGGED_RESCUES = (
    ("realistic", 2, {"model_error.engine_inertia": -0.3}),
    ("realistic", 3, {"model_error.gear": 1}),
    ("hill_start", 1, {"model_error.mass": 0.5}),
    ("hill_start", 2, {"model_error.engine_inertia": -0.3}),
    ("hill_start", 3, {"model_error.engine_inertia": -0.3}),
    ("standard_launch", 3, {"model_error.gear": 1}),
)


@pytest.mark.parametrize("law", LAWS)
def test_late_actuators_on_the_box_corners_do_not_take_the_engine_below_its_minimum(law):
    lagged = [corner for corner in corner_cases() if corner.actuator_lag > 0.0]
    cases, scenarios = [], []
    for scenario, gear, belief in LAGGED_RESCUES:
        for corner in lagged:
            cases.append(({**corner.plant_overrides(), "vehicle.gear": gear}, belief))
            scenarios.append(scenario)
    trace = _batch(LAWS[law], cases, 10.0, scenarios)
    lowest = trace["engine_speed"].min(axis=1)
    worst = int(np.argmin(lowest))
    assert lowest[worst] >= ENGINE_SPEED_MIN, (scenarios[worst], cases[worst], lowest[worst])
    assert not trace["engine_stalled"].any()


def _locked_on_a_hill(files: list) -> tuple[DecouplingController, Driveline, dict]:
    """A standing start up a 0.5 rad grade in first gear, run until the clutch is locked
    for 0.5 s (both nodes know the grade); the controller, the plant and its values."""
    scenario = load_scenario("standard_launch")
    every = [*default_param_files(), *files]
    grade = {"vehicle.road_grade": 0.5}
    values = scenario.params(CONTROLLER_NODE, every, grade)
    ctl = DecouplingController(VehicleParams.from_values(values), Settings.from_values(values),
                               Gains.from_values(values, "engine_pid"),
                               Gains.from_values(values, "slip_pid"))
    plant_values = scenario.params(PLANT_NODE, every, grade)
    plant = Driveline.from_values([plant_values])
    locked_for = 0
    while locked_for < 500:
        cmd = ctl.step(plant.time, plant.engine_speed, plant.clutch_speed, plant.wheel_speed)
        plant.step(cmd.engine_torque, cmd.clutch_torque)
        locked_for = locked_for + 1 if ctl.locked[0] and plant.stuck[0] else 0
        assert plant.time < 6.0, "the hill start did not lock"
    return ctl, plant, plant_values


def _run(ctl: DecouplingController, plant: Driveline, seconds: float) -> dict[str, list]:
    out: dict[str, list] = {"engine_speed": [], "stuck": [], "code": [], "stalled": []}
    for _ in range(int(round(seconds * 1e3))):
        cmd = ctl.step(plant.time, plant.engine_speed, plant.clutch_speed, plant.wheel_speed)
        plant.step(cmd.engine_torque, cmd.clutch_torque)
        out["engine_speed"].append(float(plant.engine_speed[0]))
        out["stuck"].append(bool(plant.stuck[0]))
        out["stalled"].append(bool(plant.stalled[0]))
        out["code"].append(int(cmd.no_kill_limit[0]))
    return out


@pytest.mark.parametrize("law", LAWS)
def test_a_locked_clutch_the_engine_cannot_carry_is_opened(law):
    ctl, plant, values = _locked_on_a_hill(LAWS[law])
    # the engine loses 40 N m while locked: at full torque it cannot carry the hill any more
    plant.set_values({**values, "faults.actuator_offset.engine": -40.0})
    run = _run(ctl, plant, 3.0)
    # a torque loss on a locked driveline is a step no belief foresaw: the dip below the
    # limit until the clutch slips is bounded (measured 88.7 rad/s observer law, 89.6 paper)
    assert min(run["engine_speed"]) >= ENGINE_SPEED_MIN - 2.0
    assert not any(run["stalled"])
    assert not all(run["stuck"]), "the clutch was never opened"


@pytest.mark.parametrize("law", LAWS)
def test_an_engine_that_cannot_hold_itself_is_reported_at_its_torque_limit(law):
    ctl, plant, values = _locked_on_a_hill(LAWS[law])
    # the engine makes 148 N m less than commanded: not even its own drag at full torque
    plant.set_values({**values, "faults.actuator_offset.engine": -148.0})
    run = _run(ctl, plant, 2.0)
    late = slice(1000, None)  # the last second: the clutch is open, the engine decays
    assert max(run["engine_speed"][late]) < ENGINE_SPEED_MIN, "beyond physics, yet held"
    assert set(run["code"][late]) == {NO_KILL_ENGINE_LIMIT}
