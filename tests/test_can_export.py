"""clutch-export / clutch-import: a recorded rig run to .mf4/.asc/.blf, read back by asammdf
and by python-can + cantools alone, imported back into a bag whose report equals the run's
within the DBC's quantisation; bad input gets one line, exit 2 and no output."""

from __future__ import annotations

from pathlib import Path

import can
import cantools
import numpy as np
import pytest
from asammdf import MDF
from cantools.autosar.end_to_end import compute_profile2_crc

from clutch_analysis.report import analyse
from clutch_bag.bag import read_bag
from clutch_can import export, importer
from clutch_msgs_config import interface as itf

ROOT = Path(__file__).resolve().parents[1]
DBC = ROOT / "clutch_can" / "clutch_can" / "dbc" / "clutch_rig.dbc"
STEP = {"EngineSpeed": 0.02, "ClutchSpeed": 0.02, "WheelSpeed": 0.005, "ClutchTorque": 0.02,
        "WheelTorque": 0.1, "PlateTemperature": 0.01, "EngineTorque": 0.01,
        "ClutchCapacity": 0.01, "EngineTorqueRequest": 0.01, "ClutchTorqueRequest": 0.01}
STATE_OF = {"EngineSpeed": "engine_speed", "ClutchSpeed": "clutch_speed",
            "WheelSpeed": "wheel_speed", "ClutchTorque": "clutch_torque",
            "WheelTorque": "wheel_torque", "ClutchStuck": "clutch_stuck",
            "EngineStalled": "engine_stalled", "CommandsStale": "commands_stale"}


@pytest.fixture(scope="module")
def run(lockstep_run):
    """One recorded lockstep run of the rig (the session's default: clutch-rig, 3 s of plant
    time): its bag."""
    return lockstep_run.bag


def _rows(bag: Path, topic: str):
    """(labels, rows, log times in s) of a labelled topic, read with the project's reader."""
    b = read_bag(bag, topics=[topic])
    labels, rows, log = None, [], []
    for m in b.messages:
        msg = b.decode(m)
        labels = labels or itf.labels_of(msg.layout.dim[0].label)
        rows.append(np.asarray(msg.data, float))
        log.append(m.log_time_ns * 1e-9)
    return labels, np.vstack(rows), np.asarray(log)


@pytest.fixture(scope="module")
def exported(run, tmp_path_factory):
    out = tmp_path_factory.mktemp("export")
    files = {}
    for suffix in (".mf4", ".asc", ".blf"):
        files[suffix] = out / f"run{suffix}"
        assert export.main([str(run), "-o", str(files[suffix])]) == 0
    return files


def test_mf4_reads_back_in_asammdf(run, exported):
    mdf = MDF(str(exported[".mf4"]))
    groups = {g.channel_group.acq_name: i for i, g in enumerate(mdf.groups)}
    assert set(groups) == {itf.STATE_TOPIC, itf.COMMAND_TOPIC, itf.CONTROLLER_STATUS_TOPIC}
    for topic, fields in ((itf.STATE_TOPIC, itf.STATE_FIELDS),
                          (itf.COMMAND_TOPIC, itf.COMMAND_FIELDS),
                          (itf.CONTROLLER_STATUS_TOPIC, itf.CONTROLLER_STATUS_FIELDS)):
        labels, rows, log = _rows(run, topic)
        g = groups[topic]
        channels = {c.name: c for c in mdf.groups[g].channels}
        assert set(channels) == {*labels, "log_time", "time"}   # time: the master
        for f in fields:
            assert channels[f.label].unit == f.unit, f.label
            if f.label != "time":
                assert channels[f.label].comment == f.meaning, f.label
            column = rows[:, labels.index(f.label)]
            values = mdf.get(f.label, group=g)
            assert len(values.samples) == len(rows)
            np.testing.assert_array_equal(values.samples, column, err_msg=f.label)
        np.testing.assert_allclose(mdf.get("log_time", group=g).samples, log, atol=1e-9)
    labels, state, _ = _rows(run, itf.STATE_TOPIC)
    np.testing.assert_array_equal(mdf.get_master(groups[itf.STATE_TOPIC]),
                                  state[:, labels.index("time")])
    # a command's time is the time of the state it answers
    _, command, _ = _rows(run, itf.COMMAND_TOPIC)
    c_time = mdf.get_master(groups[itf.COMMAND_TOPIC])
    answered = command[:, 0] >= 0
    time_of = dict(zip(state[:, labels.index("seq")], state[:, labels.index("time")],
                       strict=True))
    assert answered.sum() > 2900
    np.testing.assert_array_equal(c_time[answered],
                                  [time_of[s] for s in command[answered, 0]])
    names = {str(a.file_name): i for i, a in enumerate(mdf.attachments)}
    params = mdf.extract_attachment(names["params.yaml"])[0]
    assert bytes(params) == (run.parent / "params.yaml").read_bytes()
    assert b"clutch_plant" in bytes(mdf.extract_attachment(names["bag_parameters.yaml"])[0])
    assert "clutch rig run" in mdf.header.comment
    mdf.close()


@pytest.mark.parametrize("suffix", [".asc", ".blf"])
def test_can_log_reads_back_with_python_can_and_cantools(run, exported, suffix):
    db = cantools.database.load_file(str(DBC))
    labels, state, _ = _rows(run, itf.STATE_TOPIC)
    _, command, _ = _rows(run, itf.COMMAND_TOPIC)
    col = {label: state[:, i] for i, label in enumerate(labels)}
    got: dict[str, list] = {"RigSpeeds": [], "RigTorques": [], "RigThermal": [],
                            "RigCommand": []}
    stamps: dict[str, list] = {name: [] for name in got}
    for msg in can.LogReader(str(exported[suffix])):
        message = db.get_message_by_frame_id(msg.arbitration_id)
        data_id = message.dbc.attributes["E2E_DataID"].value
        assert msg.data[0] == compute_profile2_crc(bytes(msg.data),
                                                   (data_id + (msg.data[1] & 15)) % 256)
        got[message.name].append(db.decode_message(msg.arbitration_id, msg.data,
                                                   decode_choices=False))
        stamps[message.name].append(msg.timestamp)
    assert len(got["RigSpeeds"]) == len(got["RigTorques"]) == len(state)
    assert len(got["RigCommand"]) == len(command)
    assert len(got["RigThermal"]) == int(np.sum(col["seq"] % 10 == 0))
    np.testing.assert_allclose(stamps["RigSpeeds"], col["time"], atol=1e-6)
    for message in ("RigSpeeds", "RigTorques"):
        for signal in got[message][0]:
            if signal in STATE_OF:
                values = np.asarray([v[signal] for v in got[message]], float)
                np.testing.assert_allclose(values, col[STATE_OF[signal]], rtol=0,
                                           atol=STEP.get(signal, 0) / 2 + 1e-9,
                                           err_msg=signal)
    index = np.asarray([v["SampleIndex"] for v in got["RigTorques"]])
    np.testing.assert_array_equal(index, col["seq"] % 65536)
    thermal = col["seq"] % 10 == 0
    for signal, label in (("PlateTemperature", "plate_temperature"),
                          ("EngineTorque", "engine_torque"),
                          ("ClutchCapacity", "clutch_capacity")):
        values = np.asarray([v[signal] for v in got["RigThermal"]])
        np.testing.assert_allclose(values, col[label][thermal], atol=STEP[signal] / 2 + 1e-9)
    requests = np.asarray([(v["EngineTorqueRequest"], v["ClutchTorqueRequest"])
                           for v in got["RigCommand"]])
    np.testing.assert_allclose(requests, command[:, 1:3], atol=0.005 + 1e-9)
    modes = np.asarray([v["Command_Mode"] for v in got["RigCommand"]])
    np.testing.assert_array_equal(modes, np.where(command[:, 0] >= 0, 1, 0))


def _energy_bound(report) -> float:
    """|error| of the dissipated energy the DBC's quantisation allows: the integral of
    |T| * 0.02 + |slip| * 0.01 (slip: two speeds of half a 0.02 step each, torque half 0.02)."""
    trace = report.trace
    time = trace["time"]
    slip = np.abs(trace["engine_speed"] - trace["clutch_speed"])
    bound = np.abs(trace["clutch_torque"]) * 0.02 + slip * 0.01
    return float(np.sum(0.5 * (bound[1:] + bound[:-1]) * np.diff(time)))


@pytest.mark.parametrize("suffix", [".mf4", ".asc", ".blf"])
def test_import_report_equals_the_run(run, exported, suffix, tmp_path, capsys):
    bag = tmp_path / "imported"
    assert importer.main([str(exported[suffix]), "--dbc", str(DBC), "-o", str(bag)]) == 0
    out = capsys.readouterr().out
    original, again = analyse(run), analyse(bag)
    # the import adds no problem and no warning to the run's own (none, unless the machine
    # stalled the run: late feedback then shows as the controller's safe torques)
    assert not again.problems and len(again.warnings) == len(original.warnings), (
        again.problems, again.warnings, original.warnings)
    a, b = original.metrics, again.metrics
    assert a.samples == b.samples
    if suffix == ".mf4":   # decoded values, every digit kept
        assert (a.t_lock, a.engine_speed_min, a.dissipated_energy) == \
            (b.t_lock, b.engine_speed_min, b.dissipated_energy)
        for name in ("slip_speed_ref", "engine_torque_cmd", "friction_coefficient"):
            np.testing.assert_array_equal(again.trace[name], original.trace[name])
        assert again.gains == original.gains and again.gains   # parameters restored
        return
    assert "E2E checked on RigCommand, RigSpeeds, RigThermal, RigTorques" in out
    assert "gearbox_speed" in out and "NaN" in out
    assert abs(a.t_lock - b.t_lock) < 1e-6
    assert abs(a.engine_speed_min - b.engine_speed_min) <= 0.01 + 1e-9
    assert abs(a.dissipated_energy - b.dissipated_energy) <= _energy_bound(original)
    assert np.isnan(again.trace["gearbox_speed"]).all()


def _one_line_fail(capsys, code: int, *paths: Path) -> str:
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert err and "\n" not in err and "Traceback" not in err, err
    for path in paths:
        assert not path.exists(), path
        assert not list(path.parent.glob(f".{path.stem}*partial*")), "half-written output"
    return err


def test_unknown_frames_and_e2e_failures_are_counted(exported, tmp_path, capsys):
    frames = list(can.LogReader(str(exported[".asc"])))
    log = tmp_path / "noisy.asc"
    writer = can.ASCWriter(str(log))
    for k, msg in enumerate(frames):
        if k % 100 == 50:
            writer.on_message_received(can.Message(timestamp=msg.timestamp,
                                                   arbitration_id=0x7A0, data=b"\x00" * 8,
                                                   is_extended_id=False))
        if k == 500:  # a flipped CRC bit
            data = bytearray(msg.data)
            data[0] ^= 0x01
            msg = can.Message(timestamp=msg.timestamp, arbitration_id=msg.arbitration_id,
                              data=bytes(data), is_extended_id=False)
        writer.on_message_received(msg)
    writer.stop()
    bag = tmp_path / "noisy"
    assert importer.main([str(log), "--dbc", str(DBC), "-o", str(bag)]) == 0
    out = capsys.readouterr().out
    unknown = len(range(50, len(frames), 100))
    assert f"{unknown:,} unknown frames (ids not in the DBC)" in out
    assert "E2E bad_crc" in out
    assert analyse(bag).metrics.locked


def test_a_bench_with_other_names_maps_through_a_yaml_map(exported, tmp_path, capsys):
    text = DBC.read_text()
    for old, new in (("RigSpeeds", "BenchSpeeds"), ("EngineSpeed ", "EngSpd_rpm "),
                     ("EngineSpeed\"", "EngSpd_rpm\"")):
        text = text.replace(old, new)
    # the bench states the engine speed in rpm: same bits, scale 0.02 rad/s in rpm
    rpm = 0.02 * 60 / (2 * np.pi)
    text = text.replace('EngSpd_rpm : 16|16@1+ (0.02,0) [0|1310.7] "rad/s"',
                        f'EngSpd_rpm : 16|16@1+ ({rpm!r},0) [0|{rpm * 65535!r}] "rpm"')
    bench = tmp_path / "bench.dbc"
    bench.write_text(text)
    mapping = tmp_path / "map.yaml"
    mapping.write_text(f"engine_speed: {{signal: BenchSpeeds.EngSpd_rpm, scale: "
                       f"{2 * np.pi / 60!r}, unit: rpm}}\n"
                       "clutch_speed: BenchSpeeds.ClutchSpeed\n"
                       "wheel_speed: BenchSpeeds.WheelSpeed\n"
                       "clutch_stuck: BenchSpeeds.ClutchStuck\n"
                       "engine_stalled: BenchSpeeds.EngineStalled\n"
                       "commands_stale: null\n")
    bag = tmp_path / "bench_bag"
    assert importer.main([str(exported[".asc"]), "--dbc", str(bench), "-o", str(bag),
                          "--map", str(mapping)]) == 0
    out = capsys.readouterr().out
    assert "commands_stale" in out.split("not in the log:")[1].splitlines()[0]
    assert "BenchSpeeds" in out   # E2E still checked under the bench's names
    direct = tmp_path / "direct"
    assert importer.main([str(exported[".asc"]), "--dbc", str(DBC), "-o", str(direct)]) == 0
    a, b = analyse(direct).trace, analyse(bag).trace
    np.testing.assert_allclose(b["engine_speed"], a["engine_speed"], rtol=1e-12)
    assert np.isnan(b["commands_stale"]).all()


def test_bad_input_gets_one_line_and_no_output(run, exported, tmp_path, capsys):
    bag = tmp_path / "out_bag"
    # a DBC without the needed signals
    lacking = tmp_path / "lacking.dbc"
    lacking.write_text(DBC.read_text().replace(
        ' SG_ EngineSpeed : 16|16@1+ (0.02,0) [0|1310.7] "rad/s" ClutchController\n', ""))
    err = _one_line_fail(capsys, importer.main([str(exported[".blf"]), "--dbc", str(lacking),
                                                "-o", str(bag)]), bag)
    assert "engine_speed" in err and "RigSpeeds.EngineSpeed" in err
    out_asc = tmp_path / "out.asc"
    err = _one_line_fail(capsys, export.main([str(run), "-o", str(out_asc), "--dbc",
                                              str(lacking)]), out_asc)
    assert "EngineSpeed" in err
    # a truncated .blf
    cut = tmp_path / "cut.blf"
    data = exported[".blf"].read_bytes()
    cut.write_bytes(data[:len(data) // 2])
    err = _one_line_fail(capsys, importer.main([str(cut), "--dbc", str(DBC), "-o", str(bag)]),
                         bag)
    assert "truncated" in err
    # a map naming a signal the DBC lacks
    mapping = tmp_path / "bad_map.yaml"
    mapping.write_text("engine_speed: RigSpeeds.EngineRevs\n")
    err = _one_line_fail(capsys, importer.main([str(exported[".asc"]), "--dbc", str(DBC),
                                                "-o", str(bag), "--map", str(mapping)]), bag)
    assert "RigSpeeds.EngineRevs" in err and "lacks" in err
    # an .mf4 without the needed channels
    from asammdf import Signal

    other = tmp_path / "other.mf4"
    mdf = MDF(version="4.10")
    mdf.append([Signal(np.arange(10.0), np.arange(10) * 1e-3, name="OilTemp", unit="degC")])
    mdf.save(str(other))
    err = _one_line_fail(capsys, importer.main([str(other), "-o", str(bag)]), bag)
    assert "engine_speed" in err and "no channels" in err
    # an .mf4 without a time channel: the state group's master made a plain channel
    untimed = tmp_path / "untimed.mf4"
    data = bytearray(exported[".mf4"].read_bytes())
    mdf = MDF(str(exported[".mf4"]))
    for group in mdf.groups:
        master = next(c for c in group.channels if c.channel_type == 2)
        at = master.address + 24 + 8 * master.links_nr   # cn_type follows the links
        assert data[at] == 2
        data[at] = 0
    mdf.close()
    untimed.write_bytes(bytes(data))
    err = _one_line_fail(capsys, importer.main([str(untimed), "-o", str(bag)]), bag)
    assert "no time channel" in err
    # a bag that is none, an unknown format
    out_mf4 = tmp_path / "x.mf4"
    _one_line_fail(capsys, export.main([str(tmp_path / "nothing"), "-o", str(out_mf4)]),
                   out_mf4)
    _one_line_fail(capsys, export.main([str(run), "-o", str(tmp_path / "x.csv")]))
