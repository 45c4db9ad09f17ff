"""Bag throughput and memory, each figure beside a baseline measured in the same run.

1. Recorder zero-loss ceiling: two publisher processes send Float64 on 10 topics at stepped
   total rates for 5 s each; the recorder (a separate process, as on the rig) records them.
   Baseline: a bare rclpy subscriber on the same EventsExecutor that only counts. The
   ceiling is the highest offered rate at which every message arrived.
2. Recorder at rig rate under load: the real-time rig (plant, controller, recorder) for
   10 s, quiet, then with a CPU hog on each core and a `clutch-param set` every second:
   state samples lost (seq gaps) and samples lost before the recorder (DDS sequence gaps).
3. Report on long runs: synthetic rig bags (state, command and controller status at 1 kHz,
   /clock, per-signal topics at 100 Hz) of 1 and 10 minutes are streamed and judged by
   ``clutch-report`` in a child process: messages/s against rosbags' raw read of the same
   bag, and peak resident memory against the bag's size (and the interpreter's own).
4. Writer cost per message (one process, no DDS): ``BagWriter.write`` of rig-sized state
   messages into zstd chunks, against ``mcap.writer.Writer.add_message`` (the library
   alone, into a file) on the same messages; best of 5 rounds of 200,000.
Run: make bench (or python benchmarks/bench_bag.py [--quick]). ROS domains: a random id in
``CLUTCH_TEST_DOMAINS`` (lo:hi) when set, else in 150-200.
"""

from __future__ import annotations

import argparse
import os
import random
import resource
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

PUBLISHER = r'''
import sys, time, rclpy
from std_msgs.msg import Float64
from rclpy.qos import QoSProfile
rate, seconds = float(sys.argv[1]), float(sys.argv[2])
first, count = int(sys.argv[3]), int(sys.argv[4])
rclpy.init()
node = rclpy.create_node(f"bench_publisher_{first}")
pubs = [node.create_publisher(Float64, f"/bench/t{i}", QoSProfile(depth=1000))
        for i in range(first, first + count)]
deadline = time.monotonic() + 20
while time.monotonic() < deadline and any(p.get_subscription_count() == 0 for p in pubs):
    time.sleep(0.01)
time.sleep(1.0)
msg = Float64()
period = count / rate
start = time.monotonic()
sent = k = failed = 0
while time.monotonic() - start < seconds:
    for p in pubs:
        msg.data = float(k)
        try:
            p.publish(msg)
            sent += 1
        except Exception:
            failed += 1
    k += 1
    delay = start + k * period - time.monotonic()
    if delay > 0:
        time.sleep(delay)
print(sent, time.monotonic() - start, failed, flush=True)
time.sleep(1.0)
'''

COUNTER = r'''
import signal, sys, rclpy
from std_msgs.msg import Float64
from rclpy.qos import QoSProfile
from rclpy.experimental import EventsExecutor
rclpy.init(signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
node = rclpy.create_node("bench_counter")
count = [0]
def on_message(data):
    count[0] += 1
subs = [node.create_subscription(Float64, f"/bench/t{i}", on_message, QoSProfile(depth=1000),
                                 raw=True) for i in range(int(sys.argv[1]))]
executor = EventsExecutor()
executor.add_node(node)
stop = []
signal.signal(signal.SIGINT, lambda *_: stop.append(1))
while not stop:
    executor.spin_once(timeout_sec=0.1)
print(count[0], flush=True)
'''

HOG = "import time\nend = time.monotonic() + {s}\nwhile time.monotonic() < end: pass\n"


def _env() -> dict[str, str]:
    lo, _, hi = os.environ.get("CLUTCH_TEST_DOMAINS", "150:200").partition(":")
    return {**os.environ, "ROS_DOMAIN_ID": str(random.randint(int(lo), int(hi or lo))),
            "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}


def ceiling_step(mode: str, rate: float, topics: int = 10, publishers: int = 2,
                 seconds: float = 5.0) -> tuple[int, float, int]:
    """(sent, offered msg/s, received) for the recorder or the bare counting subscriber."""
    from clutch_bag.bag import read_bag
    from launch_scripts.rig import find_executable

    env = _env()
    work = Path(tempfile.mkdtemp(prefix="bench-bag-"))
    if mode == "recorder":
        receiver = subprocess.Popen([*find_executable("clutch_bag", "recorder"), "-o",
                                     str(work / "bag"), "--regex", "^/bench/"],
                                    env=env, stdout=subprocess.DEVNULL,
                                    stderr=subprocess.DEVNULL)
    else:
        receiver = subprocess.Popen([sys.executable, "-c", COUNTER, str(topics)], env=env,
                                    stdout=subprocess.PIPE, text=True)
    time.sleep(1.5)
    per = topics // publishers
    senders = [subprocess.Popen([sys.executable, "-c", PUBLISHER, str(rate / publishers),
                                 str(seconds), str(i * per), str(per)], env=env,
                                stdout=subprocess.PIPE, text=True) for i in range(publishers)]
    results = [s.communicate(timeout=120)[0].split() for s in senders]
    sent = sum(int(r[0]) for r in results)
    elapsed = max(float(r[1]) for r in results)
    receiver.send_signal(signal.SIGINT)
    if mode == "recorder":
        receiver.wait(60)
        received = sum(read_bag(work / "bag", topics=()).counts.values())
    else:
        received = int(receiver.communicate(timeout=60)[0])
    shutil.rmtree(work, ignore_errors=True)
    return sent, sent / elapsed, received


def recorder_ceiling(rates: list[float]) -> dict[str, float]:
    """Prints the steps; returns the zero-loss ceilings (msg/s) of "recorder" and "bare"."""
    print("1. zero-loss ceiling (2 publisher processes, 10 topics, 5 s per step)")
    best = {"bare": 0.0, "recorder": 0.0}
    for mode in best:
        misses = 0
        for rate in rates:
            sent, offered, received = ceiling_step(mode, rate)
            lost = sent - received
            print(f"   {mode:8} offered {offered:7.0f} msg/s: received {received}/{sent}, "
                  f"lost {lost}", flush=True)
            if lost == 0:
                best[mode] = max(best[mode], offered)
                misses = 0
            else:
                misses += 1
                if misses == 2:
                    break
    ratio = best["recorder"] / best["bare"] if best["bare"] else float("nan")
    print(f"   ceiling: recorder {best['recorder']:.0f} msg/s, bare subscriber (baseline) "
          f"{best['bare']:.0f} msg/s, ratio {ratio:.2f}")
    return best


def rig_under_load(seconds: float = 10.0) -> None:
    from clutch_analysis.report import analyse
    from launch_scripts.rig import find_executable

    print(f"2. recorder at rig rate, real time, {seconds:.0f} s")
    rows = {}
    for loaded in (False, True):
        env = _env()
        work = Path(tempfile.mkdtemp(prefix="bench-rig-"))
        started = [subprocess.Popen([*find_executable(pkg, exe), *args], env=env,
                                    stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
                   for pkg, exe, args in (("clutch_bag", "recorder", ["-o", str(work / "bag")]),
                                          ("clutch_controller", "controller_node", []),
                                          ("clutch_plant", "plant_node", []))]
        hogs = [subprocess.Popen([sys.executable, "-c", HOG.format(s=seconds + 3)])
                for _ in range(os.cpu_count() or 2)] if loaded else []
        param = [*find_executable("launch_scripts", "clutch-param"), "set",
                 "/clutch_controller", "slip_pid.p"]
        setters = []
        start = time.monotonic()
        for k in range(int(seconds)):
            time.sleep(max(0.0, start + k - time.monotonic()))
            if loaded:
                setters.append(subprocess.Popen([*param, str(1.52 + 0.01 * k)], env=env,
                                                stdout=subprocess.DEVNULL,
                                                stderr=subprocess.DEVNULL))
        time.sleep(max(0.0, start + seconds - time.monotonic()))
        for process in (*hogs, *setters):
            process.kill()
        for process in reversed(started):
            process.send_signal(signal.SIGINT)
            process.wait(30)
        report = analyse(work / "bag")
        dds = sum(v for k, v in report.recorder.items()
                  if k.startswith("samples_lost:") and isinstance(v, int))
        rows[loaded] = (report.metrics.samples, report.lost["state"].samples,
                        report.lost.get("command").samples if "command" in report.lost else 0,
                        dds)
        shutil.rmtree(work, ignore_errors=True)
    for loaded, (samples, lost, unanswered, dds) in rows.items():
        print(f"   {'hog on each core + param set/s' if loaded else 'quiet (baseline)':31} "
              f"{samples} state samples, {lost} lost (seq gaps), {dds} lost before the "
              f"recorder (DDS sequence gaps); {unanswered} states without a command")


def write_long_run(path: Path, minutes: float) -> tuple[int, float]:
    """A rig-like bag of ``minutes`` at 1 kHz; returns (messages, write s)."""
    import math

    from clutch_bag.bag import BagWriter, qos_dict
    from clutch_msgs_config import interface as itf
    from clutch_msgs_config.serialized import PackedMultiArray, packed_clock, packed_float64

    state_cdr, command_cdr, status_cdr = (PackedMultiArray(labels).pack for labels in (
        itf.STATE_LABELS, itf.COMMAND_LABELS, itf.CONTROLLER_STATUS_LABELS))
    float64_cdr, clock_cdr = packed_float64().pack, packed_clock().pack
    samples = int(minutes * 60_000) + 1
    start = time.perf_counter()
    count = 0
    with BagWriter(path) as writer:
        for topic in (itf.STATE_TOPIC, itf.COMMAND_TOPIC, itf.CONTROLLER_STATUS_TOPIC):
            writer.add_topic(topic, itf.FLOAT64_MULTI_ARRAY, [qos_dict(depth=1000)])
        writer.add_topic(itf.CLOCK_TOPIC, itf.CLOCK, [qos_dict(depth=10,
                                                               reliability="best_effort")])
        for topic in itf.SIGNAL_TOPICS.values():
            writer.add_topic(topic, itf.FLOAT64, [qos_dict(depth=1000)])
        lock = samples * 0.5
        for k in range(samples):
            t = k * 1e-3
            slip = max(0.0, 100.0 * (1.0 - k / lock)) + 0.05 * math.sin(2 * math.pi * 7.3 * t)
            state = dict.fromkeys(itf.STATE_LABELS, 0.0)  # by label: the layout grows
            state.update(seq=k, time=t, engine_speed=100.0 + 0.1 * math.sin(t),
                         clutch_speed=100.0 - slip, gearbox_speed=99.0 - slip,
                         wheel_speed=(100.0 - slip) / 13.65, slip_speed=slip,
                         clutch_torque=20.0 + math.cos(t),
                         wheel_torque=300.0 * (1 - slip / 100.0), engine_torque=25.0,
                         clutch_capacity=30.0, clutch_stuck=float(slip <= 0.05),
                         plate_temperature=20.0, slip_rate_at_lock=math.nan,
                         friction_coefficient=0.3)
            values = [state[label] for label in itf.STATE_LABELS]
            status = dict.fromkeys(itf.CONTROLLER_STATUS_LABELS, 0.0)
            status.update(seq=k, time=t, slip_speed_ref=slip, engine_speed_ref=100.0)
            ns = k * 1_000_000
            writer.write(itf.CLOCK_TOPIC, ns, clock_cdr(k // 1000, (k % 1000) * 10**6))
            writer.write(itf.STATE_TOPIC, ns, state_cdr(values))
            writer.write(itf.COMMAND_TOPIC, ns, command_cdr((k, 25.0, 20.0 + t)))
            writer.write(itf.CONTROLLER_STATUS_TOPIC, ns, status_cdr(
                [status[label] for label in itf.CONTROLLER_STATUS_LABELS]))
            count += 4
            if k % 10 == 0:
                for name, topic in itf.SIGNAL_TOPICS.items():  # each signal by its label
                    value = values[itf.STATE_INDEX[name]]
                    writer.write(topic, ns, float64_cdr(value))
                    count += 1
    return count, time.perf_counter() - start


REPORT_CHILD = r'''
import sys, time
from clutch_analysis import report

def peak_kb():
    # VmHWM: this process's own peak; ru_maxrss would carry the high-water mark of the
    # parent it was forked from (the benchmark, hundreds of MB after the other rows)
    with open("/proc/self/status") as status:
        return next(int(line.split()[1]) for line in status if line.startswith("VmHWM:"))

if sys.argv[1] == "imports":
    import numpy, matplotlib  # what the report loads before it reads
    print(peak_kb(), 0.0)
    raise SystemExit
start = time.perf_counter()
run = report.analyse(sys.argv[1])
print(peak_kb(), time.perf_counter() - start, run.metrics.samples)
'''


def _child(arg: str) -> list[str]:
    out = subprocess.run([sys.executable, "-c", REPORT_CHILD, arg], capture_output=True,
                         text=True, timeout=1800)
    if out.returncode:
        raise RuntimeError(out.stderr)
    return out.stdout.split()


def report_streaming(lengths: list[float]) -> list[dict[str, float]]:
    """Prints the figures; returns them per run length (read_rate and raw_rate in msg/s,
    peak_ratio: peak resident memory over the bag's size)."""
    from rosbags.highlevel import AnyReader

    from clutch_bag.bag import typestore

    print("3. report on long synthetic rig runs (state, command, status, /clock at 1 kHz; "
          "signals at 100 Hz)")
    base_kb = int(_child("imports")[0])
    figures = []
    print(f"   interpreter with the report's imports: {base_kb / 1024:.0f} MB resident")
    for minutes in lengths:
        work = Path(tempfile.mkdtemp(prefix="bench-report-"))
        total, write_s = write_long_run(work / "bag", minutes)
        size = sum(f.stat().st_size for f in (work / "bag").glob("*.mcap"))
        start = time.perf_counter()
        with AnyReader([work / "bag"], default_typestore=typestore()) as reader:
            raw = sum(1 for _ in reader.messages())
        raw_s = time.perf_counter() - start
        peak_kb, read_s, samples = _child(str(work / "bag"))
        peak = int(peak_kb) * 1024
        print(f"   {minutes:4.0f} min: {total:,} messages, {size / 1e6:.1f} MB zstd (written "
              f"at {total / write_s:,.0f} msg/s)")
        print(f"        read + judge {total / float(read_s):,.0f} msg/s ({samples} samples); "
              f"rosbags raw read (baseline) {raw / raw_s:,.0f} msg/s; ratio "
              f"{raw_s / float(read_s):.2f}")
        print(f"        peak resident {peak / 1e6:.0f} MB = {peak / size:.2f}x the bag "
              f"({(peak - base_kb * 1024) / size:.2f}x above the interpreter's "
              f"{base_kb / 1024:.0f} MB)")
        figures.append({"minutes": minutes, "messages": total, "bag_mb": size / 1e6,
                        "read_rate": total / float(read_s), "raw_rate": raw / raw_s,
                        "peak_ratio": peak / size,
                        "above_interpreter_ratio": (peak - base_kb * 1024) / size})
        shutil.rmtree(work, ignore_errors=True)
    return figures


def writer_cost(messages: int = 200_000, rounds: int = 5) -> None:
    from mcap.writer import CompressionType, IndexType, Writer

    from clutch_bag.bag import BagWriter, qos_dict
    from clutch_msgs_config import interface as itf
    from clutch_msgs_config.serialized import PackedMultiArray

    state = PackedMultiArray(itf.STATE_LABELS)
    payloads = [state.pack([float(k)] * state.size) for k in range(1000)]
    work = Path(tempfile.mkdtemp(prefix="bench-writer-"))

    def library(path: Path) -> float:
        with open(path, "wb") as stream:
            writer = Writer(stream, chunk_size=256 * 1024, compression=CompressionType.ZSTD,
                            index_types=IndexType.ALL)
            writer.start(profile="ros2", library="bench")
            schema = writer.register_schema(itf.FLOAT64_MULTI_ARRAY, "ros2msg", b"")
            channel = writer.register_channel(itf.STATE_TOPIC, "cdr", schema, {})
            add = writer.add_message
            start = time.perf_counter()
            for k in range(messages):
                add(channel, k, payloads[k % 1000], k, k)
            writer.finish()
            return time.perf_counter() - start

    def ours(path: Path) -> float:
        with BagWriter(path) as writer:
            writer.add_topic(itf.STATE_TOPIC, itf.FLOAT64_MULTI_ARRAY, [qos_dict(depth=1000)])
            write = writer.write
            topic = itf.STATE_TOPIC
            start = time.perf_counter()
            for k in range(messages):
                write(topic, k, payloads[k % 1000], k)
        return time.perf_counter() - start

    best = {"library": float("inf"), "ours": float("inf")}
    for r in range(rounds):
        for name, run in (("library", library), ("ours", ours)):
            path = work / f"{name}{r}"
            best[name] = min(best[name], run(path) / messages * 1e6)
            shutil.rmtree(path, ignore_errors=True) if path.is_dir() else path.unlink()
    shutil.rmtree(work, ignore_errors=True)
    print(f"4. writer cost per message ({len(payloads[0])} B state messages, zstd chunks of "
          f"256 KiB, best of {rounds} x {messages:,})")
    print(f"   BagWriter.write {best['ours']:.2f} us; mcap.writer.Writer.add_message alone "
          f"(baseline) {best['library']:.2f} us; ratio {best['ours'] / best['library']:.2f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="fewer steps, a shorter run")
    parser.add_argument("--only", choices=("ceiling", "rig", "report", "writer"))
    parser.add_argument("--minutes", type=float, nargs="+", help="report run lengths")
    options = parser.parse_args()
    print(f"machine: {os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f} at start")
    if options.only in (None, "ceiling"):
        recorder_ceiling([10_000, 30_000, 50_000] if options.quick
                         else [10_000, 20_000, 30_000, 40_000, 50_000, 60_000, 80_000])
    if options.only in (None, "rig"):
        rig_under_load(5.0 if options.quick else 10.0)
    if options.only in (None, "report"):
        report_streaming(options.minutes or ([1.0] if options.quick else [1.0, 10.0]))
    if options.only in (None, "writer"):
        writer_cost(50_000 if options.quick else 200_000)
    print(f"load average at the end {os.getloadavg()[0]:.1f}; child CPU "
          f"{resource.getrusage(resource.RUSAGE_CHILDREN).ru_utime:.0f} s")


if __name__ == "__main__":
    main()
