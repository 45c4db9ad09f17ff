"""The rig emulator (clutch_can.emulator) on python-can's virtual bus, the test playing the
controller with the codec; and one whole ``clutch-rig --can virtual`` run against offline."""

from __future__ import annotations

import itertools
import json

import can
import numpy as np
import pytest

from clutch_can.codec import Command, RigCodec
from clutch_can.emulator import RigEmulator
from clutch_msgs_config.config import node_params
from clutch_msgs_config.interface import PLANT_NODE
from clutch_sim.closed_loop import simulate, simulate_batch

SPEED_Q = 0.02    # rad/s, EngineSpeed / ClutchSpeed resolution (clutch_rig.dbc)
WHEEL_Q = 0.005   # rad/s, WheelSpeed
TORQUE_Q = 0.02   # N*m, ClutchTorque
_channels = itertools.count()


class FakeClock:
    """A steady clock the test moves (s)."""

    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


class Controller:
    """The test's end of the bus: the controller side of the codec."""

    def __init__(self, channel: str) -> None:
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.codec = RigCodec()

    def frames(self) -> list[tuple[str, dict]]:
        """Every bench frame waiting, decoded."""
        out = []
        while (msg := self.bus.recv(timeout=0)) is not None:
            out.append(self.codec.decode_bench(msg))
        return out

    def command(self, mode: int, engine: float, clutch: float, echo: int) -> can.Message:
        return self.codec.encode_command(Command(mode, engine, clutch, echo))


@pytest.fixture
def rig():
    """(emulator, controller, clock) on a fresh virtual channel; both buses shut after."""
    made = []

    def make(lockstep: bool = True, **overrides):
        channel = f"emulator_test_{next(_channels)}"
        values = dict(node_params(PLANT_NODE, None, overrides))
        clock = FakeClock()
        bench_bus = can.Bus(interface="virtual", channel=channel)
        controller = Controller(channel)
        emulator = RigEmulator(values, bench_bus, lockstep=lockstep, clock=clock)
        made.append((bench_bus, controller.bus))
        return emulator, controller, clock

    yield make
    for buses in made:
        for bus in buses:
            bus.shutdown()


def _answer(emulator, controller, msg) -> bool:
    """Deliver ``msg`` to the bench as it receives it from the bus."""
    controller.bus.send(msg)
    return emulator.on_frame(emulator.bus.recv(timeout=1.0))


def test_lockstep_steps_only_on_a_run_command_echoing_its_sample(rig):
    emulator, controller, clock = rig()
    emulator.begin()
    first = controller.frames()
    assert [name for name, _ in first] == ["RigTorques", "RigSpeeds", "RigThermal"]
    assert first[0][1]["SampleIndex"] == 0
    # a wrong echo, and a safe frame echoing the right sample: no step, nothing sent
    assert not _answer(emulator, controller, controller.command(1, 50.0, 30.0, 5))
    assert not _answer(emulator, controller, controller.command(0, 0.0, 0.0, 0))
    assert emulator.index == 0 and controller.frames() == []
    assert emulator.counters["out_of_step"] == 1 and emulator.counters["safe_requests"] == 1
    # the answer to sample 0: one step, sample 1 goes out (no thermal frame at index 1)
    assert _answer(emulator, controller, controller.command(1, 50.0, 30.0, 0))
    second = controller.frames()
    assert [name for name, _ in second] == ["RigTorques", "RigSpeeds"]
    assert second[0][1]["SampleIndex"] == 1 and emulator.counters["steps"] == 1
    # unanswered: re-sent after lockstep_timeout, the same measured sample
    assert not emulator.resend()
    clock.now += emulator.settings.lockstep_timeout
    assert emulator.resend() and emulator.index == 1
    assert controller.frames() == second


def test_lockstep_holds_an_answer_while_the_recorder_lags(rig):
    emulator, controller, clock = rig()
    lagging = {"on": True}
    emulator.hold = lambda index: lagging["on"]
    emulator.begin()
    controller.frames()
    assert not _answer(emulator, controller, controller.command(1, 50.0, 30.0, 0))
    assert emulator.index == 0 and emulator.counters["recorder_waits"] == 1
    clock.now += emulator.settings.lockstep_timeout
    assert not emulator.release() and not emulator.resend()  # held: nothing goes out
    assert controller.frames() == []
    lagging["on"] = False
    assert emulator.release() and emulator.index == 1
    assert controller.frames()[0][1]["SampleIndex"] == 1


def test_a_stale_command_puts_the_bench_in_its_safe_state(rig):
    emulator, controller, clock = rig(lockstep=False)
    timeout = emulator.settings.command_timeout
    period = emulator.settings.period
    emulator.begin()
    controller.frames()
    _answer(emulator, controller, controller.command(1, 50.0, 30.0, 0))
    stale_at = None
    capacity = []
    for k in range(1, 250):  # 0.25 s of bench time, one period per tick, no new command
        clock.now = k * period
        assert emulator.tick() == 1
        for name, values in controller.frames():
            if name == "RigSpeeds" and values["CommandsStale"] and stale_at is None:
                stale_at = clock.now
            if name == "RigThermal":
                capacity.append(values["ClutchCapacity"])
    assert stale_at is not None and timeout < stale_at <= timeout + period + 1e-9
    assert emulator.counters["stale_events"] == 1
    assert capacity[5] > 25.0 and capacity[-1] == 0.0  # the clutch opened at the safe ramp
    assert emulator.stale
    # a fresh command ends the safe state
    _answer(emulator, controller, controller.command(1, 50.0, 30.0, 0))
    clock.now += period
    emulator.tick()
    assert not [v for n, v in controller.frames() if n == "RigSpeeds"][-1]["CommandsStale"]


def test_a_bad_command_frame_is_refused_counted_and_not_applied(rig):
    emulator, controller, _ = rig()
    emulator.begin()
    controller.frames()
    good = controller.command(1, 50.0, 30.0, 0)
    flipped = can.Message(arbitration_id=good.arbitration_id, is_extended_id=False,
                          data=bytes([*good.data[:3], good.data[3] ^ 0x40, *good.data[4:]]))
    assert not _answer(emulator, controller, flipped)
    short = can.Message(arbitration_id=good.arbitration_id, is_extended_id=False,
                        data=bytes(good.data[:7]), dlc=7)
    assert not _answer(emulator, controller, short)
    assert emulator.index == 0 and controller.frames() == []
    assert emulator.engine_cmd == 0.0 and not emulator.commanded  # nothing applied
    assert emulator.counters["refused_crc"] == 1 and emulator.counters["refused_length"] == 1
    assert _answer(emulator, controller, good) and emulator.engine_cmd == 50.0
    assert not _answer(emulator, controller, good)  # the same frame again: a replay
    assert emulator.counters["refused_counter_repeated"] == 1
    assert emulator.counters["refused"] == 3 and emulator.index == 1


def test_open_loop_speeds_equal_the_offline_run_within_quantisation(rig):
    engine, clutch, steps = 60.0, 35.0, 400  # torques on the DBC's 0.01 N*m grid
    emulator, controller, _ = rig()
    offline = simulate_batch([emulator.values], None, steps * emulator.settings.period,
                             open_loop={"engine_torque": engine, "clutch_torque": clutch})
    emulator.begin()
    got = {"EngineSpeed": [], "ClutchSpeed": [], "WheelSpeed": [], "ClutchTorque": []}
    for k in range(steps + 1):
        for _, values in controller.frames():
            for signal in got:
                if signal in values:
                    got[signal].append(values[signal])
        if k < steps:
            assert _answer(emulator, controller, controller.command(1, engine, clutch, k))
    for signal, trace, step in (("EngineSpeed", "engine_speed", SPEED_Q),
                                ("ClutchSpeed", "clutch_speed", SPEED_Q),
                                ("WheelSpeed", "wheel_speed", WHEEL_Q),
                                ("ClutchTorque", "clutch_torque", TORQUE_Q)):
        expected = offline[trace][0]
        assert len(got[signal]) == len(expected) == steps + 1
        np.testing.assert_allclose(got[signal], expected, rtol=0, atol=step / 2 + 1e-9,
                                   err_msg=signal)
    assert offline["clutch_speed"][0][-1] > 5.0  # the clutch really drove the car


@pytest.mark.ros
def test_clutch_rig_over_can_reports_the_offline_metrics(procs, tmp_path):
    duration = 2.0  # the standard launch locks at ~1.78 s
    result = procs.run([*procs.command("launch_scripts", "clutch-rig"), "--can", "virtual",
                        "--duration", str(duration), "--runs-dir", str(tmp_path / "runs"),
                        "--domain-id", str(procs.domain)], timeout=150)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    assert "plant on CAN (virtual)" in result.stdout
    run_dir = next((tmp_path / "runs").glob("*_can-virtual"))
    metrics = json.loads((run_dir / "report.json").read_text())[0]["metrics"]
    offline = simulate("standard_launch", duration=duration)
    o, trace = offline.metrics, offline.trace
    period = float(trace["time"][1] - trace["time"][0])
    assert metrics["samples"] == len(trace["time"]) and metrics["locked"]
    assert abs(metrics["t_lock"] - o.t_lock) <= period + 1e-9
    assert abs(metrics["engine_speed_min"] - o.engine_speed_min) <= SPEED_Q
    # E = sum |T_cl slip| dt: each sample off by at most |T| dslip + |slip| dT, the speeds by
    # half a step each (slip: one step), the torque by half a step
    slip = np.abs(trace["engine_speed"] - trace["clutch_speed"])
    bound = float(np.sum(np.abs(trace["clutch_torque"]) * SPEED_Q + slip * TORQUE_Q / 2)
                  * period)
    assert abs(metrics["dissipated_energy"] - o.dissipated_energy) <= bound
