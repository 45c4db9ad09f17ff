"""Driveline plant: Karnopp stick-slip, engine limits and stall, batch kernel (offline)."""

from __future__ import annotations

import numpy as np
import pytest

from clutch_msgs_config.vehicle import VehicleParams
from clutch_plant.driveline import Driveline
from launch_scripts.closed_loop import simulate


def locked_rig(capacity: float, engine_torque: float, **vehicle) -> Driveline:
    """A rig rolling with its clutch stuck at 100 rad/s, after settling for 0.5 s."""
    v = VehicleParams(**vehicle)
    plant = Driveline(v, initial_engine_speed=100.0,
                      initial_vehicle_speed=100.0 / v.ratio * v.wheel_radius)
    for _ in range(500):
        plant.step(engine_torque, capacity)
    return plant


def test_reflected_inertia_near_benchmark():
    # SPEC §2: first gear reflects ~0.6 kg m^2 to the clutch (benchmark 0.7753)
    assert 0.55 < VehicleParams().reflected_inertia < 0.8


def test_stuck_clutch_stays_stuck_below_static_capacity():
    plant = locked_rig(capacity=100.0, engine_torque=20.0)
    assert plant.stuck[0]
    stuck = []
    for _ in range(1000):
        plant.step(20.0, 100.0)
        stuck.append(bool(plant.stuck[0]))
    assert all(stuck)
    assert abs(plant.slip_speed[0]) < 1e-9
    # what it transmits is the torque that keeps both sides together, not the capacity
    assert abs(plant.clutch_torque[0]) < 100.0 * VehicleParams().friction_ratio


def test_stuck_clutch_breaks_free_above_static_capacity_without_chatter():
    plant = locked_rig(capacity=150.0, engine_torque=60.0)
    assert plant.stuck[0]
    flags, torques = [], []
    capacity = 150.0
    for _ in range(3000):  # capacity falls 50 N m/s: it must let go exactly once
        capacity = max(0.0, capacity - 0.05)
        plant.step(60.0, capacity)
        flags.append(bool(plant.stuck[0]))
        torques.append(float(plant.clutch_torque[0]))
    changes = int(np.count_nonzero(np.diff(np.array(flags, dtype=int))))
    assert not flags[-1], "the clutch should slip once capacity is gone"
    assert changes == 1, f"stuck flag changed {changes} times: chatter"
    broke = flags.index(False)
    static = (150.0 - 0.05 * (broke + 1)) * VehicleParams().friction_ratio
    # it broke when the torque needed to stay stuck reached the static capacity
    assert torques[broke - 1] == pytest.approx(static, rel=0.05)


def test_stuck_clutch_with_zero_capacity_breaks_free():
    plant = locked_rig(capacity=200.0, engine_torque=30.0)
    assert plant.stuck[0]
    plant.step(30.0, 0.0)
    plant.step(30.0, 0.0)
    assert not plant.stuck[0]
    assert plant.clutch_torque[0] == 0.0


def test_engine_torque_is_limited_and_stall_is_latched():
    v = VehicleParams()
    plant = Driveline(v, initial_engine_speed=100.0)
    plant.step(1e6, 0.0)
    assert plant.out[0, 2] == v.engine_torque_max
    # a clutch far stronger than the engine drags it below the stall speed
    for _ in range(2000):
        plant.step(150.0, 400.0)
    assert plant.stalled[0]
    assert plant.out[0, 2] == 0.0, "a stalled engine makes no torque"
    assert plant.engine_speed[0] >= 0.0, "the engine cannot turn backwards"


def test_non_finite_commands_never_reach_the_states():
    plant = Driveline(VehicleParams())
    plant.step(np.nan, np.inf)
    plant.step(-np.inf, np.nan)
    assert np.all(np.isfinite(plant.x))


def test_batch_equals_single_runs():
    vehicles = [VehicleParams(gear=g) for g in (1, 2, 3)]
    batch = Driveline(vehicles)
    singles = [Driveline(v) for v in vehicles]
    for k in range(800):
        torque = 40.0 + 0.05 * k
        batch.step(50.0, torque)
        for s in singles:
            s.step(50.0, torque)
    for r, s in enumerate(singles):
        np.testing.assert_array_equal(batch.x[r], s.x[0])


def test_open_loop_large_clutch_torque_stalls_the_engine():
    stall = simulate("open_loop_stall").metrics
    assert stall.stalled and stall.engine_speed_min < VehicleParams().engine_stall_speed
    gentle = simulate("open_loop_engage").metrics
    assert not gentle.stalled and gentle.locked


def test_paper_headline_offline():
    m = simulate("standard_launch").metrics
    assert m.locked and 1.2 <= m.t_lock <= 1.8
    assert m.engine_speed_min >= 90.0 and not m.stalled
