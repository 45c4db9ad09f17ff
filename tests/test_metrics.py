"""Launch metrics on cases whose answer is known, and the standard launch a second way.

Synthetic traces carry exactly the signals a plant or a bag gives (``interface.STATE_LABELS``);
the vehicle-side ones are built from an analytic motion through the wheel balance
J_w dω_w/dt = T_w − r_w F_road(ω_w), so their acceleration and jerk are known in closed form.
The standard launch is re-run through the raw plant kernel stepped one integration step at a
time with the recorded commands: the kernel's own last slipping step, its wheel speed at
0.25 ms and its slip power are the independent references.
"""

from __future__ import annotations

import numpy as np
import pytest
from references import slipping_first_mode

from clutch_analysis.metrics import (
    JUDDER_FLOOR,
    PERCEPTION_ACCELERATION,
    SLIP_RATE_FROM_PLANT,
    SLIP_RATE_FROM_SAMPLES,
    format_metrics,
    launch_metrics,
    vehicle_acceleration,
)
from clutch_msgs_config.config import paper_files
from clutch_msgs_config.vehicle import VehicleParams, minimum_lock_time
from clutch_plant.driveline import N_OUT, STATUS, Driveline, P, X, advance_rig
from clutch_sim.closed_loop import simulate

ENGINE, CLUTCH, DAMPER, GEARBOX, SHAFT, WHEEL = (
    X.engine_speed, X.clutch_speed, X.damper_twist, X.gearbox_speed, X.shaft_twist, X.wheel_speed)
STUCK, P_DV = STATUS.clutch_stuck, P.stick_band

DT = 1e-3
VEHICLE = VehicleParams()
R_W = VEHICLE.wheel_radius


def make_trace(time: np.ndarray, slip: np.ndarray, *, wheel_speed: np.ndarray | None = None,
               wheel_accel: np.ndarray | None = None, clutch_torque: float = 50.0,
               **extra: np.ndarray) -> dict[str, np.ndarray]:
    """A plant-like trace: engine at 100 rad/s, the given slip (stuck where it is 0), and a
    wheel torque that makes the wheel follow ``wheel_speed`` with ``wheel_accel`` (rad/s^2)."""
    if wheel_speed is None:
        wheel_speed = np.zeros_like(time)
        wheel_accel = np.zeros_like(time)
    trace = {
        "time": time, "engine_speed": np.full_like(time, 100.0), "clutch_speed": 100.0 - slip,
        "slip_speed": slip, "wheel_speed": wheel_speed,
        "wheel_torque": VEHICLE.vehicle_inertia * wheel_accel
        + VEHICLE.road_load_torque(wheel_speed),
        "clutch_torque": np.where(slip != 0.0, clutch_torque, 0.0),
        "clutch_stuck": (slip == 0.0).astype(float),
        "engine_stalled": np.zeros_like(time),
    }
    trace.update(extra)
    return trace


def linear_slip(time: np.ndarray, t_lock: float, slip0: float = 100.0) -> np.ndarray:
    """Slip closing at the constant rate -slip0/t_lock, stuck (0) from t_lock on."""
    return np.where(time < t_lock - 1e-9, slip0 * (1.0 - time / t_lock), 0.0)


def times(duration: float) -> np.ndarray:
    return np.arange(int(round(duration / DT)) + 1) * DT


# --- slip rate at lock-up and lurch


def test_slip_rate_comes_from_the_plant_field_at_the_lock_up_sample():
    t = times(2.0)
    field = np.where(t >= 1.5 - 1e-9, -37.0, np.nan)  # NaN until the clutch has stuck
    m = launch_metrics(make_trace(t, linear_slip(t, 1.5), slip_rate_at_lock=field))
    assert m.t_lock == pytest.approx(1.5)
    assert m.slip_rate_at_lock == -37.0  # not the -66.7 the samples show
    assert m.slip_rate_source == SLIP_RATE_FROM_PLANT


def test_slip_rate_without_the_field_is_the_last_slipping_sample_interval():
    # slip closes at -10 rad/s^2 for 1.5 s, then at -150 rad/s^2 over its last 8 ms
    t = times(2.0)
    knee, slip_at_knee = 1.5, 1.2
    slip = np.where(t <= knee, slip_at_knee + 10.0 * (knee - t),
                    slip_at_knee - 150.0 * (t - knee))
    slip[slip < 1e-6] = 0.0  # stuck from 1.508 s
    m = launch_metrics(make_trace(t, slip))
    assert m.slip_rate_at_lock == pytest.approx(-150.0, rel=1e-9)
    assert m.slip_rate_source == SLIP_RATE_FROM_SAMPLES
    # a 20 ms fit over the approach would report a fraction of the true rate
    k = int(np.flatnonzero(slip == 0.0)[0])
    fit = np.polyfit(t[k - 20:k], slip[k - 20:k], 1)[0]
    assert abs(fit) < 0.7 * 150.0


def test_a_stale_field_value_falls_back_to_the_samples():
    t = times(2.0)
    m = launch_metrics(make_trace(t, linear_slip(t, 1.5), slip_rate_at_lock=np.full_like(
        t, np.nan)))
    assert m.slip_rate_at_lock == pytest.approx(-100.0 / 1.5, rel=1e-9)
    assert m.slip_rate_source == SLIP_RATE_FROM_SAMPLES


def test_lurch_is_spec_formula_and_the_bound_is_the_perception_step():
    t = times(2.0)
    m = launch_metrics(make_trace(t, linear_slip(t, 1.5)))
    je, j1 = VEHICLE.engine_inertia, VEHICLE.reflected_inertia
    assert m.lurch == pytest.approx(je * (100.0 / 1.5) / (je + j1), rel=1e-9)
    # C is the 0.063 m/s^2 vehicle step seen through the rigid first-gear driveline
    assert m.lurch_bound == pytest.approx(0.063 * 3.5 * 3.9 / 0.3, rel=1e-12)
    assert m.lurch_bound * R_W / VEHICLE.ratio == pytest.approx(PERCEPTION_ACCELERATION)
    assert m.no_lurch is False


def test_a_gentle_lock_up_meets_the_no_lurch_bound():
    t = times(12.0)
    m = launch_metrics(make_trace(t, linear_slip(t, 11.0, slip0=10.0)))  # -0.91 rad/s^2
    assert m.lurch < m.lurch_bound
    assert m.no_lurch is True


def test_the_bound_tightens_in_a_higher_gear():
    t = times(2.0)
    fifth = VehicleParams(gear=5)
    m = launch_metrics(make_trace(t, linear_slip(t, 1.5)), fifth)
    assert m.lurch_bound == pytest.approx(0.063 * 0.8 * 3.9 / 0.3, rel=1e-12)


def test_the_lock_up_time_bound_is_the_gears_and_the_text_judges_the_run_against_it():
    """First gear keeps 3 s; fifth gear's bound is twice its physics floor (about 15.8 s, so
    a 1.5 s lock-up is within it); a gear that cannot launch the car has none."""
    t = times(2.0)
    trace = make_trace(t, linear_slip(t, 1.5))
    first = launch_metrics(trace)
    assert first.t_lock_bound == 3.0
    fifth = launch_metrics(trace, VehicleParams(gear=5), engine_speed_min=80.0)
    assert fifth.t_lock_bound == 2.0 * minimum_lock_time(VehicleParams(gear=5), 80.0) > 12.0
    assert "(locked within it)" in format_metrics(fifth)
    stuck_car = launch_metrics(trace, VehicleParams(gear=5, mass=2000.0, road_grade=0.12))
    assert stuck_car.t_lock_bound is None
    never = launch_metrics(make_trace(t, 50.0 - 10.0 * t))
    assert "(not locked within it)" in format_metrics(never)


# --- runs that do not lock, runs that stall


def test_a_run_that_never_locks_has_no_lock_up_figures():
    t = times(2.0)
    m = launch_metrics(make_trace(t, 50.0 - 10.0 * t))
    assert (m.locked, m.t_lock, m.slip_rate_at_lock, m.slip_rate_source) == \
        (False, None, None, None)
    assert (m.lurch, m.lurch_bound, m.no_lurch, m.jerk_at_lock, m.accel_peak_to_peak) == \
        (None, None, None, None, None)
    assert "n/a" in format_metrics(m)


def test_a_stall_is_reported_with_a_negative_margin():
    t = times(1.0)
    engine = 100.0 - 80.0 * t  # through 90 (no-kill bound) and 50 (stall speed)
    trace = make_trace(t, engine.copy())
    trace.update(engine_speed=engine, clutch_speed=np.zeros_like(t),
                 engine_stalled=(engine < 50.0).astype(float))
    m = launch_metrics(trace)
    assert m.stalled and not m.locked
    assert m.engine_speed_min == pytest.approx(20.0)
    assert m.stall_margin == pytest.approx(-70.0)
    assert "below the no-kill bound" in format_metrics(m)


# --- energy, temperature


def test_dissipated_energy_and_peak_power_of_a_linear_slip():
    t = times(2.0)
    m = launch_metrics(make_trace(t, linear_slip(t, 1.0), clutch_torque=50.0))
    assert m.dissipated_energy == pytest.approx(50.0 * 100.0 * 1.0 / 2.0, rel=1e-3)
    assert m.peak_slip_power == pytest.approx(5000.0)


def test_peak_plate_temperature_when_the_trace_has_it():
    t = times(2.0)
    slip = linear_slip(t, 1.5)
    temperature = 25.0 + 60.0 * np.sin(np.pi * t / 2.0)  # 85 degC at 1 s
    assert launch_metrics(make_trace(t, slip, plate_temperature=temperature)) \
        .peak_plate_temperature == pytest.approx(85.0)
    assert launch_metrics(make_trace(t, slip)).peak_plate_temperature is None


# --- vehicle jerk and acceleration


def test_cubic_vehicle_position_has_its_constant_jerk():
    # x = c t^3: v = 3 c t^2, a = 6 c t, jerk = 6 c, from the wheel torque and from the speed
    c = 0.4
    t = times(2.0)
    wheel, accel = 3 * c * t**2 / R_W, 6 * c * t / R_W
    trace = make_trace(t, linear_slip(t, 1.5), wheel_speed=wheel, wheel_accel=accel)
    m = launch_metrics(trace)
    assert (m.peak_jerk, m.jerk_at_lock) == (pytest.approx(6 * c, rel=1e-6),) * 2
    del trace["wheel_torque"]
    assert launch_metrics(trace).peak_jerk == pytest.approx(6 * c, rel=1e-6)


def test_jerk_at_lock_up_and_peak_jerk_are_reported_apart():
    # a jerk pulse J sin^2 peaking at 0.6 s mid-engagement, a gentle 0.5 m/s^3 around lock-up
    t = times(3.0)
    pulse_start, width, peak = 0.4, 0.4, 12.0
    s = np.clip(t - pulse_start, 0.0, width)
    accel = peak * (s / 2.0 - width / (4 * np.pi) * np.sin(2 * np.pi * s / width))
    accel = accel + 0.5 * np.clip(t - 1.3, 0.0, 0.5)  # jerk 0.5 on [1.3, 1.8]
    speed = np.concatenate([[0.0], np.cumsum(0.5 * (accel[1:] + accel[:-1]) * DT)])
    m = launch_metrics(make_trace(t, linear_slip(t, 1.5), wheel_speed=speed / R_W,
                                  wheel_accel=accel / R_W))
    assert m.peak_jerk == pytest.approx(peak, rel=1e-4)
    assert m.peak_jerk_time == pytest.approx(pulse_start + width / 2.0, abs=DT)
    assert m.jerk_at_lock == pytest.approx(0.5, rel=1e-6)


def test_acceleration_peak_to_peak_after_lock_up():
    t = times(3.0)
    t_lock, amplitude, f = 1.5, 0.2, 2.5  # 2.5 Hz: crests fall on samples
    after = np.clip(t - t_lock, 0.0, None)
    accel = 1.0 + np.where(t >= t_lock, amplitude * np.sin(2 * np.pi * f * after), 0.0)
    speed = np.concatenate([[0.0], np.cumsum(0.5 * (accel[1:] + accel[:-1]) * DT)])
    m = launch_metrics(make_trace(t, linear_slip(t, t_lock), wheel_speed=speed / R_W,
                                  wheel_accel=accel / R_W))
    assert m.accel_peak_to_peak == pytest.approx(2 * amplitude, rel=1e-9)


# --- judder


def judder_trace(frequency: float, amplitude: float) -> dict[str, np.ndarray]:
    """Slip for 1.5 s while the wheel speed carries A sin(2 pi f t) on a smooth launch."""
    t = times(2.0)
    w = 2 * np.pi * frequency
    wheel = 0.5 * t**2 + 2.0 * t + amplitude * np.sin(w * t)
    accel = t + 2.0 + amplitude * w * np.cos(w * t)
    return make_trace(t, linear_slip(t, 1.5), wheel_speed=wheel, wheel_accel=accel)


@pytest.mark.parametrize("frequency", [6.3, 8.0, 12.7])
def test_judder_frequency_and_amplitude_of_a_sinusoid(frequency):
    m = launch_metrics(judder_trace(frequency, 0.02))
    assert m.judder_frequency == pytest.approx(frequency, abs=0.1)
    assert m.judder_amplitude == pytest.approx(0.02, rel=0.02)
    assert m.judder_acceleration == pytest.approx(0.02 * 2 * np.pi * frequency * R_W, rel=0.02)


def test_judder_is_measured_during_slip_not_over_stuck_intervals():
    # 8 Hz while slipping; a stuck interval in the middle carries a larger 12 Hz motion: the
    # spectrum is taken over slipping samples only (judder is an oscillation during slip)
    trace = judder_trace(8.0, 0.02)
    t = trace["time"]
    stuck_part = (t >= 1.1) & (t < 1.4)
    w12 = 2 * np.pi * 12.0
    wheel = trace["wheel_speed"] + np.where(stuck_part, 0.2 * np.sin(w12 * (t - 1.1)), 0.0)
    accel = (t + 2.0 + 0.02 * 2 * np.pi * 8.0 * np.cos(2 * np.pi * 8.0 * t)
             + np.where(stuck_part, 0.2 * w12 * np.cos(w12 * (t - 1.1)), 0.0))
    slip = np.where(stuck_part, 0.0, trace["slip_speed"])
    m = launch_metrics(make_trace(t, slip, wheel_speed=wheel, wheel_accel=accel))
    assert m.judder_frequency == pytest.approx(8.0, abs=0.15)
    assert m.judder_amplitude == pytest.approx(0.02, rel=0.05)


def test_judder_from_the_wheel_speed_alone():
    trace = judder_trace(8.0, 0.02)
    del trace["wheel_torque"]
    m = launch_metrics(trace)
    assert m.judder_frequency == pytest.approx(8.0, abs=0.1)
    assert m.judder_amplitude == pytest.approx(0.02, rel=0.02)


def test_dust_level_oscillation_reports_no_judder_frequency():
    m = launch_metrics(judder_trace(5.2, 1e-5))  # the 1e-5 rad/s peaks of gears 3-5
    assert m.judder_frequency is None
    assert m.judder_amplitude == pytest.approx(1e-5, rel=0.05)  # still shown, not hidden
    assert "floor" in format_metrics(m)


@pytest.mark.parametrize("factor, reported", [(0.7, False), (1.3, True)])
def test_the_judder_floor_is_the_perceptible_vehicle_acceleration(factor, reported):
    amplitude = factor * JUDDER_FLOOR / (2 * np.pi * 8.0 * R_W)
    m = launch_metrics(judder_trace(8.0, amplitude))
    assert (m.judder_frequency is not None) is reported


# --- the standard launch, checked against the raw plant kernel stepped by hand


@pytest.fixture(scope="module")
def standard_launch():
    """The offline standard launch (the paper's controller, whose figures the tests below
    name) and the same run re-stepped one RK4 step at a time."""
    run = simulate("standard_launch", files=paper_files())
    trace = run.trace
    vehicle = VehicleParams.from_values(run.plant_values)
    plant = Driveline(vehicle, initial_engine_speed=run.plant_values["initial_engine_speed"])
    x, status, out = plant.x[0].copy(), plant.status[0].copy(), np.zeros(N_OUT)
    h, substeps, p = plant.integration_step, plant.substeps, vehicle.as_array()
    je, jc = vehicle.engine_inertia, vehicle.clutch_inertia
    p_free = p.copy()
    p_free[P_DV] = 1e-300
    samples, steps, energy = [x.copy()], [], 0.0
    for k in range(len(trace["time"]) - 1):
        capacity = min(max(trace["clutch_torque_cmd"][k], 0.0), vehicle.clutch_torque_max)
        for _ in range(substeps):
            before = x[ENGINE] - x[CLUTCH]
            was_stuck = status[STUCK] > 0.5
            # the same step on a copy whose band DV is ~0 (it cannot stick by entering the
            # band): where it ends is where the step ends before any merge
            free_x, free_status = x.copy(), status.copy()
            advance_rig(free_x, free_status, trace["engine_torque_cmd"][k],
                        trace["clutch_torque_cmd"][k], p_free, h, 1, out)
            advance_rig(x, status, trace["engine_torque_cmd"][k], trace["clutch_torque_cmd"][k],
                        p, h, 1, out)
            merged_at_end = (status[STUCK] > 0.5 and not was_stuck and np.isclose(
                x[ENGINE], (je * free_x[ENGINE] + jc * free_x[CLUTCH]) / (je + jc),
                rtol=0.0, atol=1e-12))
            after = free_x[ENGINE] - free_x[CLUTCH] if merged_at_end else x[ENGINE] - x[CLUTCH]
            if not was_stuck:
                energy += capacity * abs(before + after) / 2.0 * h
            steps.append((before, after, was_stuck, status[STUCK] > 0.5, merged_at_end,
                          x[WHEEL]))
        samples.append(x.copy())
    states = np.array(samples)
    assert np.array_equal(states[:, ENGINE], trace["engine_speed"])  # the same run
    before, after, was_stuck, stuck, at_end, wheel = (np.array(c)
                                                      for c in zip(*steps, strict=True))
    # the last slipping step: the one that ended in the merge (the merge at its end), or the
    # one before a step that merged at its start
    final = int(np.flatnonzero(~was_stuck & stuck)[-1])
    last_slipping = final if at_end[final] else final - 1
    # vehicle jerk by hand from the states: d/dt of r_w (T_w - road)/J_w
    ratio, vw = vehicle.ratio, states[:, WHEEL]
    t1 = vehicle.damper_stiffness * states[:, DAMPER] + vehicle.damper_damping * (
        states[:, CLUTCH] - states[:, GEARBOX])
    tw = vehicle.driveshaft_stiffness * states[:, SHAFT] + vehicle.driveshaft_damping * (
        states[:, GEARBOX] / ratio - vw)
    wheel_accel = (tw - vehicle.road_load_torque(vw)) / vehicle.vehicle_inertia
    gearbox_accel = (t1 - tw / ratio) / vehicle.gearbox_inertia
    d_road = (vehicle.road_load_torque(vw + 1e-6) - vehicle.road_load_torque(vw - 1e-6)) / 2e-6
    d_tw = vehicle.driveshaft_stiffness * (states[:, GEARBOX] / ratio - vw) \
        + vehicle.driveshaft_damping * (gearbox_accel / ratio - wheel_accel)
    return {
        "run": run, "vehicle": vehicle,
        "last_step_rate": (after[last_slipping] - before[last_slipping]) / h,
        "wheel_fine": np.concatenate([[states[0, WHEEL]], wheel]), "h": h,
        "substeps": substeps, "energy": energy,
        "jerk": vehicle.wheel_radius * (d_tw - d_road * wheel_accel) / vehicle.vehicle_inertia,
    }


def without_plant_field(trace: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    return {k: v for k, v in trace.items() if k != "slip_rate_at_lock"}


def test_standard_launch_plant_field_is_the_kernels_last_slipping_step(standard_launch):
    run, rate = standard_launch["run"], standard_launch["last_step_rate"]
    trace = dict(run.trace)
    if "slip_rate_at_lock" not in trace:  # no plant field: make it as the plant does
        k_lock = int(round(run.metrics.t_lock / DT))
        trace["slip_rate_at_lock"] = np.where(np.arange(len(trace["time"])) >= k_lock, rate,
                                              np.nan)
    m = launch_metrics(trace, standard_launch["vehicle"])
    assert m.slip_rate_source == SLIP_RATE_FROM_PLANT
    assert m.slip_rate_at_lock == pytest.approx(rate, rel=1e-9)
    assert rate == pytest.approx(-156.8, abs=0.5)  # the slip closes fast in its last step
    assert m.no_lurch is False


def test_standard_launch_fallback_is_the_kernels_last_whole_slipping_period(standard_launch):
    run = standard_launch["run"]
    trace = without_plant_field(run.trace)
    m = launch_metrics(trace, standard_launch["vehicle"])
    k_lock = int(round(m.t_lock / DT))
    assert m.slip_rate_source == SLIP_RATE_FROM_SAMPLES
    assert not trace["clutch_stuck"][k_lock - 2:k_lock].any()
    slip = trace["engine_speed"] - trace["clutch_speed"]
    assert m.slip_rate_at_lock == pytest.approx((slip[k_lock - 1] - slip[k_lock - 2]) / DT)
    # the mean over the kernel's 4 steps of that period; the capacity step inside the final,
    # partial period (+0.5 N*m at 1.524 s) shows only in the plant's own figure
    assert m.slip_rate_at_lock == pytest.approx(-114.7, abs=0.5)
    assert m.no_lurch is False


def test_standard_launch_fails_no_lurch_which_the_old_20ms_fit_hid(standard_launch):
    trace, vehicle = without_plant_field(standard_launch["run"].trace), standard_launch["vehicle"]
    m = launch_metrics(trace, vehicle)
    k_lock = int(round(m.t_lock / DT))
    slip = trace["engine_speed"] - trace["clutch_speed"]
    window = slice(k_lock - 20, k_lock)
    fit = np.polyfit(trace["time"][window], slip[window], 1)[0]
    je, j1 = vehicle.engine_inertia, vehicle.reflected_inertia
    assert fit == pytest.approx(-10.5, abs=0.1)
    assert je * abs(fit) / (je + j1) < m.lurch_bound  # the fit would pass the bound
    assert m.lurch > 9 * m.lurch_bound and m.no_lurch is False


def test_standard_launch_acceleration_equals_the_kernels_wheel_speed_slope(standard_launch):
    run, wheel, n, h = (standard_launch[k] for k in ("run", "wheel_fine", "substeps", "h"))
    accel = vehicle_acceleration(run.trace, standard_launch["vehicle"])
    k = np.arange(1, len(accel) - 1)
    by_steps = standard_launch["vehicle"].wheel_radius * (wheel[k * n + 1] - wheel[k * n - 1]) \
        / (2 * h)
    assert np.max(np.abs(accel[k] - by_steps)) < 2e-5  # m/s^2, of up to 3.5 m/s^2


def test_standard_launch_jerk_equals_the_analytic_jerk_of_the_states(standard_launch):
    m, jerk = standard_launch["run"].metrics, np.abs(standard_launch["jerk"])
    k_peak = int(np.argmax(jerk))
    assert m.peak_jerk == pytest.approx(jerk[k_peak], rel=1e-3)
    assert m.peak_jerk_time == pytest.approx(k_peak * DT)
    assert m.peak_jerk_time == pytest.approx(0.935, abs=0.002)  # mid-engagement, not lock-up
    k_lock = int(round(m.t_lock / DT))
    assert m.jerk_at_lock == pytest.approx(np.max(jerk[k_lock - 50:k_lock + 51]), rel=1e-3)
    assert m.jerk_at_lock < 0.1 * m.peak_jerk


def test_standard_launch_energy_equals_the_kernels_slip_power_integral(standard_launch):
    m = standard_launch["run"].metrics
    # trapezoid over 1 ms samples against the per-step integral: the capacity steps at every
    # sample, which the sampled torque shows one sample late (0.09 %)
    assert m.dissipated_energy == pytest.approx(standard_launch["energy"], rel=2e-3)
    assert m.dissipated_energy == pytest.approx(3320.0, rel=0.01)  # a launch's ~3.3 kJ


def test_standard_launch_torque_step_at_lock_up_is_far_below_the_rigid_model(standard_launch):
    # the docstring's caveat: Δ stands for J_1 Δ of torque step; the plant's step is J_c-sized
    run, vehicle = standard_launch["run"], standard_launch["vehicle"]
    m, trace = launch_metrics(without_plant_field(run.trace), vehicle), run.trace
    k_lock = int(round(m.t_lock / DT))
    step = trace["clutch_torque"][k_lock] - trace["clutch_capacity"][k_lock]  # stick - slip
    assert step == pytest.approx(-1.3, abs=0.05)
    assert abs(step) < 0.1 * vehicle.reflected_inertia * m.lurch
    assert m.lurch * vehicle.wheel_radius / vehicle.ratio == pytest.approx(0.61, abs=0.01)


# --- judder on the plant itself

def test_open_loop_judder_is_the_slipping_drivelines_first_mode():
    # a lightly damped driveshaft (c2 = 5) judders while a fixed clutch torque slips
    run = simulate("open_loop_engage", plant_overrides={"vehicle.driveshaft_damping": 5.0})
    mode = slipping_first_mode(VehicleParams.from_values(run.plant_values))
    assert mode == pytest.approx(7.455, abs=0.01)
    assert run.metrics.judder_frequency == pytest.approx(mode, abs=0.13)  # FFT grid 0.12 Hz
    assert run.metrics.judder_acceleration > 10 * JUDDER_FLOOR


def test_a_smooth_third_gear_launch_reports_no_judder_frequency():
    # sub-perceptible spectral bumps in gears 3-5 are not judder
    run = simulate("standard_launch", plant_overrides={"vehicle.gear": 3}, duration=4.5)
    assert run.metrics.locked
    assert run.metrics.judder_frequency is None
    assert run.metrics.judder_acceleration < 0.1 * JUDDER_FLOOR


def test_a_stick_that_breaks_free_again_counts_against_no_lurch():
    # stick-slip (found by an independent check on the realistic scenario): the disc sticks
    # at -400 rad/s^2 at 0.5 s, slips again, then locks gently at 11 s; lock-up's lurch alone
    # would pass the launch
    t = times(12.0)
    slip = linear_slip(t, 11.0, slip0=10.0)
    slip[(t >= 0.5 - 1e-9) & (t < 0.6 - 1e-9)] = 0.0
    field = np.full_like(t, np.nan)
    field[t >= 0.5 - 1e-9] = -400.0
    field[t >= 11.0 - 1e-9] = -0.91
    m = launch_metrics(make_trace(t, slip, slip_rate_at_lock=field))
    je, j1 = VEHICLE.engine_inertia, VEHICLE.reflected_inertia
    assert m.stick_events == 2 and m.t_lock == pytest.approx(11.0)
    assert m.lurch == pytest.approx(je * 0.91 / (je + j1)) and m.lurch < m.lurch_bound
    assert m.worst_lurch == pytest.approx(je * 400.0 / (je + j1))
    assert m.worst_lurch_time == pytest.approx(0.5)
    assert m.no_lurch is False
    assert "(stick-slip: 1 broke free again)" in format_metrics(m)


def test_one_stick_is_lock_up_and_its_lurch_is_the_worst():
    t = times(12.0)
    m = launch_metrics(make_trace(t, linear_slip(t, 11.0, slip0=10.0)))
    assert m.stick_events == 1 and m.worst_lurch == m.lurch and m.no_lurch is True


def _quantised_run(step: float) -> dict:
    """The standard launch's trace without the plant's slip-rate column, its speeds rounded
    to ``step`` rad/s as a bus carries them."""
    trace = dict(simulate("standard_launch").trace)
    trace.pop("slip_rate_at_lock")
    for name in ("engine_speed", "clutch_speed"):
        trace[name] = np.round(trace[name] / step) * step
    return trace


def test_a_slip_rate_the_speeds_steps_cannot_resolve_is_no_estimate():
    # 0.02 rad/s (the rig's DBC) resolves 20 rad/s^2 over one sample, the slip closes at ~5
    m = launch_metrics(_quantised_run(0.02))
    assert m.t_lock == pytest.approx(1.782)
    assert m.slip_rate_at_lock is None and m.lurch is None and m.no_lurch is None
    assert "steps of 0.02 rad/s" in m.slip_rate_source
    assert "not resolved" in format_metrics(m)


def test_a_slip_rate_fine_steps_resolve_is_measured():
    exact = launch_metrics(_quantised_run(1e-12)).slip_rate_at_lock
    fine = launch_metrics(_quantised_run(1e-4))
    assert fine.slip_rate_source == SLIP_RATE_FROM_SAMPLES
    assert fine.slip_rate_at_lock == pytest.approx(exact, rel=0.1)
