"""Offline closed loop: one run on one core and a 1,000-run sweep on every core, compiled
whole-run loop against the per-period Python loop it replaced, measured in the same run.

Rows (the standard launch, 3 s at 1 kHz control, 4 RK4 substeps per period):
- one run, one core: ``simulate_batch`` of one rig (serial compiled loop, setup included)
  and ``simulate`` (plus metrics), against ``previous_loop`` below, a copy of the former
  per-period loop (one ``Driveline.step`` and one ``DecouplingController.step`` per period
  from Python; its sensor-fault branch left out, the standard launch has no faults);
- sweep: 1,000 launches (vehicle.mass 1000..1600 kg) in batches of 250 through the
  threaded compiled loop, simulation alone and with ``launch_metrics`` of every run
  (``sweep.run_chunks``: the next batch simulates while the last is judged), against the
  former loop run over one batch of 250 (one threaded kernel call and one controller step
  per period for the batch), scaled to 1,000;
- compile: a fresh process importing the simulator and running a 0.1 s launch, with an
  empty numba cache (cold) and with the cache it filled (warm), one rig and a batch.
Figures are the best of several repeats, wall clock and, for one core, the thread's CPU
time (what a quiet core would take); on a machine shared with other jobs they are not final.
Run: make bench.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time

import numpy as np

from clutch_controller.decoupling import DecouplingController, Settings
from clutch_controller.pid import Gains
from clutch_msgs_config.config import node_params
from clutch_msgs_config.vehicle import VehicleParams
from clutch_plant.driveline import Driveline
from clutch_sim.closed_loop import TRACE_SIGNALS, batched_values, simulate, simulate_batch
from clutch_sim.sweep import METRIC_SIGNALS, run_chunks, simulate_chunk

DURATION = 3.0
RUNS = 1000
BATCH = 250
_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def previous_loop(plant_values, controller_values, duration, signals=TRACE_SIGNALS):
    """The simulator's loop before it was compiled whole (main at d9aa198), without its
    sensor-fault branch: Python steps plant and controller once per control period."""
    n = len(plant_values)
    rate = float(plant_values[0]["control_rate"])
    plant = Driveline.from_values(plant_values)
    controller = DecouplingController(
        [VehicleParams.from_values(v) for v in controller_values],
        batched_values([Settings.from_values(v) for v in controller_values], Settings),
        batched_values([Gains.from_values(v, "engine_pid") for v in controller_values], Gains),
        batched_values([Gains.from_values(v, "slip_pid") for v in controller_values], Gains),
    )
    engine_cmd = np.zeros(n)
    clutch_cmd = np.zeros(n)
    samples = int(round(duration * rate)) + 1
    out = {name: np.zeros((n, samples)) for name in signals if name != "time"}
    out["time"] = np.zeros(samples)
    for k in range(samples):
        time_ = plant.time
        out["time"][k] = time_
        row = {
            "engine_speed": plant.engine_speed, "clutch_speed": plant.clutch_speed,
            "gearbox_speed": plant.gearbox_speed, "wheel_speed": plant.wheel_speed,
            "slip_speed": plant.slip_speed, "clutch_torque": plant.clutch_torque,
            "wheel_torque": plant.wheel_torque, "engine_torque": plant.engine_torque,
            "clutch_capacity": plant.clutch_capacity, "clutch_stuck": plant.stuck,
            "engine_stalled": plant.stalled, "plate_temperature": plant.plate_temperature,
            "slip_rate_at_lock": plant.slip_rate_at_lock,
            "friction_coefficient": plant.friction_coefficient,
        }
        cmd = controller.step(time_, plant.engine_speed, plant.clutch_speed, plant.wheel_speed)
        engine_cmd, clutch_cmd = cmd.engine_torque, cmd.clutch_torque
        last = controller.last
        row.update(slip_speed_ref=last.slip_speed_ref, engine_speed_ref=last.engine_speed_ref,
                   locked=last.locked, engine_torque_cmd=engine_cmd,
                   clutch_torque_cmd=clutch_cmd)
        for name, column in out.items():
            if name != "time":
                column[:, k] = row[name]
        plant.step(engine_cmd, clutch_cmd)
    return out


def best_of(call, repeats: int) -> tuple[float, float]:
    """(wall s, thread CPU s), each the best of ``repeats`` calls."""
    wall = cpu = float("inf")
    for _ in range(repeats):
        w, c = time.perf_counter(), time.thread_time()
        call()
        cpu = min(cpu, time.thread_time() - c)
        wall = min(wall, time.perf_counter() - w)
    return wall, cpu


def first_call(env: dict[str, str], rigs: int) -> float:
    """Wall time of a fresh process importing the simulator and running 0.1 s of ``rigs``."""
    code = ("import time; t = time.perf_counter(); "
            "from clutch_msgs_config.config import node_params; "
            "from clutch_sim.closed_loop import simulate_batch; "
            "pv, cv = node_params('clutch_plant'), node_params('clutch_controller'); "
            f"simulate_batch([pv] * {rigs}, [cv] * {rigs}, 0.1); "
            "print(time.perf_counter() - t)")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                            env=env, cwd=_ROOT, check=True)
    return float(result.stdout)


def main() -> None:
    pv, cv = node_params("clutch_plant"), node_params("clutch_controller")
    compiled = simulate_batch([pv], [cv], DURATION)  # compile (or load) outside the timing
    before = previous_loop([pv], [cv], DURATION)
    for name in ("engine_speed", "clutch_speed", "wheel_speed", "clutch_torque"):
        np.testing.assert_allclose(compiled[name], before[name], rtol=0, atol=1e-9)

    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores "
          "(figures under load are not final)")
    old_wall, old_cpu = best_of(lambda: previous_loop([pv], [cv], DURATION), 3)
    new_wall, new_cpu = best_of(lambda: simulate_batch([pv], [cv], DURATION), 20)
    sim_wall, sim_cpu = best_of(lambda: simulate("standard_launch"), 10)
    print(f"\none run, one core ({DURATION:g} s launch)    wall        CPU   x real time (CPU)")
    for label, wall, cpu in (("previous per-period loop", old_wall, old_cpu),
                             ("compiled loop (simulate_batch)", new_wall, new_cpu),
                             ("simulate() incl. metrics", sim_wall, sim_cpu)):
        print(f"  {label:32s} {wall * 1e3:8.2f} ms {cpu * 1e3:8.2f} ms {DURATION / cpu:9.0f}x")
    print(f"  ratio compiled / previous: {old_wall / new_wall:.0f}x wall, "
          f"{old_cpu / new_cpu:.0f}x CPU")

    masses = np.linspace(1000.0, 1600.0, RUNS)
    plants = [node_params("clutch_plant", None, {"vehicle.mass": m}) for m in masses]
    controllers = [node_params("clutch_controller", None, {"vehicle.mass": m})
                   for m in masses]
    jobs = [(plants[k:k + BATCH], controllers[k:k + BATCH]) for k in range(0, RUNS, BATCH)]
    simulate_chunk(plants[:4], controllers[:4], 0.1, None)
    old_batch, _ = best_of(lambda: previous_loop(plants[:BATCH], controllers[:BATCH], DURATION,
                                                 METRIC_SIGNALS), 1)
    old_sweep = old_batch * RUNS / BATCH
    sim_only, _ = best_of(lambda: [simulate_chunk(p, c, DURATION, None) for p, c in jobs], 3)
    with_metrics, _ = best_of(lambda: run_chunks(jobs, DURATION, None), 3)
    simulated = RUNS * DURATION
    print(f"\nsweep, {RUNS} x {DURATION:g} s on {os.cpu_count()} cores        wall   simulated s "
          "per wall s")
    for label, wall in ((f"previous loop (one batch of {BATCH}, x{RUNS // BATCH})", old_sweep),
                        ("compiled, simulation only", sim_only),
                        ("compiled, with launch_metrics", with_metrics)):
        print(f"  {label:38s} {wall:7.2f} s {simulated / wall:10.0f}")
    print(f"  ratio compiled / previous: {old_sweep / sim_only:.0f}x (simulation), "
          f"{old_sweep / with_metrics:.0f}x (with metrics)")

    env = {**os.environ, "PYTHONPATH": _ROOT}
    print("\nfirst call in a fresh process (import + 0.1 s launch)")
    with tempfile.TemporaryDirectory() as cache:
        for rigs, label in ((1, "one rig (serial loop)"), (4, "a batch (threaded loop)")):
            cold = first_call({**env, "NUMBA_CACHE_DIR": cache}, rigs)
            warm = first_call({**env, "NUMBA_CACHE_DIR": cache}, rigs)
            print(f"  {label:32s} cold (empty numba cache) {cold:5.2f} s, warm {warm:5.2f} s")


if __name__ == "__main__":
    main()
