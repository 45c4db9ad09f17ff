"""Real time at 1 kHz: the rig in realtime mode, quiet and under load, as rttest reports it.

    python benchmarks/bench_realtime.py [--seconds 10] [--domain-id 78] [--json out.json]

Runs ``clutch-rig --mode realtime`` (plant, controller and recorder as processes; the rig
asks for SCHED_FIFO 80, mlockall and a frozen garbage collector) twice: on the machine as it
is ("quiet": the baseline) and with the built-in load: a busy loop on every core and a
``clutch-param set`` (a new process each time, as ``ros2 param set``) every second, both
ending with the run. Prints per run: samples answered by the controller (state samples
whose command reached the plant), late periods, watchdog trips (plant ``commands_stale``
and controller ``feedback_stale`` episodes from the bag), state samples lost by the
recorder, and the plant's wake-up latency (min, mean, p99, max, histogram) from its log,
with the loaded run's figures as ratios against the quiet one. Asserts nothing.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import threading
from pathlib import Path

LIB = Path(sys.prefix) / "lib"
HOG = ("import sys, time\nend = time.monotonic() + float(sys.argv[1])\n"
       "while time.monotonic() < end: pass")  # one busy core, ending by itself


def _episodes(flags) -> int:
    """Rising edges of a 0/1 series: how many times a watchdog tripped."""
    count, before = 0, False
    for flag in flags:
        now = flag > 0.5
        count += now and not before
        before = now
    return count


def run(seconds: float, domain: int, loaded: bool, sets: list[str] = ()) -> dict:
    from clutch_bag.bag import read_bag
    from clutch_msgs_config import interface as itf

    work = Path(tempfile.mkdtemp(prefix="bench-rt-"))
    env = {**os.environ, "ROS_DOMAIN_ID": str(domain),
           "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
    stop = threading.Event()
    hogs: list[subprocess.Popen] = []
    param_sets = {"done": 0, "failed": 0}

    def started() -> bool:
        return any("simulation started" in p.read_text() for p in work.glob("*/plant.log"))

    def setter() -> None:  # a parameter set started every second, through the services,
        value = 1.52       # once the run has started (the controller exists); each call is
        calls: list[subprocess.Popen] = []  # a new process that may take longer than 1 s
        while not stop.wait(0.05) and not started():
            pass
        while not stop.wait(1.0):
            value = 1.53 if value == 1.52 else 1.52
            calls.append(subprocess.Popen(
                [str(LIB / "launch_scripts" / "clutch-param"), "set", "/clutch_controller",
                 "slip_pid.p", str(value)], env=env, stdout=subprocess.PIPE,
                stderr=subprocess.STDOUT, text=True))
        for call in calls:
            try:
                output, _ = call.communicate(timeout=30)
            except subprocess.TimeoutExpired:
                call.kill()
                output, _ = call.communicate()
            param_sets["done" if call.returncode == 0 else "failed"] += 1
            if call.returncode:
                param_sets["last_error"] = output.strip()[-200:]

    rig = subprocess.Popen([str(LIB / "launch_scripts" / "clutch-rig"), "--mode", "realtime",
                            "--duration", str(seconds), "--runs-dir", str(work),
                            *(f"--set={item}" for item in sets)], env=env,
                           stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    thread = None
    if loaded:
        hogs = [subprocess.Popen([sys.executable, "-c", HOG, str(seconds + 20)])
                for _ in range(os.cpu_count() or 2)]
        thread = threading.Thread(target=setter, daemon=True)
        thread.start()
    try:
        output, _ = rig.communicate(timeout=seconds + 120)
    finally:
        stop.set()
        for hog in hogs:
            hog.kill()
            hog.wait()
        if thread is not None:
            thread.join(35)
    run_dir = next(work.glob("*_realtime"), None)
    if run_dir is None or rig.returncode != 0:
        raise SystemExit(f"bench_realtime: the rig failed ({rig.returncode}):\n{output[-2000:]}")
    plant_log = (run_dir / "plant.log").read_text()
    summary = re.search(r"stop_time .* reached: (.*)", plant_log)
    histogram = re.search(r"wake-up latency histogram \(us\): (.*)", plant_log)
    figures = {"loaded": loaded, "rig_exit": rig.returncode, "param_sets": param_sets["done"],
               "param_sets_failed": param_sets["failed"],
               "param_error": param_sets.get("last_error", ""),
               "summary": summary.group(1) if summary else output[-500:]}
    if histogram:
        figures["histogram"] = histogram.group(1)
    wake = re.search(r"min (\d+) us, mean (\d+) us, p99 (\d+) us, max (\d+) us",
                     summary.group(1) if summary else "")
    if wake:
        figures.update(zip(("min_us", "mean_us", "p99_us", "max_us"), map(int, wake.groups()),
                           strict=True))
    periods = re.search(r"(\d+) periods in", figures["summary"])
    answered = re.search(r"answered (\d+) \(in time (\d+)\)", figures["summary"])
    late = re.search(r"late periods (\d+)", figures["summary"])
    if periods and answered and late:
        n = int(periods.group(1))
        figures.update(periods=n, answered=int(answered.group(1)),
                       answered_in_time=int(answered.group(2)), late_periods=int(late.group(1)))
    bag = read_bag(run_dir / "bag", topics=[itf.STATE_TOPIC, itf.CONTROLLER_STATUS_TOPIC])
    states = [bag.decode(m).data for m in bag.messages if m.topic == itf.STATE_TOPIC]
    status = [bag.decode(m).data for m in bag.messages
              if m.topic == itf.CONTROLLER_STATUS_TOPIC]
    stale_i = itf.STATE_LABELS.index("commands_stale")
    feedback_i = itf.CONTROLLER_STATUS_LABELS.index("feedback_stale")
    figures["recorded_states"] = len(states)
    figures["plant_stale_trips"] = int(_episodes(s[stale_i] for s in states))
    figures["controller_stale_trips"] = int(_episodes(s[feedback_i] for s in status))
    shutil.rmtree(work, ignore_errors=True)
    return figures


def rows(quiet: dict, loaded: dict) -> list[tuple[str, str, str, str]]:
    """(what, quiet, loaded, loaded / quiet) lines of the table."""
    def pct(d, key):
        return 100.0 * d.get(key, 0) / max(d.get("periods", 1), 1)

    def ratio(a, b):
        return f"{b / a:.1f}x" if a else "-"

    out = []
    for label, key, unit in (("answered", "answered", "%"),
                             ("answered in time", "answered_in_time", "%"),
                             ("late periods", "late_periods", "%")):
        out.append((f"{label} [{unit}]", f"{pct(quiet, key):.2f}", f"{pct(loaded, key):.2f}",
                    ratio(pct(quiet, key), pct(loaded, key))))
    for label, key in (("watchdog trips, plant", "plant_stale_trips"),
                       ("watchdog trips, controller", "controller_stale_trips")):
        out.append((label, str(quiet.get(key)), str(loaded.get(key)), ""))
    out.append(("states lost by the recorder",
                str(quiet.get("periods", 0) + 1 - quiet.get("recorded_states", 0)),
                str(loaded.get("periods", 0) + 1 - loaded.get("recorded_states", 0)), ""))
    for key in ("min_us", "mean_us", "p99_us", "max_us"):
        out.append((f"wake-up latency {key[:-3]} [us]", str(quiet.get(key)),
                    str(loaded.get(key)), ratio(quiet.get(key, 0), loaded.get(key, 0))))
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--domain-id", type=int, default=78)
    parser.add_argument("--json", help="also write the figures to this file")
    parser.add_argument("--set", action="append", default=[], metavar="NODE:NAME=VALUE",
                        help="passed to clutch-rig (e.g. clutch_plant:process.gc=disable)")
    options = parser.parse_args()
    load = os.getloadavg()[0]
    quiet = run(options.seconds, options.domain_id, loaded=False, sets=options.set)
    loaded = run(options.seconds, options.domain_id, loaded=True, sets=options.set)
    print(f"real time 1 kHz, {options.seconds:g} s each (load average {load:.1f} on "
          f"{os.cpu_count()} cores before the quiet run); loaded: a busy loop on each core, "
          f"the recorder, a clutch-param set every second ({loaded['param_sets']} done, "
          f"{loaded['param_sets_failed']} failed)")
    print(f"{'':34}{'quiet':>10}{'loaded':>10}{'ratio':>8}")
    for what, q, lo, r in rows(quiet, loaded):
        print(f"{what:34}{q:>10}{lo:>10}{r:>8}")
    for name, figures in (("quiet", quiet), ("loaded", loaded)):
        print(f"{name} histogram (us): {figures.get('histogram', '-')}")
    if options.json:
        Path(options.json).write_text(json.dumps({"quiet": quiet, "loaded": loaded}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
