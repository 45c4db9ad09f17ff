"""Rig orchestration and timing: one-process mode, flow control against the recorder, a
complete lockstep bag under CPU load, the launch arguments, and the real-time settings of a
node's process (SCHED_FIFO, affinity, mlockall, gc) with their fallbacks."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys

import numpy as np
import pytest
from clutch_sim.closed_loop import simulate
from test_ros_rig import run_rig

from clutch_msgs_config import interface as itf
from clutch_msgs_config.config import ConfigError
from clutch_msgs_config.realtime import HISTOGRAM_EDGES_US, LatencyStats, parse_cpus
from launch_scripts.rig import plan_from_launch_arguments


def _assert_trace_equals_offline(report) -> None:
    offline = simulate("standard_launch")
    np.testing.assert_array_equal(report.trace["time"], offline.trace["time"])
    for name in ("engine_speed", "clutch_speed", "wheel_speed", "clutch_torque"):
        np.testing.assert_allclose(report.trace[name], offline.trace[name], atol=1e-6,
                                   err_msg=name)


@pytest.mark.ros
def test_one_process_lockstep_run_matches_offline(procs, tmp_path):
    result, report = run_rig(procs, tmp_path, "--one-process")
    assert "one process" in result.stdout
    _assert_trace_equals_offline(report)
    log = next((tmp_path / "runs").glob("*/plant.log")).read_text()
    assert "[clutch_controller]" in log and "[clutch_plant]" in log  # both in one process


@pytest.mark.ros
def test_lockstep_bag_is_complete_with_a_cpu_hog_on_each_core(procs, tmp_path):
    # a recorder that falls behind must not lose samples: the plant waits for it (flow
    # control) and starts only when every topic is matched at both ends
    hogs = [subprocess.Popen([sys.executable, "-c", "import time\nend = time.monotonic() + "
                              "60\nwhile time.monotonic() < end: pass"])
            for _ in range(os.cpu_count() or 2)]
    try:
        run_rig(procs, tmp_path, "--duration", "2")
    finally:
        for hog in hogs:
            hog.kill()
            hog.wait()
    from clutch_bag.bag import read_bag

    bag = read_bag(next((tmp_path / "runs").glob("*/bag")))
    assert bag.counts[itf.STATE_TOPIC] == 2001 and bag.counts[itf.CLOCK_TOPIC] == 2001
    for topic in itf.SIGNAL_TOPICS.values():
        assert bag.counts[topic] == 201, topic
    seqs = [int(bag.decode(m).data[0]) for m in bag.messages if m.topic == itf.STATE_TOPIC]
    assert seqs == list(range(2001))


class RecorderStandIn:
    """The test plays controller and recorder: answers every state, reports progress."""

    def __init__(self, probe) -> None:
        from std_msgs.msg import Float64MultiArray, MultiArrayDimension

        self.probe = probe
        self.states: list[float] = []
        self.command = probe.node.create_publisher(Float64MultiArray, itf.COMMAND_TOPIC,
                                                   itf.ros_qos(itf.CONTROL_QOS))
        self.progress = probe.node.create_publisher(Float64MultiArray,
                                                    itf.RECORDER_PROGRESS_TOPIC,
                                                    itf.ros_qos(itf.PROGRESS_QOS))
        self.msg = Float64MultiArray()
        self.msg.layout.dim = [MultiArrayDimension(
            label=",".join(itf.RECORDER_PROGRESS_LABELS), size=4, stride=4)]
        probe.node.create_subscription(Float64MultiArray, itf.STATE_TOPIC, self._on,
                                       itf.ros_qos(itf.CONTROL_QOS))

    def _on(self, msg) -> None:
        from std_msgs.msg import Float64MultiArray

        seq = msg.data[0]
        self.states.append(seq)
        self.command.publish(Float64MultiArray(data=[seq, 0.0, 0.0]))

    def greet(self) -> None:
        """What a controller sends before its first state (seq -1: a safe command)."""
        from std_msgs.msg import Float64MultiArray

        if not self.states:
            self.command.publish(Float64MultiArray(data=[-1.0, 0.0, 0.0]))

    def report(self, seq: float) -> None:
        # this "recorder" records the state topic only, and has matched it
        mask = float(itf.topic_mask([itf.STATE_TOPIC]))
        self.msg.data = [float(seq), mask, mask, -1.0]  # no signal topics recorded
        self.progress.publish(self.msg)


@pytest.mark.ros
def test_lockstep_plant_waits_for_the_recorder_and_never_leads_it_by_more_than_allowed(
        procs, probe):
    stand_in = RecorderStandIn(probe)
    procs.start("plant", "clutch_plant", "plant_node", "--ros-args", "-p",
                "time_mode:=lockstep", "-p", "wait_for_subscribers:=1", "-p",
                "wait_for_recorder:=true", "-p", "record_lead_max:=20")
    assert probe.spin_until(lambda: stand_in.command.get_subscription_count() > 0, 20.0)
    probe.node.create_timer(0.01, stand_in.greet)
    probe.spin_for(1.0)
    assert stand_in.states == [], "the plant must not start before the recorder reports"
    stand_in.report(-1)
    assert probe.spin_until(lambda: stand_in.states, 10.0), procs.log("plant")
    probe.spin_for(1.0)  # answered at once, but the recorder has written nothing yet
    assert max(stand_in.states) == 19  # state 19 leads "-1" by 20
    assert stand_in.states == sorted(set(stand_in.states)), "no re-send while waiting"
    stand_in.report(10)
    assert probe.spin_until(lambda: max(stand_in.states) >= 30, 10.0)
    probe.spin_for(0.5)
    assert max(stand_in.states) == 30
    assert stand_in.states == [float(k) for k in range(31)]


def test_launch_arguments_one_process_and_foxglove_resolve_through_plan_rig():
    plan = plan_from_launch_arguments(scenario="", mode="lockstep", duration="1", record="true",
                                      one_process="true", foxglove="true",
                                      foxglove_port="9100")
    assert plan.one_process and plan.foxglove and plan.foxglove_port == 9100
    assert plan.plant["wait_for_recorder"] is True
    default = plan_from_launch_arguments(scenario="", mode="realtime", duration="",
                                         record="false")
    assert not default.one_process and not default.foxglove and default.foxglove_port == 8765
    assert default.plant["wait_for_recorder"] is False
    # real time: both nodes ask for SCHED_FIFO, locked memory and a frozen collector
    for values in (default.plant, default.controller):
        assert values["process.sched_priority"] == 80 and values["process.lock_memory"]


@pytest.mark.parametrize("arguments, words", [
    ({"one_process": "yes"}, "one_process:=yes"),
    ({"foxglove": "1"}, "foxglove:=1"),
    ({"foxglove_port": "http"}, "foxglove_port:=http"),
    ({"foxglove_port": "70000"}, "70000"),
])
def test_bad_launch_arguments_are_refused_in_words(arguments, words):
    with pytest.raises(ConfigError, match=words):
        plan_from_launch_arguments(scenario="", mode="lockstep", duration="", record="true",
                                   **arguments)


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
    from clutch_msgs_config.realtime import _request_cpu_latency

    text = _request_cpu_latency(0, device="/nonexistent/cpu_dma_latency")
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
