"""The observer law's gear schedule (``clutch_controller.gear_schedule``): the slip reference's
gamma lowered where the reflected inertia J_1 makes the clutch torque fall fast in its tail
(``slip_reference.tail_torque_rate``), and the terminal hold kept to what the gear's engine
carries with a reserve (``observer.hold_engine_reserve``). Offline, no ROS."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from clutch_controller.decoupling import DecouplingController, Settings
from clutch_controller.gear_schedule import hold_ceiling, reference_gamma
from clutch_controller.layout import C, X
from clutch_controller.pid import Gains
from clutch_msgs_config.config import default_param_files, load_scenario
from clutch_msgs_config.interface import CONTROLLER_NODE
from clutch_msgs_config.vehicle import VehicleParams
from clutch_sim.robustness import draw_cases, run_cases
from clutch_sim.robustness_axes import AxisCase, meets_targets, value_duration

OFF = {"observer.hold_engine_reserve": 0.0, "slip_reference.tail_torque_rate": 0.0}


def _controller(gear: int, **settings) -> DecouplingController:
    values = load_scenario("standard_launch").params(CONTROLLER_NODE, default_param_files(),
                                                      {"vehicle.gear": gear, **settings})
    return DecouplingController(VehicleParams.from_values(values), Settings.from_values(values),
                                Gains.from_values(values, "engine_pid"),
                                Gains.from_values(values, "slip_pid"))


def test_gamma_is_first_gears_in_first_gear_and_lowered_by_the_tail_rate_above_it():
    first, second = _controller(1).params[0], _controller(2).params[0]
    assert reference_gamma(first) == first[C.slip_reference_gamma] == 6.4
    tail = second[C.reflected_inertia] * (second[C.observer_terminal_slip]
                                          + second[C.slip_reference_undershoot])
    assert math.isclose(reference_gamma(second), math.sqrt(150.0 / tail))
    assert 3.5 < reference_gamma(second) < 4.5
    # the paper's law keeps its gamma in every gear
    paper = _controller(2, law="decoupling").params[0]
    assert reference_gamma(paper) == paper[C.slip_reference_gamma]


def test_the_hold_ceiling_leaves_the_engine_its_reserve_at_the_common_acceleration():
    c = _controller(4).params[0]
    x = np.zeros_like(_controller(4).state[0])
    x[X.obs_engine_speed] = 100.0
    x[X.hold_start] = 1e3  # the hold falls from its start: no clutch margin on the way
    load, engine_error = 5.0, 2.0
    ceiling = hold_ceiling(c, x, 1e3, load, engine_error)
    je, j1 = c[C.engine_inertia], c[C.reflected_inertia]
    accel = (ceiling - load) / j1  # the clutch side's, and the engine's with it
    engine = ceiling + c[C.engine_damping] * 100.0 + je * accel - engine_error
    assert math.isclose(engine + je * c[C.observer_hold_engine_reserve],
                        c[C.engine_torque_max])
    assert hold_ceiling(c, x, 50.0, load, engine_error) == 50.0  # a lower hold is kept
    # rising from its start T_0 the clutch may transmit (1 + margin) times the command's rise
    x[X.hold_start] = 40.0
    margin = c[C.observer_hold_clutch_margin]
    assert margin > 0.0
    assert math.isclose(hold_ceiling(c, x, 1e3, load, engine_error),
                        40.0 + (ceiling - 40.0) / (1.0 + margin))
    c[C.observer_hold_engine_reserve] = 0.0
    assert hold_ceiling(c, x, 1e3, load, engine_error) == 1e3


def _launch(gear: int, index: int, sets: dict) -> object:
    case = AxisCase(index, "vehicle.gear", gear, draw_cases(index + 1)[index])
    duration = value_duration(dataclasses.replace(VehicleParams(), gear=gear), 4.0)
    return run_cases([case], duration=duration, show_progress=False,
                     sets={"clutch_controller": sets})[0]


def test_box_draws_that_lurched_in_second_and_fourth_gear_now_meet_every_target():
    # second gear, draw 28 (friction -21 %, lag 37 ms): the tail's clutch-torque fall; fourth
    # gear, draw 0 (friction -28 %, noise 0.41 rad/s): a hold above what the engine carries
    for gear, index in ((2, 28), (4, 0)):
        scheduled = _launch(gear, index, {})
        assert meets_targets(scheduled.metrics), (gear, index, scheduled.metrics)
        unscheduled = _launch(gear, index, OFF)
        assert not unscheduled.metrics.no_lurch, (gear, index, unscheduled.metrics)


def test_a_stalled_terminal_slip_catches_up_in_second_gear():
    # the box's corner 203 (engine and clutch -10 N*m, friction -30 %, 50 ms lag, noise
    # 0.5 rad/s) in second gear: the weak clutch's slip stalls behind the terminal
    # reference; the catch-up raises the terminal rate and the clutch locks within 3 s
    from clutch_sim.closed_loop import simulate
    from clutch_sim.robustness import corner_cases

    case = corner_cases(200)[3]
    plant = {**case.plant_overrides(), "vehicle.gear": 2}
    t_lock = {rate: simulate("standard_launch", plant_overrides=plant, duration=4.0,
                             controller_overrides={"observer.terminal_catch_up": rate}
                             ).metrics.t_lock for rate in (0.0, 5.0)}
    assert t_lock[0.0] > 3.0
    assert t_lock[5.0] < 2.9
