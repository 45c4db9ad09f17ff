"""Soak: the rig in real time at 1 kHz for several minutes; memory and late periods over time.

Starts plant, controller and recorder as separate processes (realtime, endless plant), reads
each process's resident memory every 10 s and the plant's late-period and loop-rate figures
from /diagnostics, then stops everything cleanly and prints the growth. Not part of the test
suite (it takes minutes): `python benchmarks/soak.py --minutes 5`.
"""

from __future__ import annotations

import argparse
import os
import random
import signal
import subprocess
import tempfile
import time
from pathlib import Path


def rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--minutes", type=float, default=3.0)
    parser.add_argument("--record", action="store_true", help="also run the recorder")
    options = parser.parse_args()

    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray

    from launch_scripts.rig import find_executable

    domain = random.randint(150, 200)
    env = {**os.environ, "ROS_DOMAIN_ID": str(domain),
           "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
    work = Path(tempfile.mkdtemp(prefix="soak-"))
    procs = {
        "plant": subprocess.Popen([*find_executable("clutch_plant", "plant_node")], env=env,
                                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL),
        "controller": subprocess.Popen([*find_executable("clutch_controller",
                                                         "controller_node")], env=env,
                                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL),
    }
    if options.record:
        procs["recorder"] = subprocess.Popen(
            [*find_executable("clutch_bag", "recorder"), "-o", str(work / "bag")], env=env,
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain)
    node = rclpy.create_node("soak_probe", context=context)
    latest: dict[str, str] = {}
    node.create_subscription(DiagnosticArray, "/diagnostics", lambda m: latest.update(
        {kv.key: kv.value for s in m.status if s.name.startswith("clutch_plant")
         for kv in s.values}), 10)
    executor = rclpy.executors.SingleThreadedExecutor(context=context)
    executor.add_node(node)
    rows = []
    start = time.monotonic()
    try:
        while time.monotonic() - start < options.minutes * 60:
            until = time.monotonic() + 10
            while time.monotonic() < until:
                executor.spin_once(timeout_sec=0.1)
            row = {"t": time.monotonic() - start,
                   **{n: rss_mb(p.pid) for n, p in procs.items()},
                   "late": int(latest.get("late_periods", 0)),
                   "rate": float(latest.get("loop_rate_hz", 0))}
            rows.append(row)
            print("  ".join(f"{k} {v:8.1f}" for k, v in row.items()), flush=True)
    finally:
        for p in procs.values():
            p.send_signal(signal.SIGINT)
        for p in procs.values():
            p.wait(20)
        node.destroy_node()
        rclpy.shutdown(context=context)
    first, last = rows[1] if len(rows) > 1 else rows[0], rows[-1]
    span = (last["t"] - first["t"]) / 60
    for name in procs:
        print(f"{name}: RSS {first[name]:.1f} -> {last[name]:.1f} MB over {span:.1f} min")
    late_rate = (last["late"] - first["late"]) / max(span, 1e-9)
    print(f"plant: {last['late']} late periods in all, {late_rate:.0f} per minute after the "
          f"first 10 s; loop rate at the end {last['rate']:.0f} Hz")


if __name__ == "__main__":
    main()
