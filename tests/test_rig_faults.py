"""Faults and bad input: the rig stays safe, keeps running, and says what happened."""

from __future__ import annotations

import os
import signal
import subprocess
import time
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from ros_helpers import StateListener, get_param, set_param

from clutch_analysis.metrics import launch_metrics
from clutch_analysis.report import analyse
from clutch_msgs_config import interface as itf
from clutch_msgs_config.config import node_params, paper_files
from clutch_msgs_config.params import SCHEMAS, check_consistency, check_value
from clutch_sim.closed_loop import simulate_batch

# the levels the README states: a rig's sensors and actuators on a good day, as plant-node
# parameters (sensor faults in the injector, actuator faults in the plant kernel)
FAULT_LEVELS = {
    "speed noise 0.2 rad/s": {"faults.noise.engine_speed": 0.2,
                              "faults.noise.clutch_speed": 0.2,
                              "faults.noise.wheel_speed": 0.05, "faults.seed": 1},
    "sensor delay 5 ms": {"faults.sensor_delay": 0.005},
    "5 % samples dropped": {"faults.drop_rate": 0.05, "faults.seed": 2},
    "actuator lag 20 ms": {"faults.actuator_lag": 0.02},
    "engine torque offset -2 N m": {"faults.actuator_offset.engine": -2.0},
    "clutch torque offset +2 N m": {"faults.actuator_offset.clutch": 2.0},
}


def run_offline(plant=None, controller=None, duration=4.0, files=None):
    pv = node_params("clutch_plant", None, plant or {})
    cv = node_params("clutch_controller", files, controller or {})
    batch = simulate_batch([pv], [cv], duration)
    trace = {k: (v if v.ndim == 1 else v[0]) for k, v in batch.items()}
    return launch_metrics(trace)


@pytest.mark.parametrize("name", list(FAULT_LEVELS))
def test_standard_launch_survives_each_fault_at_its_level(name):
    m = run_offline(FAULT_LEVELS[name])
    assert m.locked and 1.0 <= m.t_lock <= 2.5, (name, m.t_lock)
    assert not m.stalled and m.engine_speed_min >= 88.0, (name, m.engine_speed_min)


@pytest.mark.parametrize("faults", [{"faults.actuator_offset.engine": 2.0},
                                    {"faults.actuator_offset.clutch": -2.0},
                                    {"faults.actuator_offset.engine": -10.0}])
def test_past_its_level_an_offset_stops_or_delays_the_papers_engagement_but_stays_safe(faults):
    # with the paper's controller: an engine stronger (or a clutch weaker) than commanded
    # leaves a standing slip that the paper's integral gains (0.012, 0.0085) take far longer
    # than the run to remove; a weaker engine makes the no-kill supervisor hold the clutch
    # back, and it locks after the 3 s target. Either way: no stall, the engine above its
    # minimum. (The default controller locks in these cases: test_observer_law.py.)
    m = run_offline(faults, duration=4.0, files=paper_files())
    assert not m.stalled and m.engine_speed_min >= 90.0
    assert not m.locked or m.t_lock > 3.0


def test_stall_guard_saves_an_engine_weaker_than_the_model():
    # the paper's controller believes 150 N m, the plant's engine gives 40: without the
    # guard it dies (the default controller's engine observer sees the missing torque
    # before the guard has to act: test_observer_law.py)
    weak = {"vehicle.engine_torque_max": 40.0}
    without = run_offline(plant=weak, controller={"stall_guard_horizon": 0.0},
                          files=paper_files())
    guarded = run_offline(plant=weak, files=paper_files())
    assert without.stalled
    assert not guarded.stalled and guarded.engine_speed_min >= 89.0 and guarded.locked


# ---------------------------------------------------------------- over DDS, separate processes
def _wait_engaging(probe, listener, capacity: float = 20.0, timeout: float = 20.0) -> bool:
    return probe.spin_until(lambda: bool(listener.rows)
                            and listener.rows[-1]["clutch_capacity"] > capacity, timeout)


@pytest.mark.ros
def test_controller_killed_mid_engagement_plant_opens_clutch_then_resumes(procs, probe):
    procs.start("plant", "clutch_plant", "plant_node")
    procs.start("controller", "clutch_controller", "controller_node")
    listener = StateListener(probe)
    assert _wait_engaging(probe, listener), procs.log("plant") + procs.log("controller")
    probe.spin_for(0.05)  # drain the probe's queue so its newest row is the plant's now
    n_before = len(listener.rows)
    killed = time.monotonic()
    procs.stop("controller", sig=signal.SIGKILL)
    assert probe.spin_until(lambda: listener.rows[-1]["clutch_capacity"] == 0.0, 5.0)
    opened_wall = time.monotonic() - killed
    rows = listener.rows[n_before - 1:]
    stale_at = next(i for i, r in enumerate(rows) if r["commands_stale"] > 0.5)
    opened_at = next(i for i in range(stale_at, len(rows)) if rows[i]["clutch_capacity"] == 0.0)
    # command_timeout 0.1 s after the last command, then the capacity ramps out at 2000 N m/s.
    # The plant's sample time at the kill: at least the probe's newest row then, and at least
    # each later row's time less the wall time from the kill to its arrival (on a busy
    # machine the probe's rows may trail the plant by a few hundred ms)
    arrived = listener.received[n_before - 1:]
    at_kill = max([rows[0]["time"]] + [r["time"] - (t - killed)
                                       for r, t in zip(rows, arrived, strict=False)
                                       if t >= killed])
    held = rows[stale_at]["time"] - at_kill
    assert 0.09 <= held <= 0.1 + 0.15, held
    ramp = rows[opened_at]["time"] - rows[stale_at]["time"]
    assert ramp <= rows[max(stale_at - 1, 0)]["clutch_capacity"] / 2000.0 + 0.01, ramp
    # plant time judges the 0.1 s above; the wall clock only that it came soon (a VM stall
    # of this 2-core machine can add a good part of a second)
    assert opened_wall < 2.0, opened_wall
    probe.spin_for(1.0)
    assert all(r["engine_stalled"] < 0.5 for r in listener.rows)
    assert min(r["engine_speed"] for r in listener.rows) > 60.0
    # restarted: it rejoins the running loop and engages again
    procs.start("controller2", "clutch_controller", "controller_node")
    assert probe.spin_until(lambda: listener.rows[-1]["clutch_stuck"] > 0.5
                            and listener.rows[-1]["commands_stale"] < 0.5, 30.0), \
        (listener.rows[-1], procs.log("controller2"), procs.log("plant"))
    assert all(r["engine_stalled"] < 0.5 for r in listener.rows)


def _children(pid: int) -> dict[int, str]:
    """{pid: command line} of the processes whose parent is ``pid``."""
    out = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                out[int(entry.name)] = (entry / "cmdline").read_bytes().replace(b"\0", b" ") \
                    .decode(errors="replace")
        except (OSError, ValueError, IndexError):
            continue  # gone meanwhile
    return out


def _run_with_a_frozen_controller(procs, runs: Path, at: float, seconds: float):
    """A recorded 5 s realtime rig run whose controller is stopped (SIGSTOP) ``at`` s into
    the simulation for ``seconds``: (rig output, report, controller log)."""
    rig = subprocess.Popen([*procs.command("launch_scripts", "clutch-rig"), "--mode",
                            "realtime", "--duration", "5", "--runs-dir", str(runs),
                            "--domain-id", str(procs.domain)], env=procs.env,
                           stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        deadline = time.monotonic() + 60.0
        while not any("simulation started" in p.read_text()
                      for p in runs.glob("*/plant.log")) and time.monotonic() < deadline:
            time.sleep(0.005)
        controller = [pid for pid, line in _children(rig.pid).items()
                      if "controller_node" in line]
        assert len(controller) == 1, _children(rig.pid)
        time.sleep(at)
        os.kill(controller[0], signal.SIGSTOP)
        time.sleep(seconds)
        os.kill(controller[0], signal.SIGCONT)
        out, _ = rig.communicate(timeout=120)
    finally:
        if rig.poll() is None:
            rig.kill()
            rig.wait()
    assert rig.returncode == 0, out
    return out, analyse(next(runs.glob("*/bag"))), next(runs.glob("*/controller.log")) \
        .read_text()


@pytest.mark.ros
def test_a_frozen_controller_in_a_realtime_run_is_reported_and_the_run_re_engages(procs,
                                                                                tmp_path):
    # the controller process stands still for 0.5 s 0.8 s into a recorded realtime run: the
    # plant's watchdog opens the clutch, a new engagement locks later, the report says when
    # the safe state held. A run the machine stalled once more on its own (a second safe
    # state) is no clean case: 3 runs at most, the first with one safe state is judged
    for attempt in range(3):
        out, report, log = _run_with_a_frozen_controller(procs, tmp_path / str(attempt),
                                                         0.8, 0.5)
        spells = report.safe_reactions["plant"]
        if len(spells) == 1:
            break
        assert spells, (report.safe_reactions, out)  # the freeze itself always shows
    else:
        pytest.fail(f"3 runs, each with more than the freeze's safe state: {spells}")
    # sim time keeps pace with the wall clock (but for resynchronised stalls): the safe
    # state starts 0.1 s (command_timeout) after the freeze, give or take the start-up poll
    (start, end), = spells
    assert 0.5 <= start <= 2.5 and end > start, spells
    assert "WARNING: the plant held its safe state" in out
    # on waking the controller either sees its feedback late first (safe commands, then a
    # new engagement) or the plant's next state first (a gap in time: a new engagement)
    assert "new engagement from the measured slip" in log, log
    assert report.lost["command"].samples >= 100  # of the 0.5 s, less its 100-state queue
    m = report.metrics
    assert m.locked and m.t_lock > end and not m.stalled, out
    assert m.engine_speed_min >= 90.0, out


def _feedback_stale(listener) -> list[str]:
    """The controller's ``feedback_stale`` values on /diagnostics, oldest first."""
    return [kv.value for d in listener.diagnostics for s in d.status
            if s.name.startswith("clutch_controller") for kv in s.values
            if kv.key == "feedback_stale"]


@pytest.mark.ros
def test_plant_killed_controller_goes_safe_then_resumes(procs, probe):
    from std_msgs.msg import Float64MultiArray

    commands = []
    probe.node.create_subscription(Float64MultiArray, itf.COMMAND_TOPIC,
                                   lambda m: commands.append(tuple(m.data)),
                                   itf.ros_qos(itf.CONTROL_QOS))
    listener = StateListener(probe)
    procs.start("controller", "clutch_controller", "controller_node")
    procs.start("plant", "clutch_plant", "plant_node")
    assert _wait_engaging(probe, listener)
    procs.stop("plant", sig=signal.SIGKILL)
    count = len(commands)
    assert probe.spin_until(lambda: any(c[0] == -1.0 for c in commands[count:]), 5.0)
    safe = [c for c in commands[count:] if c[0] == -1.0]
    assert all(c[2] == 0.0 for c in safe), "safe command: clutch open"
    # its /diagnostics (a 1 s period) say so: waited for on a condition, as a loaded CI
    # machine may deliver a period late; on a miss the controller's own log says why
    assert probe.spin_until(lambda: _feedback_stale(listener)[-1:] == ["True"], 5.0), \
        (_feedback_stale(listener), len(listener.diagnostics), procs.log("controller"))
    n = len(listener.rows)
    procs.start("plant2", "clutch_plant", "plant_node")
    assert probe.spin_until(lambda: len(listener.rows) > n
                            and listener.rows[-1]["clutch_stuck"] > 0.5, 30.0), \
        procs.log("plant2") + procs.log("controller")
    assert all(r["engine_stalled"] < 0.5 for r in listener.rows[n:])


@pytest.mark.ros
def test_frozen_sensor_makes_the_controller_go_safe(procs, probe):
    procs.start("plant", "clutch_plant", "plant_node")
    listener = StateListener(probe)
    assert probe.spin_until(lambda: len(listener.rows) > 20, 20.0)  # the probe is caught up
    procs.start("controller", "clutch_controller", "controller_node")
    assert _wait_engaging(probe, listener)  # freeze while the clutch slips under torque
    assert listener.rows[-1]["slip_speed"] > 10.0
    assert set_param(probe, "clutch_plant", "faults.frozen", True).successful
    # the controller notices after frozen_feedback_timeout (0.5 s) and commands the clutch
    # open; the plant opens it and the engine is held, nothing stalls
    assert probe.spin_until(lambda: listener.rows[-1]["clutch_capacity"] == 0.0, 5.0)
    probe.spin_for(0.5)
    assert all(r["engine_stalled"] < 0.5 for r in listener.rows)
    assert set_param(probe, "clutch_plant", "faults.frozen", False).successful
    assert probe.spin_until(lambda: listener.rows[-1]["clutch_stuck"] > 0.5, 30.0)


# ---------------------------------------------------------------- parameter fuzz
_names = {node: [s.name for s in specs] for node, specs in SCHEMAS.items()}
_values = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True, width=64),
    st.floats(min_value=-10, max_value=10),
    st.integers(min_value=-10, max_value=10_000),
    st.booleans(),
    st.sampled_from(["realtime", "lockstep", "none", "back_calculation",
                     "conditional_integration", "", "x" * 40]),
    st.lists(st.floats(min_value=-5, max_value=25), min_size=0, max_size=6),
)


def expected_ok(node: str, current: dict, name: str, value) -> bool:
    specs = {s.name: s for s in SCHEMAS[node]}
    spec = specs.get(name)
    if spec is None:
        return False
    kind = spec.kind
    if kind is float and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)  # an integer for a double is taken as that double
    if spec.read_only:  # accepted only unchanged (a dump loads back)
        return type(value) is type(current[name]) and value == current[name]
    if kind is float and not (isinstance(value, float)):
        return False
    if kind is int and (isinstance(value, bool) or not isinstance(value, int)):
        return False
    if kind is list and not (isinstance(value, list) and value
                             and all(isinstance(v, float) for v in value)):
        return False
    if check_value(spec, value) is not None:
        return False
    return check_consistency({**current, name: value}) is None


@pytest.mark.ros
@pytest.mark.parametrize("node, package, executable", [
    ("clutch_controller", "clutch_controller", "controller_node"),
    ("clutch_plant", "clutch_plant", "plant_node"),
])
def test_parameter_fuzz_refuses_invalid_applies_valid_and_never_kills(procs, probe, node,
                                                                    package, executable):
    proc = procs.start(node, package, executable)
    current = dict(node_params(node))
    outcomes = {"applied": 0, "refused": 0}

    # derandomized: the same 150 generated cases on every machine, so CI cannot draw a case
    # nobody has run; widen the search locally with derandomize=False
    @settings(max_examples=150, deadline=None, derandomize=True, database=None,
              suppress_health_check=[HealthCheck.function_scoped_fixture,
                                     HealthCheck.too_slow])
    @given(name=st.one_of(st.sampled_from(_names[node]), st.text(min_size=1, max_size=12)),
           value=_values)
    def attempt(name, value):
        if node == "clutch_plant" and name in ("stop_time",):
            return  # a valid stop_time ends the plant by design
        want = expected_ok(node, current, name, value)
        result = set_param(probe, node, name, value)
        assert proc.poll() is None, f"{node} died on {name}={value!r}"
        if want:
            assert result.successful, (name, value, result.reason)
            got = get_param(probe, node, name)
            assert got == pytest.approx(value) if isinstance(value, float) else \
                list(got) == value if isinstance(value, list) else got == value
            spec = next(s for s in SCHEMAS[node] if s.name == name)
            current[name] = float(value) if spec.kind is float else value
            outcomes["applied"] += 1
        else:
            assert not result.successful, (name, value)
            assert result.reason, f"refusal of {name}={value!r} has no reason"
            outcomes["refused"] += 1

    attempt()
    assert outcomes["refused"] > 10
    assert proc.poll() is None


# ---------------------------------------------------------------- start-up configuration
@pytest.mark.ros
@pytest.mark.parametrize("content, words", [
    ("clutch_controller:\n  ros__parameters:\n    slip_pid: {p: [1,\n", "malformed YAML"),
    ("clutch_controller:\n  ros__parameters:\n    slip_pid: {q: 1.0}\n", "slip_pid.q"),
    ("/**:\n  ros__parameters:\n    vehicle: {mass: -1.0}\n", "vehicle.mass"),
    (None, "no such file"),
    ("clutch_controller:\n  ros__parameters:\n    slip_pid: {p: true}\n", "slip_pid.p"),
])
def test_bad_configuration_at_start_is_one_clear_line(procs, tmp_path, content, words):
    path = tmp_path / "params.yaml"
    if content is not None:
        path.write_text(content)
    result = subprocess.run(
        [*procs.command("clutch_controller", "controller_node"), "--ros-args",
         "--params-file", str(path)], env=procs.env, capture_output=True, text=True,
        timeout=60)
    assert result.returncode == 2
    lines = [line for line in result.stderr.strip().splitlines() if line]
    assert len(lines) == 1 and words in lines[0] and "params.yaml" in lines[0], result.stderr
    assert "Traceback" not in result.stderr


def test_rig_launcher_refuses_bad_settings_before_starting(procs, tmp_path):
    result = procs.run([*procs.command("launch_scripts", "clutch-rig"), "--runs-dir",
                        str(tmp_path), "--set", "clutch_controller:slip_pid.p=-3"])
    assert result.returncode == 2 and "slip_pid.p" in result.stderr
    assert not any(tmp_path.iterdir()), "nothing may start"
