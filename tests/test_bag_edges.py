"""Bags at their edges: what a bag misses at its start, in its middle and at its end, said in
the plant's own seq and time by the report and by clutch-bag-reindex (clutch_bag.edges).

One lockstep rig run is recorded whole by the launcher; a realtime plant left running is
recorded by a recorder started after it (it misses the first states) and by one killed
with SIGKILL by its PID. The whole bag is then damaged on disk as a
disk, a copy or a crash damages it: cut at 10 %, the first states left out, the first chunk
damaged, eight bad bytes over the magic, metadata.yaml removed or spoiled. Counts are
cross-checked with the mcap library and rosbags reading the same files.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import struct
import subprocess
import time
from pathlib import Path

import pytest
import yaml
from conftest import Processes, fresh_domain

from clutch_analysis.report import analyse
from clutch_bag.bag import BagReader, BagWriter, typestore
from clutch_msgs_config import interface as itf

DURATION = 3.0      # s of plant time of the whole run (its stop_time)
LATE_STOP = 600.0   # s: the stop_time of the plant the late recorders join
RATE = 1000.0       # Hz, the plant's control rate (the contract's default)


def _state_seqs(bag: Path) -> list[int]:
    """The state seqs in a bag, read by rosbags (not our reader)."""
    from rosbags.highlevel import AnyReader

    out = []
    with AnyReader([bag], default_typestore=typestore()) as reader:
        connections = [c for c in reader.connections if c.topic == itf.STATE_TOPIC]
        for connection, _, raw in reader.messages(connections=connections):
            msg = reader.deserialize(raw, connection.msgtype)
            out.append(int(msg.data[itf.STATE_LABELS.index("seq")]))
    return sorted(set(out))


def _mcap_states(mcap_file: Path) -> list[int]:
    """The state seqs the mcap library's streaming reader gets from one file (it reads up
    to a torn end)."""
    from mcap.exceptions import McapError
    from mcap.stream_reader import StreamReader

    seqs = set()
    topics = {}
    with open(mcap_file, "rb") as stream:
        try:
            for record in StreamReader(stream, skip_magic=False).records:
                kind = type(record).__name__
                if kind == "Channel":
                    topics[record.id] = record.topic
                elif kind == "Message" and topics.get(record.channel_id) == itf.STATE_TOPIC:
                    seqs.add(_seq_and_time(record.data)[0])
        except (McapError, EOFError, ValueError, struct.error):  # a torn end: read up to it
            pass
    return sorted(seqs)


def _seq_and_time(raw: bytes) -> tuple[int, float]:
    """seq and plant time of a serialized state, decoded by rosbags."""
    msg = typestore().deserialize_cdr(raw, itf.FLOAT64_MULTI_ARRAY)
    return (int(msg.data[itf.STATE_LABELS.index("seq")]),
            float(msg.data[itf.STATE_LABELS.index("time")]))


def _tool(package: str, executable: str, *args, procs: Processes) -> subprocess.CompletedProcess:
    return subprocess.run([*procs.command(package, executable), *map(str, args)],
                          capture_output=True, text=True, timeout=120)


@pytest.fixture(scope="module")
def run(lockstep_run):
    """A whole lockstep rig run (the session's default run: standard_launch, DURATION s,
    the launcher's own recorder), read by rosbags too."""
    whole = lockstep_run.bag
    return {"whole": whole, "procs": lockstep_run.procs, "report": analyse(whole),
            "seqs": _state_seqs(whole)}


@pytest.fixture(scope="module")
def late_run(tmp_path_factory):
    """A realtime plant (stop_time LATE_STOP) already running when two recorders start: one
    stopped with SIGINT after a second of states, one killed with SIGKILL by its PID once
    some chunks are on disk."""
    base = tmp_path_factory.mktemp("late")
    procs = Processes(fresh_domain(), base)
    late_bag, killed_bag = base / "late", base / "killed"
    try:
        procs.start("plant", "clutch_plant", "plant_node", "--ros-args", "-p",
                    f"stop_time:={LATE_STOP}")
        assert procs.wait_for_log("plant", "simulation started", timeout=60), \
            procs.log("plant")
        late = procs.start("late", "clutch_bag", "clutch-record", "-o", str(late_bag))
        killed = procs.start("killed", "clutch_bag", "clutch-record", "-o", str(killed_bag),
                             "--chunk-size", "16384")
        for name in ("late", "killed"):
            assert procs.wait_for_log(name, "started late", timeout=60), procs.log(name)
            assert procs.wait_for_log(name, "parameters of /clutch_plant", timeout=30), \
                procs.log(name)
        mcap = killed_bag / "killed_0.mcap"
        deadline = time.monotonic() + 30
        while mcap.stat().st_size < 50_000:   # some chunks on disk, then the kill
            assert time.monotonic() < deadline, procs.log("killed")
            time.sleep(0.05)
        os.kill(killed.pid, signal.SIGKILL)
        killed.wait(10)
        time.sleep(0.5)
        assert procs.stop("late") == 0 and late.returncode == 0, procs.log("late")
    finally:
        procs.stop_all()
    return {"late": late_bag, "killed": killed_bag, "procs": procs}


def _copy(run, tmp_path: Path, name: str) -> Path:
    bag = tmp_path / name
    shutil.copytree(run["whole"], bag)
    return bag


def _missing(text: str, where: str) -> tuple[int, int, int, float, float]:
    """(samples, first seq, last seq, first time, last time) of a 'missing <where>' line."""
    found = re.search(rf"missing {where}: ([\d,]+) state samples? \(seq (\d+)-?(\d*), "
                      rf"t = ([\d.]+)-([\d.]+) s\)", text)
    assert found, text
    n, a, b, t0, t1 = found.groups()
    return int(n.replace(",", "")), int(a), int(b or a), float(t0), float(t1)


def test_the_whole_run_misses_nothing(run):
    report = run["report"]
    assert run["seqs"][0] == 0 and report.edges.first_seq == 0
    assert report.edges.start is None and report.edges.end is None, report.warnings
    assert report.edges.last_seq == run["seqs"][-1] == round(DURATION * RATE)
    assert not report.partial and report.metrics.t_lock is not None


def test_a_recorder_started_late_says_what_it_missed(late_run):
    procs, bag = late_run["procs"], late_run["late"]
    seqs = _state_seqs(bag)
    first = seqs[0]
    assert first > 0, "the late recorder got state 0: not late"
    log = procs.log("late")
    assert f"started late: {first:,} state samples (seq 0-{first - 1}" in log, log
    end_line = next(line for line in log.splitlines() if "wrote " in line)
    assert "started late" in end_line, end_line
    record = BagReader(bag)
    list(record.messages())
    assert record.metadata["clutch_rig/recorder_start"]["first_seq"] == str(first)
    assert record.metadata["clutch_rig/recorder"][
        f"samples_missed_at_start:{itf.STATE_TOPIC}"] == str(first)
    report = analyse(bag)
    n, a, b, t0, t1 = _missing("\n".join(report.warnings), "at the start")
    assert (n, a, b) == (first, 0, first - 1)
    assert (t0, t1) == (0.0, pytest.approx((first - 1) / RATE, abs=1e-3))
    assert report.metrics.dissipated_energy is None
    assert report.partial["dissipated_energy"].startswith("n/a")


def test_a_killed_recorders_bag_says_so_and_reindex_leaves_no_reserve(late_run, tmp_path):
    procs, bag = late_run["procs"], late_run["killed"]
    assert not (bag / "metadata.yaml").exists()
    assert (bag / ".clutch_bag_reserve").is_file()    # as the kill left it
    seqs = _mcap_states(next(bag.glob("*.mcap")))
    out = _tool("clutch_analysis", "clutch-report", bag, "--no-plots", "--no-html", "-o",
                tmp_path / "out", procs=procs)
    assert out.returncode == 0, out.stderr
    assert "the recorder did not close the bag (no metadata.yaml" in out.stdout, out.stdout
    assert f"the last state in the bag is seq {seqs[-1]} at t = {seqs[-1] / RATE:.3f} s" \
        in out.stdout, out.stdout
    n, a, b, _, t1 = _missing(out.stdout, "at the end")
    assert (n, a, b, t1) == (round(LATE_STOP * RATE) - seqs[-1], seqs[-1] + 1,
                             round(LATE_STOP * RATE), LATE_STOP)
    assert ".clutch_bag_reserve" in out.stdout and "holds no bag data" in out.stdout
    doc = json.loads((tmp_path / "out" / "report.json").read_text())[0]
    fixed = _tool("clutch_bag", "clutch-bag-reindex", bag, procs=procs)
    assert fixed.returncode == 0, fixed.stderr
    assert "the recorder did not close the bag" in fixed.stdout, fixed.stdout
    assert not (bag / ".clutch_bag_reserve").exists()
    repaired = Path(f"{bag}_repaired")
    assert not (repaired / ".clutch_bag_reserve").exists()
    assert _state_seqs(repaired) == seqs
    from mcap.reader import make_reader

    with open(next(repaired.glob("*.mcap")), "rb") as stream:   # the reserve is no data
        stats = make_reader(stream).get_summary().statistics
    assert stats.message_count == sum(doc["message_counts"].values())


def test_a_bag_cut_at_ten_percent_says_what_the_end_misses(run, tmp_path):
    bag = _copy(run, tmp_path, "cut")
    mcap = next(bag.glob("*.mcap"))
    os.truncate(mcap, mcap.stat().st_size // 10)
    kept = _mcap_states(mcap)
    last = run["seqs"][-1]
    report = analyse(bag)
    text = "\n".join(report.warnings)
    n, a, b, t0, t1 = _missing(text, "at the end")
    assert (n, a, b) == (last - kept[-1], kept[-1] + 1, last)
    assert t0 == pytest.approx((kept[-1] + 1) / RATE, abs=1e-3) and t1 == DURATION
    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert f"metadata.yaml says {info['message_count']:,} messages over " \
           f"{info['duration']['nanoseconds'] * 1e-9:.3f} s" in text, text
    assert "t_lock" in report.partial or report.metrics.t_lock is None
    fixed = _tool("clutch_bag", "clutch-bag-reindex", bag, procs=run["procs"])
    assert fixed.returncode == 0, fixed.stderr
    assert f"missing at the end: {n:,} state samples" in fixed.stdout, fixed.stdout


def _without_first_states(source: Path, target: Path, first: int) -> None:
    """The bag as a recorder started at state ``first`` writes it: every message from that
    state's log time on but the states before it (a recorder on sim time that lags stamps
    several states with one /clock), the parameter records."""
    reader = BagReader(source)
    messages = list(reader.messages())
    start = next(m.log_time_ns for m in messages if m.topic == itf.STATE_TOPIC
                 and _seq_and_time(m.data)[0] == first)
    with BagWriter(target) as writer:
        for name, data in reader.metadata.items():
            if name.startswith("clutch_rig/parameters/"):
                writer.add_metadata(name, data)
        for message in messages:
            if message.log_time_ns < start or (message.topic == itf.STATE_TOPIC
                                               and _seq_and_time(message.data)[0] < first):
                continue
            writer.add_topic(message.topic, message.msgtype, reader.qos[message.topic])
            writer.write(message.topic, message.log_time_ns, message.data)


@pytest.mark.parametrize("how", ["left_out", "first_chunk_damaged"])
def test_a_bag_without_its_first_states_keeps_t_lock_in_plant_time(run, tmp_path, how):
    bag = tmp_path / how
    if how == "left_out":
        _without_first_states(run["whole"], bag, 1006)
    else:
        from mcap.reader import make_reader

        shutil.copytree(run["whole"], bag)
        mcap = next(bag.glob("*.mcap"))
        with open(mcap, "rb") as stream:
            chunks = make_reader(stream).get_summary().chunk_indexes
        first = min(chunks, key=lambda c: c.chunk_start_offset)
        data = bytearray(mcap.read_bytes())
        middle = first.chunk_start_offset + first.chunk_length // 2
        data[middle:middle + 16] = b"\xff" * 16
        mcap.write_bytes(bytes(data))
    seqs = _state_seqs(bag) if how == "left_out" else None
    report = analyse(bag)
    first_seq = report.edges.first_seq
    if seqs is not None:
        assert seqs[0] == first_seq == 1006
    n, a, b, t0, t1 = _missing("\n".join(report.warnings), "at the start")
    assert (n, a, b, t0) == (first_seq, 0, first_seq - 1, 0.0)
    assert t1 == pytest.approx((first_seq - 1) / RATE, abs=1e-3)
    assert report.metrics.t_lock == pytest.approx(run["report"].metrics.t_lock, abs=1e-9)
    assert report.metrics.dissipated_energy is None and "n/a" in report.partial[
        "dissipated_energy"]


def test_eight_bad_bytes_over_the_magic_lose_nothing(run, tmp_path):
    from mcap.reader import make_reader

    bag = _copy(run, tmp_path, "magic")
    mcap = next(bag.glob("*.mcap"))
    data = bytearray(mcap.read_bytes())
    data[:8] = b"\xde\xad\xbe\xef\x00\x11\x22\x33"
    mcap.write_bytes(bytes(data))
    report = analyse(bag)
    assert report.counts == run["report"].counts
    assert any("first 8 bytes are damaged" in p for p in report.problems), report.problems
    fixed = _tool("clutch_bag", "clutch-bag-reindex", bag, procs=run["procs"])
    assert fixed.returncode == 0, fixed.stderr
    repaired = Path(f"{bag}_repaired")
    with open(next(repaired.glob("*.mcap")), "rb") as stream:   # the mcap library agrees
        stats = make_reader(stream).get_summary().statistics
    assert stats.message_count == sum(run["report"].counts.values())
    assert _state_seqs(repaired) == run["seqs"]


def _spoil(meta: Path, how: str) -> None:
    text = meta.read_text()
    if how == "not_found":
        meta.unlink()
    elif how == "not_yaml":
        lines = text.splitlines()
        lines[4] += ": : ["
        meta.write_text("\n".join(lines))
    elif how == "wrong_key":
        meta.write_text(text.replace("rosbag2_bagfile_information:", "rosbag2_info:"))
    elif how == "bad_count":
        doc = yaml.safe_load(text)
        for topic in doc["rosbag2_bagfile_information"]["topics_with_message_count"]:
            if topic["topic_metadata"]["name"] == itf.STATE_TOPIC:
                topic["message_count"] = "many"
        meta.write_text(yaml.safe_dump(doc))
    elif how == "more_counted":
        doc = yaml.safe_load(text)
        for topic in doc["rosbag2_bagfile_information"]["topics_with_message_count"]:
            if topic["topic_metadata"]["name"] == itf.STATE_TOPIC:
                topic["message_count"] += 99
        meta.write_text(yaml.safe_dump(doc))


@pytest.mark.parametrize(("how", "words"), [
    ("not_found", "metadata.yaml not found, but the .mcap files are whole"),
    ("not_yaml", "metadata.yaml is not a rosbag2 metadata file: not valid YAML (line 5, "
                 "column"),
    ("wrong_key", "no 'rosbag2_bagfile_information' map at its top"),
    ("bad_count", f"topics_with_message_count[0] ({itf.STATE_TOPIC}): message_count 'many'"),
    ("more_counted", f"messages on {itf.STATE_TOPIC}, the files hold"),
])
def test_a_spoiled_metadata_yaml_is_named_and_the_bag_is_not_truncated(run, tmp_path, how,
                                                                         words):
    bag = _copy(run, tmp_path, how)
    _spoil(bag / "metadata.yaml", how)
    report = analyse(bag)
    assert not report.truncated, report.problems
    assert any(words in p for p in report.problems), report.problems
    assert not any("metadata.yaml missing" in p for p in report.problems)
    assert report.counts == run["report"].counts
    assert report.edges.end is None and report.edges.start is None, report.warnings
    if how == "more_counted":
        assert any("metadata.yaml is wrong" in p for p in report.problems), report.problems
