"""Bags after faults: damaged chunks, truncation, full disks, read-only media, lost samples.

Offline (no DDS): bags are written with BagWriter, damaged on purpose and read back by our
reader, by rosbags' AnyReader and by mcap's indexed reader. A full disk is a real small
filesystem (tmpfs, mounted by the test: we are root here) so every write past it fails with
ENOSPC exactly as on a full disk; RLIMIT_FSIZE would only give EFBIG to the one process and
one file over the limit, not a disk that is full for metadata.yaml, logs and the report too.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from array import array
from pathlib import Path

import numpy as np
import pytest
import yaml
from bag_readers import data_field, every_reader
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from rclpy.serialization import serialize_message
from std_msgs.msg import Float64, Float64MultiArray, MultiArrayDimension

from clutch_analysis.report import LabelledTable, analyse
from clutch_bag.bag import BagError, BagReader, BagWriter, qos_dict, read_bag, typestore
from clutch_msgs_config import interface as itf

EMPTY_TOPIC = "/never_published"


def _state(k: int, t: float) -> bytes:
    msg = Float64MultiArray()
    msg.layout.dim = [MultiArrayDimension(label=",".join(itf.STATE_LABELS),
                                          size=len(itf.STATE_LABELS), stride=1)]
    slip = max(0.0, 100.0 * (1.0 - t / 2.0))
    values = dict.fromkeys(itf.STATE_LABELS, 0.0)
    values.update(seq=float(k), time=t, engine_speed=100.0, clutch_speed=100.0 - slip,
                  gearbox_speed=100.0 - slip, wheel_speed=(100.0 - slip) / 13.65,
                  slip_speed=slip, clutch_torque=20.0 if slip else 0.0,
                  clutch_stuck=float(slip == 0.0))
    msg.data = array("d", (values[label] for label in itf.STATE_LABELS))
    return serialize_message(msg)


def write_run(path: Path, samples: int = 3000, *, drop: set[int] = frozenset(),
              chunk_size: int = 256 * 1024, log_time=lambda k: k * 1_000_000,
              command_drop: set[int] = frozenset(), compression: str = "zstd") -> Path:
    """A synthetic 1 kHz run: state (labelled), command answering each seq, one signal
    topic every 10th sample, one declared topic that never gets a message."""
    with BagWriter(path, chunk_size=chunk_size, compression=compression) as writer:
        writer.add_topic(itf.STATE_TOPIC, itf.FLOAT64_MULTI_ARRAY, [qos_dict(depth=1000)])
        writer.add_topic(itf.COMMAND_TOPIC, itf.FLOAT64_MULTI_ARRAY, [qos_dict(depth=1000)])
        writer.add_topic("/clutch_rig/engine_speed", itf.FLOAT64, [qos_dict(depth=1000)])
        writer.add_topic(EMPTY_TOPIC, itf.BOOL, [qos_dict(depth=7)])
        command = Float64MultiArray()
        command.layout.dim = [MultiArrayDimension(label=",".join(itf.COMMAND_LABELS),
                                                  size=3, stride=1)]
        for k in range(samples):
            t = k * 1e-3
            if k not in drop:
                writer.write(itf.STATE_TOPIC, log_time(k), _state(k, t))
            if k not in command_drop:
                command.data = array("d", (float(k), 50.0, 20.0))
                writer.write(itf.COMMAND_TOPIC, log_time(k), serialize_message(command))
            if k % 10 == 0:
                writer.write("/clutch_rig/engine_speed", log_time(k),
                             serialize_message(Float64(data=100.0)))
    return path


@pytest.fixture(scope="module")
def small_bag(tmp_path_factory) -> Path:
    """~9 zstd chunks, 4 topics (one without messages)."""
    return write_run(tmp_path_factory.mktemp("bags") / "small", samples=900, chunk_size=8192)


def _file(bag: Path) -> Path:
    return next(bag.glob("*.mcap"))


def _chunks(mcap_file: Path):
    from mcap.reader import make_reader

    with open(mcap_file, "rb") as stream:
        summary = make_reader(stream).get_summary()
    return sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset), summary


def _chunk_messages(mcap_file: Path, index, summary) -> set[tuple[str, int]]:
    """(topic, log time) of the messages in one chunk, decoded by the mcap library."""
    import io

    from mcap.data_stream import ReadDataStream
    from mcap.records import Chunk, Message
    from mcap.stream_reader import breakup_chunk

    raw = mcap_file.read_bytes()[index.chunk_start_offset + 9:
                                 index.chunk_start_offset + index.chunk_length]
    chunk = Chunk.read(ReadDataStream(io.BytesIO(raw)))
    return {(summary.channels[r.channel_id].topic, r.log_time) for r in breakup_chunk(chunk)
            if isinstance(r, Message)}


def _written(bag: Path) -> dict[tuple[str, int], bytes]:
    return {(m.topic, m.log_time_ns): m.data for m in read_bag(bag).messages}


def _tool(module: str, *args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", module, *map(str, args)], capture_output=True,
                          text=True, timeout=120, cwd=cwd)


# ------------------------------------------------------------------ damaged chunks
def test_a_flipped_byte_in_chunk_5_of_9_loses_only_chunk_5(small_bag, tmp_path):
    chunks, summary = _chunks(_file(small_bag))
    assert len(chunks) >= 9
    fifth = chunks[4]
    in_fifth = _chunk_messages(_file(small_bag), fifth, summary)
    data = bytearray(_file(small_bag).read_bytes())
    data[fifth.chunk_start_offset + fifth.chunk_length // 2] ^= 0x40
    damaged = tmp_path / "damaged.mcap"
    damaged.write_bytes(bytes(data))

    written = _written(small_bag)
    reader = BagReader(damaged)
    got = [(m.topic, m.log_time_ns) for m in reader.messages()]
    assert len(got) == len(set(got)), "a message read twice"
    assert set(got) == set(written) - in_fifth   # every other chunk, before and after, once
    assert len(reader.damage) == 1 and reader.damage[0].exact
    assert reader.lost_messages == len(in_fifth)
    summary = reader.damage_summary()
    t0 = (fifth.message_start_time - reader.start_ns) * 1e-9
    assert summary.startswith(f"1 chunk damaged, {len(in_fifth):,} messages lost, {t0:.3f}-")


def test_reindex_writes_each_readable_message_once(small_bag, tmp_path):
    from rosbags.highlevel import AnyReader

    chunks, _ = _chunks(_file(small_bag))
    bag = tmp_path / "bag"
    shutil.copytree(small_bag, bag)
    data = bytearray(_file(bag).read_bytes())
    data[chunks[4].chunk_start_offset + chunks[4].chunk_length // 2] ^= 0x40
    _file(bag).write_bytes(bytes(data))
    out = _tool("clutch_bag.reindex", bag)
    assert out.returncode == 0, out.stderr
    assert "lost: 1 chunk damaged" in out.stdout
    expected = [(m.topic, m.log_time_ns) for m in read_bag(bag).messages]
    with AnyReader([tmp_path / "bag_repaired"], default_typestore=typestore()) as reader:
        got = [(c.topic, t) for c, t, _ in reader.messages()]
    assert sorted(got) == sorted(expected) and len(set(got)) == len(got)


def test_reindex_in_place_keeps_the_name_and_every_channel(small_bag, tmp_path):
    from rosbags.highlevel import AnyReader

    bag = tmp_path / "run"
    shutil.copytree(small_bag, bag)
    (bag / "metadata.yaml").unlink()          # as after SIGKILL: no metadata.yaml ...
    data = _file(bag).read_bytes()
    chunks, _ = _chunks(_file(bag))
    _file(bag).write_bytes(data[:chunks[-2].chunk_start_offset + 10])   # ... and a torn end
    before = read_bag(bag, topics=())
    out = _tool("clutch_bag.reindex", "--in-place", bag)
    assert out.returncode == 0, out.stderr
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["relative_file_paths"] == [p.name for p in sorted(bag.glob("*.mcap"))]
    assert [f["path"] for f in meta["files"]] == meta["relative_file_paths"]
    assert (tmp_path / "run_damaged").is_dir()
    with AnyReader([bag], default_typestore=typestore()) as reader:
        topics = {c.topic for c in reader.connections}
        total = sum(1 for _ in reader.messages())
    assert EMPTY_TOPIC in topics and len(topics) == 4    # the topic without messages too
    assert total == sum(before.counts.values())
    assert not read_bag(bag, topics=()).truncated


# ------------------------------------------------------------------ property-based faults
def _check_reader(blob: bytes, tmp: Path, written: dict[tuple[str, int], bytes]) -> None:
    """Never raises (a BagError only when nothing is readable), never a message twice or
    one that was not written, and a short read always says what it lost."""
    path = tmp / "fault.mcap"
    path.write_bytes(blob)
    reader = BagReader(path)
    try:
        messages = list(reader.messages())
    except BagError as exc:
        assert "no whole message" in str(exc) or "not an MCAP file" in str(exc)
        return
    keys = [(m.topic, m.log_time_ns) for m in messages]
    assert len(keys) == len(set(keys))
    assert all(written.get((m.topic, m.log_time_ns)) == m.data for m in messages)
    if len(keys) < len(written):
        assert (reader.truncated or reader.damage) and reader.problems


_FUZZ = settings(max_examples=150, derandomize=True, deadline=None,
                 suppress_health_check=[HealthCheck.function_scoped_fixture])


@pytest.fixture(scope="module")
def fuzz_bag(small_bag):
    return _file(small_bag).read_bytes(), _written(small_bag)


@_FUZZ
@given(data=st.data())
def test_property_truncated_at_any_offset(fuzz_bag, tmp_path, data):
    blob, written = fuzz_bag
    cut = data.draw(st.integers(0, len(blob)))
    _check_reader(blob[:cut], tmp_path, written)


@_FUZZ
@given(data=st.data())
def test_property_any_byte_flipped(fuzz_bag, tmp_path, data):
    blob, written = fuzz_bag
    at = data.draw(st.integers(0, len(blob) - 1))
    bit = data.draw(st.integers(0, 7))
    damaged = bytearray(blob)
    damaged[at] ^= 1 << bit
    _check_reader(bytes(damaged), tmp_path, written)


@_FUZZ
@given(garbage=st.binary(min_size=1, max_size=3000))
def test_property_garbage_appended(fuzz_bag, tmp_path, garbage):
    blob, written = fuzz_bag
    _check_reader(blob + garbage, tmp_path, written)
    messages = list(BagReader(tmp_path / "fault.mcap").messages())
    assert len(messages) == len(written)      # nothing of the file itself is lost


@_FUZZ
@given(data=st.data())
def test_property_summary_removed(fuzz_bag, small_bag, tmp_path, data):
    blob, written = fuzz_bag
    chunks, _ = _chunks(_file(small_bag))
    cut = data.draw(st.integers(chunks[-1].chunk_start_offset + chunks[-1].chunk_length,
                                len(blob) - 1))   # anywhere after the last chunk
    _check_reader(blob[:cut], tmp_path, written)
    reader = BagReader(tmp_path / "fault.mcap")
    assert len(list(reader.messages())) == len(written) and reader.truncated


# ------------------------------------------------------------------ writer format
def test_summary_has_no_empty_group_and_one_schema_per_type(small_bag):
    from mcap.opcode import Opcode
    from mcap.records import SummaryOffset

    _, summary = _chunks(_file(small_bag))
    data = _file(small_bag).read_bytes()
    offsets = []
    footer_start = len(data) - 37
    summary_offset_start = int.from_bytes(data[footer_start + 17:footer_start + 25], "little")
    p = summary_offset_start
    while p < footer_start:
        length = int.from_bytes(data[p + 1:p + 9], "little")
        assert data[p] == Opcode.SUMMARY_OFFSET
        offsets.append(SummaryOffset(group_opcode=data[p + 9],
                                     group_start=int.from_bytes(data[p + 10:p + 18], "little"),
                                     group_length=int.from_bytes(data[p + 18:p + 26],
                                                                 "little")))
        p += 9 + length
    assert offsets and all(o.group_length > 0 for o in offsets)  # SUMMARY_OFFSET_WITHOUT_GROUP
    for o in offsets:  # each group holds records of its opcode only
        q = o.group_start
        while q < o.group_start + o.group_length:
            assert data[q] == o.group_opcode
            q += 9 + int.from_bytes(data[q + 1:q + 9], "little")
    assert Opcode.ATTACHMENT_INDEX not in {o.group_opcode for o in offsets}
    types = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
    assert len(summary.schemas) == len(set(types.values())) == 3
    for channel in summary.channels.values():
        assert channel.metadata["topic_type_hash"] == typestore().hash_rihs01(
            types[channel.topic])


def test_ros_distro_comes_from_the_environment(tmp_path, monkeypatch):
    from rosbag2_rules import decode_bag_metadata

    monkeypatch.setenv("ROS_DISTRO", "jazzy")
    with BagWriter(tmp_path / "j") as writer:
        writer.add_topic("/x", itf.FLOAT64)
    monkeypatch.delenv("ROS_DISTRO")
    with BagWriter(tmp_path / "k") as writer:
        writer.add_topic("/x", itf.FLOAT64)
    for name, distro in (("j", "jazzy"), ("k", "kilted")):
        doc = yaml.safe_load((tmp_path / name / "metadata.yaml").read_text())
        assert decode_bag_metadata(doc["rosbag2_bagfile_information"])["ros_distro"] == distro


def test_fast_state_decode_equals_rosbags(tmp_path):
    """The report's batch decode (layout bytes checked, doubles at a fixed offset) gives the
    same columns as rosbags' decoder, also for a message with another layout among them."""
    from clutch_bag.bag import BagMessage

    rng = np.random.default_rng(3)
    messages, expected = [], []
    for k in range(500):
        msg = Float64MultiArray()
        msg.layout.dim = [MultiArrayDimension(label="seq,a,b", size=3, stride=1)]
        msg.data = array("d", (float(k), *rng.normal(size=2)))
        if k == 250:   # a longer label: the doubles move, the slow path must take it
            msg.layout.dim[0].label = "seq, a, b"
        raw = serialize_message(msg)
        messages.append(BagMessage("/t", itf.FLOAT64_MULTI_ARRAY, k, raw))
        expected.append(list(typestore().deserialize_cdr(raw, itf.FLOAT64_MULTI_ARRAY).data))
    table = LabelledTable("/t")
    for message in messages:
        table.add(message)
    times, columns = table.result()
    assert table.skipped == 0 and list(times) == list(range(500))
    got = np.column_stack([columns[label] for label in ("seq", "a", "b")])
    np.testing.assert_array_equal(got, np.array(expected))


# ------------------------------------------------------------------ report
def test_report_counts_lost_samples_in_seq_gaps(tmp_path):
    rng = np.random.default_rng(11)
    starts = np.sort(rng.choice(np.arange(100, 2800, 90), 27, replace=False))
    sizes = rng.integers(5, 23, 27)
    sizes[-1] = 380 - sizes[:-1].sum()
    assert 0 < sizes[-1] < 60
    drop = {int(s + i) for s, n in zip(starts, sizes, strict=True) for i in range(n)}
    assert len(drop) == 380
    bag = write_run(tmp_path / "gaps", drop=drop, command_drop={1000, 1001, 2000})
    report = analyse(bag)
    assert (report.lost["state"].samples, report.lost["state"].gaps) == (380, 27)
    assert (report.lost["command"].samples, report.lost["command"].gaps) == (3, 2)
    first = sorted(drop)[0]
    assert report.lost["state"].spans[0] == pytest.approx(((first - 1) * 1e-3,
                                                           (first + sizes[0]) * 1e-3))
    out = _tool("clutch_analysis.report", bag, "-o", tmp_path / "out")
    assert out.returncode == 0, out.stderr
    assert "LOST 380 state samples in 27 gaps of seq" in out.stdout
    assert "LOST 3 command samples in 2 gaps of seq" in out.stdout
    doc = json.loads((tmp_path / "out" / "report.json").read_text())
    assert doc[0]["lost_samples"]["state"]["gaps"] == 27


def _labelled(labels: tuple[str, ...], values: dict[str, float]) -> bytes:
    msg = Float64MultiArray()
    msg.layout.dim = [MultiArrayDimension(label=",".join(labels), size=len(labels), stride=1)]
    msg.data = array("d", (values.get(label, 0.0) for label in labels))
    return serialize_message(msg)


def test_report_tells_the_rigs_safe_reactions_apart_from_greeting_and_goodbye(tmp_path):
    # 1 kHz, 1000 samples: the plant's watchdog holds k = 400..449; the controller's sends
    # safe commands (seq -1) at k 600..619 instead of answers (its feedback was late), and
    # also greets before its first answer and says goodbye after the plant's last sample:
    # those two are no reactions during the run
    path = tmp_path / "reactions"
    ms = 1_000_000
    with BagWriter(path) as writer:
        writer.add_topic(itf.STATE_TOPIC, itf.FLOAT64_MULTI_ARRAY)
        writer.add_topic(itf.COMMAND_TOPIC, itf.FLOAT64_MULTI_ARRAY)
        safe = _labelled(itf.COMMAND_LABELS, {"seq": -1.0, "engine_torque": 1.8})
        writer.write(itf.COMMAND_TOPIC, 0, safe)  # greeting
        for k in range(1000):
            t = k * 1e-3
            writer.write(itf.STATE_TOPIC, (k + 1) * ms, _labelled(itf.STATE_LABELS, {
                "seq": k, "time": t, "engine_speed": 100.0, "clutch_speed": 50.0,
                "slip_speed": 50.0, "commands_stale": float(400 <= k < 450)}))
            answer = {"seq": k, "engine_torque": 20.0, "clutch_torque": 10.0}
            writer.write(itf.COMMAND_TOPIC, (k + 1) * ms + ms // 2,
                         safe if 600 <= k < 620 else _labelled(itf.COMMAND_LABELS, answer))
        for j in range(3):  # the controller's watchdog after the plant has stopped
            writer.write(itf.COMMAND_TOPIC, 1100 * ms + j * 10 * ms, safe)
    report = analyse(path)
    assert report.safe_reactions == {"plant": [(0.4, 0.449)],
                                     "controller": [(0.6, pytest.approx(0.619))]}
    assert report.lost["command"].samples == 20
    out = _tool("clutch_analysis.report", path, "-o", tmp_path / "out")
    assert out.returncode == 0, out.stderr
    assert ("WARNING: the plant held its safe state (commands older than its command_timeout: "
            "clutch opened, engine to idle) 1 time, at t = 0.400-0.449 s") in out.stdout
    assert ("WARNING: the controller commanded its safe torques (feedback older than its "
            "feedback_timeout: clutch open) 1 time, at t = 0.600-0.619 s") in out.stdout
    doc = json.loads((tmp_path / "out" / "report.json").read_text())
    assert doc[0]["safe_reactions"]["plant"] == [[0.4, 0.449]]


def test_a_clean_run_reports_no_safe_reaction(small_bag):
    assert analyse(small_bag).safe_reactions == {"plant": [], "controller": []}


def test_a_report_whose_reader_has_gone_ends_quietly(small_bag, tmp_path):
    # `clutch-report BAG | head -1`, with the reader gone before the first line: no
    # BrokenPipeError traceback, and the report's files are written all the same
    reader, writer = os.pipe()
    os.close(reader)
    try:
        done = subprocess.run([sys.executable, "-m", "clutch_analysis.report", str(small_bag), "-o",
                               str(tmp_path / "out"), "--no-plots", "--no-html"],
                              stdout=writer, stderr=subprocess.PIPE, text=True, timeout=120)
    finally:
        os.close(writer)
    assert done.returncode == 0, done.stderr
    assert "Traceback" not in done.stderr and "BrokenPipe" not in done.stderr, done.stderr
    assert json.loads((tmp_path / "out" / "report.json").read_text())[0]["metrics"]["samples"] \
        == 900


def test_report_warns_when_the_clock_never_advanced(tmp_path):
    bag = write_run(tmp_path / "frozen", samples=500, log_time=lambda k: 0)
    out = _tool("clutch_analysis.report", bag, "--no-plots")
    assert out.returncode == 0, out.stderr
    assert "WARNING: the bag's clock never advanced: 1,050 messages all logged at t = 0.000 s" \
        in out.stdout
    assert out.stderr.count("WARNING") == 1


def test_report_warns_when_plant_time_does_not_advance(tmp_path):
    path = tmp_path / "stuck_time"
    with BagWriter(path) as writer:
        writer.add_topic(itf.STATE_TOPIC, itf.FLOAT64_MULTI_ARRAY)
        for k in range(300):   # 250 samples advance, then the plant's time stands still
            writer.write(itf.STATE_TOPIC, k * 1_000_000, _state(k, min(k, 250) * 1e-3))
    report = analyse(path)
    assert any("plant's time did not advance in 49 of 299 steps" in w for w in report.warnings)


def test_report_refuses_a_run_whose_plant_time_never_advanced(tmp_path):
    path = tmp_path / "no_time"
    with BagWriter(path) as writer:
        writer.add_topic(itf.STATE_TOPIC, itf.FLOAT64_MULTI_ARRAY)
        for k in range(300):
            writer.write(itf.STATE_TOPIC, k * 1_000_000, _state(k, 0.5))
    out = _tool("clutch_analysis.report", path, "--no-plots")
    assert out.returncode == 2 and out.stderr.count("\n") == 1, out.stderr
    assert "cannot judge the run: the plant's time did not advance in 299 of 299 steps" \
        in out.stderr


# ------------------------------------------------------------------ real small disks
@pytest.fixture
def small_disk(tmp_path):
    """A 2 MiB tmpfs: writes past it fail with ENOSPC (skipped where mount is refused)."""
    mount = tmp_path / "disk"
    mount.mkdir()
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=2m", "tmpfs", str(mount)],
                          capture_output=True, text=True)
    if done.returncode:
        pytest.skip(f"cannot mount a tmpfs here ({done.stderr.strip()})")
    yield mount
    subprocess.run(["umount", "-l", str(mount)], capture_output=True)


def _fill(disk: Path, leave: int) -> None:
    """Fill ``disk`` up to ``leave`` free bytes."""
    free = os.statvfs(disk).f_bavail * os.statvfs(disk).f_frsize
    with open(disk / "filler", "wb") as f:
        os.posix_fallocate(f.fileno(), 0, max(0, free - leave))


def test_writer_on_a_full_disk_keeps_a_whole_indexed_bag(small_disk):
    from rosbags.highlevel import AnyReader

    _fill(small_disk, 600_000)
    writer = BagWriter(small_disk / "bag", chunk_size=16384, compression="none")
    writer.add_topic(itf.STATE_TOPIC, itf.FLOAT64_MULTI_ARRAY)
    error = None
    for k in range(100_000):
        try:
            writer.write(itf.STATE_TOPIC, k * 1_000_000, _state(k, k * 1e-3))
        except BagError as exc:
            error = exc
            break
    assert error is not None and error.disk_full and "disk full" in str(error)
    writer.close(metadata={"why": {"stopped": "disk full"}})
    kept = writer.counts_on_disk()[itf.STATE_TOPIC]
    assert 0 < kept < k and writer.sealed
    assert sorted(p.name for p in (small_disk / "bag").iterdir()) == ["bag_0.mcap",
                                                                      "metadata.yaml"]
    bag = read_bag(small_disk / "bag")
    assert bag.counts[itf.STATE_TOPIC] == kept and not bag.truncated and not bag.problems
    assert bag.metadata["why"] == {"stopped": "disk full"}
    with AnyReader([small_disk / "bag"], default_typestore=typestore()) as reader:
        assert sum(1 for _ in reader.messages()) == kept


def test_reindex_onto_a_full_disk_says_so_and_leaves_nothing(small_bag, small_disk):
    _fill(small_disk, 40_000)
    for _ in range(2):   # the second try meets no leftover of the first
        out = _tool("clutch_bag.reindex", small_bag, "-o", small_disk / "repaired")
        assert out.returncode == 1
        assert out.stderr.count("\n") == 1 and "disk full" in out.stderr, out.stderr
        assert "Traceback" not in out.stderr
        assert not (small_disk / "repaired").exists()


def test_report_onto_a_full_disk_says_so_in_one_line(small_bag, small_disk):
    _fill(small_disk, 20_000)
    out = _tool("clutch_analysis.report", small_bag, "-o", small_disk / "out")
    assert out.returncode == 1
    assert "t_lock" in out.stdout                        # the analysis itself was printed
    assert out.stderr.count("\n") == 1 and "disk full" in out.stderr, out.stderr
    left = list((small_disk / "out").iterdir()) if (small_disk / "out").exists() else []
    assert all(p.stat().st_size > 0 and not p.name.startswith(".") for p in left), left


def test_report_of_a_read_only_bag_goes_to_the_working_folder(small_bag, small_disk,
                                                             tmp_path):
    shutil.copytree(small_bag, small_disk / "run")
    done = subprocess.run(["mount", "-o", "remount,ro", str(small_disk)], capture_output=True)
    assert done.returncode == 0
    work = tmp_path / "work"
    work.mkdir()
    out = _tool("clutch_analysis.report", small_disk / "run", cwd=work)
    assert out.returncode == 0, out.stderr
    assert out.stderr.count("\n") == 1 and "not writable" in out.stderr
    assert (work / "run_report" / "report.json").stat().st_size > 100
    assert (work / "run_report" / "speeds.png").is_file()




def test_report_without_plotly_says_so_in_one_line(small_bag, tmp_path):
    """An install that lacks a Python dependency (a ROS install without the README's
    dependency step): the analysis is printed, report.json and the figures are written,
    report.html is not, one line names the missing module, exit 1, no leftovers."""
    out_dir = tmp_path / "out"
    code = ("import sys; sys.modules['plotly'] = None\n"  # import plotly now fails
            "from clutch_analysis.report import main\n"
            f"raise SystemExit(main([{str(small_bag)!r}, '-o', {str(out_dir)!r}]))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 1, out.stderr
    assert "t_lock" in out.stdout
    assert out.stderr.count("\n") == 1 and "'plotly' is missing" in out.stderr, out.stderr
    assert "Traceback" not in out.stderr
    assert (out_dir / "report.json").stat().st_size > 100
    assert (out_dir / "speeds.png").is_file()
    assert sorted(p.name for p in out_dir.iterdir()) == sorted(
        ["report.json", "speeds.png", "slip.png", "torques.png"])

# ------------------------------------------------------------------ every failure point
def _check_every_reader(bag: Path, writer: BagWriter, accepted: int) -> int:
    """Every reader returns the same messages, which are those the writer says are on
    disk; with the ones it counts as lost they make up every accepted message."""
    got = every_reader(bag)
    ours = got.pop("ours")
    bag_read = read_bag(bag, topics=())
    decoded = sorted(((topic, t, data_field(typestore().deserialize_cdr(
        data, bag_read.topics[topic]))) for topic, t, data in ours),
        key=lambda m: (m[0], m[1], repr(m[2])))
    assert got.pop("mcap_ros2") == decoded
    for name, messages in got.items():
        assert messages == ours, name
    assert not bag_read.problems and not bag_read.truncated and not bag_read.damage
    on_disk = {t: n for t, n in writer.counts_on_disk().items() if n}
    assert bag_read.counts == on_disk
    assert {t: n for t, n in bag_read.metadata_counts.items() if n} == on_disk
    assert sum(on_disk.values()) + sum(writer.lost_counts().values()) == accepted
    assert writer.sealed
    return len(ours)


def _recording(path: Path, payloads: list[bytes], *, chunk_size: int = 16384,
               split_size: int = 0, steal_reserve: Path | None = None
               ) -> tuple[BagWriter, int, BagError | None]:
    """What the recorder does, writer alone: 3 topics (one never written), a parameters
    record every 400 samples, until the disk refuses; then close with a final record
    made from the final counts. ``steal_reserve``: a hard link that keeps the reserve's
    blocks when the writer releases it (another process took the space)."""
    writer = BagWriter(path, chunk_size=chunk_size, compression="none",
                       split_size=split_size)
    if steal_reserve is not None:
        os.link(path / ".clutch_bag_reserve", steal_reserve)
    error = None
    try:
        writer.add_topic(itf.STATE_TOPIC, itf.FLOAT64_MULTI_ARRAY, [qos_dict(depth=1000)])
        writer.add_topic("/clutch_rig/engine_speed", itf.FLOAT64, [qos_dict(depth=1000)])
        writer.add_topic(EMPTY_TOPIC, itf.BOOL, [qos_dict(depth=7)])
        for k, payload in enumerate(payloads):
            writer.write(itf.STATE_TOPIC, k * 1_000_000, payload)
            if k % 3 == 0:
                writer.write("/clutch_rig/engine_speed", k * 1_000_000,
                             serialize_message(Float64(data=float(k))))
            if k % 400 == 0:
                writer.add_parameters(f"/node_{k}", {"gain": k * 0.5, "name": "x" * 40})
    except BagError as exc:
        error = exc
    writer.close(metadata=lambda: {"why": {"stopped": str(error), "lost": str(
        sum(writer.lost_counts().values()))}})
    return writer, writer.message_count, error


class _Payloads(list):
    """State messages to record (a short repr: hypothesis prints its arguments)."""

    def __repr__(self) -> str:
        return f"<{len(self)} state messages>"


@pytest.fixture(scope="module")
def payloads() -> _Payloads:
    return _Payloads(_state(k, k * 1e-3) for k in range(2500))


@pytest.fixture(scope="module")
def record_starts(payloads, tmp_path_factory) -> _Payloads:
    """The recording written without limit: the offset of every record in its file, and
    the file's size last."""
    path = tmp_path_factory.mktemp("whole") / "bag"
    _recording(path, payloads)
    blob = _file(path).read_bytes()
    starts, p = _Payloads(), 8
    while p < len(blob) - 8:
        starts.append(p)
        p += 9 + int.from_bytes(blob[p + 1:p + 9], "little")
    starts.append(len(blob))
    return starts


@settings(max_examples=30, derandomize=True, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_property_a_file_size_limit_anywhere_leaves_a_bag_every_reader_agrees_on(
        payloads, record_starts, tmp_path_factory, data):
    """RLIMIT_FSIZE cuts the .mcap file at an exact byte near any record boundary (inside a
    chunk, its message indexes, a metadata record, the summary, the footer): the finished
    bag reads the same in every reader, the summary indexes exactly the whole chunks on
    disk, and what did not fit is counted as lost (also in the bag's final record)."""
    import resource
    import signal

    reserve = 340_000         # the reserve file is held to the same limit
    at = data.draw(st.sampled_from([p for p in record_starts if p > reserve]))
    limit = at + data.draw(st.integers(-20, 40))
    path = tmp_path_factory.mktemp("fsize") / "bag"
    old_handler = signal.signal(signal.SIGXFSZ, signal.SIG_IGN)   # EFBIG, not killed
    old_limit = resource.getrlimit(resource.RLIMIT_FSIZE)
    resource.setrlimit(resource.RLIMIT_FSIZE, (limit, old_limit[1]))
    try:
        writer, accepted, _ = _recording(path, payloads)
    finally:
        resource.setrlimit(resource.RLIMIT_FSIZE, old_limit)
        signal.signal(signal.SIGXFSZ, old_handler)
    assert _file(path).stat().st_size <= limit
    if limit < record_starts[-1]:
        assert "file size limit reached" in str(writer.error)
    kept = _check_every_reader(path, writer, accepted)
    assert read_bag(path, topics=()).metadata["why"]["lost"] == str(accepted - kept)


@settings(max_examples=40, derandomize=True, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(pages=st.integers(86, 170), split=st.sampled_from([0, 150_000]), steal=st.booleans())
def test_property_a_full_disk_anywhere_leaves_a_bag_every_reader_agrees_on(
        payloads, small_disk, pages, split, steal):
    """A real full disk (tmpfs, ``pages`` of 4 KiB free) fills inside a chunk, its message
    indexes or a metadata record: the finished bag reads the same in every reader. With
    ``steal`` another process took the space the writer's reserve gave back at the end:
    the tail and metadata.yaml do not fit either, so the writer cuts its last chunks
    (removing a split file left without any) until they do, and counts them as lost."""
    for leftover in small_disk.iterdir():
        (shutil.rmtree if leftover.is_dir() else os.unlink)(leftover)
    _fill(small_disk, pages * 4096)
    writer, accepted, error = _recording(small_disk / "bag", payloads, split_size=split,
                                         steal_reserve=small_disk / "stolen" if steal
                                         else None)
    assert error is not None and error.disk_full
    assert steal or writer.chunks_dropped == 0     # the reserve held room for the tail
    assert sorted(p.name for p in (small_disk / "bag").iterdir() if not p.name.endswith(
        ".mcap")) == ["metadata.yaml"]
    kept = _check_every_reader(small_disk / "bag", writer, accepted)
    assert read_bag(small_disk / "bag", topics=()).metadata["why"]["lost"] == \
        str(accepted - kept)


def _float64_mcap(path: Path, count: int, **options) -> Path:
    """``count`` std_msgs/Float64 messages on /x, 1 us apart, written by mcap's own Writer
    with ``options``."""
    from mcap.writer import Writer

    with open(path, "wb") as stream:
        writer = Writer(stream, **options)
        writer.start(profile="ros2", library="test")
        msgdef, _ = typestore().generate_msgdef(itf.FLOAT64, ros_version=2)
        schema = writer.register_schema(itf.FLOAT64, "ros2msg", msgdef.encode())
        channel = writer.register_channel("/x", "cdr", schema, {
            "offered_qos_profiles": yaml.safe_dump([qos_dict()]), "topic_type_hash": ""})
        for k in range(count):
            writer.add_message(channel, k * 1000, serialize_message(Float64(data=k)), k * 1000)
        writer.finish()
    return path


def test_chunks_without_message_indexes_are_said_and_reindex_adds_them(tmp_path):
    """A file whose chunks have no message indexes (mcap's IndexType.CHUNK): rosbags'
    reader skips those chunks, ours reads them and says so; the reindexed bag reads the
    same in both."""
    from mcap.writer import CompressionType, IndexType
    from rosbags.highlevel import AnyReader

    source = _float64_mcap(tmp_path / "unindexed.mcap", 1000, chunk_size=4096,
                           compression=CompressionType.ZSTD, index_types=IndexType.CHUNK)
    reader = BagReader(source)
    assert len(list(reader.messages())) == 1000
    assert any("1,000 messages in chunks without message indexes: rosbags' reader skips "
               "them" in p for p in reader.problems), reader.problems
    out = _tool("clutch_bag.reindex", source, "-o", tmp_path / "fixed")
    assert out.returncode == 0, out.stderr
    with AnyReader([tmp_path / "fixed"], default_typestore=typestore()) as bag:
        assert [t for _, t, _ in bag.messages()] == [k * 1000 for k in range(1000)]
    assert not read_bag(tmp_path / "fixed").problems


def test_our_chunks_equal_the_mcap_librarys(tmp_path):
    """The data section we write record by record equals mcap.writer.Writer's for the same
    schemas, channels and messages (checked through the library's own stream reader), and
    so does its layout: chunk sizes, message index offsets and times, from the first chunk
    on (the header's library field differs)."""
    from mcap.records import Channel, Message, MessageIndex, Schema
    from mcap.stream_reader import StreamReader
    from mcap.writer import CompressionType, IndexType, Writer

    from clutch_bag.storage.mcapfile import DataSection, McapFile

    rng = np.random.default_rng(5)
    messages = [(int(c), k * 1000 + int(rng.integers(0, 900)), rng.bytes(int(rng.integers(4, 300))))
                for k, c in enumerate(rng.integers(1, 4, 3000))]
    schema = Schema(id=1, name="std_msgs/msg/Float64", encoding="ros2msg", data=b"float64 data")
    channels = [Channel(id=i, topic=f"/t{i}", message_encoding="cdr", schema_id=1,
                        metadata={"k": str(i)}) for i in (1, 2, 3)]
    with open(tmp_path / "library.mcap", "wb") as stream:
        writer = Writer(stream, chunk_size=8192, compression=CompressionType.ZSTD,
                        index_types=IndexType.CHUNK | IndexType.MESSAGE)
        writer.start(profile="ros2", library="x")
        writer.register_schema(schema.name, schema.encoding, schema.data)
        for channel in channels:
            writer.register_channel(channel.topic, "cdr", 1, channel.metadata)
        for seq, (channel, t, data) in enumerate(messages):
            writer.add_message(channel, t, data, t, seq)
        writer.finish()
    file = McapFile(tmp_path / "ours.mcap")
    ours = DataSection(file, chunk_size=8192, compression="zstd")
    for record in (schema, *channels):
        ours.add(record)
    for seq, (channel, t, data) in enumerate(messages):
        ours.add_message(channel, seq, t, t, data)
    ours.flush()
    file.seal([schema], channels)
    file.close()

    def data_section(path: Path) -> list:
        return [r for r in StreamReader(str(path), emit_chunks=False, validate_crcs=True).records
                if isinstance(r, Message | Schema | Channel | MessageIndex)]

    library, mine = data_section(tmp_path / "library.mcap"), data_section(tmp_path / "ours.mcap")
    assert len(mine) == len(library) > 3000
    assert mine == library

    def layout(path: Path) -> list:   # the chunk index, offsets from the first chunk on
        chunks = _chunks(path)[0]
        base = chunks[0].chunk_start_offset
        return [(c.chunk_start_offset - base, c.chunk_length, c.message_index_length,
                 {k: v - base for k, v in c.message_index_offsets.items()},
                 c.message_start_time, c.message_end_time, c.uncompressed_size)
                for c in chunks]

    assert len(layout(tmp_path / "ours.mcap")) > 10
    assert layout(tmp_path / "ours.mcap") == layout(tmp_path / "library.mcap")


@pytest.mark.parametrize("statistics", [False, True])
def test_an_unchunked_file_is_read_whole_with_or_without_statistics(tmp_path, statistics):
    """mcap's Writer(use_chunking=False, use_statistics=False) writes a summary with neither
    chunk indexes nor statistics: its messages are read record by record, not taken for
    an empty file (the report would say 'not a clutch rig run', reindex save 0 messages)."""
    source = _float64_mcap(tmp_path / "unchunked.mcap", 300, use_chunking=False,
                           use_statistics=statistics)
    assert [m.log_time_ns for m in BagReader(source).messages()] == [k * 1000
                                                                     for k in range(300)]
    out = _tool("clutch_bag.reindex", source, "-o", tmp_path / "fixed")
    assert out.returncode == 0, out.stderr
    assert len(read_bag(tmp_path / "fixed").messages) == 300


@pytest.mark.parametrize("option", [["-b", "-1"], ["-d", "-1"], ["-d", "inf"],
                                    ["--chunk-size", "0"]])
def test_the_recorder_refuses_a_negative_split_or_chunk_size(tmp_path, option):
    # a negative split size would count as "split": a new file for every message, messages
    # lost while the recorder said none were
    out = _tool("clutch_bag.recorder", "-o", tmp_path / "bag", *option)
    assert out.returncode == 2 and "must be a finite number" in out.stderr, out.stderr
    assert "Traceback" not in out.stderr and not (tmp_path / "bag").exists()
    with pytest.raises(BagError, match="must be"):
        BagWriter(tmp_path / "direct", split_size=-1)


def _edited_metadata(small_bag: Path, tmp_path: Path, edit) -> Path:
    bag = tmp_path / "edited"
    shutil.copytree(small_bag, bag)
    meta = bag / "metadata.yaml"
    doc = yaml.safe_load(meta.read_text())
    edit(doc["rosbag2_bagfile_information"])
    meta.write_text(yaml.safe_dump(doc))
    return bag


def _state_count(info: dict, value) -> None:
    for topic in info["topics_with_message_count"]:
        if topic["topic_metadata"]["name"] == itf.STATE_TOPIC:
            topic["message_count"] = value


@pytest.mark.parametrize(("edit", "words"), [
    (lambda info: info["relative_file_paths"].append(info["relative_file_paths"][0]),
     "lists a file more than once"),
    (lambda info: _state_count(info, 10 ** 12), "says 1000000000000 messages"),
    (lambda info: _state_count(info, float("inf")), "lists its topics wrongly"),
])
def test_a_lying_metadata_yaml_does_not_change_what_is_read(small_bag, tmp_path, edit, words):
    # a file listed twice is read once (not every sample doubled, also by reindex); a claim
    # of 1e12 messages does not size the report's arrays; .inf gives no traceback
    states = len([m for m in read_bag(small_bag).messages if m.topic == itf.STATE_TOPIC])
    bag = _edited_metadata(small_bag, tmp_path, edit)
    read = read_bag(bag)
    assert len([m for m in read.messages if m.topic == itf.STATE_TOPIC]) == states
    report = analyse(bag)
    assert len(report.trace["time"]) == states
    assert any(words in p for p in [*read.problems, *report.problems, *report.warnings]), (
        read.problems, report.problems, report.warnings)


def _foreign_run(path: Path, topic: str, msgtype: str, payload: bytes) -> Path:
    """A synthetic run whose ``topic`` carries ``msgtype`` messages (``payload``)."""
    with BagWriter(path) as writer:
        writer.add_topic(topic, msgtype, [qos_dict(depth=1000)])
        if topic != itf.STATE_TOPIC:
            writer.add_topic(itf.STATE_TOPIC, itf.FLOAT64_MULTI_ARRAY, [qos_dict(depth=1000)])
        for k in range(2500):
            if topic != itf.STATE_TOPIC:
                writer.write(itf.STATE_TOPIC, k * 1_000_000, _state(k, k * 1e-3))
            if topic == itf.STATE_TOPIC or k % 100 == 0:
                writer.write(topic, k * 1_000_000, payload)
    return path


@pytest.mark.parametrize(("topic", "msgtype", "payload", "words"), [
    (itf.COMMAND_TOPIC, "std_msgs/msg/String", None, "carries std_msgs/msg/String"),
    (itf.PARAMETER_EVENTS_TOPIC, "std_msgs/msg/String", None, "carries std_msgs/msg/String"),
    (itf.CONTROLLER_STATUS_TOPIC, itf.FLOAT64_MULTI_ARRAY, b"\x07" * 40, "cannot decode"),
])
def test_foreign_messages_on_the_rigs_topics_get_one_line(tmp_path, topic, msgtype, payload,
                                                          words):
    # a String on a rig topic, or bytes that are no CDR, get one line, not a traceback
    from std_msgs.msg import String

    data = payload if payload is not None else serialize_message(String(data="hello"))
    bag = _foreign_run(tmp_path / "run", topic, msgtype, data)
    out = _tool("clutch_analysis.report", bag, "-o", tmp_path / "out", "--no-html")
    assert "Traceback" not in out.stderr, out.stderr
    assert words in out.stdout + out.stderr, (out.stdout, out.stderr)
    # a foreign type is left out and the run is judged; bytes that do not decode stop it
    assert out.returncode == (0 if payload is None else 2), out.stderr


def test_the_player_meets_bad_input_with_one_line(procs, tmp_path):
    # one line, not a traceback, for a type not installed, an infinite offset, --lockstep on
    # a state of another type; a loop starting past the bag's end ends
    from mcap.writer import Writer
    from std_msgs.msg import String

    play = procs.command("clutch_bag", "player")
    run = write_run(tmp_path / "run", samples=300)
    custom = tmp_path / "custom.mcap"
    with open(custom, "wb") as stream:
        writer = Writer(stream)
        writer.start(profile="ros2", library="test")
        schema = writer.register_schema("my_pkg/msg/Thing", "ros2msg", b"int32 x")
        channel = writer.register_channel(itf.STATE_TOPIC, "cdr", schema, {})
        writer.add_message(channel, 0, b"\x00\x01\x00\x00\x07\x00\x00\x00", 0)
        writer.finish()
    strings = _foreign_run(tmp_path / "strings", itf.STATE_TOPIC, "std_msgs/msg/String",
                           serialize_message(String(data="hello")))
    cases = [
        ([str(custom)], "'my_pkg/msg/Thing' is not installed here"),
        ([str(run), "--start-offset", "inf"], "--start-offset must be a finite number"),
        ([str(run), "--clock", "-5"], "--clock must be a finite number"),
        ([str(strings), "--lockstep"], "--lockstep needs /clutch_rig/state"),
    ]
    for args, words in cases:
        out = procs.run([*play, *args])
        assert out.returncode == 2 and words in out.stderr, (args, out.stderr)
        assert "Traceback" not in out.stderr
    looped = procs.run([*play, str(run), "--loop", "--start-offset", "100", "--wait", "0"],
                       timeout=60)
    assert looped.returncode == 0 and "published 0 messages" in looped.stderr, looped.stderr


def test_a_wrong_type_in_metadata_yaml_yields_to_the_files_schema(small_bag, tmp_path):
    # the file's schema wins over metadata.yaml: otherwise reindex would write a bag declaring
    # the state as String (which then does not decode) and the player publish a String topic
    def wrong(info):
        for topic in info["topics_with_message_count"]:
            if topic["topic_metadata"]["name"] == itf.STATE_TOPIC:
                topic["topic_metadata"]["type"] = "std_msgs/msg/String"

    bag = _edited_metadata(small_bag, tmp_path, wrong)
    read = read_bag(bag)
    assert read.topics[itf.STATE_TOPIC] == itf.FLOAT64_MULTI_ARRAY
    assert any("the schema's type is used" in p for p in read.problems), read.problems
    out = _tool("clutch_bag.reindex", bag, "-o", tmp_path / "fixed")
    assert out.returncode == 0, out.stderr
    assert read_bag(tmp_path / "fixed").topics[itf.STATE_TOPIC] == itf.FLOAT64_MULTI_ARRAY
