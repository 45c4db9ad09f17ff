"""``batch_launch_metrics`` gives every run of a batch the figures ``launch_metrics`` gives its
trace alone, bit for bit, on every field: simulated batches (scenarios, gears, presets, sensor
and actuator faults, stick-slip, never locking, stalls) and measured-like traces (quantised
slip, no plant columns, NaNs, uneven sampling)."""

from __future__ import annotations

import numpy as np
import pytest

from clutch_analysis.batch_metrics import batch_launch_metrics
from clutch_analysis.metrics import launch_metrics
from clutch_msgs_config.config import load_scenario, paper_files
from clutch_msgs_config.interface import CONTROLLER_NODE, PLANT_NODE
from clutch_msgs_config.vehicle import VehicleParams
from clutch_sim.closed_loop import simulate_batch
from clutch_sim.sweep import METRIC_SIGNALS, chunk_metrics

DURATION = 3.0  # s per simulated run

# (scenario, parameter files, plant overrides): one closed-loop batch
CLOSED_LOOP = (
    ("standard_launch", None, {}),
    ("standard_launch", None, {"vehicle.gear": 2}),
    ("standard_launch", None, {"vehicle.gear": 5}),  # does not lock in 3 s
    ("hill_start", None, {}),                        # stick-slip, judder
    ("realistic", None, {}),
    ("standard_launch", "paper", {}),
    ("standard_launch", None, {"faults.noise.engine_speed": 0.3, "faults.noise.clutch_speed": 0.3,
                               "faults.actuator_lag": 0.03, "faults.sensor_delay": 0.02}),
    ("standard_launch", None, {"faults.actuator_offset.clutch": 120.0}),
    ("standard_launch", None, {"faults.friction_error": 0.3,
                               "faults.actuator_offset.engine": -10.0}),
    ("standard_launch", None, {"vehicle.mass": 2500.0, "vehicle.road_grade": 0.2}),  # no lock
)


def _same(batch, per_run) -> None:
    """Every field equal, floats bit for bit (repr round-trips a float; NaN equals NaN)."""
    for r, (b, one) in enumerate(zip(batch, per_run, strict=True)):
        for key, value in one.as_dict().items():
            assert repr(b.as_dict()[key]) == repr(value), f"run {r}: {key}"


def _per_run(trace, vehicles, bounds, **kwargs):
    return [launch_metrics({k: (v if np.ndim(v) == 1 else v[r]) for k, v in trace.items()},
                           vehicles[r], engine_speed_min=bounds[r], **kwargs)
            for r in range(len(vehicles))]


def _values(cases):
    plants, controllers = [], []
    for name, files, overrides in cases:
        values = load_scenario(name).resolve(paper_files() if files else None,
                                             {PLANT_NODE: overrides, CONTROLLER_NODE: {}})
        plants.append(values[PLANT_NODE])
        controllers.append(values[CONTROLLER_NODE])
    return plants, controllers


def test_a_closed_loop_batch_is_judged_as_each_run_alone():
    plants, controllers = _values(CLOSED_LOOP)
    trace = simulate_batch(plants, controllers, DURATION, signals=METRIC_SIGNALS)
    vehicles = [VehicleParams.from_values(v) for v in plants]
    bounds = [float(v["engine_speed_min"]) for v in controllers]
    per_run = _per_run(trace, vehicles, bounds)
    _same(batch_launch_metrics(trace, vehicles, bounds), per_run)
    # the batch covers what it claims: never locking, stick-slip, judder found
    assert any(m.t_lock is None for m in per_run)
    assert any(m.stick_events > 1 for m in per_run)
    assert any(m.judder_frequency is not None for m in per_run)
    assert len({m.t_lock_bound for m in per_run}) > 1  # gears with their own lock-up bound
    # the sweep's judging is this batch call
    assert chunk_metrics(plants, controllers, trace) == [m.as_dict() for m in per_run]


def test_an_open_loop_batch_with_a_stall_is_judged_as_each_run_alone():
    plants, _ = _values([("open_loop_stall", None, {}), ("open_loop_engage", None, {}),
                                   ("judder", None, {})])
    open_loop = {key: np.array([load_scenario(s).open_loop[key] for s in
                                ("open_loop_stall", "open_loop_engage", "judder")])
                 for key in ("engine_torque", "clutch_torque")}
    trace = simulate_batch(plants, None, 2.0, open_loop=open_loop)
    vehicles = [VehicleParams.from_values(v) for v in plants]
    per_run = _per_run(trace, vehicles, [90.0] * 3, time_origin=-0.5)
    _same(batch_launch_metrics(trace, vehicles, [90.0] * 3, time_origin=-0.5), per_run)
    assert per_run[0].stalled and not per_run[1].stalled


def _measured_batch(time: np.ndarray) -> dict[str, np.ndarray]:
    """Rows like decoded bus data: quantised slip, stick-slip, stuck from the start, never
    locking, NaNs in a speed and in the plate temperature (no plant-only columns)."""
    n = len(time)
    ramp = np.clip(1.0 - time / 1.2, 0.0, None)
    stick_slip = np.where(np.sin(40.0 * time) > 0.3, 0.0, 3.0 * ramp) * (time < 1.5)
    slips = np.array([
        np.round(40.0 * ramp / 0.02) * 0.02,  # quantised on a 0.02 rad/s bus step
        40.0 * ramp,
        stick_slip,
        np.zeros(n),                          # stuck from the first sample
        30.0 + 0.0 * time,                    # never locks
        40.0 * ramp,
    ])
    engine = 100.0 + 20.0 * np.sin(3.0 * time) + 0.0 * slips
    engine[5, n // 3] = np.nan
    wheel = np.cumsum(np.full((6, n), 1e-3), axis=1) * (1.0 + 0.01 * np.sin(60.0 * time))
    plate = 20.0 + np.cumsum(np.abs(slips), axis=1) * 1e-3
    plate[1, :] = np.nan
    plate[2, 10:20] = np.nan
    return {"time": time, "engine_speed": engine, "clutch_speed": engine - slips,
            "wheel_speed": wheel, "clutch_torque": np.where(slips != 0.0, 60.0, 0.0),
            "plate_temperature": plate}


@pytest.mark.parametrize("uneven", [False, True])
def test_measured_like_traces_are_judged_as_each_run_alone(uneven):
    time = np.arange(2501) * 1e-3
    if uneven:  # a recording's jittered stamps
        time = time + np.random.default_rng(3).uniform(-2e-4, 2e-4, len(time))
    trace = _measured_batch(time)
    vehicles = [VehicleParams(gear=g) for g in (1, 1, 2, 3, 1, 4)]
    bounds = [90.0, 95.0, 80.0, 90.0, 90.0, 90.0]
    per_run = _per_run(trace, vehicles, bounds)
    _same(batch_launch_metrics(trace, vehicles, bounds), per_run)
    assert per_run[0].slip_rate_source.startswith("not resolved")
    assert per_run[1].peak_plate_temperature is None and np.isnan(per_run[5].engine_speed_min)


def test_plant_columns_with_gaps_are_judged_as_each_run_alone():
    """The plant's slip rate missing at one lock-up (the sample rate then), a wheel torque
    with a NaN (that run's acceleration from the wheel speed), a stall flag."""
    time = np.arange(2001) * 1e-3
    trace = _measured_batch(time)
    trace = {k: (v if k == "time" else v[:4]) for k, v in trace.items()}
    vehicle = VehicleParams()
    wheel_torque = vehicle.vehicle_inertia * 2.0 + vehicle.road_load_torque(trace["wheel_speed"])
    wheel_torque[2, 700] = np.nan
    stuck = (np.abs(trace["engine_speed"] - trace["clutch_speed"]) < 0.1).astype(float)
    rate = np.where(stuck > 0.5, -3.5, np.nan)
    rate[1, :] = np.nan
    stalled = np.zeros((4, len(time)))
    stalled[3, 1500:] = 1.0
    trace.update(wheel_torque=wheel_torque, clutch_stuck=stuck, slip_rate_at_lock=rate,
                 engine_stalled=stalled)
    vehicles = [vehicle] * 4
    per_run = _per_run(trace, vehicles, [90.0] * 4)
    _same(batch_launch_metrics(trace, vehicles, [90.0] * 4), per_run)
    assert per_run[1].slip_rate_source != per_run[0].slip_rate_source
    assert per_run[3].stalled


@pytest.mark.parametrize("length", [1, 2, 3, 4, 300, 1707, 4000])
def test_the_judder_input_is_numpys_quadratic_residual_times_a_hann_window(length):
    """``hann_detrended`` (compiled, one pass) against numpy's own least squares
    (``np.polyfit``) and window (``np.hanning``) on an uneven time axis, to round-off."""
    import warnings

    from clutch_analysis.batch_metrics import hann_detrended

    rng = np.random.default_rng(length)
    time = 10.0 + np.cumsum(rng.uniform(0.0005, 0.0015, length + 20))
    values = rng.normal(size=length + 20) + 40.0 * (time - 10.0) ** 2
    start, stop = 7, 7 + length
    t, y = time[start:stop], values[start:stop]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # polyfit of three points or fewer: rank warning
        trend = np.polyval(np.polyfit(t - t[0], y, min(2, length - 1)), t - t[0])
    expected = (y - trend) * np.hanning(length)
    weighted, weight = hann_detrended(time, values, start, stop)
    assert np.allclose(weighted, expected, rtol=0.0, atol=1e-9 * np.max(np.abs(y)))
    assert weight == pytest.approx(np.sum(np.hanning(length)), rel=1e-12, abs=1e-12)
