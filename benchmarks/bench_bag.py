"""Bag throughput: recorder messages/s with zero loss, report read speed on a long run.

1. A publisher process sends Float64 messages on 10 topics at a stepped total rate for 5 s
   each; the recorder (a separate process, as on the rig) records them; the highest rate at
   which every message arrives is the sustained zero-loss throughput.
2. A long synthetic run (10 min at 1 kHz: 600,001 state samples plus per-signal topics) is
   written with BagWriter, then read back and judged by the report (messages/s).
Run: make bench.
"""

from __future__ import annotations

import os
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from array import array
from pathlib import Path

PUBLISHER = r'''
import sys, time, rclpy
from std_msgs.msg import Float64
from rclpy.qos import QoSProfile
rate, seconds, topics = float(sys.argv[1]), float(sys.argv[2]), int(sys.argv[3])
rclpy.init()
node = rclpy.create_node("bench_publisher")
pubs = [node.create_publisher(Float64, f"/bench/t{i}", QoSProfile(depth=1000))
        for i in range(topics)]
deadline = time.monotonic() + 10
while time.monotonic() < deadline and any(p.get_subscription_count() == 0 for p in pubs):
    time.sleep(0.01)
time.sleep(0.5)
msg = Float64()
period = topics / rate
start = time.monotonic()
sent = 0
k = 0
while time.monotonic() - start < seconds:
    for p in pubs:
        msg.data = float(k)
        p.publish(msg)
        sent += 1
    k += 1
    due = start + k * period
    delay = due - time.monotonic()
    if delay > 0:
        time.sleep(delay)
print(sent, time.monotonic() - start)
time.sleep(1.0)
'''


def recorder_throughput(rate: float, topics: int = 10, seconds: float = 5.0):
    from clutch_bag.bag import read_bag
    from launch_scripts.rig import find_executable

    work = Path(tempfile.mkdtemp(prefix="bench-bag-"))
    env = {**os.environ, "ROS_DOMAIN_ID": str(random.randint(150, 200)),
           "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
    recorder = subprocess.Popen([*find_executable("clutch_bag", "recorder"), "-o",
                                 str(work / "bag"), "--regex", "^/bench/"], env=env,
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    time.sleep(1.0)
    out = subprocess.run([sys.executable, "-c", PUBLISHER, str(rate), str(seconds),
                          str(topics)], env=env, capture_output=True, text=True, timeout=120)
    sent, elapsed = out.stdout.split()
    recorder.send_signal(signal.SIGINT)
    recorder.wait(30)
    received = sum(read_bag(work / "bag", topics=()).counts.values())
    shutil.rmtree(work, ignore_errors=True)
    return int(sent), float(elapsed), received


def report_read_speed():
    from rclpy.serialization import serialize_message
    from std_msgs.msg import Float64, Float64MultiArray, MultiArrayDimension

    from clutch_bag.bag import BagWriter, qos_dict
    from clutch_bag.report import analyse
    from clutch_msgs_config import interface as itf

    work = Path(tempfile.mkdtemp(prefix="bench-report-"))
    samples = 600_001
    state = Float64MultiArray()
    state.layout.dim = [MultiArrayDimension(label=",".join(itf.STATE_LABELS),
                                            size=len(itf.STATE_LABELS), stride=1)]
    start = time.perf_counter()
    with BagWriter(work / "bag") as writer:
        writer.add_topic(itf.STATE_TOPIC, itf.FLOAT64_MULTI_ARRAY, [qos_dict(depth=100)])
        for topic in itf.SIGNAL_TOPICS.values():
            writer.add_topic(topic, itf.FLOAT64, [qos_dict(depth=100)])
        for k in range(samples):
            t = k * 1e-3
            slip = 100.0 * max(0.0, 1.0 - t / 300.0)
            state.data = array("d", (k, t, 100.0, 100.0 - slip, 100.0 - slip, 7.0, slip, 10.0,
                                     100.0, 12.0, 12.0, float(slip == 0), 0.0, 0.0))
            ns = int(k * 1e6)
            writer.write(itf.STATE_TOPIC, ns, serialize_message(state))
            for topic in itf.SIGNAL_TOPICS.values():
                writer.write(topic, ns, serialize_message(Float64(data=slip)))
    written = time.perf_counter() - start
    total = samples * (1 + len(itf.SIGNAL_TOPICS))
    size = sum(f.stat().st_size for f in (work / "bag").glob("*.mcap"))
    start = time.perf_counter()
    report = analyse(work / "bag")
    read = time.perf_counter() - start
    shutil.rmtree(work, ignore_errors=True)
    return total, written, read, size, report.metrics.samples


def main() -> None:
    print("recorder (separate process, 10 topics, 5 s per step):")
    best = 0.0
    for rate in (5_000, 10_000, 20_000, 40_000):
        sent, elapsed, received = recorder_throughput(rate)
        lost = sent - received
        print(f"  offered {sent / elapsed:8.0f} msg/s: recorded {received}/{sent}, lost {lost}")
        if lost == 0:
            best = max(best, sent / elapsed)
    print(f"  sustained with zero loss: {best:.0f} msg/s")
    total, written, read, size, samples = report_read_speed()
    print(f"report on a 10 min, 1 kHz synthetic run ({total} messages, {size / 1e6:.1f} MB "
          f"zstd): write {total / written:.0f} msg/s, read + judge {total / read:.0f} msg/s "
          f"({samples} state samples)")


if __name__ == "__main__":
    main()
