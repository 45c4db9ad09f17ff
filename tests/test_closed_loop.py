"""The compiled offline closed loop against the per-period Python loop it replaced, and the
compiled sensor faults (generator, statistics, delay, freeze; node == offline with noise)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from clutch_controller.decoupling import DecouplingController, Settings
from clutch_controller.pid import Gains
from clutch_msgs_config.config import load_scenario, node_params, scenario_names
from clutch_msgs_config.vehicle import VehicleParams
from clutch_plant.driveline import Driveline
from clutch_plant.faults import FaultInjector, FaultSettings, philox4x32
from clutch_sim.closed_loop import TRACE_SIGNALS, simulate, simulate_batch


def reference_run(plant_values, controller_values, duration, open_loop=None):
    """The simulator's former loop, one rig, one control period per Python iteration: the
    plant's ``Driveline.step``, the node's ``FaultInjector``, ``DecouplingController.step``.
    A dropped sample leaves the controller unstepped and its command held (the node)."""
    rate = float(plant_values["control_rate"])
    plant = Driveline.from_values([plant_values])
    stop = float(plant_values.get("stop_time", 0.0))
    if stop:
        duration = min(duration, stop)
    controller = None
    if open_loop is None:
        cv = controller_values
        controller = DecouplingController(VehicleParams.from_values(cv),
                                          Settings.from_values(cv),
                                          Gains.from_values(cv, "engine_pid"),
                                          Gains.from_values(cv, "slip_pid"))
    sensor = FaultSettings.from_values(plant_values)
    injector = FaultInjector(sensor, 1.0 / rate) if sensor.active else None
    engine_cmd = clutch_cmd = 0.0
    samples = int(round(duration * rate)) + 1
    out = {name: np.zeros(samples) for name in TRACE_SIGNALS}
    for k in range(samples):
        s = plant.sample()
        row = {name: getattr(s, name) for name in TRACE_SIGNALS if hasattr(s, name)}
        row.update(slip_speed_ref=np.nan, engine_speed_ref=np.nan, locked=False)
        if controller is not None:
            measured = injector.measure(s.engine_speed, s.clutch_speed, s.wheel_speed) \
                if injector is not None else ([[s.engine_speed], [s.clutch_speed],
                                               [s.wheel_speed]], None)
            if measured is not None:
                speeds = measured[0]
                cmd = controller.step(s.time, speeds[0][0], speeds[1][0], speeds[2][0])
                engine_cmd, clutch_cmd = float(cmd.engine_torque[0]), float(cmd.clutch_torque[0])
            if controller.last is not None:
                row.update(slip_speed_ref=controller.last.slip_speed_ref[0],
                           engine_speed_ref=controller.last.engine_speed_ref[0],
                           locked=controller.last.locked[0])
        else:
            engine_cmd = float(open_loop["engine_torque"])
            clutch_cmd = float(open_loop["clutch_torque"])
        row.update(engine_torque_cmd=engine_cmd, clutch_torque_cmd=clutch_cmd)
        for name in TRACE_SIGNALS:
            out[name][k] = row[name]
        plant.step(engine_cmd, clutch_cmd)
    return out


def assert_same_trace(got, want, rig=None, what=""):
    for name in TRACE_SIGNALS:
        value = got[name] if rig is None or name == "time" else got[name][rig]
        # same kernels, same order of operations: equal to round-off (here: bit for bit)
        np.testing.assert_allclose(value, want[name], rtol=0, atol=1e-9,
                                   err_msg=f"{what}: {name}")


DRIVELINE_SCENARIOS = [n for n in scenario_names() if load_scenario(n).model == "driveline"]


@pytest.mark.parametrize("name", DRIVELINE_SCENARIOS)
def test_compiled_run_equals_the_python_loop_on_every_scenario(name):
    scenario = load_scenario(name)
    run = simulate(scenario)
    open_loop = scenario.open_loop
    if open_loop is None and run.controller_values["open_loop.enabled"]:
        open_loop = {"engine_torque": run.controller_values["open_loop.engine_torque"],
                     "clutch_torque": run.controller_values["open_loop.clutch_torque"]}
    want = reference_run(run.plant_values, run.controller_values, scenario.duration,
                         open_loop)
    assert_same_trace(run.trace, want, what=name)


SENSOR_CASES = {
    "noise": {"faults.noise.engine_speed": 0.3, "faults.noise.clutch_speed": 0.2,
              "faults.noise.wheel_speed": 0.05, "faults.seed": 11},
    "delay 7 ms": {"faults.sensor_delay": 0.007},
    "20 % drops": {"faults.drop_rate": 0.2, "faults.seed": 3},
    "frozen": {"faults.frozen": True},
    "all sensor faults": {"faults.noise.engine_speed": 0.3, "faults.sensor_delay": 0.003,
                          "faults.drop_rate": 0.1, "faults.seed": 5},
    "sensor and actuator faults": {"faults.noise.clutch_speed": 0.2, "faults.drop_rate": 0.05,
                                   "faults.actuator_lag": 0.02,
                                   "faults.actuator_offset.clutch": 1.0, "faults.seed": 9},
    "none": {},
}


def test_compiled_batch_equals_the_python_loop_for_every_fault_case():
    # one threaded batch, every rig its own faults; each rig against its own run alone
    plants = [node_params("clutch_plant", None, f) for f in SENSOR_CASES.values()]
    controllers = [node_params("clutch_controller")] * len(plants)
    batch = simulate_batch(plants, controllers, 2.5)
    for r, name in enumerate(SENSOR_CASES):
        assert_same_trace(batch, reference_run(plants[r], controllers[r], 2.5), r, name)


def test_threaded_and_serial_batches_are_identical():
    plants = [node_params("clutch_plant", None, f) for f in SENSOR_CASES.values()]
    controllers = [node_params("clutch_controller", None, {"slip_reference.gamma": g})
                   for g in np.linspace(3.0, 7.0, len(plants))]
    threaded = simulate_batch(plants, controllers, 2.0, parallel=True)
    serial = simulate_batch(plants, controllers, 2.0, parallel=False)
    for name in TRACE_SIGNALS:
        np.testing.assert_array_equal(threaded[name], serial[name], err_msg=name)


def test_a_batch_may_mix_anti_windup_strategies():
    strategies = ("none", "back_calculation", "conditional_integration")
    controllers = [node_params("clutch_controller", None, {"slip_pid.antiwindup_strategy": s,
                                                           "engine_pid.antiwindup_strategy": s})
                   for s in strategies]
    plants = [node_params("clutch_plant")] * len(strategies)
    batch = simulate_batch(plants, controllers, 2.0)
    for r, cv in enumerate(controllers):
        assert_same_trace(batch, reference_run(plants[r], cv, 2.0), r, strategies[r])


def test_unknown_trace_signal_is_refused_by_name():
    with pytest.raises(ValueError, match="wheel_sped"):
        simulate_batch([node_params("clutch_plant")], [node_params("clutch_controller")], 0.1,
                       signals=("time", "wheel_sped"))


def test_interpreted_source_equals_compiled_with_and_without_sensor_faults():
    """NUMBA_DISABLE_JIT=1 runs the very same loop, controller, plant and generator source as
    plain Python: a short fault-free launch and a short noisy, delayed, dropping one agree
    with the compiled runs (both runs in one process per mode: one interpreter start each)."""
    code = ("import json; from clutch_sim.closed_loop import simulate; "
            "clean = simulate('standard_launch', duration=0.4); "
            "faulty = simulate('standard_launch', duration=0.3, plant_overrides={"
            "'faults.noise.engine_speed': 0.3, 'faults.noise.wheel_speed': 0.1, "
            "'faults.sensor_delay': 0.002, 'faults.drop_rate': 0.2, 'faults.seed': 4}); "
            "print(json.dumps({f'{run} {k}': r.trace[k].tolist() "
            "for run, r in (('clean', clean), ('faulty', faulty)) for k in "
            "('engine_speed', 'clutch_speed', 'wheel_speed', 'clutch_torque_cmd')}))")
    out = {}
    for jit in ("0", "1"):
        result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                                timeout=300, env={**os.environ, "NUMBA_DISABLE_JIT": jit})
        assert result.returncode == 0, result.stderr
        out[jit] = json.loads(result.stdout)
    assert len(out["0"]["clean engine_speed"]) == 401
    assert len(out["0"]["faulty engine_speed"]) == 301
    for name in out["0"]:
        np.testing.assert_allclose(out["0"][name], out["1"][name], rtol=1e-12, atol=1e-9,
                                   err_msg=name)


# ---------------------------------------------------------------- the generator
# Random123 tests/kat_vectors, the three "philox4x32 10" lines: counter, key, result
PHILOX_KAT = [
    ((0, 0, 0, 0), (0, 0), (0x6627E8D5, 0xE169C58D, 0xBC57AC4C, 0x9B00DBD8)),
    ((0xFFFFFFFF,) * 4, (0xFFFFFFFF,) * 2, (0x408F276D, 0x41C83B0E, 0xA20BC7C6, 0x6D5451FD)),
    ((0x243F6A88, 0x85A308D3, 0x13198A2E, 0x03707344), (0xA4093822, 0x299F31D0),
     (0xD16CFE09, 0x94FDCCEB, 0x5001E420, 0x24126EA1)),
]


@pytest.mark.parametrize("counter, key, result", PHILOX_KAT)
def test_philox_matches_the_random123_known_answers(counter, key, result):
    words = philox4x32(*(np.uint64(v) for v in (*counter, *key)))
    assert tuple(int(w) for w in words) == result


def measure_many(settings: FaultSettings, true, samples: int, allow_drop: bool = True):
    """(measured (samples, 3) with NaN rows where dropped, kept mask) for constant or
    per-sample true speeds."""
    injector = FaultInjector(settings, 1e-3)
    true = np.broadcast_to(np.asarray(true, float), (samples, 3))
    measured = np.full((samples, 3), np.nan)
    for k in range(samples):
        got = injector.measure(*true[k], allow_drop=allow_drop)
        if got is not None:
            measured[k] = got[0][:, 0]
    return measured, ~np.isnan(measured[:, 0]), injector


def test_noise_has_its_mean_and_sigma_per_signal_and_no_correlation():
    n = 40_000
    sigma = np.array([0.5, 2.0, 0.05])
    measured, _, _ = measure_many(FaultSettings(noise_engine_speed=0.5,
                                                noise_clutch_speed=2.0,
                                                noise_wheel_speed=0.05, seed=17),
                                  (100.0, 40.0, 3.0), n)
    z = (measured - (100.0, 40.0, 3.0)) / sigma
    # 5 standard errors: a correct generator fails this about once in 3 million runs
    assert np.all(np.abs(z.mean(axis=0)) < 5 / np.sqrt(n)), z.mean(axis=0)
    assert np.all(np.abs(z.std(axis=0) - 1.0) < 5 / np.sqrt(2 * n)), z.std(axis=0)
    corr = np.corrcoef(z.T)
    assert np.all(np.abs(corr[np.triu_indices(3, 1)]) < 5 / np.sqrt(n)), corr
    lag1 = [np.corrcoef(z[1:, i], z[:-1, i])[0, 1] for i in range(3)]
    assert np.all(np.abs(lag1) < 5 / np.sqrt(n)), lag1
    # Gaussian tails: share beyond 2 sigma (4.55 %), binomial 5 standard errors
    tail = np.mean(np.abs(z) > 2.0)
    assert abs(tail - 0.0455) < 5 * np.sqrt(0.0455 * 0.9545 / (3 * n)), tail


def test_drop_rate_is_met_and_a_lockstep_caller_gets_every_sample():
    n = 40_000
    _, kept, injector = measure_many(FaultSettings(drop_rate=0.1, seed=2), (1.0, 1.0, 1.0), n)
    rate = 1.0 - kept.mean()
    assert abs(rate - 0.1) < 5 * np.sqrt(0.1 * 0.9 / n), rate
    assert injector.dropped == n - kept.sum()
    _, kept, injector = measure_many(FaultSettings(drop_rate=0.5, seed=2), (1.0, 1.0, 1.0),
                                     2000, allow_drop=False)
    assert kept.all() and injector.dropped == 0


def test_seeds_give_different_streams_and_a_seed_repeats_its_own():
    runs = [measure_many(FaultSettings(noise_engine_speed=1.0, seed=s), (0.0, 0.0, 0.0),
                         500)[0][:, 0] for s in (1, 1, 2)]
    np.testing.assert_array_equal(runs[0], runs[1])
    assert abs(np.corrcoef(runs[0], runs[2])[0, 1]) < 0.2


def test_sensor_delay_is_exact_in_whole_periods():
    true = np.column_stack([np.arange(50.0), 100 + np.arange(50.0), 200 + np.arange(50.0)])
    measured, _, _ = measure_many(FaultSettings(sensor_delay=0.0049), true, 50)  # 5 periods
    np.testing.assert_array_equal(measured[5:], true[:-5])
    np.testing.assert_array_equal(measured[:5], np.repeat(true[:1], 5, axis=0))  # oldest kept


def test_a_longer_delay_set_live_reaches_back_only_as_far_as_samples_were_kept():
    injector = FaultInjector(FaultSettings(sensor_delay=0.001), 1e-3)  # 1 period, depth 2
    for k in range(10):
        injector.measure(float(k), 0.0, 0.0)
    injector.update(FaultSettings(sensor_delay=0.004))  # 4 periods: only 2 samples kept
    got = [injector.measure(float(k), 0.0, 0.0)[0][0, 0] for k in range(10, 16)]
    # samples 8 and 9 were kept; the line fills up until it reaches 4 periods back
    assert got == [8.0, 8.0, 8.0, 9.0, 10.0, 11.0]


def test_frozen_sensor_repeats_its_value_until_released():
    injector = FaultInjector(FaultSettings(), 1e-3)
    injector.measure(1.0, 2.0, 3.0)
    injector.update(FaultSettings(frozen=True))
    frozen = [injector.measure(10.0 + k, 20.0, 30.0)[0][:, 0].tolist() for k in range(3)]
    assert frozen == [[10.0, 20.0, 30.0]] * 3
    injector.update(FaultSettings())
    assert injector.measure(5.0, 6.0, 7.0)[0][:, 0].tolist() == [5.0, 6.0, 7.0]
    injector.update(FaultSettings(frozen=True))  # freezes anew at the next sample
    assert injector.measure(8.0, 9.0, 1.0)[0][:, 0].tolist() == [8.0, 9.0, 1.0]
    assert injector.measure(0.0, 0.0, 0.0)[0][:, 0].tolist() == [8.0, 9.0, 1.0]


# ---------------------------------------------------------------- node == offline, with noise
NOISY = {"faults.noise.engine_speed": 0.2, "faults.noise.clutch_speed": 0.2,
         "faults.noise.wheel_speed": 0.05, "faults.sensor_delay": 0.002, "faults.seed": 21}


@pytest.mark.ros
def test_lockstep_run_with_sensor_noise_over_ros_equals_offline(procs, tmp_path):
    from ros_helpers import run_rig

    # 2 s of the launch: the engagement and the lock (t_lock 1.77 s) with their noisy
    # measured speeds, without the locked second after it (each lockstep second costs wall time)
    _, report = run_rig(procs, tmp_path, "--duration", "2", *(f"--set=clutch_plant:{k}={v}"
                                                             for k, v in NOISY.items()))
    offline = simulate("standard_launch", duration=2.0, plant_overrides=NOISY)
    quiet = simulate("standard_launch", duration=2.0)
    assert offline.metrics.locked and offline.metrics.t_lock < 1.9, offline.metrics.t_lock
    # the plant node draws the same numbers (same generator, seed and sample index), so the
    # controller node sees the same noisy speeds and the traces agree to round-off. The
    # bag's state carries the measured speeds, the offline trace the true ones: compare
    # what no sensor touches (the gearbox speed, the torques), which the noise steers
    assert len(report.trace["time"]) == len(offline.trace["time"])
    for name in ("gearbox_speed", "clutch_torque", "wheel_torque", "engine_torque",
                 "clutch_capacity"):
        np.testing.assert_allclose(report.trace[name], offline.trace[name], atol=1e-6,
                                   err_msg=name)
    assert not np.allclose(offline.trace["clutch_torque"], quiet.trace["clutch_torque"],
                           atol=1e-3), "the noise must change the run"
