"""The real-time settings of a node's process (clutch_msgs_config.realtime: SCHED_FIFO,
affinity, mlockall, a CPU latency request, gc) with their fallbacks, the wake-up latency
statistics, and the settings in force on a node's /diagnostics."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys

import numpy as np
import pytest

from clutch_msgs_config import interface as itf
from clutch_msgs_config.realtime import HISTOGRAM_EDGES_US, LatencyStats, parse_cpus


def test_latency_statistics_agree_with_numpy():
    rng = np.random.default_rng(7)
    samples = rng.exponential(80e-6, 5000) + 5e-6  # s
    stats = LatencyStats(window=10000)
    for value in samples:
        stats.add(float(value))
    us = samples * 1e6
    summary = stats.summary()
    assert summary["samples"] == 5000
    assert summary["min_us"] == pytest.approx(us.min())
    assert summary["max_us"] == pytest.approx(us.max())
    assert summary["mean_us"] == pytest.approx(us.mean())
    assert summary["p99_us"] == pytest.approx(np.percentile(us, 99, method="inverted_cdf"))
    counts = dict(stats.histogram())
    assert sum(counts.values()) == 5000
    assert counts["0-10"] == int((us < 10).sum())
    assert counts[f">={HISTOGRAM_EDGES_US[-1]}"] == int((us >= HISTOGRAM_EDGES_US[-1]).sum())


def test_cpu_lists_parse_and_bad_ones_are_refused():
    assert parse_cpus("1") == {1} and parse_cpus("0,1") == {0, 1} and parse_cpus("0-1") == {0, 1}
    for bad in ("x", "1-0", "-1"):
        with pytest.raises(ValueError):
            parse_cpus(bad)


APPLY = r"""
import json, os, sys
from clutch_msgs_config.realtime import apply_process_settings
warnings = []
status = apply_process_settings(json.loads(sys.argv[1]), warnings.append)
policies = {os.sched_getscheduler(int(t)) for t in os.listdir("/proc/self/task")}
print(json.dumps({"status": status, "warnings": warnings, "fifo": policies == {os.SCHED_FIFO},
                  "affinity": sorted(os.sched_getaffinity(0))}))
"""


def _apply_in_child(values: dict) -> dict:
    out = subprocess.run([sys.executable, "-c", APPLY, json.dumps(values)],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout)


def test_real_time_settings_say_what_is_in_force():
    got = _apply_in_child({"process.sched_priority": 10, "process.lock_memory": True,
                           "process.gc": "freeze", "process.cpus": "0"})
    status = got["status"]
    # where the OS permits it (root here) every thread is SCHED_FIFO; else it says refused
    assert got["fifo"] == status["sched"].startswith("SCHED_FIFO 10"), status
    assert got["fifo"] or status["sched"].startswith("refused")
    assert got["affinity"] == [0] and status["cpus"] == "CPUs 0"
    assert status["memory"].startswith(("locked", "refused"))
    assert status["gc"] == "frozen after start-up"
    assert len(got["warnings"]) == sum(v.startswith("refused") for v in status.values())


CPU_LATENCY = r"""
import json, sys
from clutch_msgs_config.realtime import CPU_DMA_LATENCY, apply_process_settings
status = apply_process_settings({"process.cpu_dma_latency": int(sys.argv[1])})
try:
    with open(CPU_DMA_LATENCY, "rb") as device:  # the aggregate request now in force
        held = int.from_bytes(device.read(4), "little", signed=True)
except OSError:
    held = None
print(json.dumps({"status": status["cpu_latency"], "held": held}))
"""


def _cpu_latency_in_child(microseconds: int) -> dict:
    out = subprocess.run([sys.executable, "-c", CPU_LATENCY, str(microseconds)],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout)


def test_a_cpu_latency_request_is_held_while_the_process_runs():
    got = _cpu_latency_in_child(7)
    if got["status"].startswith("refused"):  # no /dev/cpu_dma_latency or not root: said so
        assert got["held"] is None or got["held"] != 7
        pytest.skip(f"no PM QoS request here: {got['status']}")
    assert got["status"].startswith("7 us (PM QoS request"), got
    assert got["held"] == 7                  # the kernel's aggregate is our request
    after = _cpu_latency_in_child(-1)        # -1 touches nothing: the request went with us
    assert after["status"] == "as the system sets it" and after["held"] != 7


def test_a_refused_cpu_latency_request_says_why():
    from clutch_msgs_config.realtime import request_cpu_latency

    text = request_cpu_latency(0, device="/nonexistent/cpu_dma_latency")
    assert text.startswith("refused (No such file or directory)"), text


def test_a_refused_real_time_setting_falls_back_and_is_logged_once():
    cpus = max(os.sched_getaffinity(0)) + 1  # a CPU this machine does not have
    got = _apply_in_child({"process.cpus": str(cpus)})
    assert got["status"]["cpus"].startswith("refused") and got["status"]["sched"].startswith(
        "normal")
    assert got["affinity"] == sorted(os.sched_getaffinity(0))  # unchanged
    assert len(got["warnings"]) == 1 and "cpus" in got["warnings"][0]


@pytest.mark.ros
def test_node_real_time_settings_show_on_diagnostics(procs, probe):
    from diagnostic_msgs.msg import DiagnosticArray

    seen: dict[str, str] = {}

    def on_diag(msg) -> None:
        for status in msg.status:
            if status.name.startswith("clutch_plant"):
                seen.update({kv.key: kv.value for kv in status.values})

    probe.node.create_subscription(DiagnosticArray, itf.DIAGNOSTICS_TOPIC, on_diag, 10)
    proc = procs.start("plant", "clutch_plant", "plant_node", "--ros-args", "-p",
                       "process.sched_priority:=5", "-p", "process.gc:=disable")
    assert probe.spin_until(lambda: "rt_sched" in seen and "wakeup_p99_us" in seen, 20.0), \
        procs.log("plant")
    tasks = os.listdir(f"/proc/{proc.pid}/task")
    fifo = all(os.sched_getscheduler(int(t)) == os.SCHED_FIFO for t in tasks)
    assert fifo == seen["rt_sched"].startswith("SCHED_FIFO 5"), seen["rt_sched"]
    assert seen["rt_gc"].startswith("frozen, off")
    assert float(seen["wakeup_max_us"]) >= float(seen["wakeup_p99_us"]) >= float(
        seen["wakeup_min_us"])
    assert procs.stop("plant", sig=signal.SIGINT) == 0
    assert procs.log("plant").count("gc frozen, off") == 1  # one line says what is in force
