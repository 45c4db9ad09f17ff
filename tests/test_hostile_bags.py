"""Hostile bag folders through ``clutch-report`` and ``clutch-bag-reindex``: messages from a
stray publisher (impossible seq or time, another layout, bytes that do not decode) are left out,
counted and named while the run is reported from the rest; any mutated bag gets a report that
counts what it left out, or one line and a non-zero exit: never a traceback, never a hang.

Bags are written with the project's BagWriter (a synthetic 1 kHz run: state, command and
controller status answering each seq) and read by the console scripts, or in the fuzz by their
``main`` in this process (the same code, without a Python start per example)."""

from __future__ import annotations

import contextlib
import functools
import io
import json
import math
import shutil
import subprocess
import time
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from rclpy.serialization import serialize_message
from ros_helpers import labelled_array

from clutch_analysis import report as clutch_report
from clutch_analysis.report import analyse
from clutch_bag import reindex
from clutch_bag.bag import BagWriter, qos_dict
from clutch_msgs_config import interface as itf

RIG_TOPICS = (itf.STATE_TOPIC, itf.COMMAND_TOPIC, itf.CONTROLLER_STATUS_TOPIC)
LABELS = {itf.STATE_TOPIC: itf.STATE_LABELS, itf.COMMAND_TOPIC: itf.COMMAND_LABELS,
          itf.CONTROLLER_STATUS_TOPIC: itf.CONTROLLER_STATUS_LABELS}
TOOL_TIMEOUT = 60.0   # s: a console script that takes longer hangs
FUZZ_SAMPLES = 300    # periods of the fuzz's runs (0.3 s: small bags, many examples)


def labelled(labels: tuple[str, ...] | list[str], values: list[float]) -> bytes:
    """A serialized Float64MultiArray labelled with ``labels`` holding ``values``."""
    return serialize_message(labelled_array(labels, values))


def rig_row(topic: str, k: int) -> list[float]:
    """Sample ``k`` of a synthetic engagement (1 kHz, the slip closes over 2 s) on ``topic``,
    in that topic's label order."""
    t = k * 1e-3
    slip = max(0.0, 100.0 * (1.0 - t / 2.0))
    values = dict.fromkeys(LABELS[topic], 0.0)
    values.update(seq=float(k), time=t)
    if topic == itf.STATE_TOPIC:
        values.update(engine_speed=100.0, clutch_speed=100.0 - slip, gearbox_speed=100.0 - slip,
                      wheel_speed=(100.0 - slip) / 13.65, slip_speed=slip,
                      clutch_torque=20.0 if slip else 0.0, clutch_stuck=float(slip == 0.0))
    elif topic == itf.COMMAND_TOPIC:
        values.update(engine_torque=50.0, clutch_torque=20.0)
    else:
        values.update(slip_speed_ref=slip, engine_speed_ref=100.0, locked=float(slip == 0.0))
    return [values[label] for label in LABELS[topic]]


@functools.cache
def rig_message(topic: str, k: int) -> bytes:
    """The serialized message of sample ``k`` on ``topic`` (serialized once per session)."""
    return labelled(LABELS[topic], rig_row(topic, k))


def write_rig_bag(path: Path, samples: int = 3000,
                  stray: dict[int, list[tuple[str, bytes]]] | None = None) -> Path:
    """A synthetic recorded run of ``samples`` periods; ``stray`` adds, after period k's
    messages, (topic, serialized message) pairs of another publisher."""
    stray = stray or {}
    with BagWriter(path, chunk_size=64 * 1024) as writer:
        for topic in RIG_TOPICS:
            writer.add_topic(topic, itf.FLOAT64_MULTI_ARRAY, [qos_dict(depth=1000)])
        writer.add_topic(itf.PARAMETER_EVENTS_TOPIC, "rcl_interfaces/msg/ParameterEvent")
        for k in range(samples):
            stamp = k * 1_000_000
            for topic in RIG_TOPICS:
                writer.write(topic, stamp, rig_message(topic, k))
            for j, (topic, data) in enumerate(stray.get(k, ())):
                writer.write(topic, stamp + j + 1, data)
    return path


def stray_state(k: int, **values: float) -> bytes:
    """State ``k`` of the run with some of its values replaced."""
    row = rig_row(itf.STATE_TOPIC, k)
    for name, value in values.items():
        row[itf.STATE_INDEX[name]] = value
    return labelled(itf.STATE_LABELS, row)


def console(package: str, executable: str, *args: object) -> subprocess.CompletedProcess:
    from launch_scripts.rig import find_executable

    return subprocess.run([*find_executable(package, executable), *map(str, args)],
                          capture_output=True, text=True, timeout=TOOL_TIMEOUT)


@pytest.fixture(scope="module")
def clean_metrics(tmp_path_factory) -> dict:
    """The launch metrics of the run without any stray message."""
    bag = write_rig_bag(tmp_path_factory.mktemp("clean") / "bag")
    return analyse(bag).metrics.as_dict()


def _report_json(out: Path) -> dict:
    return json.loads((out / "report.json").read_text())[0]


def same_metrics(a: dict, b: dict) -> bool:
    """Equal launch metrics, NaN equal to NaN (as report.json writes them)."""
    return json.dumps(a, sort_keys=True) == json.dumps(b, sort_keys=True)


@pytest.mark.parametrize("values, why", [
    ({"seq": math.inf}, "impossible seq"),
    ({"seq": math.nan}, "impossible seq"),
    ({"seq": -3.0}, "impossible seq"),
    ({"seq": 1500.5}, "impossible seq"),
    ({"seq": 1e15}, "impossible seq"),          # more periods than the plant's time holds
    ({"seq": 3000.0, "time": math.inf}, "impossible time"),
    ({"seq": 3000.0, "time": -1.0}, "impossible time"),
    ({"seq": 3000.0, "time": 2e9}, "impossible time"),
    ({"seq": 2999.0, "time": 0.5}, "impossible time (outside"),   # a plausible seq, another
    ({"seq": 1501.0, "time": 1e8}, "impossible time (outside"),   # time than its neighbours'
])
def test_one_state_with_an_impossible_seq_or_time_is_left_out_named_and_the_run_reported(
        tmp_path, clean_metrics, values, why):
    # a single state with seq = inf among 3,001 ended clutch-report with "cannot decode the
    # rig's messages (OverflowError ...)"; seq = NaN gave a report with a misleading "time did
    # not advance" warning and the metrics of half the run
    bag = write_rig_bag(tmp_path / "bag", stray={1500: [(itf.STATE_TOPIC,
                                                         stray_state(1500, **values))]})
    out = console("clutch_analysis", "clutch-report", bag, "-o", tmp_path / "out",
                  "--no-plots", "--no-html")
    assert out.returncode == 0, out.stderr
    assert "Traceback" not in out.stderr and "did not advance" not in out.stdout + out.stderr
    assert f"{itf.STATE_TOPIC}: 1 message left out: {why}" in out.stdout, out.stdout
    doc = _report_json(tmp_path / "out")
    assert same_metrics(doc["metrics"], clean_metrics)
    (reason, count), = doc["left_out"].pop(itf.STATE_TOPIC).items()
    assert reason.startswith(why) and count == 1 and not doc["left_out"], reason


def test_stray_messages_on_every_rig_topic_are_counted_by_topic_and_reason(
        tmp_path, clean_metrics):
    # a stray publisher's first message comes before the plant's: the run's layout is the one
    # most of the topic's messages have, not the first one's
    foreign = labelled(["seq", "time", "x"], [0.0, 0.0, 1.0])
    stray = {
        0: [(itf.STATE_TOPIC, foreign)],
        10: [(itf.COMMAND_TOPIC, labelled(itf.COMMAND_LABELS, [math.nan, 1.0, 2.0]))],
        20: [(itf.COMMAND_TOPIC, labelled(itf.COMMAND_LABELS, [-7.0, 1.0, 2.0]))],
        30: [(itf.CONTROLLER_STATUS_TOPIC, b"\x00\x01\x00\x00" + b"\xff" * 40)],  # no CDR
        40: [(itf.STATE_TOPIC, labelled(itf.STATE_LABELS, [40.0, 0.04]))],    # too short
        50: [(itf.STATE_TOPIC, b"\x07" * 33)],
        60: [(itf.PARAMETER_EVENTS_TOPIC, b"\x00\x01\x00\x00\x05")],
    }
    bag = write_rig_bag(tmp_path / "bag", stray=stray)
    out = console("clutch_analysis", "clutch-report", bag, "-o", tmp_path / "out",
                  "--no-plots", "--no-html")
    assert out.returncode == 0, out.stderr
    assert "Traceback" not in out.stderr
    doc = _report_json(tmp_path / "out")
    assert same_metrics(doc["metrics"], clean_metrics)
    counts = {topic: sum(reasons.values()) for topic, reasons in doc["left_out"].items()}
    assert counts == {itf.STATE_TOPIC: 3, itf.COMMAND_TOPIC: 2,
                      itf.CONTROLLER_STATUS_TOPIC: 1, itf.PARAMETER_EVENTS_TOPIC: 1}, \
        doc["left_out"]
    assert f"{itf.STATE_TOPIC}: 1 message left out: does not decode" in out.stdout
    assert f"{itf.COMMAND_TOPIC}: 2 messages left out: impossible seq" in out.stdout
    assert f"{itf.STATE_TOPIC}: 2 messages left out: another layout" in out.stdout, out.stdout


# ------------------------------------------------------------------ fuzz
VALUES = st.one_of(st.sampled_from([math.nan, math.inf, -math.inf, 1e300, -1e300, 1e15,
                                    -1.0, 0.5, 0.0, 2.0 ** 53, 2.0 ** 64]),
                   st.floats(allow_nan=True, allow_infinity=True))


@st.composite
def impossible_message(draw) -> tuple[str, bytes]:
    """A message no rig node publishes, on one of the rig's topics: another layout, a length
    that does not match its labels, an impossible seq or time, or bytes that are no CDR."""
    topic = draw(st.sampled_from([*RIG_TOPICS, itf.PARAMETER_EVENTS_TOPIC]))
    kind = draw(st.sampled_from(["labels", "length", "seq", "time", "bytes"]))
    if topic == itf.PARAMETER_EVENTS_TOPIC:
        kind = "bytes"
    labels = list(LABELS.get(topic, ()))
    row = rig_row(topic, draw(st.integers(0, FUZZ_SAMPLES - 1))) if labels else []
    if kind == "labels":
        other = draw(st.lists(st.text(min_size=0, max_size=12), min_size=1, max_size=30))
        if ",".join(other) == ",".join(labels):
            other.append("extra")
        return topic, labelled(other, [draw(VALUES) for _ in other])
    if kind == "length":
        size = draw(st.integers(0, 2 * len(labels)).filter(lambda n: n != len(labels)))
        return topic, labelled(labels, [draw(VALUES) for _ in range(size)])
    if kind == "seq":
        seq = draw(st.one_of(st.sampled_from([math.nan, math.inf, -math.inf, -2.0, 0.5, 1e300,
                                              1e15, 2.0 ** 64]),
                             st.floats(max_value=-1.5), st.floats(min_value=1e9)))
        row[labels.index("seq")] = seq
        return topic, labelled(labels, row)
    if kind == "time" and "time" in labels and topic == itf.STATE_TOPIC:
        row[labels.index("time")] = draw(st.one_of(
            st.sampled_from([math.nan, math.inf, -math.inf, -1e-3, 1e300]),
            st.floats(max_value=-1e-9), st.floats(min_value=1.01e9)))
        return topic, labelled(labels, row)
    return topic, draw(st.binary(min_size=0, max_size=80).filter(
        lambda b: len(b) < 2 or b[1] > 1))   # no CDR encapsulation: nothing decodes it


def _in_process(tool, args: list[str]) -> tuple[int, str, str, float]:
    """(exit code, stdout, stderr, seconds) of a console script's ``main`` run here; an
    exception escapes (a traceback on the console)."""
    stdout, stderr = io.StringIO(), io.StringIO()
    start = time.monotonic()
    with contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(stderr):
        code = tool.main(args)
    return code, stdout.getvalue(), stderr.getvalue(), time.monotonic() - start


@pytest.fixture(scope="module")
def fuzz_base(tmp_path_factory) -> tuple[Path, dict]:
    base = tmp_path_factory.mktemp("fuzz")
    bag = write_rig_bag(base / "clean", samples=FUZZ_SAMPLES)
    return base, analyse(bag).metrics.as_dict()


@settings(max_examples=100, deadline=None, derandomize=True,
          suppress_health_check=list(HealthCheck))
@given(stray=st.dictionaries(st.integers(0, FUZZ_SAMPLES - 1),
                             st.lists(impossible_message(), min_size=1, max_size=3),
                             min_size=1, max_size=4))
def test_property_stray_messages_are_counted_and_change_nothing(fuzz_base, stray):
    base, metrics = fuzz_base
    folder = base / "case"
    shutil.rmtree(folder, ignore_errors=True)
    bag = write_rig_bag(folder / "bag", samples=FUZZ_SAMPLES, stray=stray)
    code, stdout, stderr, seconds = _in_process(
        clutch_report, [str(bag), "-o", str(folder / "out"), "--no-plots", "--no-html"])
    assert code == 0, stderr
    assert seconds < 20.0
    doc = _report_json(folder / "out")
    assert same_metrics(doc["metrics"], metrics), stdout
    left_out = sum(n for reasons in doc["left_out"].values() for n in reasons.values())
    assert left_out == sum(len(v) for v in stray.values()), (doc["left_out"], stray)
    code, stdout, stderr, seconds = _in_process(reindex, [str(bag), "-o", str(folder / "re")])
    assert code == 0 and seconds < 20.0, stderr


@st.composite
def damaged(draw) -> list[tuple[str, int, bytes]]:
    """Edits of a bag folder's files: (file, offset as a fraction of its size in 1e-6,
    bytes: b'' cuts the file there, b'-' removes it; others overwrite from there)."""
    edits = []
    for _ in range(draw(st.integers(1, 3))):
        name = draw(st.sampled_from(["mcap", "mcap", "mcap", "metadata.yaml"]))
        where = draw(st.integers(0, 1_000_000))
        action = draw(st.one_of(st.just(b""), st.just(b"-"), st.binary(min_size=1, max_size=16)))
        edits.append((name, where, action))
    return edits


def _apply(folder: Path, edits: list[tuple[str, int, bytes]]) -> None:
    for name, where, action in edits:
        path = next(folder.glob("*.mcap"), None) if name == "mcap" else folder / name
        if path is None or not path.exists():
            continue
        if action == b"-":
            path.unlink()
            continue
        blob = bytearray(path.read_bytes())
        at = len(blob) * where // 1_000_000
        if action == b"":
            del blob[at:]
        else:
            blob[at:at + len(action)] = action
        path.write_bytes(bytes(blob))


@settings(max_examples=60, deadline=None, derandomize=True,
          suppress_health_check=list(HealthCheck))
@given(stray=st.dictionaries(st.integers(0, FUZZ_SAMPLES - 1),
                             st.lists(impossible_message(), max_size=2), max_size=2),
       edits=damaged())
def test_property_a_damaged_bag_gets_a_report_or_one_line(fuzz_base, stray, edits):
    base, _ = fuzz_base
    folder = base / "damaged"
    shutil.rmtree(folder, ignore_errors=True)
    bag = write_rig_bag(folder / "bag", samples=FUZZ_SAMPLES, stray=stray)
    _apply(bag, edits)
    for tool, args in ((clutch_report, [str(bag), "-o", str(folder / "out"), "--no-plots",
                                        "--no-html"]),
                       (reindex, [str(bag), "-o", str(folder / "re")])):
        code, stdout, stderr, seconds = _in_process(tool, args)
        assert seconds < 20.0, (tool.__name__, seconds)
        if code:
            lines = stderr.strip().splitlines()
            assert len(lines) == 1 and lines[0].startswith(("clutch-report:",
                                                            "clutch-bag-reindex:")), stderr
        else:
            assert stdout.strip(), (tool.__name__, stderr)


def test_a_damaged_bag_through_the_console_scripts_gets_one_line(tmp_path):
    # the fuzz above runs the scripts' main in-process; here the installed console scripts
    # themselves, on a bag cut in its middle and with stray messages
    bag = write_rig_bag(tmp_path / "bag", samples=600,
                        stray={5: [(itf.STATE_TOPIC, stray_state(5, seq=math.inf))]})
    mcap = next(bag.glob("*.mcap"))
    mcap.write_bytes(mcap.read_bytes()[: mcap.stat().st_size // 2])
    out = console("clutch_analysis", "clutch-report", bag, "-o", tmp_path / "out")
    assert out.returncode == 0 and "Traceback" not in out.stderr, out.stderr
    assert f"{itf.STATE_TOPIC}: 1 message left out: impossible seq" in out.stdout
    (bag / "metadata.yaml").write_text("rosbag2_bagfile_information: [")
    mcap.write_bytes(b"\x89MCAP0\r\n" + b"\x00" * 64)
    for package, executable, args in (("clutch_analysis", "clutch-report", ["--no-plots"]),
                                      ("clutch_bag", "clutch-bag-reindex", [])):
        out = console(package, executable, bag, *args)
        assert out.returncode != 0 and "Traceback" not in out.stderr, out.stderr
        assert len(out.stderr.strip().splitlines()) == 1, out.stderr


def test_an_alias_bomb_in_metadata_yaml_is_refused_not_expanded(tmp_path):
    # rosbag2 writes no YAML aliases; nine nested ones stand for 10^9 values
    bag = write_rig_bag(tmp_path / "bag", samples=600)
    before = analyse(bag).metrics.as_dict()
    lines = ["rosbag2_bagfile_information:", "  version: 8", "  custom_data:",
             '    a0: &a0 ["x", "x", "x", "x", "x", "x", "x", "x", "x", "x"]']
    lines += [f"    a{i}: &a{i} [{', '.join([f'*a{i - 1}'] * 10)}]" for i in range(1, 10)]
    (bag / "metadata.yaml").write_text("\n".join(lines) + "\n")
    start = time.monotonic()
    out = console("clutch_analysis", "clutch-report", bag, "--no-plots", "-o", tmp_path / "out")
    assert time.monotonic() - start < TOOL_TIMEOUT / 2
    assert out.returncode == 0 and "Traceback" not in out.stderr, out.stderr
    assert "metadata.yaml is not a rosbag2 metadata file" in out.stdout + out.stderr
    assert same_metrics(_report_json(tmp_path / "out")["metrics"], before)
