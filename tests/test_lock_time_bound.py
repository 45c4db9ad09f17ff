"""The physics floor of a gear's lock-up time (``vehicle.minimum_lock_time``) and the lock-up
target built on it (``vehicle.lock_time_bound``): the closed form where there is one, and a
second way, a bang-bang open-loop launch of the compliant driveline in the offline simulator
(engine at full torque, the clutch passing all of it that does not turn the engine, so the
engine holds its speed while the vehicle side catches up)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from clutch_analysis.batch_metrics import batch_launch_metrics
from clutch_msgs_config.config import load_scenario
from clutch_msgs_config.interface import CONTROLLER_NODE, PLANT_NODE
from clutch_msgs_config.vehicle import (
    FIRST_GEAR_LOCK_TIME,
    LOCK_TIME_FACTOR,
    VehicleParams,
    lock_time_bound,
    minimum_lock_time,
)
from clutch_sim.closed_loop import simulate_batch


def test_a_constant_load_gives_the_closed_form():
    """No rolling resistance or drag, a grade: T_L is constant and
    t_min = J_1 w / (T_max - b_e w - r_w m g sin(theta) / i)."""
    vehicle = VehicleParams(gear=3, rolling_resistance=0.0, drag_area=0.0, road_grade=0.05)
    w = 90.0
    load = vehicle.wheel_radius * vehicle.mass * 9.81 * np.sin(0.05) / vehicle.ratio
    expected = vehicle.reflected_inertia * w / (
        vehicle.engine_torque_max - vehicle.engine_damping * w - load)
    assert minimum_lock_time(vehicle, w) == pytest.approx(expected, rel=1e-12)


def test_the_floor_grows_with_gear_mass_and_grade_and_a_hopeless_launch_has_none():
    floors = [minimum_lock_time(VehicleParams(gear=g), 90.0) for g in range(1, 6)]
    assert floors == sorted(floors) and 0.3 < floors[0] < 0.5 and 7.0 < floors[4] < 9.0
    assert minimum_lock_time(VehicleParams(mass=2000.0), 90.0) > floors[0]
    assert minimum_lock_time(VehicleParams(road_grade=0.12), 90.0) > floors[0]
    # 2000 kg on 12 % in fifth: the load at the clutch exceeds the engine's torque
    assert minimum_lock_time(VehicleParams(gear=5, mass=2000.0, road_grade=0.12), 90.0) \
        == math.inf


def test_the_bound_is_three_seconds_in_first_gear_and_twice_the_floor_in_high_gears():
    for gear in (1, 2):
        assert lock_time_bound(VehicleParams(gear=gear), 90.0) == FIRST_GEAR_LOCK_TIME
    for gear in (3, 4, 5):
        vehicle = VehicleParams(gear=gear)
        assert lock_time_bound(vehicle, 90.0) == LOCK_TIME_FACTOR * minimum_lock_time(vehicle,
                                                                                      90.0)
    assert lock_time_bound(VehicleParams(gear=5, mass=2000.0, road_grade=0.12), 90.0) is None


# (gear, mass kg, grade rad)
LAUNCHES = ((1, 1200.0, 0.0), (3, 1200.0, 0.0), (5, 1200.0, 0.0), (2, 2000.0, 0.12),
            (4, 900.0, -0.05))


def test_a_bang_bang_open_loop_launch_locks_at_the_floor():
    """The compliant driveline of the plant, engine torque T_max and clutch torque
    T_max - b_e w_0 from w_0 = the initial engine speed: the engine holds w_0, the lock-up
    comes within 1.5 % of ``minimum_lock_time(vehicle, w_0)`` (the disc swinging on the
    damper sticks it a little early)."""
    plants = [load_scenario("standard_launch").resolve(None, {
        PLANT_NODE: {"vehicle.gear": g, "vehicle.mass": m, "vehicle.road_grade": grade},
        CONTROLLER_NODE: {}})[PLANT_NODE] for g, m, grade in LAUNCHES]
    vehicles = [VehicleParams.from_values(p) for p in plants]
    start = np.array([float(p["initial_engine_speed"]) for p in plants])
    clutch = np.array([v.engine_torque_max - v.engine_damping * w
                       for v, w in zip(vehicles, start, strict=True)])
    engine = np.array([v.engine_torque_max for v in vehicles])
    floors = [minimum_lock_time(v, w) for v, w in zip(vehicles, start, strict=True)]
    trace = simulate_batch(plants, None, max(floors) + 0.5,
                           open_loop={"engine_torque": engine, "clutch_torque": clutch})
    metrics = batch_launch_metrics(trace, vehicles, [90.0] * len(plants))
    for floor, w, m in zip(floors, start, metrics, strict=True):
        assert m.t_lock == pytest.approx(floor, rel=0.015)
        assert m.engine_speed_min == pytest.approx(w, abs=0.05)


def test_the_bound_without_the_quadrature_is_the_bound_with_it():
    """Where the floor is short enough to leave first gear's 3 s (``_floor_is_short``, no
    quadrature), the bound is what max(3 s, 2 t_min) of the quadrature gives, over random
    vehicles of every gear, and the shortcut does take some of them (lower gears)."""
    from clutch_msgs_config.vehicle import _floor_is_short, _lock_time_inputs

    rng = np.random.default_rng(7)
    taken = 0
    for _ in range(400):
        vehicle = VehicleParams(gear=int(rng.integers(1, 6)), mass=float(rng.uniform(500, 3000)),
                                road_grade=float(rng.uniform(-0.3, 0.3)),
                                rolling_resistance=float(rng.uniform(0.0, 0.05)),
                                drag_area=float(rng.uniform(0.0, 2.0)),
                                engine_torque_max=float(rng.uniform(50.0, 300.0)))
        speed = float(rng.uniform(0.0, 200.0))
        floor = minimum_lock_time(vehicle, speed)
        expected = max(FIRST_GEAR_LOCK_TIME, LOCK_TIME_FACTOR * floor) \
            if math.isfinite(floor) else None
        assert lock_time_bound(vehicle, speed) == expected
        taken += _floor_is_short(*_lock_time_inputs(vehicle, speed))
    assert 50 < taken < 350
