"""`make bench`: ONE table of the rig's speed, each row against its baseline in the same run,
written to docs/benchmarks.md with the machine it ran on.

    python benchmarks/bench.py [--quick] [--json out.json] [--page docs/benchmarks.md | --no-page]
    python benchmarks/bench.py --from-json out.json [--page PATH]   # the page again, no measuring

Rows and their baselines (all measured now, on this machine, under its present load):
- offline closed loop, one run (3 s launch): the compiled whole-run loop against the
  per-period Python loop (``bench_closed_loop.previous_loop``), CPU time of one core;
- sweep, 1,000 x 3 s launches on every core: compiled (simulation only) against the
  per-period loop over one batch of 250, scaled;
- lockstep over DDS, plant and controller in two processes, recorded (the baseline) and
  ``--no-record``: the plant's own simulated/wall time from its first sample to its stop
  time (start-up excluded);
- lockstep in one process (``clutch-rig --one-process``), recorded (the recorder a node of
  that process), and without a recorder: against the two-process lockstep;
- ``make run``: ``clutch-rig --one-process`` on the 3 s standard launch, start to report and
  offline comparison (what ``make run`` runs once the environment exists), against its 3 s
  of simulated time;
- the commands end to end, each beside the piece of it measured above: ``clutch-rig`` two
  processes recorded, ``--no-record``, ``--one-process`` and ``--one-process --no-record``,
  and ``clutch-sim``, each timed by difference (a long run minus a short one: start-up,
  discovery, stop, report and offline comparison cancel, what a further simulated second
  costs remains), and ``clutch-sweep`` (``bench_commands.sweep_command``) beside its
  simulation alone;
- real time 1 kHz quiet (the baseline) and under the built-in load (a busy loop on every
  core, the recorder, a parameter set every second): ``bench_realtime``;
- recorder: states lost in the loaded real-time run, and the zero-loss ceiling against a
  bare subscriber (``bench_bag.recorder_ceiling``);
- report on a long run (``bench_bag.report_streaming``): read + judge against a raw rosbags
  read, peak memory against the bag's size.
The load generator is built in and ends with its run; the whole table takes ~6 min (quiet
machine; ``--quick``: ~2 min). Figures taken while other jobs load the machine are not final:
the load average is printed beside them and written on the page.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))  # the other bench scripts

LIB = Path(sys.prefix) / "lib"
DOMAIN = 79
ROOT = Path(__file__).resolve().parents[1]
PAGE = ROOT / "docs" / "benchmarks.md"
NAN = float("nan")
MAKE_RUN_ARGS = ("--scenario", "standard_launch", "--one-process")  # the Makefile's run


def _env() -> dict[str, str]:
    return {**os.environ, "ROS_DOMAIN_ID": str(DOMAIN),
            "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}


def offline_rows(quick: bool) -> dict[str, float]:
    from bench_closed_loop import BATCH, DURATION, RUNS, best_of, previous_loop

    from clutch_msgs_config.config import node_params
    from clutch_sim.closed_loop import simulate_batch
    from clutch_sim.sweep import METRIC_SIGNALS, simulate_chunk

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
    """Plant and controller nodes as two processes, no recorder (the piece of
    ``clutch-rig --no-record``: the plant's speed from its first sample to its stop time)."""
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


COMMAND_REPEATS = 3  # runs of each command length (make run too), their median taken
RIG_COMMANDS = {  # row key -> clutch-rig arguments (lockstep standard launch)
    "two_processes": (),
    "two_processes_no_record": ("--no-record",),
    "one_process": ("--one-process",),
    "one_process_no_record": ("--one-process", "--no-record"),
}


def _command_wall(command: list[str], check: str) -> float:
    """Wall seconds of one command, start to exit (it must print ``check``)."""
    start = time.monotonic()
    out = subprocess.run(command, env=_env(), capture_output=True, text=True, timeout=600)
    wall = time.monotonic() - start
    if out.returncode or check not in out.stdout:
        raise RuntimeError(out.stdout[-1000:] + out.stderr[-1000:])
    return wall


def rig_command(args: tuple[str, ...], short: float, long: float, repeats: int = 1) -> float:
    """``clutch-rig ARGS`` end to end as a user runs it, in simulated s per wall s: a
    ``long`` run minus a ``short`` one (start-up, discovery, stop, report and offline
    comparison cancel; what each further simulated second costs remains, recorder and the
    report's share of a longer bag included), each the median of ``repeats`` runs taken in
    turn (one slow short run would otherwise inflate the figure, one slow long run deflate
    it)."""
    check = "no report" if "--no-record" in args else "offline simulator"
    walls: dict[float, list[float]] = {short: [], long: []}
    with tempfile.TemporaryDirectory(prefix="bench-command-") as work:
        for _ in range(repeats):
            for seconds in (short, long):
                walls[seconds].append(_command_wall(
                    [str(LIB / "launch_scripts" / "clutch-rig"), "--duration", f"{seconds:g}",
                     "--runs-dir", work, "--domain-id", str(DOMAIN), *args], check))
    extra = statistics.median(walls[long]) - statistics.median(walls[short])
    return (long - short) / extra if extra > 0 else NAN


def offline_command(short: float, long: float) -> float:
    """``clutch-sim --scenario standard_launch --duration D`` end to end (simulation,
    metrics, printed report), long minus short, in simulated s per wall s."""
    walls = [_command_wall([str(LIB / "clutch_sim" / "clutch-sim"), "--duration",
                            f"{seconds:g}"], "t_lock") for seconds in (short, long)]
    return (long - short) / (walls[1] - walls[0]) if walls[1] > walls[0] else NAN


def command_rows(quick: bool) -> dict[str, float]:
    """Every command of the table end to end (``rig_command``, ``offline_command`` and
    ``bench_commands.sweep_command``'s end to end and simulation-only rates)."""
    short, long = (1.0, 6.0) if quick else (2.0, 12.0)
    repeats = 1 if quick else COMMAND_REPEATS
    rows = {name: _measure(f"command: clutch-rig {' '.join(args)}".rstrip(),
                           lambda args=args: rig_command(args, short, long, repeats), NAN)
            for name, args in RIG_COMMANDS.items()}
    rows["offline"] = _measure("command: clutch-sim", lambda: offline_command(
        10.0, 110.0 if quick else 310.0), NAN)
    try:
        import bench_commands
    except ImportError:  # the sweep's row stays empty
        return rows
    sweep = _measure("command: clutch-sweep", lambda: bench_commands.sweep_command(quick), {})
    rows["sweep"] = sweep.get("end_to_end", NAN)
    rows["sweep_simulation_only"] = sweep.get("simulation_only", NAN)
    return rows


def make_run(repeats: int = 1) -> float:
    """Wall time of ``clutch-rig`` on the standard launch, as ``make run`` runs it: the
    median of ``repeats`` runs (each printed)."""
    walls = []
    for _ in range(repeats):
        with tempfile.TemporaryDirectory(prefix="bench-run-") as work:
            walls.append(_command_wall([str(LIB / "launch_scripts" / "clutch-rig"),
                                        *MAKE_RUN_ARGS, "--runs-dir", work, "--domain-id",
                                        str(DOMAIN)], "offline simulator"))
    print(f"  make run walls: {', '.join(f'{w:.2f}' for w in walls)} s", flush=True)
    return statistics.median(walls)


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


def machine() -> dict[str, str]:
    """What the figures were measured on: CPUs, CPU model, Python, kernel, date, commit."""
    model = "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        commit = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"],
                                capture_output=True, text=True, timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(ROOT), "status", "--porcelain",
                                "--untracked-files=no"], capture_output=True, text=True,
                               timeout=10).stdout.strip()
        commit = (commit + (" with local changes" if dirty else "")) if commit else "unknown"
    except (OSError, subprocess.SubprocessError):
        commit = "unknown"
    usable = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None
    return {"date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
            "commit": commit, "nproc": str(usable or os.cpu_count()),
            "cpu_model": model, "python": platform.python_version(),
            "system": f"{platform.system()} {platform.release()}"}


def measure(quick: bool) -> dict:
    """Every figure of the table (a failed row is NaN, with its line printed)."""
    import bench_bag
    import bench_realtime

    figures: dict = {"load": {"start": os.getloadavg()[0]}, "quick": quick}
    print(f"clutch-rig benchmark: {os.cpu_count()} cores, load average "
          f"{figures['load']['start']:.1f} at start", flush=True)
    figures["offline"] = _measure("offline", lambda: offline_rows(quick), {
        "one_run_x": NAN, "one_run_old_x": NAN, "sweep_rate": NAN, "sweep_old_rate": NAN})
    seconds = 5.0 if quick else 10.0
    figures["lockstep"] = {
        "two_processes_x": _measure("lockstep, two processes",
                                    lambda: lockstep_run(seconds), NAN),
        "two_processes_no_recorder_x": _measure(
            "lockstep, two processes, no recorder",
            lambda: two_processes_without_recorder(seconds), NAN),
        "one_process_x": _measure("lockstep, one process",
                                  lambda: lockstep_run(seconds, "--one-process"), NAN),
        "one_process_no_recorder_x": _measure(
            "lockstep, one process, no recorder",
            lambda: one_process_without_recorder(seconds), NAN)}
    figures["make_run_s"] = _measure(
        "make run", lambda: make_run(1 if quick else COMMAND_REPEATS), NAN)
    figures["commands"] = command_rows(quick)
    rt_seconds = 5.0 if quick else 10.0
    figures["realtime"] = {
        "quiet": _measure("real time, quiet",
                          lambda: bench_realtime.run(rt_seconds, DOMAIN, loaded=False), {}),
        "loaded": _measure("real time, loaded",
                           lambda: bench_realtime.run(rt_seconds, DOMAIN, loaded=True), {})}
    print("\n(recorder ceiling and long-run report: bench_bag's own lines)", flush=True)
    figures["recorder_ceiling"] = _measure("recorder ceiling", lambda: bench_bag.recorder_ceiling(
        [10_000, 20_000, 30_000, 50_000] if quick else [10_000, 20_000, 30_000, 40_000,
                                                        50_000, 70_000]),
        {"recorder": NAN, "bare": NAN})
    figures["report"] = _measure("report on a long run",
                                 lambda: bench_bag.report_streaming([1.0 if quick else 10.0])[0],
                                 {"read_rate": NAN, "raw_rate": NAN, "peak_ratio": NAN,
                                  "above_interpreter_ratio": NAN, "minutes": NAN})
    figures["can"] = _measure("CAN export/import", lambda: can_rows(quick), {})
    figures["tune"] = _measure("clutch-tune throughput", lambda: tune_rows(quick), {})
    figures["load"]["end"] = os.getloadavg()[0]
    return figures


def can_rows(quick: bool) -> dict[str, float]:
    """clutch-export / clutch-import rates on a long offline run (``bench_can``)."""
    import bench_can

    with tempfile.TemporaryDirectory(prefix="bench_can_") as tmp:
        rows = bench_can.measure(1.0 if quick else 10.0, Path(tmp))
    rows["bridge"] = bench_can.bridge_latency(1000 if quick else 3000)
    return rows


def tune_rows(quick: bool) -> dict:
    """clutch-tune's launches per second in process, on local workers and on a local Dask
    cluster (``bench_tune``)."""
    import bench_tune

    return bench_tune.tune_throughput(quick)


def _ratio(a: float, b: float) -> float:
    return a / b if b else NAN


def table_rows(figures: dict) -> list[tuple[str, str, str, str]]:
    """(what, figure, baseline, ratio) of every row, from ``measure``'s figures."""
    off = figures.get("offline", {})
    lockstep = figures.get("lockstep", {})
    two, two_bare = lockstep.get("two_processes_x", NAN), lockstep.get(
        "two_processes_no_recorder_x", NAN)
    one, bare = lockstep.get("one_process_x", NAN), lockstep.get("one_process_no_recorder_x",
                                                                  NAN)
    run_s = figures.get("make_run_s", NAN)
    commands = figures.get("commands", {})
    quiet = figures.get("realtime", {}).get("quiet", {})
    loaded = figures.get("realtime", {}).get("loaded", {})
    ceiling = figures.get("recorder_ceiling", {})
    report = figures.get("report", {})

    def pct(d: dict, key: str) -> float:
        return 100.0 * d.get(key, 0) / max(d.get("periods", 1), 1)

    def trips(d: dict) -> int:
        return int(d.get("plant_stale_trips", 0)) + int(d.get("controller_stale_trips", 0))

    def lost(d: dict) -> int:
        return int(d.get("periods", 0)) + 1 - int(d.get("recorded_states", 0))

    def rt_text(d: dict) -> str:
        return (f"{pct(d, 'answered'):.2f} % answered, {pct(d, 'late_periods'):.2f} % late, "
                f"{trips(d)} trips, p99 {d.get('p99_us')} us, max {d.get('max_us')} us")

    minutes = report.get("minutes", NAN)
    can_ = figures.get("can", {})
    bridge = can_.get("bridge", {})
    tune = figures.get("tune", {})

    def rates(kind: str) -> str:
        return " / ".join(f"{can_.get(f'{kind}.{s}', NAN):,.0f}" for s in ("mf4", "asc", "blf"))
    return [
        ("offline closed loop, one run, one core",
         f"{off.get('one_run_x', NAN):,.0f}x real time",
         f"per-period loop {off.get('one_run_old_x', NAN):,.0f}x",
         f"{_ratio(off.get('one_run_x', NAN), off.get('one_run_old_x', NAN)):,.0f}x"),
        ("sweep 1,000 x 3 s, all cores", f"{off.get('sweep_rate', NAN):,.0f} sim s / wall s",
         f"per-period loop {off.get('sweep_old_rate', NAN):,.0f}",
         f"{_ratio(off.get('sweep_rate', NAN), off.get('sweep_old_rate', NAN)):,.0f}x"),
        ("lockstep, two processes (recorded)", f"{two:.2f}x real time", "(baseline)", ""),
        ("lockstep, two processes, no recorder", f"{two_bare:.2f}x real time",
         f"two processes recorded {two:.2f}x", f"{_ratio(two_bare, two):.1f}x"),
        ("lockstep, one process (recorded)", f"{one:.2f}x real time", f"two processes "
         f"{two:.2f}x", f"{_ratio(one, two):.1f}x"),
        ("lockstep, one process, no recorder", f"{bare:.2f}x real time", f"two processes "
         f"{two:.2f}x", f"{_ratio(bare, two):.1f}x"),
        ("make run (3 s launch, one process, report, offline)", f"{run_s:.1f} s wall",
         "3 s simulated", f"{run_s / 3.0:.2f}x"),
        *_command_rows(commands, {"two_processes": two, "two_processes_no_record": two_bare,
                                  "one_process": one, "one_process_no_record": bare,
                                  "offline": off.get("one_run_x", NAN),
                                  "sweep": commands.get("sweep_simulation_only", NAN)}),
        ("real time 1 kHz, quiet", rt_text(quiet), "(baseline)", ""),
        ("real time 1 kHz, loaded", rt_text(loaded) + f"; clutch-param sets "
         f"{loaded.get('param_sets', 0)} done, {loaded.get('param_sets_failed', 0)} failed",
         "quiet",
         f"p99 {loaded.get('p99_us', 0) / max(quiet.get('p99_us', 1), 1):.1f}x"),
        ("recorder under load (real time)", f"{lost(loaded)} states lost of "
         f"{int(loaded.get('periods', 0)) + 1}", f"quiet: {lost(quiet)} lost", ""),
        ("recorder zero-loss ceiling", f"{ceiling.get('recorder', NAN):,.0f} msg/s",
         f"bare subscriber {ceiling.get('bare', NAN):,.0f}",
         f"{ceiling.get('recorder', NAN) / max(ceiling.get('bare', 1), 1):.2f}x"),
        (f"report, {minutes:.0f} min run at 1 kHz" if math.isfinite(minutes)
         else "report, long run at 1 kHz",
         f"{report.get('read_rate', NAN):,.0f} msg/s, peak memory "
         f"{report.get('peak_ratio', NAN):.1f}x bag "
         f"({report.get('above_interpreter_ratio', NAN):.1f}x above the interpreter)",
         f"rosbags raw read {report.get('raw_rate', NAN):,.0f}",
         f"{_ratio(report.get('read_rate', NAN), report.get('raw_rate', NAN)):.2f}x"),
        (f"clutch-export, {can_.get('minutes', NAN):.0f} min run (.mf4 / .asc / .blf)",
         f"{rates('export')} msg/s", "", ""),
        (f"clutch-import, {can_.get('minutes', NAN):.0f} min run (.mf4 / .asc / .blf)",
         f"{rates('import')} msg/s", "", ""),
        ("CAN bridge at 1 kHz: bench frames → state, command → frame (median / p99)",
         f"{bridge.get('bench_to_state_median', NAN) * 1e3:.2f} / "
         f"{bridge.get('bench_to_state_p99', NAN) * 1e3:.2f} ms, "
         f"{bridge.get('command_to_frame_median', NAN) * 1e3:.2f} / "
         f"{bridge.get('command_to_frame_p99', NAN) * 1e3:.2f} ms",
         "the 1 ms period",
         f"round trip {bridge.get('round_trip_median', NAN) * 1e3:.2f} ms, reader CPU "
         f"{bridge.get('reader_cpu_per_frame', NAN) * 1e6:.0f} µs/frame"),
        (f"clutch-tune, {tune.get('trials', '?')} trials x {tune.get('launches_per_trial', '?')}"
         " launches: local processes / local Dask cluster",
         f"{tune.get('local_processes', NAN):,.1f} / {tune.get('dask_local_cluster', NAN):,.1f}"
         " launches/s", f"in process {tune.get('in_process', NAN):,.1f}",
         f"{_ratio(tune.get('local_processes', NAN), tune.get('in_process', NAN)):.2f}x / "
         f"{_ratio(tune.get('dask_local_cluster', NAN), tune.get('in_process', NAN)):.2f}x"),
    ]


COMMAND_ROWS = {  # row key -> (the command, the piece of it make bench measures)
    "sweep": ("clutch-sweep 1,000 x 3 s", "its simulation alone"),
    "two_processes": ("clutch-rig (two processes, recorded)", "its lockstep"),
    "two_processes_no_record": ("clutch-rig --no-record", "two processes, no recorder"),
    "one_process": ("clutch-rig --one-process (recorded)", "one process, recorded"),
    "one_process_no_record": ("clutch-rig --one-process --no-record",
                              "one process, no recorder"),
    "offline": ("clutch-sim (offline)", "one run, one core"),
}


def _command_rows(commands: dict, pieces: dict) -> list[tuple[str, str, str, str]]:
    """One row per command end to end (long run minus short), beside the piece it holds."""
    rows = []
    for key, (command, piece) in COMMAND_ROWS.items():
        unit = " sim s / wall s" if key == "sweep" else "x real time"
        value, inside = commands.get(key, NAN), pieces.get(key, NAN)
        rows.append((f"command end to end: {command}", f"{value:,.2f}{unit}",
                     f"{piece} {inside:,.2f}{unit}", f"{_ratio(value, inside):.0%} of it"))
    return rows


def markdown_table(rows: list[tuple[str, str, str, str]]) -> str:
    lines = ["| what | figure | baseline (same run) | ratio |", "|---|---|---|---|"]
    lines += [f"| {what} | {figure} | {baseline} | {ratio} |"
              for what, figure, baseline, ratio in rows]
    return "\n".join(lines)


ABOUT_ROWS = """\
## What each row measures

- **offline closed loop, one run**: the compiled whole-run loop of `clutch_sim.closed_loop`
  (plant, sensors and controller in one numba call) on the 3 s standard launch at 1 kHz,
  4 RK4 substeps per period, CPU time of one core; baseline: the same run through the
  per-period Python loop (`bench_closed_loop.previous_loop`), which the tests keep as the
  reference the compiled loop must equal.
- **sweep**: 1,000 launches of 3 s on every core in batches of 250 (simulation only, the
  metrics not included); baseline: the per-period loop over one batch, scaled.
- **lockstep**: the plant's own simulated time over wall time from its first sample to its
  stop time (start-up excluded), plant and controller in two processes or in one
  (`--one-process`), with and without the recorder.
- **lockstep, one process (recorded)**: the recorder is a node of that process, taking the
  sample topics straight from their publishers (`one_process_rig --record`).
- **make run**: `clutch-rig --one-process` on the standard launch from start to its report
  and the offline comparison, as `make run` runs it once the environment exists (the median
  of three runs).
- **command end to end**: each command as a user types it, timed by difference (`clutch-rig
  --duration 12` minus `--duration 2`; `clutch-sim --duration 310` minus 10; `clutch-sweep`
  1,000 runs minus 100, `benchmarks/bench_commands.py`; each clutch-rig length the median of
  three runs taken in turn): start-up, discovery, stop, report and
  offline comparison cancel, what a further simulated second costs remains, beside the piece
  of the command measured above (its ratio: how much of the piece's speed the command keeps).
- **real time**: `clutch-rig --mode realtime`, quiet and under the built-in load (a busy loop
  on every core, the recorder, a `clutch-param set` started every second): controller answers,
  late periods, watchdog trips and the plant's wake-up latency (`benchmarks/bench_realtime.py`).
- **recorder**: states lost in the loaded real-time run, and the highest message rate the
  recorder takes without a loss against an rclpy subscriber on the same executor that only
  counts (`bench_bag.recorder_ceiling`).
- **report**: `clutch-report` reading and judging a synthetic, rig-shaped long bag (state,
  command, status and /clock at 1 kHz, 7 signals at 100 Hz) against rosbags' raw read of the
  same bag, and its peak resident memory against the bag's size (`bench_bag.report_streaming`).
- **clutch-export / clutch-import**: bag messages per second exporting an offline run (10 min
  at 1 kHz, 1.8 M messages; `--quick`: 1 min) to .mf4 (all three labelled topics), .asc and
  .blf (states and commands as 3.1 CAN frames per sample), and importing each back into a bag
  (`benchmarks/bench_can.py`).
- **CAN bridge**: the bridge node on python-can's virtual bus with the benchmark as the bench
  (a sample's two frames every ms) and a stand-in controller answering each state at once, in
  one process: bench frames → /clutch_rig/state, /clutch_rig/command → RigCommand, the round
  trip, and the bridge reader thread's CPU per frame (`bench_can.bridge_latency`).

- **clutch-tune**: launches judged per second by a study's trials (optuna's TPE asks, the
  box of Monte-Carlo launches is simulated and judged, optuna is told) on one worker process
  per core and on a local Dask cluster of one single-threaded worker per core, against the
  same trials in the calling process (`benchmarks/bench_tune.py`).

## What bounds the figures

- The offline rows are bound by the plant kernel (the RK4 substeps of the driveline); the
  controller is a small share. On a virtual machine two vCPUs do not always run as two cores,
  so the sweep row varies most from run to run.
- A two-process lockstep period is bound by Fast DDS: a state and its command cross between
  processes every period, against a few µs of Python work. Recorded, the recorder is a third
  process that takes several messages a period. In one process the cost left is the rclpy
  publishes and the two callbacks. `benchmarks/bench_lockstep.py` breaks a period down
  (the pieces, a bare two-process ping-pong floor, each process's CPU per period).
- Late periods in real time depend on how the host schedules the vCPUs, quiet or loaded.
  Under the built-in load, `clutch-param set` processes (normal priority, a new DDS
  participant each) may not find the node within their 5 s; the rig's answers and recording
  are not affected by that.
- The recorder's ceiling is measured against a subscriber that does nothing but count: it
  cannot be above that subscriber's own ceiling on the same machine.

Every bench script also runs alone with its own detailed figures (`make bench-details`);
`python benchmarks/soak.py --minutes 5 --record` runs the real-time rig and prints memory and
late periods over time.
"""


def page(figures: dict) -> str:
    """docs/benchmarks.md: the table, the machine it was measured on, how to regenerate it."""
    host = figures.get("machine", {})
    load = figures.get("load", {})
    quick = " with `--quick` (shorter runs, fewer repeats: not final)" if figures.get(
        "quick") else ""
    return "\n".join([
        "# Benchmarks",
        "",
        "This page is written by `make bench` (`benchmarks/bench.py`); do not edit it by hand.",
        "To regenerate it, run `make bench` on an otherwise idle machine (about 6 minutes of",
        "full CPU); `python benchmarks/bench.py --quick` is shorter but its figures are not",
        "final. Every row is measured against its baseline in the same run.",
        "",
        "## Machine",
        "",
        f"- measured {host.get('date', 'unknown')}{quick}, commit {host.get('commit', 'unknown')}",
        f"- {host.get('nproc', '?')} CPUs (nproc), {host.get('cpu_model', 'unknown')}",
        f"- Python {host.get('python', '?')}, {host.get('system', '?')}",
        f"- load average {load.get('start', NAN):.1f} at the start, {load.get('end', NAN):.1f}"
        " at the end (the benchmark's own load included; other jobs' load makes figures not"
        " final)",
        "",
        "## Results",
        "",
        markdown_table(table_rows(figures)),
        "",
        ABOUT_ROWS,
    ])


def write_page(path: Path, figures: dict) -> Path:
    """The page, written whole or not at all."""
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(page(figures))
    tmp.replace(path)
    return path


def main(args: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="shorter runs, fewer repeats")
    parser.add_argument("--json", help="also write every figure to this file")
    parser.add_argument("--page", default=str(PAGE),
                        help="the Markdown page to write (default docs/benchmarks.md)")
    parser.add_argument("--no-page", action="store_true", help="print the table only")
    parser.add_argument("--from-json", metavar="FILE",
                        help="write the page from the figures a --json run saved; measure "
                        "nothing")
    options = parser.parse_args(args)
    if options.from_json:
        figures = json.loads(Path(options.from_json).read_text())
    else:
        figures = measure(options.quick)
        figures["machine"] = machine()
    print("\n" + markdown_table(table_rows(figures)))
    load = figures.get("load", {})
    print(f"\n{figures.get('machine', {}).get('nproc', '?')} CPUs; load average "
          f"{load.get('start', NAN):.1f} at start, {load.get('end', NAN):.1f} at the end "
          "(other jobs' load makes figures not final)")
    if options.json and not options.from_json:
        Path(options.json).write_text(json.dumps(figures, indent=1, default=str))
    if not options.no_page:
        print(f"page: {write_page(Path(options.page), figures)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
