"""`make bench`: ONE table with every row of issue 10, each against its baseline in this run.

    python benchmarks/bench.py [--quick] [--json out.json]

Rows and their baselines (all measured now, on this machine, under its present load):
- offline closed loop, one run (3 s launch): the compiled loop against the former per-period
  Python loop (``bench_closed_loop.previous_loop``), CPU time of one core;
- sweep, 1,000 x 3 s launches on every core: compiled (simulation only) against the former
  loop over one batch of 250, scaled;
- lockstep over DDS, plant and controller in two processes, recorded (the baseline) and
  ``--no-record``: the plant's own simulated/wall time from its first sample to its stop
  time (start-up excluded);
- lockstep in one process (``clutch-rig --one-process``), recorded, and without a recorder:
  against the two-process lockstep;
- ``make run``: ``clutch-rig`` on the 3 s standard launch, start to report and offline
  comparison (what ``make run`` runs once the environment exists), against its 3 s of
  simulated time;
- real time 1 kHz quiet (the baseline) and under the built-in load (a busy loop on every
  core, the recorder, a parameter set every second): ``bench_realtime``;
- recorder: states lost in the loaded real-time run, and the zero-loss ceiling against a
  bare subscriber (``bench_bag.recorder_ceiling``);
- report on a long run (``bench_bag.report_streaming``): read + judge against a raw rosbags
  read, peak memory against the bag's size.
The load generator is built in and ends with its run; the whole table takes ~6 min (quiet
machine; ``--quick``: ~2 min). Figures taken while other jobs load the machine are not final:
the load average is printed beside them.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))  # the other bench scripts

LIB = Path(sys.prefix) / "lib"
DOMAIN = 79


def _env() -> dict[str, str]:
    return {**os.environ, "ROS_DOMAIN_ID": str(DOMAIN),
            "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}


def offline_rows(quick: bool) -> dict[str, float]:
    from bench_closed_loop import BATCH, DURATION, RUNS, best_of, previous_loop
    from clutch_sim.closed_loop import simulate_batch
    from clutch_sim.sweep import METRIC_SIGNALS, simulate_chunk

    from clutch_msgs_config.config import node_params

    pv, cv = node_params("clutch_plant"), node_params("clutch_controller")
    simulate_batch([pv], [cv], DURATION)  # compile (or load) outside the timing
    _, old_cpu = best_of(lambda: previous_loop([pv], [cv], DURATION), 1 if quick else 2)
    _, new_cpu = best_of(lambda: simulate_batch([pv], [cv], DURATION), 10)
    masses = [1000.0 + 600.0 * k / (RUNS - 1) for k in range(RUNS)]
    plants = [node_params("clutch_plant", None, {"vehicle.mass": m}) for m in masses]
    controllers = [node_params("clutch_controller", None, {"vehicle.mass": m})
                   for m in masses]
    jobs = [(plants[k:k + BATCH], controllers[k:k + BATCH]) for k in range(0, RUNS, BATCH)]
    simulate_chunk(plants[:4], controllers[:4], 0.1, None)
    old_batch, _ = best_of(lambda: previous_loop(plants[:BATCH], controllers[:BATCH],
                                                 DURATION, METRIC_SIGNALS), 1)
    sweep, _ = best_of(lambda: [simulate_chunk(p, c, DURATION, None) for p, c in jobs],
                       1 if quick else 2)
    return {"one_run_x": DURATION / new_cpu, "one_run_old_x": DURATION / old_cpu,
            "sweep_rate": RUNS * DURATION / sweep,
            "sweep_old_rate": RUNS * DURATION / (old_batch * RUNS / BATCH)}


def _plant_speed(log: str) -> float:
    found = re.search(r"\(([\d.]+)x real time", log)
    return float(found.group(1)) if found else float("nan")


def lockstep_run(seconds: float, *extra: str) -> float:
    """The plant's simulated/wall time of one recorded clutch-rig lockstep run."""
    with tempfile.TemporaryDirectory(prefix="bench-lockstep-") as work:
        out = subprocess.run([str(LIB / "launch_scripts" / "clutch-rig"), "--duration",
                              str(seconds), "--runs-dir", work, "--domain-id", str(DOMAIN),
                              *extra], env=_env(), capture_output=True, text=True, timeout=300)
        if out.returncode:
            raise RuntimeError(out.stdout[-1000:] + out.stderr[-1000:])
        return _plant_speed(next(Path(work).glob("*/plant.log")).read_text())


def one_process_without_recorder(seconds: float) -> float:
    from launch_scripts.rig import plan_rig, write_params_file

    plan = plan_rig("standard_launch", duration=seconds, record=False, one_process=True)
    with tempfile.TemporaryDirectory(prefix="bench-one-") as work:
        params = write_params_file(Path(work) / "params.yaml", plan.node_parameters())
        out = subprocess.run([str(LIB / "launch_scripts" / "one_process_rig"), "--ros-args",
                              "--params-file", str(params)], env=_env(), capture_output=True,
                             text=True, timeout=300)
        return _plant_speed(out.stdout + out.stderr)


def two_processes_without_recorder(seconds: float) -> float:
    """Plant and controller nodes as two processes, no recorder (``clutch-rig --no-record``
    still records, to a folder it deletes)."""
    from launch_scripts.rig import plan_rig, write_params_file

    plan = plan_rig("standard_launch", duration=seconds, record=False)
    with tempfile.TemporaryDirectory(prefix="bench-two-") as work:
        params = write_params_file(Path(work) / "params.yaml", plan.node_parameters())
        args = ["--ros-args", "--params-file", str(params)]
        controller = subprocess.Popen(
            [str(LIB / "clutch_controller" / "controller_node"), *args], env=_env(),
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            out = subprocess.run([str(LIB / "clutch_plant" / "plant_node"), *args],
                                 env=_env(), capture_output=True, text=True, timeout=300)
        finally:
            controller.terminate()
            controller.wait(30)
        return _plant_speed(out.stdout + out.stderr)


def make_run() -> float:
    """Wall time of ``clutch-rig`` on the standard launch, as ``make run`` runs it."""
    with tempfile.TemporaryDirectory(prefix="bench-run-") as work:
        start = time.monotonic()
        out = subprocess.run([str(LIB / "launch_scripts" / "clutch-rig"), "--runs-dir", work,
                              "--domain-id", str(DOMAIN)], env=_env(), capture_output=True,
                             text=True, timeout=300)
        wall = time.monotonic() - start
        if out.returncode or "offline simulator" not in out.stdout:
            raise RuntimeError(out.stdout[-1000:] + out.stderr[-1000:])
        return wall


def _measure(name: str, call, default):
    """``call()``, printed as it comes; a failure is one line and the row shows it."""
    print(f"measuring: {name} ...", flush=True)
    try:
        value = call()
    except Exception as exc:  # a failed row must not lose the others
        print(f"  {name} failed: {str(exc).strip().splitlines()[-1] if str(exc) else exc!r}",
              flush=True)
        return default
    print(f"  {name}: {value}", flush=True)
    return value


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="shorter runs, fewer repeats")
    parser.add_argument("--json", help="also write every figure to this file")
    options = parser.parse_args()
    import bench_bag
    import bench_realtime

    quick = options.quick
    load = {"start": os.getloadavg()[0]}
    figures: dict[str, object] = {}
    print(f"clutch-rig benchmark: {os.cpu_count()} cores, load average {load['start']:.1f} "
          "at start", flush=True)
    nan = float("nan")
    figures["offline"] = off = _measure("offline", lambda: offline_rows(quick), {
        "one_run_x": nan, "one_run_old_x": nan, "sweep_rate": nan, "sweep_old_rate": nan})
    seconds = 5.0 if quick else 10.0
    two = _measure("lockstep, two processes", lambda: lockstep_run(seconds), nan)
    two_bare = _measure("lockstep, two processes, no recorder",
                        lambda: two_processes_without_recorder(seconds), nan)
    one = _measure("lockstep, one process", lambda: lockstep_run(seconds, "--one-process"),
                   nan)
    bare = _measure("lockstep, one process, no recorder",
                    lambda: one_process_without_recorder(seconds), nan)
    figures["lockstep"] = {"two_processes_x": two, "two_processes_no_recorder_x": two_bare,
                           "one_process_x": one,
                           "one_process_no_recorder_x": bare}
    figures["make_run_s"] = run_s = _measure("make run", make_run, nan)
    rt_seconds = 5.0 if quick else 10.0
    quiet = _measure("real time, quiet",
                     lambda: bench_realtime.run(rt_seconds, DOMAIN, loaded=False), {})
    loaded = _measure("real time, loaded",
                      lambda: bench_realtime.run(rt_seconds, DOMAIN, loaded=True), {})
    figures["realtime"] = {"quiet": quiet, "loaded": loaded}
    print("\n(recorder ceiling and long-run report: bench_bag's own lines)", flush=True)
    ceiling = _measure("recorder ceiling", lambda: bench_bag.recorder_ceiling(
        [10_000, 20_000, 30_000, 50_000] if quick else [10_000, 20_000, 30_000, 40_000,
                                                        50_000, 70_000]),
        {"recorder": nan, "bare": nan})
    report = _measure("report on a long run",
                      lambda: bench_bag.report_streaming([1.0 if quick else 10.0])[0],
                      {"read_rate": nan, "raw_rate": nan, "peak_ratio": nan,
                       "above_interpreter_ratio": nan, "minutes": nan})
    figures["recorder_ceiling"], figures["report"] = ceiling, report
    load["end"] = os.getloadavg()[0]

    def pct(d: dict, key: str) -> float:
        return 100.0 * d.get(key, 0) / max(d.get("periods", 1), 1)

    def trips(d: dict) -> int:
        return int(d.get("plant_stale_trips", 0)) + int(d.get("controller_stale_trips", 0))

    def lost(d: dict) -> int:
        return int(d.get("periods", 0)) + 1 - int(d.get("recorded_states", 0))

    def rt_text(d: dict) -> str:
        return (f"{pct(d, 'answered'):.2f} % answered, {pct(d, 'late_periods'):.2f} % late, "
                f"{trips(d)} trips, p99 {d.get('p99_us')} us, max {d.get('max_us')} us")

    rows = [
        ("offline closed loop, one run, one core", f"{off['one_run_x']:,.0f}x real time",
         f"per-period loop {off['one_run_old_x']:,.0f}x",
         f"{off['one_run_x'] / off['one_run_old_x']:,.0f}x"),
        ("sweep 1,000 x 3 s, all cores", f"{off['sweep_rate']:,.0f} sim s / wall s",
         f"per-period loop {off['sweep_old_rate']:,.0f}",
         f"{off['sweep_rate'] / off['sweep_old_rate']:,.0f}x"),
        ("lockstep, two processes (recorded)", f"{two:.2f}x real time", "(baseline)", ""),
        ("lockstep, two processes, no recorder", f"{two_bare:.2f}x real time",
         f"two processes recorded {two:.2f}x", f"{two_bare / two:.1f}x"),
        ("lockstep, one process (recorded)", f"{one:.2f}x real time", f"two processes "
         f"{two:.2f}x", f"{one / two:.1f}x"),
        ("lockstep, one process, no recorder", f"{bare:.2f}x real time", f"two processes "
         f"{two:.2f}x", f"{bare / two:.1f}x"),
        ("make run (3 s launch, report, offline)", f"{run_s:.1f} s wall", "3 s simulated",
         f"{run_s / 3.0:.2f}x"),
        ("real time 1 kHz, quiet", rt_text(quiet), "(baseline)", ""),
        ("real time 1 kHz, loaded", rt_text(loaded) + f"; clutch-param sets "
         f"{loaded.get('param_sets', 0)} done, {loaded.get('param_sets_failed', 0)} failed",
         "quiet",
         f"p99 {loaded.get('p99_us', 0) / max(quiet.get('p99_us', 1), 1):.1f}x"),
        ("recorder under load (real time)", f"{lost(loaded)} states lost of "
         f"{int(loaded.get('periods', 0)) + 1}", f"quiet: {lost(quiet)} lost", ""),
        ("recorder zero-loss ceiling", f"{ceiling['recorder']:,.0f} msg/s",
         f"bare subscriber {ceiling['bare']:,.0f}",
         f"{ceiling['recorder'] / max(ceiling['bare'], 1):.2f}x"),
        (f"report, {report['minutes']:.0f} min run at 1 kHz",
         f"{report['read_rate']:,.0f} msg/s, peak memory {report['peak_ratio']:.1f}x bag "
         f"({report['above_interpreter_ratio']:.1f}x above the interpreter)",
         f"rosbags raw read {report['raw_rate']:,.0f}",
         f"{report['read_rate'] / report['raw_rate']:.2f}x"),
    ]
    print("\n| what | figure | baseline (same run) | ratio |\n|---|---|---|---|")
    for what, figure, baseline, ratio in rows:
        print(f"| {what} | {figure} | {baseline} | {ratio} |")
    print(f"\n{os.cpu_count()} cores; load average {load['start']:.1f} at start, "
          f"{load['end']:.1f} at the end (other jobs' load makes figures not final)")
    if options.json:
        Path(options.json).write_text(json.dumps({"load": load, **figures}, indent=1,
                                                 default=str))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
