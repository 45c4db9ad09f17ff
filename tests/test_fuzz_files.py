"""Fuzz of the project's file loaders with mutated bytes of real files: the shipped parameter
files and scenarios through every parameter-file reader (the nodes', ``clutch-param load``'s,
the scenario reader, the CAN tools' map and params readers), and one small bag (written once
per module with the project's BagWriter) with its metadata.yaml or MCAP bytes mutated
through the bag reader, ``clutch-report`` and ``clutch-bag-reindex``.

Invariant: a loader returns, or raises the project's own error type with a one-line message,
within a time and memory bound; never another exception. The loaders are called in this
process (the console scripts are thin shells over them); a few mutated files go through the
installed console scripts too."""

from __future__ import annotations

import contextlib
import io
import resource
import shutil
import subprocess
import time
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from clutch_msgs_config.config import (
    ConfigError,
    config_dir,
    load_scenario,
    node_params,
    read_params_file,
)

SEEDS = sorted([*config_dir().glob("*.yaml"), *(config_dir() / "scenarios").glob("*.yaml")])
# what a hostile or careless edit writes: YAML structure, aliases, tags, numbers beyond every
# range, scalars PyYAML resolves but cannot build, bytes that are not UTF-8
PIECES = [b"&a ", b"*a", b"<<: *a", b"[", b"]", b"{", b"}", b"- ", b"? ", b": ", b"\n",
          b"\n  ", b"\t", b"'", b'"', b"#", b"!!binary ", b"!!set ", b"!!python/object:os.x ",
          b"1e309", b"1" + b"0" * 30, b"9" * 5000, b"0x" + b"f" * 40, b"1e-05", b".nan",
          b"2001-13-14", b"0000-01-01", b":".join([b"59"] * 300) + b".5", b"\xff", b"\xe9",
          b"\x00", b"~", b"---\n", b"..."]
SECONDS = 2.0          # s one loader may take on one file
MEMORY_MB = 512        # MB the process may grow by over the fuzz


def _grown_mb(start_kb: int) -> float:
    return (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - start_kb) / 1024


@st.composite
def mutated(draw, seed: bytes) -> bytes:
    """``seed`` with 1-4 edits: a piece or random bytes inserted or written over, or a cut."""
    blob = bytearray(seed)
    for _ in range(draw(st.integers(1, 4))):
        at = draw(st.integers(0, len(blob)))
        piece = draw(st.one_of(st.sampled_from(PIECES), st.binary(min_size=1, max_size=8)))
        how = draw(st.sampled_from(["insert", "overwrite", "cut", "repeat"]))
        if how == "insert":
            blob[at:at] = piece
        elif how == "overwrite":
            blob[at:at + len(piece)] = piece
        elif how == "cut":
            del blob[at:at + draw(st.integers(1, 64))]
        else:  # a piece many times: deep nesting, long lines, many nodes
            blob[at:at] = piece * draw(st.integers(2, 2000))
    return bytes(blob)


def param_file(draw_seed=st.sampled_from(SEEDS)):
    return draw_seed.flatmap(lambda p: mutated(p.read_bytes()))


def _one_line(exc: BaseException, path: Path) -> None:
    text = str(exc)
    assert text and "\n" not in text, repr(text)
    assert path.name in text or "no parameters" in text or "unknown" in text, text


@pytest.fixture(scope="module")
def memory_start() -> int:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss


@settings(max_examples=200, deadline=None, derandomize=True,
          suppress_health_check=list(HealthCheck))
@given(content=param_file())
def test_property_a_mutated_parameter_file_loads_or_is_one_line(tmp_path_factory, memory_start,
                                                               content):
    from clutch_can.importer import ImportError_, params_file_parameters
    from clutch_can.signal_map import SignalMapError, load_map
    from launch_scripts.param import parameters_from_file

    path = tmp_path_factory.mktemp("fuzz") / "mutated.yaml"
    path.write_bytes(content)
    loaders = [
        (lambda: read_params_file(path), ConfigError),
        (lambda: node_params("clutch_plant", [path]), ConfigError),
        (lambda: node_params("clutch_controller", [path]), ConfigError),
        (lambda: parameters_from_file(path, "/clutch_controller"), ConfigError),
        (lambda: load_scenario(path), ConfigError),
        (lambda: load_map(path), SignalMapError),
        (lambda: params_file_parameters(path), ImportError_),
    ]
    for load, own_error in loaders:
        started = time.monotonic()
        try:
            load()
        except own_error as exc:
            _one_line(exc, path)
        assert time.monotonic() - started < SECONDS, "a loader's work is bounded"
    assert _grown_mb(memory_start) < MEMORY_MB


# ------------------------------------------------------------------ bags
BAG_SAMPLES = 300   # 0.3 s at 1 kHz: a small bag, many examples


@pytest.fixture(scope="module")
def small_bag(tmp_path_factory) -> Path:
    """One bag of a synthetic run (state, command, controller status per period), written
    once with the project's BagWriter."""
    from rclpy.serialization import serialize_message
    from ros_helpers import labelled_array

    from clutch_bag.bag import BagWriter, qos_dict
    from clutch_msgs_config import interface as itf

    path = tmp_path_factory.mktemp("bag") / "bag"
    topics = {itf.STATE_TOPIC: itf.STATE_LABELS, itf.COMMAND_TOPIC: itf.COMMAND_LABELS,
              itf.CONTROLLER_STATUS_TOPIC: itf.CONTROLLER_STATUS_LABELS}
    with BagWriter(path, chunk_size=16 * 1024) as writer:
        for topic in topics:
            writer.add_topic(topic, itf.FLOAT64_MULTI_ARRAY, [qos_dict(depth=1000)])
        for k in range(BAG_SAMPLES):
            slip = 100.0 * (1.0 - k / BAG_SAMPLES)
            for topic, labels in topics.items():
                values = dict.fromkeys(labels, 0.0)
                values.update(seq=float(k), time=k * 1e-3, engine_speed=100.0,
                              clutch_speed=100.0 - slip, slip_speed=slip,
                              engine_torque=50.0, clutch_torque=20.0, slip_speed_ref=slip)
                message = labelled_array(labels, [values[label] for label in labels])
                writer.write(topic, k * 1_000_000, serialize_message(message))
    return path


def _copy_with(small_bag: Path, folder: Path, name: str, content: bytes) -> Path:
    shutil.rmtree(folder, ignore_errors=True)
    shutil.copytree(small_bag, folder)
    target = folder / name if name == "metadata.yaml" else next(folder.glob("*.mcap"))
    target.write_bytes(content)
    return folder


def _main(tool, args: list[str]) -> tuple[int, str]:
    stdout, stderr = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(stderr):
        code = tool.main(args)
    return code, stderr.getvalue()


@settings(max_examples=150, deadline=None, derandomize=True,
          suppress_health_check=list(HealthCheck))
@given(data=st.data())
def test_property_a_mutated_metadata_yaml_reads_or_is_named(small_bag, tmp_path_factory,
                                                           memory_start, data):
    from clutch_bag.storage.errors import BagError
    from clutch_bag.storage.reader import bag_files

    seed = (small_bag / "metadata.yaml").read_bytes()
    folder = _copy_with(small_bag, tmp_path_factory.getbasetemp() / "meta", "metadata.yaml",
                        data.draw(mutated(seed)))
    started = time.monotonic()
    try:
        files, _, problems, state = bag_files(folder)
    except BagError as exc:
        assert "\n" not in str(exc)
    else:
        assert files and state in ("read", "unreadable")
        assert all("\n" not in problem for problem in problems), problems
    assert time.monotonic() - started < SECONDS
    assert _grown_mb(memory_start) < MEMORY_MB


@settings(max_examples=40, deadline=None, derandomize=True,
          suppress_health_check=list(HealthCheck))
@given(data=st.data())
def test_property_a_mutated_bag_gets_a_report_or_one_line(small_bag, tmp_path_factory,
                                                         memory_start, data):
    from clutch_analysis import report
    from clutch_bag import reindex

    name = data.draw(st.sampled_from(["metadata.yaml", "mcap"]))
    seed = (small_bag / "metadata.yaml").read_bytes() if name == "metadata.yaml" else next(
        small_bag.glob("*.mcap")).read_bytes()
    base = tmp_path_factory.getbasetemp()
    folder = _copy_with(small_bag, base / "mutated_bag", name, data.draw(mutated(seed)))
    for tool, args in ((report, [str(folder), "-o", str(base / "out"), "--no-plots",
                                 "--no-html"]),
                       (reindex, [str(folder), "-o", str(base / "re")])):
        shutil.rmtree(base / "re", ignore_errors=True)
        started = time.monotonic()
        code, stderr = _main(tool, args)
        assert time.monotonic() - started < 20.0, tool.__name__
        if code:
            assert len(stderr.strip().splitlines()) == 1, stderr
    assert _grown_mb(memory_start) < MEMORY_MB


def test_mutated_files_through_the_console_scripts_are_one_line(procs, small_bag, tmp_path):
    # the same loaders as above, through the installed scripts: files the fuzz's pieces make
    controller = (config_dir() / "controller.yaml").read_bytes()
    params = tmp_path / "params.yaml"
    params.write_bytes(controller.replace(b"ros__parameters:", b"ros__parameters: &a\n"
                                          b"    x: 2001-13-14\n    y: *a", 1))
    for args in ([*procs.command("clutch_sim", "clutch-sim"), "--params-file", str(params),
                  "--duration", "0.1"],
                 [*procs.command("launch_scripts", "clutch-param"), "load",
                  "/clutch_controller", str(params)]):
        result = procs.run(args)
        lines = result.stderr.strip().splitlines()
        assert result.returncode == 2 and len(lines) == 1 and params.name in lines[0], (
            result.stderr[-600:])
    meta = (small_bag / "metadata.yaml").read_bytes()
    folder = _copy_with(small_bag, tmp_path / "bag", "metadata.yaml",
                        meta.replace(b"message_count:", b"message_count: " + b"[" * 300, 1))
    for package, executable, extra in (("clutch_analysis", "clutch-report",
                                        ["--no-plots", "--no-html", "-o", str(tmp_path / "o")]),
                                       ("clutch_bag", "clutch-bag-reindex",
                                        ["-o", str(tmp_path / "re")])):
        result = subprocess.run([*procs.command(package, executable), str(folder), *extra],
                                env=procs.env, capture_output=True, text=True, timeout=60)
        assert result.returncode == 0 and "Traceback" not in result.stderr, result.stderr
        assert "metadata.yaml is not a rosbag2 metadata file" in result.stdout + result.stderr
