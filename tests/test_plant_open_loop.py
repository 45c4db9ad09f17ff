"""The plant node's open-loop commands from a third process (as `ros2 topic pub`), hostile
commands, the reset service and the number of log lines a start produces: the plant (and
controller) as real processes."""

from __future__ import annotations

import math
import re
import time

import pytest
from ros_helpers import StateListener

from clutch_msgs_config import interface as itf
from clutch_msgs_config.vehicle import VehicleParams

pytestmark = pytest.mark.ros


class OpenLoop:
    """Publishes per-signal torque commands at ``rate`` Hz, as `ros2 topic pub -r`."""

    def __init__(self, probe) -> None:
        from std_msgs.msg import Float64

        self.probe = probe
        self.msg = Float64
        self.engine = probe.node.create_publisher(Float64, itf.ENGINE_TORQUE_CMD_TOPIC, 10)
        self.clutch = probe.node.create_publisher(Float64, itf.CLUTCH_TORQUE_CMD_TOPIC, 10)

    def hold(self, seconds: float, *, engine: float | None = None,
             clutch: float | None = None, rate: float = 20.0) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            if engine is not None:
                self.engine.publish(self.msg(data=engine))
            if clutch is not None:
                self.clutch.publish(self.msg(data=clutch))
            self.probe.spin_for(1.0 / rate)


def _plant(procs, probe, *params: str) -> StateListener:
    procs.start("plant", "clutch_plant", "plant_node",
                *(("--ros-args", *(x for p in params for x in ("-p", p))) if params else ()))
    listener = StateListener(probe)
    assert probe.spin_until(lambda: len(listener.rows) > 50, 20.0), procs.log("plant")
    return listener


def _share(rows: list[dict], condition) -> float:
    return sum(1 for r in rows if condition(r)) / max(len(rows), 1)


def test_a_clutch_command_alone_leaves_the_engine_on_its_governor(procs, probe):
    # before: a clutch-only command set the engine torque to 0, the engine stalled at once
    listener = _plant(procs, probe)
    OpenLoop(probe).hold(2.0, clutch=50.0, rate=50.0)
    rows = listener.rows[-500:]
    assert all(r["engine_stalled"] < 0.5 for r in listener.rows)
    # the command held (a loaded machine may stall this process past command_timeout once)
    assert _share(rows, lambda r: r["clutch_capacity"] == 50.0 and r["commands_stale"] < 0.5) \
        > 0.9, rows[-1]
    assert min(r["engine_speed"] for r in rows) > 60.0
    assert all(r["engine_torque"] > 0.0 for r in rows), "the governor drives the engine"


def test_an_engine_command_keeps_the_last_clutch_command(procs, probe):
    # the watchdog drops held commands for good (a fresh engine command does not revive the
    # clutch's), so one stall of this process past the 0.1 s command_timeout would end the
    # test's premise: the watchdog has its own tests, here it waits a second
    listener = _plant(procs, probe, "command_timeout:=1.0")
    commands = OpenLoop(probe)
    commands.hold(0.5, clutch=40.0, rate=50.0)
    commands.hold(1.0, engine=55.0, rate=50.0)  # the clutch topic is silent now
    rows = listener.rows[-300:]  # the last 0.3 s: every engine command since came alone
    assert _share(rows, lambda r: r["clutch_capacity"] == 40.0 and r["engine_torque"] == 55.0
                  and r["commands_stale"] < 0.5) > 0.9, rows[-1]


def test_hostile_commands_never_reach_the_integrator(procs, probe):
    from std_msgs.msg import Float64, Float64MultiArray

    proc = procs.start("plant", "clutch_plant", "plant_node")
    listener = StateListener(probe)
    command = probe.node.create_publisher(Float64MultiArray, itf.COMMAND_TOPIC, 10)
    engine = probe.node.create_publisher(Float64, itf.ENGINE_TORQUE_CMD_TOPIC, 10)
    clutch = probe.node.create_publisher(Float64, itf.CLUTCH_TORQUE_CMD_TOPIC, 10)
    assert probe.spin_until(lambda: len(listener.rows) > 50, 15.0), procs.log("plant")
    hostile = [math.nan, math.inf, -math.inf, 1e12, -1e12, -50.0, 1e300]
    start = len(listener.rows)
    t0 = time.monotonic()
    k = 0
    while time.monotonic() - t0 < 2.0:  # ~2 kHz of garbage, faster than the control rate
        bad = hostile[k % len(hostile)]
        command.publish(Float64MultiArray(data=[float(k), bad, hostile[(k + 3) % 7]]))
        engine.publish(Float64(data=bad))
        clutch.publish(Float64(data=hostile[(k + 1) % 7]))
        k += 1
        probe.executor.spin_once(timeout_sec=0.0005)
    elapsed = time.monotonic() - t0
    probe.spin_for(1.2)  # a diagnostics period
    rows = listener.rows[start:]
    assert proc.poll() is None
    v = VehicleParams()
    for row in rows:
        # slip_rate_at_lock is NaN until the clutch has stuck (interface contract)
        assert all(math.isfinite(x) for name, x in row.items()
                   if name != "slip_rate_at_lock")
        assert v.engine_torque_min <= row["engine_torque"] <= v.engine_torque_max
        assert 0.0 <= row["clutch_capacity"] <= v.clutch_torque_max
    # it kept publishing at its rate (the VM may stall now and then: 80 % is the bar)
    assert len(rows) >= 0.8 * 1000 * elapsed
    values = {kv.key: kv.value for d in listener.diagnostics for s in d.status
              if s.name.startswith("clutch_plant") for kv in s.values}
    assert int(values["rejected"]) > 100 and int(values["clamped"]) > 100
    # (a stall of this process past command_timeout adds a "commands stale" line: one per
    # episode, another matter)
    warnings = [line for line in procs.log("plant").splitlines()
                if "WARN" in line and "commands stale" not in line]
    assert len(warnings) <= 12, "warnings must be throttled, not one per command"


def test_open_loop_clutch_torque_too_large_stalls_over_ros(procs, probe):
    from std_msgs.msg import Float64

    procs.start("plant", "clutch_plant", "plant_node")
    listener = StateListener(probe)
    engine = probe.node.create_publisher(Float64, itf.ENGINE_TORQUE_CMD_TOPIC, 10)
    clutch = probe.node.create_publisher(Float64, itf.CLUTCH_TORQUE_CMD_TOPIC, 10)
    assert probe.spin_until(lambda: len(listener.rows) > 20, 15.0), procs.log("plant")

    def stalled() -> bool:
        engine.publish(Float64(data=60.0))
        clutch.publish(Float64(data=150.0))
        return bool(listener.rows) and listener.rows[-1]["engine_stalled"] > 0.5

    assert probe.spin_until(stalled, 10.0), "the plant should report the stall"
    assert listener.rows[-1]["engine_speed"] < VehicleParams().engine_stall_speed


def _plant_counter(listener: StateListener, key: str) -> int | None:
    """The plant's newest /diagnostics value of ``key``."""
    for array in reversed(listener.diagnostics):
        for status in array.status:
            if status.name.startswith(itf.PLANT_NODE):
                for kv in status.values:
                    if kv.key == key:
                        return int(float(kv.value))
    return None


def _fresh_counter(probe, listener: StateListener, key: str) -> int | None:
    """``key`` from a plant diagnostics message that comes after this call (1 Hz)."""
    n = len(listener.diagnostics)
    assert probe.spin_until(lambda: len(listener.diagnostics) > n
                            and _plant_counter(listener, key) is not None, 5.0)
    return _plant_counter(listener, key)


def test_a_single_command_lasts_command_timeout(procs, probe):
    listener = _plant(procs, probe)
    commands = OpenLoop(probe)
    # held for command_timeout (0.1 s), judged in plant time: the probe's rows come 1 ms
    # apart, and plant time keeps pace with the watchdog's wall clock unless the machine
    # stalls the plant (it catches up at most 50 periods, then resynchronises). A hold off the
    # bar is tried again only when the plant counted late periods meanwhile; 3 tries
    for attempt in range(3):
        late_before = _fresh_counter(probe, listener, "late_periods")
        n = len(listener.rows)
        commands.hold(0.01, clutch=50.0)  # one message, as `ros2 topic pub --once`
        assert probe.spin_until(lambda n=n: any(
            r["clutch_capacity"] == 50.0 for r in listener.rows[n:])
            and listener.rows[-1]["commands_stale"] > 0.5, 5.0), (attempt, listener.rows[-1])
        rows = listener.rows[n:]
        applied = [r["time"] for r in rows if r["clutch_capacity"] == 50.0]
        stale = next(r["time"] for r in rows
                     if r["time"] > applied[0] and r["commands_stale"] > 0.5)
        if 0.09 <= stale - applied[0] <= 0.1 + 0.05:
            break
        late_after = _fresh_counter(probe, listener, "late_periods")
        assert late_after > late_before, (attempt, applied[0], stale, late_before)
    else:
        pytest.fail(f"3 holds off the bar, each with late periods: last {stale - applied[0]}")
    assert probe.spin_until(lambda: listener.rows[-1]["clutch_capacity"] == 0.0, 2.0)


def test_reset_clears_a_latched_stall_without_a_restart(procs, probe):
    from std_srvs.srv import Trigger

    listener = _plant(procs, probe)
    OpenLoop(probe).hold(1.5, clutch=150.0, rate=50.0)  # too much clutch: the engine dies
    assert listener.rows[-1]["engine_stalled"] > 0.5
    answer = probe.call(Trigger, f"/{itf.PLANT_NODE}/{itf.PLANT_RESET_SERVICE}",
                        Trigger.Request())
    assert answer.success and "stalled" in answer.message, answer.message
    n = len(listener.rows)
    assert probe.spin_until(lambda: len(listener.rows) > n + 200, 5.0)
    after = listener.rows[-1]
    assert after["engine_stalled"] < 0.5 and after["engine_speed"] == pytest.approx(100.0,
                                                                                    abs=0.5)
    assert after["time"] < 1.0, "the simulation starts again at t = 0"
    assert procs.started["plant"].poll() is None


_STAMP = re.compile(r"\[(\d+\.\d+)\]")


def _stamped(log: str, words: str) -> list[float]:
    return [float(_STAMP.search(line).group(1)) for line in log.splitlines()
            if words in line and _STAMP.search(line)]


def test_a_rig_start_logs_each_event_once(procs, probe):
    # realtime plant and controller started together (as ros2 launch does): before, the
    # controller logged "new engagement ... (plant in its safe state)" 80-180 times and the
    # plant "N periods late; resynchronising" for its own start-up
    procs.start("controller", "clutch_controller", "controller_node")
    plant = procs.start("plant", "clutch_plant", "plant_node", "--ros-args",
                        "-p", "stop_time:=3.0")
    plant.wait(60)
    procs.stop("controller")
    plant_log, controller_log = procs.log("plant"), procs.log("controller")
    started = _stamped(plant_log, "simulation started")
    assert len(started) == 1, plant_log
    late = _stamped(plant_log, "periods late")
    assert not [t for t in late if t - started[0] < 0.2], plant_log
    stale_episodes = len(_stamped(plant_log, "commands stale"))
    safe_lines = len(_stamped(controller_log, "(plant in its safe state)"))
    assert safe_lines <= stale_episodes, controller_log
    assert len(_stamped(controller_log, "new engagement")) <= stale_episodes + 1, \
        controller_log
