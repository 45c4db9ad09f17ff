"""The no-kill supervisor's lifting floor (``stall_guard.lift_floor``, observer law): a dip
that only its prediction puts below the guard level gets the engine torque that lifts the
prediction back, not full torque. Box draws with a clutch stronger than believed and a long
lag, where the full-torque floor flared the engine into a cycle that never locked, now lock.
Run with the headroom credit off (``stall_guard.headroom`` 0), which by default keeps the
supervisor from tripping on these dips at all (tests/test_gear_edges.py). Offline, no ROS."""

from __future__ import annotations

import dataclasses

from clutch_msgs_config.vehicle import VehicleParams
from clutch_sim.robustness import draw_cases, run_cases
from clutch_sim.robustness_axes import AxisCase, meets_targets, value_duration


def _launch(axis: str, value, index: int, lift: bool):
    case = AxisCase(index, axis, value, draw_cases(index + 1)[index])
    name = axis.removeprefix("vehicle.")
    duration = value_duration(dataclasses.replace(VehicleParams(), **{name: value}), 4.0)
    return run_cases([case], duration=duration, show_progress=False,
                     sets={"clutch_controller": {"stall_guard.lift_floor": lift,
                                                 "stall_guard.headroom": 0.0}})[0].metrics


def test_strong_clutch_long_lag_draws_lock_with_the_lifting_floor_and_not_without():
    # draw 118 (clutch +17 % and +9.5 N*m, engine -7.4 N*m, lag 36 ms) in second gear; draw 32
    # (clutch +28 % and +9 N*m, lag 48 ms) on a 0.12 rad climb
    for axis, value, index in (("vehicle.gear", 2, 118), ("vehicle.road_grade", 0.12, 32)):
        lifted = _launch(axis, value, index, True)
        assert meets_targets(lifted), (axis, value, index, lifted)
        assert lifted.engine_speed_min >= 95.0
        full = _launch(axis, value, index, False)
        assert not meets_targets(full), (axis, value, index, full)
