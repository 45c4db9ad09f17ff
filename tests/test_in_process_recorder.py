"""The recorder as a node of the one-process rig (``one_process_rig --record``): its bag of a
lockstep run holds the same messages, topic by topic in the same order, as the recorder
process writes for the same one-process run, with the same QoS and parameter records; its
log times are each sample's own sim time (the recorder process stamps a message with the
last /clock it has taken over DDS by the time it writes it: that sample's or a later one,
varying from run to run)."""

from __future__ import annotations

import dataclasses
import signal

import numpy as np
import pytest

from clutch_bag.bag import read_bag
from clutch_msgs_config import interface as itf
from launch_scripts.rig import plan_rig, write_params_file

pytestmark = pytest.mark.ros

# every topic whose content a lockstep run fixes (not /diagnostics, /parameter_events: wall
# clock rates and parameter services)
DETERMINED_TOPICS = (*itf.rig_topics(), itf.CLOCK_TOPIC, itf.VEHICLE_TOPIC)


def _plain(value):
    """A decoded message as plain, exactly comparable values (arrays as their bytes)."""
    if dataclasses.is_dataclass(value):
        return tuple((f.name, _plain(getattr(value, f.name)))
                     for f in dataclasses.fields(value) if f.name != "__msgtype__")
    if isinstance(value, np.ndarray):
        return (str(value.dtype), value.tobytes())
    if isinstance(value, list | tuple):
        return tuple(_plain(v) for v in value)
    return value


def _content(bag_dir) -> dict[str, list]:
    """Per topic: every message as (log time ns, decoded content), in the bag's order."""
    bag = read_bag(bag_dir, topics=DETERMINED_TOPICS)
    out: dict[str, list] = {topic: [] for topic in bag.topics if topic in DETERMINED_TOPICS}
    for message in bag.messages:
        out[message.topic].append((message.log_time_ns, _plain(bag.decode(message))))
    return out


def _run(procs, name: str, *args: str) -> None:
    plant = procs.start(name, "launch_scripts", "one_process_rig", *args)
    assert plant.wait(60) == 0, procs.log(name)


def test_in_process_bag_equals_the_recorder_process_bag(procs, tmp_path):
    # the controller's watchdogs off: they run on the wall clock, so a plant held for its
    # recorder on a loaded machine would add safe commands that no lockstep run fixes
    plan = plan_rig("standard_launch", duration=1.0, one_process=True, record=True,
                    sets=["clutch_controller:feedback_timeout=0",
                          "clutch_controller:frozen_feedback_timeout=0"])
    params = write_params_file(tmp_path / "params.yaml", plan.node_parameters())
    ros_args = ["--ros-args", "--params-file", str(params)]
    # today's one-process rig: the recorder a process of its own, on sim time
    reference = tmp_path / "reference"
    procs.start("recorder", "clutch_bag", "recorder", "-o", str(reference), "--ros-args",
                "-p", "use_sim_time:=true")
    _run(procs, "separate", *ros_args)
    assert procs.stop("recorder", signal.SIGINT) == 0, procs.log("recorder")
    # the recorder in the nodes' process, no recorder process at all
    in_process = tmp_path / "in_process"
    _run(procs, "in_process", "--record", str(in_process), *ros_args)

    expected, got = _content(reference), _content(in_process)
    assert got.keys() == expected.keys()
    assert len(got[itf.STATE_TOPIC]) == 1001
    for topic in expected:  # the same messages, in the same order
        assert [c for _, c in got[topic]] == [c for _, c in expected[topic]], topic
        # stamped with their sample's /clock: never before it, and exactly it in process
        assert all(r >= g for (g, _), (r, _) in zip(got[topic], expected[topic],
                                                     strict=True)), topic
    clock = [t for t, _ in got[itf.CLOCK_TOPIC]]
    assert clock == [k * 1_000_000 for k in range(1001)]
    for topic in (itf.STATE_TOPIC, itf.COMMAND_TOPIC, itf.CONTROLLER_STATUS_TOPIC):
        assert [t for t, _ in got[topic]] == clock, topic
    bag, ref = read_bag(in_process), read_bag(reference)
    assert {t: bag.qos[t] for t in got} == {t: ref.qos[t] for t in got}
    # both nodes' parameters in force; a recorder process reads them over the services and
    # can miss a node on a loaded machine, so the reference is compared node by node
    assert set(bag.parameters()) == {itf.PLANT_NODE, itf.CONTROLLER_NODE}
    assert ref.parameters(), procs.log("recorder")
    assert all(bag.parameters()[node] == values for node, values in ref.parameters().items())
    # taken from the publishers: nothing lost, the plant started on its report
    assert bag.metadata["clutch_rig/recorder"][f"samples_lost:{itf.STATE_TOPIC}"] == "0"
    log = procs.log("in_process")
    assert "[clutch_recorder]" in log and "simulation started" in log


def test_a_full_disk_ends_the_one_process_rig_in_words(procs, tmp_path):
    # the recorder's write error ends the nodes' process (exit 3); clutch-rig says so, and
    # the bag keeps its whole chunks, readable
    import subprocess

    disk = tmp_path / "disk"
    disk.mkdir()
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=1m", "tmpfs", str(disk)],
                          capture_output=True, text=True)
    if done.returncode:
        pytest.skip(f"cannot mount a tmpfs here ({done.stderr.strip()})")
    try:
        result = procs.run([*procs.command("launch_scripts", "clutch-rig"), "--one-process",
                            "--duration", "30", "--runs-dir", str(disk / "runs"),
                            "--domain-id", str(procs.domain)], timeout=120)
        bag = read_bag(next((disk / "runs").glob("*/bag")))
    finally:
        subprocess.run(["umount", "-l", str(disk)], capture_output=True)
    assert result.returncode == 1, result.stdout + result.stderr
    lines = [x for x in result.stderr.splitlines() if "recording stopped" in x]
    assert len(lines) == 1 and "disk full at t = " in lines[0], result.stderr
    seconds = float(lines[0].partition("disk full at t = ")[2].split()[0])
    assert 0 < seconds < 30  # sim time, as the messages are stamped
    assert "the nodes' process ended with it" in result.stderr
    assert "Traceback" not in result.stderr
    assert bag.counts[itf.STATE_TOPIC] > 100 and bag.metadata["clutch_rig/recorder"]["stopped"]


def test_topics_to_be_handed_over_get_no_dds_reader_unless_they_are_not(procs, tmp_path):
    # a topic the nodes of the process hand over has no DDS subscription at any time; one
    # announced but not handed over (a real-time rig publishes no /clock) is subscribed
    import rclpy

    from clutch_bag.recorder import RecorderNode

    context = rclpy.Context()
    rclpy.init(context=context, domain_id=procs.domain)
    try:
        announced = [itf.STATE_TOPIC, itf.COMMAND_TOPIC, itf.CLOCK_TOPIC]
        recorder = RecorderNode(tmp_path / "bag", in_process=announced, context=context)
        try:
            def readers(topic: str) -> int:
                return len(recorder.get_subscriptions_info_by_topic(topic))

            assert [readers(t) for t in announced] == [0, 0, 0]
            assert readers(itf.CONTROLLER_STATUS_TOPIC) == 1  # not announced: over DDS
            recorder.take_in_process([itf.STATE_TOPIC, itf.COMMAND_TOPIC], sim_time=True)
            assert [readers(t) for t in announced] == [0, 0, 1]
            assert recorder.in_process == {itf.STATE_TOPIC, itf.COMMAND_TOPIC}
        finally:
            recorder.close()
            recorder.destroy_node()
    finally:
        rclpy.shutdown(context=context)
    assert itf.STATE_TOPIC in read_bag(tmp_path / "bag").topics


@pytest.mark.parametrize(("sim_time", "topics", "clock_readers"), [
    (True, None, 1),                      # the recording's reader sets the log time
    (True, [itf.STATE_TOPIC], 1),         # /clock not recorded: the time source's reader
    (False, None, 1),                     # wall time: the recording's reader only
])
def test_a_sim_time_recorder_reads_clock_once(tmp_path, sim_time, topics, clock_readers):
    import rclpy
    from conftest import fresh_domain

    from clutch_bag.recorder import RecorderNode

    context = rclpy.Context()
    rclpy.init(args=["--ros-args", "-p", f"use_sim_time:={str(sim_time).lower()}"],
               context=context, domain_id=fresh_domain())
    try:
        node = RecorderNode(tmp_path / "bag", topics=topics, context=context)
        readers = [s for s in node.subscriptions if s.topic_name == itf.CLOCK_TOPIC]
        assert len(readers) == clock_readers
        assert (node.log_time_ns() == 0) is sim_time  # sim time: no /clock taken yet
        node.writer.close()
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)
