"""Recording, replay and reports through real bag files (rosbags and mcap readers)."""

from __future__ import annotations

import contextlib
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from bag_readers import every_reader
from conftest import Processes, fresh_domain

from clutch_analysis.report import analyse
from clutch_bag.bag import BagWriter, qos_dict, read_bag, typestore
from clutch_bag.recorder import RECORDER_NODE
from clutch_msgs_config import interface as itf
from clutch_msgs_config.config import node_params
from clutch_sim.closed_loop import simulate


@pytest.fixture
def recorded_run(lockstep_run):
    """The session's one lockstep closed-loop run recorded by the rig launcher: (bag, result)."""
    return lockstep_run.bag, lockstep_run.result


def test_round_trip_with_rosbags_anyreader(recorded_run):
    from rosbags.highlevel import AnyReader

    bag_dir, _ = recorded_run
    meta = yaml.safe_load((bag_dir / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["storage_identifier"] == "mcap" and meta["version"] == 9
    declared = {t["topic_metadata"]["name"]: t["message_count"]
                for t in meta["topics_with_message_count"]}
    counted: dict[str, int] = {}
    last: dict[str, int] = {}
    seqs, lags = [], []
    with AnyReader([bag_dir], default_typestore=typestore()) as reader:
        for connection, timestamp, raw in reader.messages():
            counted[connection.topic] = counted.get(connection.topic, 0) + 1
            assert timestamp >= last.get(connection.topic, 0), "log times out of order"
            last[connection.topic] = timestamp
            if connection.topic == itf.STATE_TOPIC:
                msg = reader.deserialize(raw, connection.msgtype)
                seqs.append(int(msg.data[0]))
                lags.append(timestamp * 1e-9 - msg.data[1])
    # log time = sim time at reception, not the wall clock (1.8e9 s away): as a rule at or
    # some periods after the sample (the recorder's queue may trail a lockstep loop); the
    # exact sample time travels in the message. rclpy's /clock reader (the node's ROS time,
    # as rosbag2's) is best effort, depth 1: under load it may miss a tick and trail a state
    assert max(abs(lag) for lag in lags) < 1.0, (min(lags), max(lags))
    assert -1e-9 <= float(np.median(lags)) < 0.5, float(np.median(lags))
    assert counted == {k: v for k, v in declared.items() if v}
    # none lost at 1 kHz: every sample 0..3000 once; the signal topics carry every 10th
    # (signal_rate 100 Hz), /clock every sample
    assert seqs == list(range(3001))
    for topic in itf.SIGNAL_TOPICS.values():
        assert counted[topic] == 301
    # /clock (reliable, the samples' history): any tick that still does not reach the
    # recorder is reported lost; recorded + reported lost accounts for every sample
    lost = read_bag(bag_dir, topics=()).metadata["clutch_rig/recorder"]
    assert counted[itf.CLOCK_TOPIC] + int(lost["samples_lost:/clock"]) == \
        counted[itf.STATE_TOPIC]


def test_round_trip_with_mcap_ros2_reader(recorded_run):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    bag_dir, _ = recorded_run
    mcap_file = next(bag_dir.glob("*.mcap"))
    with open(mcap_file, "rb") as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        header = reader.get_header()
        summary = reader.get_summary()
        assert header.profile == "ros2"
        assert {s.encoding for s in summary.schemas.values()} == {"ros2msg"}
        assert {c.message_encoding for c in summary.channels.values()} == {"cdr"}
        assert all("offered_qos_profiles" in c.metadata for c in summary.channels.values())
        assert {i.compression for i in summary.chunk_indexes} == {"zstd"}
        names = {m.name for m in reader.iter_metadata()}
        assert "rosbag2" in names
        count = 0
        for _schema, channel, _message, decoded in reader.iter_decoded_messages(
                topics=[itf.ENGINE_TORQUE_CMD_TOPIC, "/clutch_rig/engine_speed"]):
            assert channel.topic == "/clutch_rig/engine_speed"
            assert 0.0 < decoded.data < 200.0
            count += 1
    assert count == 301


def test_parameters_in_force_are_in_the_bag(recorded_run):
    bag = read_bag(recorded_run[0], topics=())
    params = bag.parameters()
    controller = params["clutch_controller"]
    defaults = node_params("clutch_controller")
    assert controller["slip_pid.p"] == defaults["slip_pid.p"] == 9.0
    assert controller["law"] == defaults["law"] == "disturbance_observer"
    assert params["clutch_plant"]["time_mode"] == "lockstep"


def test_report_of_a_lockstep_bag_equals_offline(recorded_run, tmp_path):
    bag_dir, _ = recorded_run
    report = analyse(bag_dir)
    offline = simulate("standard_launch").metrics
    for key in ("t_lock", "engine_speed_min", "dissipated_energy", "slip_rate_at_lock"):
        assert getattr(report.metrics, key) == pytest.approx(getattr(offline, key), rel=1e-6)
    out = subprocess.run([*Processes(0, tmp_path).command("clutch_analysis", "report"),
                          str(bag_dir), "-o", str(tmp_path)], capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 0, out.stderr
    assert "t_lock" in out.stdout and "gains in force" in out.stdout
    data = json.loads((tmp_path / "report.json").read_text())
    assert data[0]["metrics"]["t_lock"] == pytest.approx(offline.t_lock)
    for name in ("speeds.png", "slip.png", "torques.png"):
        assert (tmp_path / name).stat().st_size > 10_000


def test_two_bags_side_by_side(recorded_run, tmp_path):
    bag_dir, _ = recorded_run
    out = subprocess.run([*Processes(0, tmp_path).command("clutch_analysis", "report"),
                          str(bag_dir), str(bag_dir), "-o", str(tmp_path)],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert "metric" in out.stdout and out.stdout.count("t_lock") >= 3


def test_replayed_states_rerun_the_controller(recorded_run, tmp_path):
    """Play only the recorded plant states to a live controller in lockstep (each state when
    the previous one is answered): it answers every one, as recorded, at any load."""
    bag_dir, _ = recorded_run
    procs = Processes(fresh_domain(), tmp_path)
    answers_bag = tmp_path / "answers"
    try:
        procs.start("controller", "clutch_controller", "controller_node")
        procs.start("recorder", "clutch_bag", "recorder", "-o", str(answers_bag), "--topics",
                    itf.COMMAND_TOPIC)
        # commands are volatile: the recorder must be reading them before the first answer
        # (it subscribes once it sees the controller's writer; the writer then has to learn
        # of the new reader)
        assert procs.wait_for_log("recorder", f"recording {itf.COMMAND_TOPIC} "), \
            procs.log("recorder")
        time.sleep(2.0)
        player = procs.start("player", "clutch_bag", "player", str(bag_dir), "--topics",
                             itf.STATE_TOPIC, "--lockstep", "--wait", "20")
        player.wait(60)
        assert player.returncode == 0, procs.log("player")
        time.sleep(0.5)
    finally:
        procs.stop_all()

    def commands(path: Path) -> dict[int, tuple[float, float]]:
        bag = read_bag(path, topics=[itf.COMMAND_TOPIC])
        out: dict[int, tuple[float, float]] = {}
        for message in bag.messages:
            data = bag.decode(message).data
            out.setdefault(int(data[0]), (data[1], data[2]))
        return out

    recorded, answers = commands(bag_dir), commands(answers_bag)
    assert sorted(s for s in answers if s >= 0) == list(range(3001))
    for s in range(3001):
        assert answers[s] == pytest.approx(recorded[s], abs=1e-9), s


def _wait_for_states_on_disk(bag_dir: Path, states: int, timeout: float) -> bool:
    """Wait until the chunks a recording has finished in ``bag_dir`` hold more than
    ``states`` plant states (True) or ``timeout`` s pass (False)."""
    from clutch_bag.bag import BagError

    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if any(bag_dir.glob("*.mcap")):
            with contextlib.suppress(BagError):  # no whole chunk yet
                if read_bag(bag_dir, topics=()).counts.get(itf.STATE_TOPIC, 0) > states:
                    return True
        time.sleep(0.2)
    return False


def test_recorder_killed_keeps_the_finished_chunks(tmp_path):
    procs = Processes(fresh_domain(), tmp_path)
    bag_dir = tmp_path / "killed"
    try:
        procs.start("plant", "clutch_plant", "plant_node")
        procs.start("recorder", "clutch_bag", "recorder", "-o", str(bag_dir),
                    "--chunk-size", "65536")
        assert procs.wait_for_log("recorder", f"recording {itf.STATE_TOPIC} "), \
            procs.log("recorder")
        # kill once the finished 64 KiB chunks on disk hold over 1000 states (read as a torn
        # bag while it grows): under load the plant and recorder may take far over 1 s
        assert _wait_for_states_on_disk(bag_dir, 1000, timeout=60.0), procs.log("recorder")
        procs.stop("recorder", sig=signal.SIGKILL)
    finally:
        procs.stop_all()
    assert not (bag_dir / "metadata.yaml").exists()
    bag = read_bag(bag_dir, topics=[itf.STATE_TOPIC])
    assert bag.truncated and bag.counts[itf.STATE_TOPIC] > 1000
    seqs = [int(bag.decode(m).data[0]) for m in bag.messages]
    assert seqs == sorted(seqs)
    report = subprocess.run([*procs.command("clutch_analysis", "report"), str(bag_dir),
                             "--no-plots"], capture_output=True, text=True, timeout=60)
    assert report.returncode == 0, report.stderr
    assert "TRUNCATED" in report.stdout
    fixed = subprocess.run([*procs.command("clutch_bag", "clutch-bag-reindex"), str(bag_dir)],
                           capture_output=True, text=True, timeout=60)
    assert fixed.returncode == 0, fixed.stderr
    repaired = Path(str(bag_dir) + "_repaired")
    from rosbags.highlevel import AnyReader

    with AnyReader([repaired], default_typestore=typestore()) as reader:
        total = sum(1 for c, _, _ in reader.messages() if c.topic == itf.STATE_TOPIC)
    assert total == bag.counts[itf.STATE_TOPIC]
    assert not read_bag(repaired, topics=()).truncated


def _write_small_bag(path: Path, topics=("/other",)) -> Path:
    from rclpy.serialization import serialize_message
    from std_msgs.msg import Float64

    with BagWriter(path) as writer:
        for topic in topics:
            writer.add_topic(topic, "std_msgs/msg/Float64", [qos_dict()])
            for k in range(10):
                writer.write(topic, k * 1_000_000, serialize_message(Float64(data=float(k))))
    return path


@pytest.mark.parametrize("case", ["missing", "not_a_bag", "corrupt", "truncated", "no_rig"])
def test_bad_bags_get_one_clear_line(tmp_path, case, recorded_run):
    if case == "missing":
        target = tmp_path / "nope"
    elif case == "not_a_bag":
        target = tmp_path / "notes.txt"
        target.write_text("hello")
    elif case == "corrupt":
        target = tmp_path / "corrupt.mcap"
        target.write_bytes(b"\x89MCAP0\r\n" + os.urandom(5000))
    elif case == "truncated":
        good = next(recorded_run[0].glob("*.mcap")).read_bytes()
        target = tmp_path / "half.mcap"
        target.write_bytes(good[:200])
    else:
        target = _write_small_bag(tmp_path / "other_bag")
    out = subprocess.run([*Processes(0, tmp_path).command("clutch_analysis", "report"), str(target),
                          "--no-plots"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 2
    assert "Traceback" not in out.stderr and len(out.stderr.strip().splitlines()) == 1, \
        out.stderr


def test_writer_splits_by_size_and_reader_reads_all_files(tmp_path):
    from rclpy.serialization import serialize_message
    from std_msgs.msg import Float64

    path = tmp_path / "split"
    with BagWriter(path, chunk_size=4096, split_size=20_000) as writer:
        writer.add_topic("/x", "std_msgs/msg/Float64", [qos_dict(depth=5)])
        for k in range(5000):
            writer.write("/x", k * 1000, serialize_message(Float64(data=float(k))))
    files = sorted(path.glob("*.mcap"))
    assert len(files) > 2
    bag = read_bag(path)
    assert not bag.truncated and bag.counts["/x"] == 5000
    values = [bag.decode(m).data for m in bag.messages]
    assert values == [float(k) for k in range(5000)]
    assert bag.qos["/x"][0]["depth"] == 5


def test_cdr_of_rosbags_equals_rclpy(tmp_path):
    from rclpy.serialization import serialize_message
    from std_msgs.msg import Float64MultiArray

    msg = Float64MultiArray(data=np.arange(5.0).tolist())
    raw = serialize_message(msg)
    decoded = typestore().deserialize_cdr(raw, "std_msgs/msg/Float64MultiArray")
    assert list(decoded.data) == [0.0, 1.0, 2.0, 3.0, 4.0]


# ---------------------------------------------------------------- rosbag2 compatibility
def test_rosbag2_decodes_the_in_file_metadata_record(recorded_run):
    """The record rosbag2_storage_mcap reads for ``ros2 bag info x.mcap`` and the player:
    every key rosbag2's decoder needs (rules of yaml.hpp / qos.cpp, replayed)."""
    from mcap.reader import make_reader
    from rosbag2_rules import decode_qos_list, decode_serialized_metadata

    bag_dir, _ = recorded_run
    meta = yaml.safe_load((bag_dir / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    for mcap_file in sorted(bag_dir.glob("*.mcap")):
        with open(mcap_file, "rb") as stream:
            reader = make_reader(stream)
            records = [m for m in reader.iter_metadata() if m.name == "rosbag2"]
            channels = reader.get_summary().channels.values()
        assert len(records) == 1 and set(records[0].metadata) == {"serialized_metadata"}
        decoded = decode_serialized_metadata(records[0].metadata["serialized_metadata"])
        assert decoded["version"] == 9 and decoded["storage_identifier"] == "mcap"
        assert decoded["ros_distro"] == os.environ.get("ROS_DISTRO", "kilted")
        entry = next(f for f in decoded["files"] if f["path"] == mcap_file.name)
        assert entry["message_count"] == sum(t["message_count"] for t in decoded["topics"])
        assert entry["message_count"] == sum(meta["topics_with_message_count"][i]
                                             ["message_count"] for i in
                                             range(len(meta["topics_with_message_count"])))
        for channel in channels:   # what rosbag2 reads from each channel
            decode_qos_list(yaml.safe_load(channel.metadata["offered_qos_profiles"]))
            assert channel.metadata["topic_type_hash"].startswith("RIHS01_")


def test_rosbag2_decodes_metadata_yaml(recorded_run):
    from rosbag2_rules import decode_bag_metadata

    bag_dir, _ = recorded_run
    doc = yaml.safe_load((bag_dir / "metadata.yaml").read_text())
    decoded = decode_bag_metadata(doc["rosbag2_bagfile_information"])
    assert decoded["relative_file_paths"] == [f["path"] for f in decoded["files"]]
    assert decoded["duration"] > 0 and decoded["message_count"] > 3000
    state = next(t for t in decoded["topics"] if t["name"] == itf.STATE_TOPIC)
    assert state["offered_qos_profiles"][0]["depth"] == itf.PUBLISH_QOS.depth


def test_discovered_topics_keep_the_qos_the_graph_reports(procs, probe, tmp_path):
    from clutch_bag.recorder import offered_qos

    bag_dir = tmp_path / "bag"
    procs.start("plant", "clutch_plant", "plant_node")
    procs.start("recorder", "clutch_bag", "recorder", "-o", str(bag_dir), "--topics",
                itf.PARAMETER_EVENTS_TOPIC, itf.STATE_TOPIC)
    assert probe.spin_until(lambda: len(probe.node.get_publishers_info_by_topic(
        itf.PARAMETER_EVENTS_TOPIC)) >= 2, 20.0)
    probe.spin_for(2.0)
    graph = [offered_qos(p.qos_profile) for p in
             probe.node.get_publishers_info_by_topic(itf.PARAMETER_EVENTS_TOPIC)]
    procs.stop("recorder")
    bag = read_bag(bag_dir, topics=())
    recorded = bag.qos[itf.PARAMETER_EVENTS_TOPIC]
    assert recorded and all(profile in graph for profile in recorded), (recorded, graph)
    assert bag.qos[itf.STATE_TOPIC] == [qos_dict(depth=itf.PUBLISH_QOS.depth)]


def _threads_of(pid: int) -> list[int]:
    return [int(t) for t in os.listdir(f"/proc/{pid}/task")]


@pytest.mark.parametrize("priority", ["-5", "fifo:30"])
def test_the_recorders_priority_holds_for_every_thread(procs, tmp_path, priority):
    # Linux schedules threads: a nice value or a policy set on the main thread alone would
    # leave the DDS threads (started with the node, before the recorder raises it) behind
    recorder = procs.start("recorder", "clutch_bag", "recorder", "-o", str(tmp_path / "bag"),
                           "--priority", priority)
    assert procs.wait_for_log("recorder", "recording into"), procs.log("recorder")
    log = procs.log("recorder")
    if "refused" in log:  # no CAP_SYS_NICE here: said so, and nothing half-applied
        assert "normal priority" in log, log
        pytest.skip(f"this machine refuses {priority}: {log.strip()}")
    threads = _threads_of(recorder.pid)
    assert len(threads) > 3, threads  # the DDS threads are there
    if priority.startswith("fifo:"):
        assert {os.sched_getscheduler(t) for t in threads} == {os.SCHED_FIFO}, log
        assert {os.sched_getparam(t).sched_priority for t in threads} == {30}
    else:
        assert {os.getpriority(os.PRIO_PROCESS, t) for t in threads} == {-5}, log


# ---------------------------------------------------------------- loss accounting
LOSSY_PUBLISHER = r'''
import sys, time, rclpy
from std_msgs.msg import Float64MultiArray
from rclpy.qos import QoSProfile, ReliabilityPolicy
rclpy.init()
node = rclpy.create_node("lossy")
pub = node.create_publisher(Float64MultiArray, "/lossy",
                            QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT))
deadline = time.monotonic() + 20
while pub.get_subscription_count() == 0 and time.monotonic() < deadline:
    time.sleep(0.05)
time.sleep(0.5)
msg = Float64MultiArray(data=[1.0] * 200)
sent, start = 0, time.monotonic()
while time.monotonic() - start < float(sys.argv[1]):
    pub.publish(msg)
    sent += 1
    time.sleep(0.0002)
print(sent, flush=True)
'''


def test_recorder_counts_the_samples_dds_lost(procs, tmp_path):
    """A best-effort publisher keeps sending while the recorder is frozen (SIGSTOP): the
    samples that never arrived (gaps in the publication sequence) are counted and stored
    in the bag; recorded + lost is what was sent after the recording began."""
    bag_dir = tmp_path / "bag"
    recorder = procs.start("recorder", "clutch_bag", "recorder", "-o", str(bag_dir),
                           "--topics", "/lossy")
    publisher = subprocess.Popen([sys.executable, "-c", LOSSY_PUBLISHER, "4"], env=procs.env,
                                 stdout=subprocess.PIPE, text=True)
    # the publisher sends for 4 s from 0.5 s after the recorder's reader has matched: freeze
    # the recorder ~1 s into that
    assert procs.wait_for_log("recorder", "recording /lossy "), procs.log("recorder")
    time.sleep(1.5)
    recorder.send_signal(signal.SIGSTOP)
    time.sleep(1.5)
    recorder.send_signal(signal.SIGCONT)
    sent = int(publisher.communicate(timeout=60)[0])
    time.sleep(1.0)
    assert procs.stop("recorder") == 0
    bag = read_bag(bag_dir, topics=())
    lost = int(bag.metadata["clutch_rig/recorder"]["samples_lost:/lossy"])
    assert lost > 100, procs.log("recorder")
    assert bag.counts["/lossy"] + lost <= sent
    assert bag.counts["/lossy"] + lost >= sent - 100   # every sample accounted for
    assert "samples lost on /lossy" in procs.log("recorder")


HOG = "import time\nend = time.monotonic() + {s}\nwhile time.monotonic() < end: pass\n"


def test_recorder_loses_nothing_under_load(procs, probe, tmp_path):
    """Real time, a CPU hog on each core, a parameter set every second (a CLI process,
    as `ros2 param set`): every state sample the plant published is in the bag and DDS
    reported none lost. (Commands the controller did not answer under this load are the
    controller's real-time matter, not the recorder's.)"""
    bag_dir = tmp_path / "bag"
    seconds = 8.0
    procs.start("recorder", "clutch_bag", "recorder", "-o", str(bag_dir))
    procs.start("controller", "clutch_controller", "controller_node")
    procs.start("plant", "clutch_plant", "plant_node")
    # the setters start once the recorder listens to /parameter_events and the controller
    # announces on it (a change made before the recorder is up cannot be in the bag)
    def recorder_hears_the_controller() -> bool:
        subs = probe.node.get_subscriptions_info_by_topic(itf.PARAMETER_EVENTS_TOPIC)
        pubs = probe.node.get_publishers_info_by_topic(itf.PARAMETER_EVENTS_TOPIC)
        return (any(i.node_name == RECORDER_NODE for i in subs)
                and any(i.node_name == itf.CONTROLLER_NODE for i in pubs))

    assert probe.spin_until(recorder_hears_the_controller, 30.0), procs.log("recorder")
    probe.spin_for(0.5)  # matched in the graph; give the two endpoints a moment to pair
    hogs = [subprocess.Popen([sys.executable, "-c", HOG.format(s=seconds + 2)])
            for _ in range(os.cpu_count() or 2)]
    setters = []
    try:
        param = Processes(procs.domain, tmp_path).command("launch_scripts", "clutch-param")
        start = time.monotonic()
        for k in range(int(seconds)):   # one `param set` process started every second
            time.sleep(max(0.0, start + k - time.monotonic()))
            setters.append(subprocess.Popen(
                [*param, "set", "/clutch_controller", "slip_pid.p", str(1.52 + 0.01 * k)],
                env=procs.env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        done = [s.wait(60) == 0 for s in setters]
    finally:
        for hog in hogs:
            hog.kill()
        for setter in setters:
            if setter.poll() is None:
                setter.kill()
        procs.stop("plant")
        procs.stop("controller")
        time.sleep(0.5)
        procs.stop("recorder")
    report = analyse(bag_dir)
    assert report.metrics.samples > 3000
    assert report.lost["state"].samples == 0, report.lost
    assert all(v == 0 for key, v in report.recorder.items()
               if key.startswith("samples_lost")), report.recorder
    # every value a setter saw accepted is recorded (a setter killed at the end may have got
    # its change through without seeing the answer); counted by value: the controller's
    # parameter gate may announce one change in more than one event
    values = {round(c["value"], 6) for c in report.changes if c["name"] == "slip_pid.p"}
    assert sum(done) >= 1 and sum(done) <= len(values) <= len(done), (done, report.changes)


# ---------------------------------------------------------------- a full disk
@pytest.fixture(scope="module")
def full_disk_run(tmp_path_factory):
    """The rig (lockstep, 30 s) recording onto a 640 KiB tmpfs: the disk fills within ~2 s of
    plant time (``clutch-rig --duration 30`` onto a tmpfs of 1 MiB stopped at t = 2.7 s, of
    512 KiB at t = 0.8 s), and each lockstep second costs wall time."""
    base = tmp_path_factory.mktemp("fulldisk")
    disk = base / "disk"
    disk.mkdir()
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=640k", "tmpfs", str(disk)],
                          capture_output=True, text=True)
    if done.returncode:
        pytest.skip(f"cannot mount a tmpfs here ({done.stderr.strip()})")
    procs = Processes(fresh_domain(), base)
    result = procs.run([*procs.command("launch_scripts", "clutch-rig"), "--runs-dir",
                        str(disk / "runs"), "--duration", "30", "--domain-id",
                        str(procs.domain)], timeout=120)
    bag_dir = next((disk / "runs").glob("*/bag"))
    copy = base / "bag"   # off the tmpfs, before it goes
    shutil.copytree(bag_dir, copy)
    yield result, copy, sorted(p.name for p in bag_dir.iterdir())
    subprocess.run(["umount", "-l", str(disk)], capture_output=True)


def test_rig_ends_the_run_when_the_disk_is_full(full_disk_run):
    result, _, _ = full_disk_run
    assert result.returncode == 1
    line = [x for x in result.stderr.splitlines() if "recording stopped" in x]
    assert len(line) == 1 and re.search(r"recording stopped: disk full at t = \d+\.\d{3} s",
                                        line[0]), result.stderr
    assert "the engagement was ended" in result.stderr
    assert "Traceback" not in result.stderr


def test_a_full_disk_leaves_a_whole_bag(full_disk_run):
    """Every reader returns the same messages of the bag the recorder finished after
    ENOSPC; its record counts what it received and could not keep."""
    _, bag_dir, names = full_disk_run
    assert names == ["bag_0.mcap", "metadata.yaml"]      # no reserve or temporary left
    bag = read_bag(bag_dir, topics=())
    assert not bag.truncated and not bag.problems and bag.counts[itf.STATE_TOPIC] > 500
    assert {t: n for t, n in bag.metadata_counts.items() if n} == bag.counts
    record = bag.metadata["clutch_rig/recorder"]
    lost = int(record["messages_lost_writing"])
    assert int(record["messages_received"]) - lost == sum(bag.counts.values())
    assert re.fullmatch(r"recording stopped: disk full at t = \d+\.\d{3} s; "
                        rf"{lost:,} received messages lost \(.*\)", record["stopped"])
    got = every_reader(bag_dir)
    assert len(got["ours"]) == sum(bag.counts.values())
    for name in ("rosbags", "mcap", "mcap_stream"):
        assert got[name] == got["ours"], name
    assert [m[:2] for m in got["mcap_ros2"]] == [m[:2] for m in got["ours"]]


def test_topics_given_one_qos_profile_write_a_metadata_file_without_aliases(tmp_path):
    from rclpy.serialization import serialize_message
    from std_msgs.msg import Float64

    path = tmp_path / "shared_qos"
    profile = [qos_dict(depth=5)]
    with BagWriter(path) as writer:
        for topic in ("/a", "/b"):
            writer.add_topic(topic, "std_msgs/msg/Float64", profile)
            writer.write(topic, 1_000_000, serialize_message(Float64(data=1.0)))
    assert "&id" not in (path / "metadata.yaml").read_text()
    bag = read_bag(path)
    assert not bag.truncated and bag.counts == {"/a": 1, "/b": 1}
