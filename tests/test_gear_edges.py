"""Every gear with the box at its edges (offline, no ROS): the no-kill supervisor's credit of
the engine's torque headroom (``stall_guard.headroom``), the terminal hold's allowance for a
clutch that transmits more than its command's rise (``observer.hold_clutch_margin``) and the
clamp's ramp scaled with the gear's ratio (``clamp_reference_ratio``). Each box case below
missed a target without its setting (docs/robustness.md, "At the edges")."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from clutch_controller.decoupling import DecouplingController, Settings
from clutch_controller.gear_schedule import clamp_rate
from clutch_controller.layout import C, X
from clutch_controller.limits import headroom_credit
from clutch_controller.pid import Gains
from clutch_msgs_config.config import default_param_files, load_scenario
from clutch_msgs_config.interface import CONTROLLER_NODE
from clutch_msgs_config.vehicle import VehicleParams
from clutch_sim.robustness import corner_cases, draw_cases, run_cases
from clutch_sim.robustness_axes import AxisCase, meets_targets, value_duration

DRAWS = 200  # the published box: draws 0-199, then its corners 200-231


def _params(gear: int, **settings) -> np.ndarray:
    values = load_scenario("standard_launch").params(CONTROLLER_NODE, default_param_files(),
                                                      {"vehicle.gear": gear, **settings})
    return DecouplingController(VehicleParams.from_values(values), Settings.from_values(values),
                                Gains.from_values(values, "engine_pid"),
                                Gains.from_values(values, "slip_pid")).params[0]


def _launch(gear: int, index: int, sets: dict):
    box = draw_cases(index + 1)[index] if index < DRAWS else corner_cases(DRAWS)[index - DRAWS]
    case = AxisCase(index, "vehicle.gear", gear, box)
    duration = value_duration(dataclasses.replace(VehicleParams(), gear=gear), 4.0)
    return run_cases([case], duration=duration, show_progress=False,
                     sets={"clutch_controller": sets})[0].metrics


def test_the_clamp_ramps_at_clamp_rate_in_first_gear_and_slower_with_the_ratio():
    first, third = _params(1), _params(3)
    assert clamp_rate(first) == first[C.clamp_rate] == 500.0
    assert np.isclose(clamp_rate(third), 500.0 * third[C.ratio] / first[C.ratio])
    assert clamp_rate(_params(3, law="decoupling")) == 500.0  # the paper's law as it was


def test_the_headroom_credit_is_the_engine_acceleration_left_over_the_prediction():
    c = _params(2)
    x = np.zeros(X.phase + 1)
    x[X.phase] = 2  # slipping
    span = c[C.stall_guard_horizon] + c[C.observer_clutch_lag] - c[C.observer_engine_lag]
    expected = c[C.stall_guard_headroom] * 50.0 / c[C.engine_inertia] * span
    assert np.isclose(headroom_credit(c, x, c[C.engine_torque_max] - 50.0), expected)
    assert headroom_credit(c, x, c[C.engine_torque_max]) == 0.0  # at full torque: none
    x[X.phase] = 3  # terminal: the engine closes the slip, its dips are not credited
    assert headroom_credit(c, x, 0.0) == 0.0
    x[X.phase] = 2
    assert headroom_credit(_params(2, law="decoupling"), x, 0.0) == 0.0


@pytest.mark.parametrize(("gear", "index", "setting", "off"), [
    # draw 118 (clutch +17 % and +9.5 N*m, lag 36 ms): the supervisor tripped on a predicted
    # dip, flared the engine and re-tripped on its pull back; never locked
    (2, 118, "stall_guard.headroom", 0.0),
    # corner 228 (engine and clutch +10 N*m, friction +30 %): the hold's rise outran the
    # engine at full torque and the disc stuck at 92 rad/s^2 (lurch 1.57 against 0.66)
    (5, 228, "observer.hold_clutch_margin", 0.0),
    # corner 229 (as 228 with noise): lock-up declared with 0.16 rad/s still slipping, the
    # full clamp grabbed the disc (lurch 1.74 against 1.15)
    (3, 229, "clamp_reference_ratio", 0.0),
])
def test_box_cases_that_missed_in_higher_gears_meet_every_target(gear, index, setting, off):
    assert meets_targets(_launch(gear, index, {})), (gear, index)
    assert not meets_targets(_launch(gear, index, {setting: off})), (gear, index, setting)
