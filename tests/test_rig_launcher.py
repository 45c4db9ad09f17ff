"""Whole rig runs through the launcher (``clutch-rig``) over real DDS: the nodes in separate
processes or in one, lockstep and realtime, each scenario's trace that of the offline
simulator, and a complete lockstep bag with a CPU hog on each core."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest
from ros_helpers import run_rig

from clutch_msgs_config import interface as itf
from clutch_sim.closed_loop import simulate

pytestmark = pytest.mark.ros


def test_lockstep_run_over_ros_matches_offline(procs, tmp_path):
    result, report = run_rig(procs, tmp_path)
    offline = simulate("standard_launch")
    m, o = report.metrics, offline.metrics
    # the paper's headline, over ROS 2
    assert m.locked and 1.2 <= m.t_lock <= 1.8, result.stdout
    assert m.engine_speed_min >= 90.0 and not m.stalled
    assert m.t_lock == pytest.approx(o.t_lock, rel=0.02)
    # every sample arrived, in order, and the traces agree: same code, same doubles on the
    # wire (CDR float64 is exact), so anything above round-off is a lost or late sample
    assert len(report.trace["time"]) == len(offline.trace["time"])
    np.testing.assert_array_equal(report.trace["time"], offline.trace["time"])
    for name in ("engine_speed", "clutch_speed", "wheel_speed", "clutch_torque"):
        np.testing.assert_allclose(report.trace[name], offline.trace[name], atol=1e-6,
                                   err_msg=name)
    assert "offline simulator" in result.stdout and "t_lock" in result.stdout


def test_open_loop_scenario_over_ros_stalls_like_offline(procs, tmp_path):
    # paper VI.2 with the same command line as offline: the controller node answers every
    # sample with the scenario's fixed torques
    _, report = run_rig(procs, tmp_path, "--scenario", "open_loop_stall")
    offline = simulate("open_loop_stall")
    assert report.metrics.stalled and offline.metrics.stalled
    np.testing.assert_allclose(report.trace["engine_speed"], offline.trace["engine_speed"],
                               atol=1e-6)


def test_basic_two_plate_scenario_over_ros_equals_offline(procs, tmp_path):
    # paper III / VI.1: the plant node runs the two-plate model, the controller node feeds
    # the input torque (open loop); same command line as offline
    _, report = run_rig(procs, tmp_path, "--scenario", "basic_two_plate")
    offline = simulate("basic_two_plate")
    assert report.trace["engine_speed"][-1] == pytest.approx(32.5, abs=0.3)
    for name in ("engine_speed", "clutch_speed"):
        np.testing.assert_allclose(report.trace[name], offline.trace[name], atol=1e-6)


def test_realtime_run_over_ros_engages(procs, tmp_path):
    # a shared machine can stall a process past the 0.1 s watchdogs (the VM loses its CPU:
    # steal time); the rig's safe reaction then opens the clutch, as documented, and the
    # report says when. Such a run is no test of the engagement: up to 3 runs, each one
    # locks or reports a safe reaction, and the first run without one is judged
    for attempt in range(3):
        result, report = run_rig(procs, tmp_path / str(attempt), "--mode", "realtime")
        m = report.metrics
        reactions = [s for spells in report.safe_reactions.values() for s in spells]
        if not reactions:
            break
        assert any("safe" in w for w in report.warnings), report.warnings
    else:
        pytest.fail(f"3 realtime runs all had safe reactions: {report.warnings}")
    logs = "".join(p.read_text() for p in sorted((tmp_path / str(attempt)).glob("*/*/*.log")))
    # the command of sample k lands at k+1 or k+2 (round trip vs the 1 ms period), which
    # moves the lock-up by up to ~0.3 s with the paper's weak slip gains: the bar is "engages,
    # no kill", close to the deterministic run
    assert m.locked and abs(m.t_lock - simulate("standard_launch").metrics.t_lock) < 0.5, (
        result.stdout + logs)
    assert m.engine_speed_min >= 90.0 and not m.stalled
    # at 1 kHz in real time the samples come 1 ms apart (late periods are caught up)
    assert np.median(np.diff(report.trace["time"])) == pytest.approx(1e-3)


def _assert_trace_equals_offline(report) -> None:
    offline = simulate("standard_launch")
    np.testing.assert_array_equal(report.trace["time"], offline.trace["time"])
    for name in ("engine_speed", "clutch_speed", "wheel_speed", "clutch_torque"):
        np.testing.assert_allclose(report.trace[name], offline.trace[name], atol=1e-6,
                                   err_msg=name)


def test_one_process_lockstep_run_matches_offline(procs, tmp_path):
    result, report = run_rig(procs, tmp_path, "--one-process")
    assert "one process" in result.stdout
    _assert_trace_equals_offline(report)
    log = next((tmp_path / "runs").glob("*/plant.log")).read_text()
    assert "[clutch_controller]" in log and "[clutch_plant]" in log  # both in one process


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
