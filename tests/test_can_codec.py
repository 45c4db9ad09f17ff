"""The CAN codec: the DBC check, E2E profile 2 and the encode/decode of the rig's frames."""

from __future__ import annotations

import math
import re
import subprocess
import sys
from pathlib import Path

import can
import cantools
import numpy as np
import pytest
from crccheck.crc import Crc8Autosar

from clutch_can.codec import (
    BenchSample,
    Command,
    DbcError,
    FrameError,
    RigCodec,
    Thermal,
)
from clutch_can.dbc import SHIPPED_DBC, bus_load, load_rig_dbc, shipped_dbc_path
from clutch_can.dbc import main as dbc_main

DBC_TEXT = SHIPPED_DBC.read_text()
DB = cantools.database.load_file(str(SHIPPED_DBC))  # cantools alone, for independent checks
SCRIPT = Path(sys.prefix) / "lib" / "clutch_can" / "clutch-can-dbc"


def _sample(**kw) -> BenchSample:
    base = dict(sample_index=7, engine_speed=150.0, clutch_speed=80.0, wheel_speed=20.0,
                clutch_torque=120.0, wheel_torque=1500.0, clutch_stuck=False,
                engine_stalled=True, commands_stale=False)
    return BenchSample(**{**base, **kw})


def _limits(message: str, signal: str) -> tuple[float, float, float]:
    s = DB.get_message_by_name(message).get_signal_by_name(signal)
    return s.minimum, s.maximum, s.scale


# --------------------------------------------------------------------------- round trips
@pytest.mark.parametrize("end", [0, 1])
def test_every_signal_round_trips_at_both_ends_of_its_range(end):
    ctrl, bench = RigCodec(), RigCodec()

    def pick(message, signal):
        return _limits(message, signal)[end]

    cmd = Command(2 * end, pick("RigCommand", "EngineTorqueRequest"),
                  pick("RigCommand", "ClutchTorqueRequest"), 65535 * end)
    assert bench.decode_command(ctrl.encode_command(cmd)) == cmd
    sample = BenchSample(65535 * end, pick("RigSpeeds", "EngineSpeed"),
                         pick("RigSpeeds", "ClutchSpeed"), pick("RigSpeeds", "WheelSpeed"),
                         pick("RigTorques", "ClutchTorque"), pick("RigTorques", "WheelTorque"),
                         bool(end), not end, bool(end))
    frames = bench.encode_bench_sample(sample)
    assert [f.arbitration_id for f in frames] == [0x120, 0x110]  # RigTorques, then RigSpeeds
    (n1, torques), (n2, speeds) = (ctrl.decode_bench(f) for f in frames)
    assert (n1, n2) == ("RigTorques", "RigSpeeds")
    assert torques == pytest.approx({"SampleIndex": sample.sample_index,
                                     "ClutchTorque": sample.clutch_torque,
                                     "WheelTorque": sample.wheel_torque}, abs=1e-9)
    assert speeds == pytest.approx({"EngineSpeed": sample.engine_speed,
                                    "ClutchSpeed": sample.clutch_speed,
                                    "WheelSpeed": sample.wheel_speed,
                                    "ClutchStuck": bool(end), "EngineStalled": not end,
                                    "CommandsStale": bool(end)}, abs=1e-9)
    assert type(speeds["ClutchStuck"]) is bool and type(torques["SampleIndex"]) is int
    thermal = Thermal(pick("RigThermal", "PlateTemperature"), pick("RigThermal", "EngineTorque"),
                      pick("RigThermal", "ClutchCapacity"))
    name, values = ctrl.decode_bench(bench.encode_thermal(thermal))
    assert name == "RigThermal"
    assert values == pytest.approx({"PlateTemperature": thermal.plate_temperature,
                                    "EngineTorque": thermal.engine_torque,
                                    "ClutchCapacity": thermal.clutch_capacity}, abs=1e-9)


def test_sample_indices_wrap_mod_65536_and_negative_ones_are_refused():
    ctrl, bench = RigCodec(), RigCodec()
    assert bench.decode_command(ctrl.encode_command(Command(1, 0.0, 0.0, 600_001))).sample_echo \
        == 600_001 % 65536
    with pytest.raises(FrameError) as err:
        ctrl.encode_command(Command(1, 0.0, 0.0, -1))
    assert err.value.kind == "range"


def test_values_encode_to_the_nearest_step():
    rng = np.random.default_rng(19)
    ctrl, bench = RigCodec(), RigCodec()
    lo_e, hi_e, step_e = _limits("RigCommand", "EngineTorqueRequest")
    lo_c, hi_c, step_c = _limits("RigCommand", "ClutchTorqueRequest")
    lo_s, hi_s, step_s = _limits("RigSpeeds", "ClutchSpeed")
    lo_w, hi_w, step_w = _limits("RigSpeeds", "WheelSpeed")
    for _ in range(300):
        te, tc = rng.uniform(lo_e, hi_e), rng.uniform(lo_c, hi_c)
        got = bench.decode_command(ctrl.encode_command(Command(1, te, tc, 0)))
        assert abs(got.engine_torque - te) <= step_e / 2 + 1e-9
        assert abs(got.clutch_torque - tc) <= step_c / 2 + 1e-9
        ws, cs = rng.uniform(lo_w, hi_w), rng.uniform(lo_s, hi_s)
        _, speeds = ctrl.decode_bench(
            bench.encode_bench_sample(_sample(clutch_speed=cs, wheel_speed=ws))[1])
        assert abs(speeds["ClutchSpeed"] - cs) <= step_s / 2 + 1e-9
        assert abs(speeds["WheelSpeed"] - ws) <= step_w / 2 + 1e-9
    # the lock threshold's neighbourhood: 0.15 rad/s lands on 0.14 or 0.16, never further
    _, speeds = ctrl.decode_bench(bench.encode_bench_sample(_sample(clutch_speed=0.15))[1])
    assert abs(speeds["ClutchSpeed"] - 0.15) <= 0.01 + 1e-12


# --------------------------------------------------------------------------- refused values
@pytest.mark.parametrize("bad", [
    dict(engine_speed=math.nan), dict(clutch_speed=math.inf), dict(wheel_speed=-math.inf),
    dict(engine_speed=-1.0), dict(clutch_speed=700.0), dict(wheel_torque=4000.0),
    dict(clutch_stuck=2), dict(sample_index=1.5), dict(clutch_torque="12"),
])
def test_bad_bench_values_are_refused_before_encoding_and_advance_no_counter(bad):
    ctrl, bench = RigCodec(), RigCodec()
    for f in bench.encode_bench_sample(_sample(sample_index=1)):
        ctrl.decode_bench(f)
    with pytest.raises(FrameError) as err:
        bench.encode_bench_sample(_sample(**bad))
    assert err.value.kind == "range" and "\n" not in str(err.value)
    for f in bench.encode_bench_sample(_sample(sample_index=2)):  # no frame was lost
        ctrl.decode_bench(f)
    assert ctrl.e2e_counts["RigSpeeds"]["ok"] == 1
    assert ctrl.e2e_counts["RigTorques"]["ok"] == 1


@pytest.mark.parametrize("cmd", [Command(3, 0.0, 0.0, 0), Command(-1, 0.0, 0.0, 0),
                                 Command(1, math.nan, 0.0, 0), Command(1, 0.0, -0.5, 0),
                                 Command(1, 400.0, 0.0, 0), Command(1, 0.0, 700.0, 0),
                                 Command(1.0, 0.0, 0.0, 0)])
def test_bad_commands_are_refused_not_clipped(cmd):
    with pytest.raises(FrameError) as err:
        RigCodec().encode_command(cmd)
    assert err.value.kind == "range"
    with pytest.raises(FrameError) as err:
        RigCodec().encode_thermal(Thermal(20.0, 0.0, -1.0))
    assert err.value.kind == "range"


# --------------------------------------------------------------------------- E2E
def _command_frames(n: int) -> list[can.Message]:
    ctrl = RigCodec()
    return [ctrl.encode_command(Command(1, 10.0, 20.0, i)) for i in range(n)]


def _kind(codec: RigCodec, msg: can.Message) -> str | None:
    try:
        codec.decode_command(msg)
    except FrameError as exc:
        assert "\n" not in str(exc) and str(exc).startswith(exc.kind)
        return exc.kind
    return None


def test_repeated_counter_is_refused_and_the_next_frame_passes():
    frames = _command_frames(3)
    bench = RigCodec()
    assert [_kind(bench, f) for f in (frames[0], frames[0], frames[1], frames[1], frames[2])] \
        == [None, "counter_repeated", None, "counter_repeated", None]
    assert bench.e2e_counts["RigCommand"] == {"initial": 1, "ok": 2, "repeated": 2}


def test_counter_jump_is_refused_and_resyncs():
    frames = _command_frames(20)
    bench = RigCodec()
    kinds = [_kind(bench, frames[i]) for i in (0, 1, 4, 5, 6)]
    assert kinds == [None, None, "counter_jump", None, None]
    assert bench.e2e_counts["RigCommand"] == {"initial": 1, "ok": 2, "wrong_sequence": 1,
                                              "resync": 1}
    # the counter wraps 15 -> 0 without a jump
    bench = RigCodec()
    assert [_kind(bench, f) for f in frames[14:18]] == [None] * 4


@pytest.mark.parametrize("byte, bit", [(0, 0), (0, 7), (1, 0), (1, 6), (3, 2), (7, 7)])
def test_a_flipped_bit_fails_the_crc_and_leaves_the_state(byte, bit):
    frames = _command_frames(3)
    bench = RigCodec()
    assert _kind(bench, frames[0]) is None
    data = bytearray(frames[1].data)
    data[byte] ^= 1 << bit
    bad = can.Message(arbitration_id=frames[1].arbitration_id, data=data, is_extended_id=False)
    assert _kind(bench, bad) == "crc"
    assert _kind(bench, frames[1]) is None  # the corrupted frame did not move the state
    assert _kind(bench, frames[2]) is None


def test_a_frame_of_another_message_with_the_same_bytes_fails_the_crc():
    """The data ID binds a frame to its message: RigThermal's bytes under RigSpeeds' id."""
    bench, ctrl = RigCodec(), RigCodec()
    thermal = bench.encode_thermal(Thermal(20.0, 0.0, 0.0))
    forged = can.Message(arbitration_id=0x110, data=thermal.data, is_extended_id=False)
    with pytest.raises(FrameError) as err:
        ctrl.decode_bench(forged)
    assert err.value.kind == "crc"


def test_crc_checked_with_crccheck_directly_as_the_dbc_comment_defines_it():
    """byte 0 = CRC8H2F(bytes 1..7 + (E2E_DataID + counter) mod 256), without the project."""
    ctrl, bench = RigCodec(), RigCodec()
    frames = []
    for i in range(17):
        frames.append(("RigCommand", ctrl.encode_command(Command(1, i * 1.5, i * 2.0, i))))
        t, s = bench.encode_bench_sample(_sample(sample_index=i, engine_speed=100 + i))
        frames += [("RigTorques", t), ("RigSpeeds", s)]
        frames.append(("RigThermal", bench.encode_thermal(Thermal(20.0 + i, 1.0, 2.0))))
    seen = {}
    for name, msg in frames:
        data = bytes(msg.data)
        data_id = DB.get_message_by_name(name).dbc.attributes["E2E_DataID"].value
        counter = data[1] & 0x0F
        assert data[0] == Crc8Autosar.calc(data[1:8] + bytes([(data_id + counter) % 256]))
        seen.setdefault(name, []).append(counter)
    for counters in seen.values():
        assert counters == [i % 16 for i in range(17)]
    assert Crc8Autosar.calc(b"123456789") == 0xDF  # the catalogue check value of CRC-8/AUTOSAR


# --------------------------------------------------------------------------- bad frames
def test_bad_frames_are_refused_with_their_kind():
    bench, ctrl = RigCodec(), RigCodec()
    good = RigCodec().encode_command(Command(1, 0.0, 0.0, 0))
    data = bytes(good.data)
    cases = {
        "unknown_id": can.Message(arbitration_id=0x7FF, data=data, is_extended_id=False),
        "length": can.Message(arbitration_id=0x100, data=data[:7], is_extended_id=False),
        "error_frame": can.Message(arbitration_id=0, is_error_frame=True),
        "decode": can.Message(arbitration_id=0x100, is_remote_frame=True, dlc=8,
                              is_extended_id=False),
    }
    for kind, msg in cases.items():
        assert _kind(bench, msg) == kind
    ext = can.Message(arbitration_id=0x100, data=data, is_extended_id=True)
    assert _kind(bench, ext) == "unknown_id"
    with pytest.raises(FrameError) as err:  # the controller side does not receive commands
        ctrl.decode_bench(good)
    assert err.value.kind == "unknown_id"
    with pytest.raises(FrameError) as err:  # the bench side does not receive speeds
        bench.decode_command(RigCodec().encode_bench_sample(_sample())[1])
    assert err.value.kind == "unknown_id"
    assert _kind(bench, good) is None  # none of the refusals touched the E2E state


def test_a_raw_value_outside_the_dbc_range_is_refused_on_decode():
    """Command_Mode 3 (two bits allow it, the DBC says [0|2]), CRC made with cantools."""
    msg = DB.get_message_by_name("RigCommand")
    payload = bytearray(msg.encode({"Command_CRC": 0, "Command_Counter": 0, "Command_Mode": 3,
                                    "EngineTorqueRequest": 0, "ClutchTorqueRequest": 0,
                                    "Command_SampleEcho": 0}, strict=False))
    payload[0] = cantools.autosar.end_to_end.compute_profile2_crc(bytes(payload), 16)
    with pytest.raises(FrameError) as err:
        RigCodec().decode_command(can.Message(arbitration_id=0x100, data=payload,
                                              is_extended_id=False))
    assert err.value.kind == "range" and "Command_Mode" in str(err.value)


def test_decoded_values_equal_cantools_alone():
    rng = np.random.default_rng(7)
    ctrl, bench = RigCodec(), RigCodec()
    for i in range(50):
        sample = _sample(sample_index=i, engine_speed=rng.uniform(0, 1300),
                         clutch_speed=rng.uniform(-650, 650), wheel_speed=rng.uniform(-160, 160),
                         clutch_torque=rng.uniform(-650, 650), wheel_torque=rng.uniform(-3e3, 3e3),
                         clutch_stuck=bool(i % 2))
        thermal = Thermal(rng.uniform(-50, 600), rng.uniform(-300, 300), rng.uniform(0, 650))
        frames = [*bench.encode_bench_sample(sample), bench.encode_thermal(thermal)]
        for f in frames:
            name, values = ctrl.decode_bench(f)
            reference = DB.decode_message(f.arbitration_id, bytes(f.data), decode_choices=False)
            assert DB.get_message_by_frame_id(f.arbitration_id).name == name
            for signal, value in values.items():
                assert value == pytest.approx(reference[signal], abs=1e-9), signal
        cmd = ctrl.encode_command(Command(i % 3, rng.uniform(-300, 300), rng.uniform(0, 650), i))
        got = bench.decode_command(cmd)
        ref = DB.decode_message(0x100, bytes(cmd.data), decode_choices=False)
        assert (got.mode, got.sample_echo) == (ref["Command_Mode"], ref["Command_SampleEcho"])
        assert got.engine_torque == pytest.approx(ref["EngineTorqueRequest"], abs=1e-9)
        assert got.clutch_torque == pytest.approx(ref["ClutchTorqueRequest"], abs=1e-9)


# --------------------------------------------------------------------------- the DBC check
def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "bench.dbc"
    path.write_text(text)
    return path


BAD_DBCS = {
    "missing signal": (lambda t: re.sub(r" SG_ WheelSpeed .*\n", "", t),
                       r"signal WheelSpeed is missing"),
    "missing message": (lambda t: re.sub(r"BO_ 304 RigThermal(.|\n)*?\n\n", "", t),
                        r"message RigThermal is missing"),
    "too narrow": (lambda t: t.replace('EngineSpeed : 16|16@1+ (0.02,0) [0|1310.7]',
                                       'EngineSpeed : 16|16@1+ (0.02,0) [0|500]'),
                   r"EngineSpeed carries \[0, 500\].*too narrow"),
    "too few bits": (lambda t: t.replace('ClutchTorque : 32|16@1- (0.02,0) [-655.36|655.34]',
                                         'ClutchTorque : 32|8@1- (0.02,0) [-655.36|655.34]'),
                     r"ClutchTorque carries \[-2.56, 2.54\]"),
    "too coarse": (lambda t: t.replace('ClutchSpeed : 32|16@1- (0.02,0) [-655.36|655.34]',
                                       'ClutchSpeed : 32|16@1- (0.1,0) [-3276.8|3276.7]'),
                   r"ClutchSpeed has a step of 0.1"),
    "wrong kind": (lambda t: t.replace('ClutchStuck : 12|1@1+', 'ClutchStuck : 12|1@1-'),
                   r"ClutchStuck must be an unsigned raw flag"),
    "no data id": (lambda t: t.replace('BA_ "E2E_DataID" BO_ 288 80;\n', ''),
                   r"RigTorques has no E2E_DataID"),
    "short frame": (lambda t: t.replace("BO_ 304 RigThermal: 8", "BO_ 304 RigThermal: 6")
                    .replace(' SG_ ClutchCapacity : 48|16@1+ (0.01,0) [0|655.35] "N*m" '
                             'ClutchController\n', ''), r"RigThermal is 6 bytes"),
    "not parseable": (lambda t: t.replace("BO_ 272 RigSpeeds: 8 Bench", "BO_ 272 RigSpeeds 8"),
                      r"not a DBC cantools can load: .*Invalid syntax"),
    "overlap": (lambda t: t.replace("EngineStalled : 13|1", "EngineStalled : 12|1"),
                r"not a DBC cantools can load: .*overlap"),
}


@pytest.mark.parametrize("case", BAD_DBCS)
def test_a_dbc_that_cannot_carry_the_rig_is_one_line_naming_the_file(tmp_path, case):
    edit, pattern = BAD_DBCS[case]
    text = edit(DBC_TEXT)
    assert text != DBC_TEXT
    path = _write(tmp_path, text)
    with pytest.raises(DbcError) as err:
        RigCodec(path)
    line = str(err.value)
    assert "\n" not in line and line.startswith(str(path)), line
    assert re.search(pattern, line), line


def test_the_shipped_dbc_passes_and_its_bus_load_matches_its_comment():
    assert shipped_dbc_path().is_file()
    rig = load_rig_dbc()
    assert {n: m.cycle_time for n, m in rig.messages.items()} == {
        "RigCommand": 0.001, "RigSpeeds": 0.001, "RigTorques": 0.001, "RigThermal": 0.01}
    assert 0.39 <= bus_load(rig) <= 0.43  # 3.1 frames/ms of <= 135 bits at 1 Mbit/s
    installed = Path(sys.prefix) / "share" / "clutch_can" / "dbc" / "clutch_rig.dbc"
    if installed.exists():
        assert installed.read_text() == DBC_TEXT


def test_clutch_can_dbc_check_exit_codes(tmp_path):
    def run(*args):
        return subprocess.run([str(SCRIPT), *args], capture_output=True, text=True, timeout=60)

    out = run("--check", str(SHIPPED_DBC))
    assert (out.returncode, out.stdout) == (0, "OK\n")
    bad = _write(tmp_path, BAD_DBCS["missing signal"][0](DBC_TEXT))
    out = run("--check", str(bad))
    assert out.returncode == 2 and out.stdout == ""
    assert out.stderr.count("\n") == 1 and "WheelSpeed is missing" in out.stderr


def test_clutch_can_dbc_prints_the_path_describes_and_names_a_missing_file(tmp_path, capsys):
    assert dbc_main([]) == 0
    assert Path(capsys.readouterr().out.strip()) == SHIPPED_DBC
    assert dbc_main(["--check", str(tmp_path / "nowhere.dbc")]) == 2
    assert "no such DBC file" in capsys.readouterr().err
    assert dbc_main(["--describe"]) == 0
    out = capsys.readouterr().out
    assert re.search(r"RigSpeeds +id 0x110 .*every 1 ms", out)
    assert re.search(r"ClutchSpeed .*scale 0.02 .*13% of lock_slip_threshold 0.15", out)
    assert "bus load 41.9%" in out
