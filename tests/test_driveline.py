"""Driveline plant: Karnopp stick-slip, engine limits and stall, batch kernel (offline)."""

from __future__ import annotations

import numpy as np
import pytest

from clutch_msgs_config.config import load_scenario, paper_files
from clutch_msgs_config.vehicle import PlantParams, VehicleParams
from clutch_plant.driveline import Driveline, advance_rig
from clutch_sim.closed_loop import simulate, simulate_batch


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
    m = simulate("standard_launch", files=paper_files()).metrics
    assert m.locked and 1.2 <= m.t_lock <= 1.8
    assert m.engine_speed_min >= 90.0 and not m.stalled


# ---------------------------------------------------------------- breakaway (issue 9 item 2)
def breakaway_run(step: float) -> tuple[np.ndarray, np.ndarray]:
    """Issue 9's case, one sample per integration step: a driveline locked at 100 rad/s with
    capacity 30 N m (static 36 N m), the engine torque stepped from 20 to 60 N m."""
    v = VehicleParams()
    plant = Driveline(v, control_period=step, integration_step=step,
                      initial_engine_speed=100.0,
                      initial_vehicle_speed=100.0 / v.ratio * v.wheel_radius)
    for _ in range(int(round(0.5 / step))):
        plant.step(20.0, 30.0)
    assert plant.stuck[0]
    flags, disc = [], []
    for _ in range(int(round(0.2 / step))):
        plant.step(60.0, 30.0)
        flags.append(bool(plant.stuck[0]))
        disc.append(float(plant.clutch_speed[0]))
    return np.array(flags), np.array(disc)


def test_breakaway_is_final_and_converges_with_the_step():
    fine = 1e-3 / 128
    ref_flags, ref_disc = breakaway_run(fine)
    assert np.count_nonzero(np.diff(ref_flags.astype(int))) == 1
    errors = {}
    for step in (2.5e-4, 1.25e-4):
        flags, disc = breakaway_run(step)
        toggles = int(np.count_nonzero(np.diff(flags.astype(int))))
        assert toggles == 1 and not flags[-1], f"step {step}: stuck flag toggled {toggles} times"
        every = int(round(step / fine))
        errors[step] = float(np.max(np.abs(disc - ref_disc[every - 1::every])))
    # the break instant is located inside the step: no O(1) error left from re-sticking
    # (the flickering kernel left 0.08-0.16 rad/s here); halving the step shrinks it
    assert errors[2.5e-4] < 1e-3, errors
    assert errors[1.25e-4] < 0.5 * errors[2.5e-4], errors


def test_a_slip_that_enters_the_band_is_published_stuck_at_that_sample():
    # gamma 8: the slip enters the band on the last integration step of a period; the sample
    # at that instant is stuck with the speeds merged (it was published slipping at 0.069
    # rad/s, inside the band, and stuck one sample later)
    from clutch_sim.closed_loop import simulate

    trace = simulate("gamma_8").trace
    slip = trace["engine_speed"] - trace["clutch_speed"]
    stuck = trace["clutch_stuck"] > 0.5
    k = int(np.flatnonzero(~stuck)[-1]) + 1  # lock-up sample
    band = VehicleParams().stick_band
    assert abs(slip[k - 1]) >= band and slip[k] == 0.0 and stuck[k]
    assert not np.any((np.abs(slip) < band) & (slip != 0.0) & ~stuck & (trace["time"] > 0.5))


# ---------------------------------------------------------------- slip rate at lock-up
def test_slip_rate_at_lock_is_the_rate_of_the_last_slipping_step():
    # the clutch side in exact equilibrium (rolling uphill, capacity = the load it carries:
    # the driveline starts twisted to carry it) and no engine friction: the engine side is
    # one inertia under constant torques, so the slip falls linearly at (T_e - T_cap) / J_e
    v = VehicleParams(engine_damping=0.0, road_grade=0.05)
    clutch_speed = 80.0
    plant = Driveline(v, initial_engine_speed=100.0,
                      initial_vehicle_speed=clutch_speed / v.ratio * v.wheel_radius)
    capacity = float(v.load_torque_at_clutch(clutch_speed / v.ratio))
    engine_torque = capacity - 10.0
    expected = (engine_torque - capacity) / v.engine_inertia  # -50 rad/s^2
    assert np.isnan(plant.sample().slip_rate_at_lock)
    for _ in range(1000):
        plant.step(engine_torque, capacity)
        if plant.stuck[0]:
            break
        assert np.isnan(plant.slip_rate_at_lock[0]), "NaN until the clutch has stuck"
    assert plant.stuck[0]
    # it sticks at the first sample whose slip is inside the band: 20 rad/s of slip closing
    # at 50 rad/s^2 enters |slip| < DV at (20 - DV) / 50 s, published at that sample
    assert plant.time == pytest.approx((20.0 - v.stick_band) / 50.0, abs=1.01e-3)
    assert plant.sample().slip_rate_at_lock == pytest.approx(expected, rel=1e-9)


# ---------------------------------------------------------------- defaults change nothing
def test_default_realistic_knobs_keep_the_standard_launch():
    # the figures of the standard launch (the paper's controller) before the realistic
    # clutch and engine existed
    m = simulate("standard_launch", files=paper_files()).metrics
    assert m.t_lock == pytest.approx(1.525, abs=1e-9)
    assert m.engine_speed_min == pytest.approx(99.94565, abs=1e-5)
    assert m.dissipated_energy == pytest.approx(3318.52, abs=0.01)


# ---------------------------------------------------------------- realistic clutch (SPEC 4a)
def mu_formula(plant: PlantParams, friction_ratio: float, slip: float, temperature: float):
    """SPEC 4a, written out independently of the kernel."""
    mu_k = plant.mu_kinetic
    stribeck = ((friction_ratio - 1.0) * mu_k * np.exp(-(abs(slip) / plant.stribeck_speed) ** 2)
                if plant.stribeck_speed > 0 else 0.0)
    mu = (mu_k + stribeck + plant.friction_slope * abs(slip)) * (
        1.0 + plant.fade_coefficient * (temperature - plant.reference_temperature))
    return (1.0 + plant.friction_error) * max(mu, 0.0)


def test_slipping_clutch_transmits_with_the_actual_friction_coefficient():
    pp = PlantParams(stribeck_speed=30.0, friction_slope=-0.0004, fade_coefficient=-0.002,
                     reference_temperature=20.0, initial_temperature=150.0,
                     friction_error=-0.1)
    v = VehicleParams()
    plant = Driveline(v, plant=pp)  # engine at 100 rad/s, car at rest: slips throughout
    capacity = 20.0
    for k in range(1500):
        plant.step(40.0, capacity)
        if k % 100 == 0:
            s = plant.sample()
            assert not s.clutch_stuck and s.slip_speed > 5.0
            mu = mu_formula(pp, v.friction_ratio, s.slip_speed, s.plate_temperature)
            assert s.friction_coefficient == pytest.approx(mu, rel=1e-12)
            assert s.clutch_torque == pytest.approx(capacity * mu / pp.mu_kinetic, rel=1e-12)


def test_static_capacity_follows_the_actual_friction():
    # a stuck clutch breaks when the torque to stay stuck exceeds mu(0, T)/mu_k * T_cap:
    # 20 % less friction than believed and a fade of 10 % make it 0.8 * 0.9 * 1.2 * T_cap
    pp = PlantParams(friction_error=-0.2, fade_coefficient=-0.001, initial_temperature=120.0,
                     thermal_resistance=1e6)
    v = VehicleParams()
    plant = Driveline(v, plant=pp, initial_engine_speed=100.0,
                      initial_vehicle_speed=100.0 / v.ratio * v.wheel_radius)
    for _ in range(500):
        plant.step(60.0, 150.0)
    assert plant.stuck[0]
    capacity, torques, flags = 150.0, [], []
    for _ in range(3000):
        capacity = max(0.0, capacity - 0.05)
        plant.step(60.0, capacity)
        torques.append(float(plant.clutch_torque[0]))
        flags.append(bool(plant.stuck[0]))
    broke = flags.index(False)
    assert np.count_nonzero(np.diff(np.array(flags, dtype=int))) == 1
    static = (150.0 - 0.05 * broke) * 0.8 * (1.0 - 0.001 * 100.0) * v.friction_ratio
    assert torques[broke - 1] == pytest.approx(static, rel=2e-3)


def test_plate_temperature_closes_the_energy_balance_of_a_launch():
    # adiabatic plates: C_th * (T_end - T_0) must equal the energy the clutch dissipated,
    # integral of T_cl * slip over the trace (trapezoid at 1 kHz, independent of the kernel)
    run = simulate("standard_launch", plant_overrides={"clutch.thermal_resistance": 1e6})
    trace = run.trace
    dissipated = float(np.trapezoid(trace["clutch_torque"] * trace["slip_speed"], trace["time"]))
    heat = 3000.0 * (trace["plate_temperature"][-1] - trace["plate_temperature"][0])
    assert dissipated > 3000.0
    assert heat == pytest.approx(dissipated, rel=2e-3)


def test_plate_cools_to_ambient_with_its_time_constant():
    pp = PlantParams(thermal_capacity=100.0, thermal_resistance=0.01, ambient_temperature=20.0,
                     initial_temperature=120.0)
    plant = Driveline(VehicleParams(), plant=pp)
    for _ in range(2000):
        plant.step(3.0, 0.0)  # clutch open: no slip power
    expected = 20.0 + 100.0 * np.exp(-2.0 / (100.0 * 0.01))
    assert plant.plate_temperature[0] == pytest.approx(expected, abs=1e-8)


# ---------------------------------------------------------------- actuators and mismatch
def produced_torques(pp: PlantParams, demand: float, periods: int) -> np.ndarray:
    plant = Driveline(VehicleParams(), plant=pp)
    out = []
    for _ in range(periods):
        plant.step(demand, 0.0)
        out.append(plant.sample().engine_torque)
    return np.array(out)


def test_engine_torque_follows_the_demand_with_a_first_order_lag():
    torques = produced_torques(PlantParams(engine_torque_lag=0.04), 100.0, 200)
    time = 1e-3 * np.arange(1, 201)
    np.testing.assert_allclose(torques, 100.0 * (1.0 - np.exp(-time / 0.04)), atol=1e-9)


def test_engine_torque_error_and_offset_act_within_the_engine_limits():
    pp = PlantParams(engine_torque_error=0.1, engine_torque_offset=-2.0)
    assert produced_torques(pp, 50.0, 1)[0] == pytest.approx(1.1 * 50.0 - 2.0, abs=1e-12)
    assert produced_torques(pp, 149.0, 1)[0] == VehicleParams().engine_torque_max
    assert produced_torques(pp, 1.0, 1)[0] == VehicleParams().engine_torque_min


def applied_capacities(pp: PlantParams, commands) -> np.ndarray:
    plant = Driveline(VehicleParams(), plant=pp)
    out = []
    for command in commands:
        plant.step(50.0, command)
        out.append(plant.sample().clutch_capacity)
    return np.array(out)


def test_clutch_actuator_rate_limits_rise_and_fall():
    pp = PlantParams(clutch_rise_rate=200.0, clutch_fall_rate=400.0)
    commands = [100.0] * 700 + [0.0] * 400
    applied = applied_capacities(pp, commands)
    time = 1e-3 * np.arange(1, 1101)
    expected = np.where(time <= 0.7, np.minimum(200.0 * time, 100.0),
                        np.maximum(100.0 - 400.0 * (time - 0.7), 0.0))
    np.testing.assert_allclose(applied, expected, atol=1e-9)


def test_clutch_actuator_lag_and_the_lag_fault_add_up():
    # clutch.actuator_lag 30 ms plus faults.actuator_lag 20 ms: one 50 ms first-order lag
    pp = PlantParams(clutch_actuator_lag=0.03, actuator_lag=0.02, clutch_torque_offset=5.0)
    applied = applied_capacities(pp, [40.0] * 300)
    time = 1e-3 * np.arange(1, 301)
    np.testing.assert_allclose(applied, 45.0 * (1.0 - np.exp(-time / 0.05)), atol=1e-9)


# ---------------------------------------------------------------- judder from the physics
def first_mode(v: VehicleParams, friction_damping: float) -> tuple[float, float]:
    """Frequency (Hz) and growth rate (1/s) of the lowest oscillatory mode of the slipping
    driveline linearised about a slip > 0: T_cl = const + friction_damping * (w_e - w_c)."""
    je, jc, jg, jw, i = (v.engine_inertia, v.clutch_inertia, v.gearbox_inertia,
                         v.vehicle_inertia, v.ratio)
    k1, c1, k2, c2 = (v.damper_stiffness, v.damper_damping, v.driveshaft_stiffness,
                      v.driveshaft_damping)
    cf, be = friction_damping, v.engine_damping
    a = np.array([  # states w_e, w_c, phi_c - phi_g, w_g, phi_g/i - phi_w, w_w
        [-(be + cf) / je, cf / je, 0, 0, 0, 0],
        [cf / jc, -(cf + c1) / jc, -k1 / jc, c1 / jc, 0, 0],
        [0, 1, 0, -1, 0, 0],
        [0, c1 / jg, k1 / jg, -(c1 + c2 / i**2) / jg, -k2 / (i * jg), c2 / (i * jg)],
        [0, 0, 0, 1 / i, 0, -1],
        [0, 0, 0, c2 / (i * jw), k2 / jw, -c2 / jw],
    ])
    eig = np.linalg.eigvals(a)
    oscillating = eig[np.abs(eig.imag) > 1e-6]
    low = oscillating[np.argmin(np.abs(oscillating.imag))]
    return abs(low.imag) / (2 * np.pi), low.real


def wheel_speed_peak(trace) -> tuple[float, float]:
    """Largest 5-15 Hz component (Hz, rad/s) of the wheel speed while the clutch slips."""
    stuck = trace["clutch_stuck"] > 0.5
    end = int(np.argmax(stuck)) if stuck.any() else len(stuck)
    time, wheel = trace["time"][:end], trace["wheel_speed"][:end]
    wheel = wheel - np.polyval(np.polyfit(time, wheel, 3), time)  # the car's acceleration
    window = np.hanning(len(wheel))
    n = 16 * len(wheel)  # zero padding: a finer grid to read the peak from
    amplitude = np.abs(np.fft.rfft(wheel * window, n)) * 2 / window.sum()
    freq = np.fft.rfftfreq(n, time[1] - time[0])
    band = (freq >= 5.0) & (freq <= 15.0)
    k = int(np.argmax(np.where(band, amplitude, 0.0)))
    return float(freq[k]), float(amplitude[k])


def test_negative_friction_slope_makes_the_open_loop_take_up_judder_at_the_first_mode():
    scenario = load_scenario("judder")
    base = scenario.params("clutch_plant")
    slip0 = 100.0 - base["initial_vehicle_speed"] / 0.3 * VehicleParams().ratio  # 25 rad/s
    mu_k = base["clutch.mu_kinetic"]
    transmitted = scenario.open_loop["clutch_torque"] * (
        mu_k + base["clutch.friction_slope"] * slip0) / mu_k
    peaks = {}
    for slope in (-0.003, 0.0, 0.003):  # the same take-up: same torque at the start
        values = {**base, "clutch.friction_slope": slope}
        capacity = transmitted * mu_k / (mu_k + slope * slip0)
        batch = simulate_batch([values], None, scenario.duration, open_loop={
            "engine_torque": scenario.open_loop["engine_torque"], "clutch_torque": capacity})
        trace = {k: (v if v.ndim == 1 else v[0]) for k, v in batch.items()}
        peaks[slope] = wheel_speed_peak(trace)
        if slope < 0:
            frequency, growth = first_mode(VehicleParams(road_grade=0.1),
                                           capacity * slope / mu_k)
    assert growth > 0.0, "the negative slope must destabilise the first mode"
    assert peaks[-0.003][0] == pytest.approx(frequency, abs=0.3), (peaks, frequency)
    assert 7.0 < frequency < 7.8  # README: the first mode of this model, ~7.4 Hz
    assert peaks[0.0][1] < 0.01 * peaks[-0.003][1], peaks
    assert peaks[0.003][1] < 0.01 * peaks[-0.003][1], peaks


def test_kernel_refuses_arrays_of_an_older_layout():
    # compiled code would read and write past a short array silently
    plant = Driveline(VehicleParams())
    x, status, out = plant.x[0].copy(), plant.status[0].copy(), plant.out[0].copy()
    with pytest.raises(ValueError, match="N_STATES"):
        advance_rig(x, status[:3].copy(), 50.0, 20.0, plant.params[0], 2.5e-4, 4, out)
    with pytest.raises(ValueError, match="KERNEL_FIELDS"):
        advance_rig(x, status, 50.0, 20.0, plant.params[0][:23].copy(), 2.5e-4, 4, out)
