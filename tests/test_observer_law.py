"""The default controller, the disturbance-observer law (clutch_controller.observer_law and
.observers), against issue 9's targets (SPEC §3, §4b): lock-up within 3 s, the engine never
below 90 rad/s, no stall, lurch under metrics.py's bound; the paper preset beside it;
observers on analytic cases; bad input; live retuning over DDS; the no-kill reason on
/diagnostics and in the report. Its Monte Carlo is in test_robustness.py."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from references import slipping_first_mode, targets_met
from ros_helpers import PlantStandIn, get_param, set_param

from clutch_analysis.report import no_kill_note
from clutch_controller.decoupling import DecouplingController, Settings, first_mode_period
from clutch_controller.layout import (
    LAW_DISTURBANCE_OBSERVER,
    LOCKED,
    N_CONTROL_PARAMS,
    N_CONTROL_STATE,
    NO_KILL_NONE,
    NO_KILL_OFF,
    TERMINAL,
    C,
    U,
    X,
)
from clutch_controller.observers import slip_observer_update
from clutch_controller.pid import Gains
from clutch_msgs_config import interface as itf
from clutch_msgs_config.config import default_param_files, load_scenario, node_params, paper_files
from clutch_msgs_config.interface import CONTROLLER_NODE, PLANT_NODE
from clutch_msgs_config.vehicle import VehicleParams
from clutch_plant.driveline import Driveline
from clutch_sim import robustness
from clutch_sim.closed_loop import simulate, simulate_batch

PAPER = paper_files()
VEHICLE = VehicleParams()


def controller(overrides: dict | None = None, files=None) -> DecouplingController:
    values = node_params("clutch_controller", files, overrides or {})
    return DecouplingController(VehicleParams.from_values(values), Settings.from_values(values),
                                Gains.from_values(values, "engine_pid"),
                                Gains.from_values(values, "slip_pid"))


# ------------------------------------------------------------------ the two presets
def test_paper_preset_reproduces_the_papers_headline_exactly_as_before():
    m = simulate("standard_launch", files=PAPER).metrics
    assert m.t_lock == pytest.approx(1.525, abs=1e-9)
    assert m.engine_speed_min == pytest.approx(99.94565, abs=1e-5)


def test_default_law_on_the_standard_launch_meets_every_target():
    run = simulate("standard_launch")
    assert run.controller_values["law"] == "disturbance_observer"
    m = run.metrics
    assert targets_met(m), m
    assert 1.4 <= m.t_lock <= 1.9 and m.engine_speed_min >= 99.0  # 1.674 s, 99.76 measured
    assert m.lurch < 0.5 * m.lurch_bound                              # 0.96 of 2.87 rad/s^2


# ------------------------------------------------------------------ issue 9's cases
ISSUE_9 = {  # issue 9 item 3: each left the paper's controller slipping, stalled or low
    "engine +2 N m": {"faults.actuator_offset.engine": 2.0},
    "clutch -2 N m": {"faults.actuator_offset.clutch": -2.0},
    "clutch -5 N m": {"faults.actuator_offset.clutch": -5.0},
    "friction +20 %": {"faults.friction_error": 0.2},
    "friction -20 %": {"faults.friction_error": -0.2},
    "clutch +10 N m": {"faults.actuator_offset.clutch": 10.0},
    "engine -10 N m": {"faults.actuator_offset.engine": -10.0},
}


@pytest.mark.parametrize("name", list(ISSUE_9))
def test_issue_9_cases_meet_every_target(name):
    m = simulate("standard_launch", plant_overrides=ISSUE_9[name], duration=4.0).metrics
    assert targets_met(m), (name, m)


def test_engine_torque_offset_minus_10_drops_the_papers_engine_but_not_the_defaults():
    offset = {"faults.actuator_offset.engine": -10.0}
    paper = simulate("standard_launch", files=PAPER, plant_overrides=offset, duration=4.0)
    default = simulate("standard_launch", plant_overrides=offset, duration=4.0)
    unguarded = simulate("standard_launch", files=PAPER, duration=4.0, plant_overrides=offset,
                         controller_overrides={"stall_guard_horizon": 0.0})
    assert unguarded.metrics.engine_speed_min < 90.0  # 68 rad/s with both guards off
    # the no-kill supervisor on the measured speed holds the paper's engine (96.2 rad/s)
    assert paper.metrics.engine_speed_min >= 90.0 and not paper.metrics.stalled
    assert default.metrics.engine_speed_min >= 98.0 and default.metrics.locked


# ------------------------------------------------------------------ the observers
def rigid_step(cmd, engine: float, side: float, engine_error: float = 0.0,
               clutch_error: float = 0.0, dt: float = 1e-3) -> tuple[float, float]:
    """One explicit 1 ms step of the rigid slipping model of SPEC §3 under ``cmd``, with
    constant unknown torques (N*m) on the engine and the clutch side: the new engine and
    clutch-side speeds (rad/s)."""
    je, j1, b = VEHICLE.engine_inertia, VEHICLE.reflected_inertia, VEHICLE.engine_damping
    te, tcl = float(cmd.engine_torque[0]), float(cmd.clutch_torque[0])
    load = float(VEHICLE.road_load_torque(side / VEHICLE.ratio)) / VEHICLE.ratio
    return (engine + dt * (te - b * engine - tcl + engine_error) / je,
            side + dt * (tcl - load + clutch_error) / j1)


def rigid_launch(ctl, engine_error: float, clutch_error: float, seconds: float):
    """The rigid slipping model of SPEC §3 (what the observers assume) with unknown constant
    torques on the engine and on the clutch side, closed with ``ctl``; the clutch-side speed
    is fed as the disc and the wheel speed (then the momentum speed is it). Returns the
    estimates (d_e, d_c) at every 1 ms step."""
    dt, engine, side = 1e-3, 100.0, 0.0
    estimates = []
    for k in range(int(round(seconds / dt))):
        cmd = ctl.step(k * dt, engine, side, side / VEHICLE.ratio)
        estimates.append((ctl.commands[0, U.engine_disturbance],
                          ctl.commands[0, U.clutch_disturbance]))
        engine, side = rigid_step(cmd, engine, side, engine_error, clutch_error)
    return np.array(estimates)


def rigid_slip_launch(engine_error: float, clutch_error: float, seconds: float = 2.0):
    """The rigid model of ``rigid_launch`` (no sticking: the slip may cross zero), closed with
    the default controller told there is no lag. Returns the controller, the slip (rad/s),
    the engine torque command (N*m), and the terminal and locked flags at every 1 ms step."""
    ctl = controller({"observer.engine_lag": 0.0, "observer.clutch_lag": 0.0})
    dt, engine, side = 1e-3, 100.0, 0.0
    rows = []
    for k in range(int(round(seconds / dt))):
        cmd = ctl.step(k * dt, engine, side, side / VEHICLE.ratio)
        engine, side = rigid_step(cmd, engine, side, engine_error, clutch_error)
        rows.append((engine - side, float(cmd.engine_torque[0]), ctl.phase[0] == TERMINAL,
                     ctl.phase[0] == LOCKED))
    return (ctl, *np.array(rows).T)


def test_the_terminal_phase_reaches_zero_slip_at_one_rate_whatever_the_errors():
    # the engine closes the slip towards -undershoot from the observed slip, and the slip
    # observer makes up the torque errors: at zero slip d(slip)/dt is about -gamma_t *
    # undershoot (-2.13 rad/s^2) for engine and clutch-side errors up to 8 N*m: measured
    # -2.32 ... -2.56 (the error estimate lags the road load's slow rise by 2 zeta / w times
    # its rate). The terminal PI of observer.terminal_bandwidth 0 spreads -1.65 ... -2.30.
    rates, expected = [], []
    for errors in [(0.0, 0.0), (-5.0, 3.0), (4.0, -6.0), (8.0, 8.0), (-8.0, -8.0)]:
        ctl, slip, _, terminal, _ = rigid_slip_launch(*errors)
        crossing = int(np.argmax(slip <= 0.0))
        assert crossing > int(np.argmax(terminal > 0.5)) > 0
        rates.append((slip[crossing] - slip[crossing - 1]) / 1e-3)
        expected.append(-ctl.state[0, X.terminal_gamma] * ctl.settings.slip_reference_undershoot)
    assert max(rates) - min(rates) < 0.35, rates
    assert rates == pytest.approx(expected, rel=0.25), (rates, expected)


@pytest.mark.parametrize("dt", [1e-3, 0.03, 0.06])
def test_the_slip_observer_tracks_a_closing_slip_sampled_late(dt):
    # a slip closing at -2 rad/s^2 that the plan puts at -1: s_hat on the slip and e_hat on
    # the -1 it misses, also when samples come 30 or 60 ms apart (sub-steps against the slip
    # interpolated between samples; with the newest sample at every sub-step s_hat lagged by
    # 0.05 rad/s at 60 ms)
    c = np.zeros(N_CONTROL_PARAMS)
    c[C.observer_terminal_bandwidth], c[C.observer_damping] = 12.0, 0.7
    x = np.zeros(N_CONTROL_STATE)
    x[X.slip_estimate], x[X.planned_slip_rate], x[X.slip_rate_error] = 5.0, -1.0, -1.0
    for k in range(1, int(round(1.0 / dt)) + 1):
        slip_observer_update(c, x, 5.0 - 2.0 * (k - 1) * dt, 5.0 - 2.0 * k * dt, dt)
    assert x[X.slip_estimate] == pytest.approx(5.0 - 2.0 * k * dt, abs=0.005)
    assert x[X.slip_rate_error] == pytest.approx(-1.0, abs=0.01)


def controller_lock_up(run) -> tuple[int, float]:
    """The sample at which the controller declared lock-up, and its delay (s) after the
    plant's clutch stuck for good."""
    at = int(np.argmax(run.trace["locked"] > 0.5))
    assert run.trace["locked"][at] > 0.5
    return at, float(run.trace["time"][at]) - run.metrics.t_lock


def test_the_engine_torque_does_not_step_at_lock_up():
    # the locked driveline's law sees the load through the driveline observer, the slip
    # phase's through the slip observer: their torques differ (2.2 N*m here, up to 6.8 at the
    # corners); the difference is carried over and fades. Largest step within 50 ms of
    # lock-up: 0.08 N*m (the torque moves by ~0.01 N*m a step before it)
    run = simulate("standard_launch")
    at, _ = controller_lock_up(run)
    steps = np.abs(np.diff(run.trace["engine_torque_cmd"][at - 50:at + 50]))
    assert steps.max() < 0.2, steps.max()


@pytest.mark.parametrize("threshold", [0.15, 0.05])
def test_lock_up_is_declared_a_dwell_after_the_disc_sticks(threshold):
    # a stuck disc reads zero slip in the slip observer (its model lets a closing slip stick
    # at zero rather than run through it): lock-up follows by lock_dwell (0.1 s), also with a
    # narrow lock band (before, a stuck disc read -0.1 rad/s there and was never locked)
    run = simulate("standard_launch", controller_overrides={"lock_slip_threshold": threshold})
    _, delay = controller_lock_up(run)
    assert 0.05 <= delay <= 0.15, delay  # 0.099 / 0.118 s measured


def test_lock_up_follows_the_sticking_by_the_dwell_at_every_corner():
    cases = robustness.corner_cases(200)
    scenario = load_scenario(robustness.SCENARIO)
    files = default_param_files()
    trace = simulate_batch([scenario.params(PLANT_NODE, files, c.plant_overrides())
                            for c in cases],
                           [scenario.params(CONTROLLER_NODE, files)] * len(cases), 3.0)
    for r, case in enumerate(cases):
        stuck, locked = trace["clutch_stuck"][r], trace["locked"][r]
        stuck_at = len(stuck) - int(np.argmax(stuck[::-1] < 0.5))
        delay = (int(np.argmax(locked > 0.5)) - stuck_at) * 1e-3
        assert 0.0 < delay <= 0.2, (case, delay)  # 0.037-0.145 s measured


def test_the_slip_observer_restarts_from_the_measured_slip_after_a_law_switch():
    # the paper's law for 50 ms in the terminal phase, then the observer law again: its slip
    # observer starts afresh from the disc slip, not from where it was left
    ctl = controller({"observer.engine_lag": 0.0, "observer.clutch_lag": 0.0})
    dt, engine, side, law = 1e-3, 100.0, 0.0, None
    for k in range(2000):
        if law is None and ctl.phase[0] == TERMINAL and engine - side < 4.0:
            law, switched = "decoupling", k
            ctl.settings = dataclasses.replace(ctl.settings, law="decoupling")
        elif law == "decoupling" and k == switched + 50:
            law = "disturbance_observer"
            ctl.settings = dataclasses.replace(ctl.settings, law=law)
        cmd = ctl.step(k * dt, engine, side, side / VEHICLE.ratio)
        if law == "disturbance_observer" and k == switched + 52:  # 2 samples after it
            break
        engine, side = rigid_step(cmd, engine, side)
    assert law == "disturbance_observer"
    # (left where it was, it is 0.26 rad/s off here)
    assert ctl.state[0, X.slip_estimate] == pytest.approx(engine - side, abs=0.05)


def test_a_slip_observer_switched_on_mid_phase_does_not_lock_on_its_stale_slip():
    # observer.terminal_bandwidth 0 -> 8 rad/s live, 3 rad/s from lock-up, with lock_dwell 0:
    # lock-up is judged on the slip the observer starts from, not on the slot's old value
    ctl = controller({"observer.engine_lag": 0.0, "observer.clutch_lag": 0.0,
                      "observer.terminal_bandwidth": 0.0, "lock_dwell": 0.0})
    dt, engine, side, switched = 1e-3, 100.0, 0.0, None
    for k in range(2000):
        if switched is None and ctl.phase[0] == TERMINAL and engine - side < 3.0:
            switched = k
            ctl.settings = dataclasses.replace(ctl.settings, observer_terminal_bandwidth=8.0)
        cmd = ctl.step(k * dt, engine, side, side / VEHICLE.ratio)
        if switched is not None and k >= switched + 5:
            break
        engine, side = rigid_step(cmd, engine, side)
    assert switched is not None
    assert not ctl.locked[0]
    # it starts on the 20 ms low-passed disc slip, which trails a closing slip (0.25 here)
    assert ctl.state[0, X.slip_estimate] == pytest.approx(engine - side, abs=0.5)


def test_observers_estimate_constant_torque_errors_of_the_rigid_model():
    # no actuator lag in this plant: the observers are told so
    ctl = controller({"observer.engine_lag": 0.0, "observer.clutch_lag": 0.0})
    d_e, d_c = -5.0, 3.0
    est = rigid_launch(ctl, d_e, d_c, 1.5)  # it locks at 1.9 s: the slip phase only
    # engine observer (w_o 40 rad/s, ramp model): within 2 % of d_e from 0.25 s on (2.1 %
    # for 9 ms at 0.86 s, as the terminal phase turns the engine's torque)
    assert np.all(np.abs(est[250:, 0] - d_e) < 0.025 * abs(d_e)), est[250:, 0]
    # clutch side, S - d_e with the whole-driveline observer at 5 rad/s (zeta 0.7: it
    # overshoots to 6 at 0.1 s and settles in ~4 / (zeta w_o) = 1.1 s): within 2 % at 1.5 s
    assert abs(est[-1, 1] - d_c) < 0.02 * abs(d_c), est[-1]
    # and not from the start: estimates, not the answer
    assert abs(est[10, 0] - d_e) > 1.0


def test_the_momentum_speed_the_observer_measures_obeys_the_rigid_model_through_judder():
    # the judder scenario grows the first mode (7.4 Hz) on the disc; the clutch side's
    # momentum speed (J_c w_c + J_g w_g + J_w/i w_w) / J_1 does not see it
    run = simulate("judder", duration=1.5)
    t = run.trace
    v = VehicleParams.from_values(run.plant_values)
    jw = v.mass * v.wheel_radius ** 2 + v.wheel_inertia
    momentum = (v.clutch_inertia * t["clutch_speed"] + v.gearbox_inertia * t["gearbox_speed"]
                + jw / v.ratio * t["wheel_speed"]) / v.reflected_inertia
    load = np.array([float(v.road_load_torque(w)) for w in t["wheel_speed"]]) / v.ratio
    rigid = (t["clutch_torque"] - load) / v.reflected_inertia
    slipping = slice(200, 1200)
    momentum_error = np.gradient(momentum, t["time"])[slipping] - rigid[slipping]
    disc_error = np.gradient(t["clutch_speed"], t["time"])[slipping] - rigid[slipping]
    assert np.max(np.abs(disc_error)) > 100.0                      # the mode on the disc
    assert np.max(np.abs(momentum_error)) < 0.01 * np.max(np.abs(disc_error))


def test_the_controllers_first_mode_is_the_drivelines():
    # the terminal hold ramps over one period of it; the metrics tests' eigenvalues agree
    assert 1.0 / first_mode_period(VEHICLE) == pytest.approx(slipping_first_mode(VEHICLE),
                                                              rel=1e-3)


# ------------------------------------------------------------------ rules, bad input
def drive(ctl, steps: int, start: int = 0):
    rows = []
    for k in range(start, start + steps):
        engine = 100.0 - 3.0 * math.sin(k / 200.0)
        clutch = min(engine, 0.04 * k)
        rows.append(ctl.step(k * 1e-3, engine, clutch, clutch / VEHICLE.ratio))
    return rows


def test_observer_settings_change_at_the_next_sample():
    a, b = controller(), controller()
    drive(a, 300)
    drive(b, 300)
    values = node_params("clutch_controller", None, {"observer.engine_bandwidth": 10.0})
    b.settings = Settings.from_values(values)
    after_a, after_b = drive(a, 50, 300), drive(b, 50, 300)
    assert after_b[0].engine_torque[0] != pytest.approx(after_a[0].engine_torque[0],
                                                        abs=1e-6)


@pytest.mark.parametrize("engine_speed", [math.nan, math.inf, 1e10, -2001.0])
def test_a_non_finite_or_impossible_sample_is_refused_without_touching_the_observers(
        engine_speed):
    # 1e10 rad/s once (a glitch) blew the observers up: NaN commands ever after
    ctl = controller()
    drive(ctl, 400)
    state, last = ctl.state.copy(), ctl.last
    cmd = ctl.step(0.4, engine_speed, 30.0, 2.0)
    keep = np.ones(ctl.state.shape[1], bool)
    keep[[X.rejected, X.ignored]] = False
    np.testing.assert_array_equal(ctl.state[:, keep], state[:, keep])
    assert cmd.clutch_torque[0] == last.clutch_torque[0] and ctl.rejected == 1
    assert np.isfinite(drive(ctl, 1, 401)[0].engine_torque[0])


def test_a_repeated_sample_time_is_ignored():
    ctl = controller()
    drive(ctl, 200)
    before = ctl.state.copy()
    ctl.step(0.199, 80.0, 10.0, 1.0)
    assert ctl.ignored == 1
    keep = np.ones(ctl.state.shape[1], bool)
    keep[[X.rejected, X.ignored]] = False
    np.testing.assert_array_equal(ctl.state[:, keep], before[:, keep])


def test_switching_to_the_observer_law_mid_engagement_starts_its_observers():
    ctl = controller(files=PAPER)
    before = drive(ctl, 300)[-1]
    values = node_params("clutch_controller", PAPER, {"law": "disturbance_observer"})
    ctl.settings = Settings.from_values(values)
    assert ctl.params[0, C.law] == LAW_DISTURBANCE_OBSERVER
    rows = drive(ctl, 300, 300)
    assert all(np.isfinite(r.engine_torque[0]) and np.isfinite(r.clutch_torque[0])
               for r in rows)
    # no jump of the clutch: its capacity moves at most clutch_rate_max per sample
    rate = values["clutch_rate_max"] * 1e-3
    assert abs(rows[0].clutch_torque[0] - before.clutch_torque[0]) <= rate + 1e-9


def test_unknown_shape_or_law_is_refused():
    assert "reference_shape must be one of" in Settings(slip_reference_shape="cubic").validate()
    with pytest.raises(ValueError, match="law"):
        controller().settings = Settings(law="robust")


# ------------------------------------------------------------------ no-kill: why
def _no_kill_codes(files, overrides: dict) -> tuple[list[int], float]:
    """The no-kill codes of 3 s of standard launch with 10 N m less engine torque, and the
    lowest engine speed (rad/s)."""
    ctl = controller(overrides, files=files)
    plant = Driveline.from_values([node_params("clutch_plant", None,
                                               {"faults.actuator_offset.engine": -10.0})])
    codes, lowest = [], math.inf
    for _ in range(3000):
        cmd = ctl.step(plant.time, plant.engine_speed, plant.clutch_speed, plant.wheel_speed)
        codes.append(int(cmd.no_kill_limit[0]))
        lowest = min(lowest, float(np.ravel(plant.engine_speed)[0]))
        plant.step(cmd.engine_torque, cmd.clutch_torque)
    return codes, lowest


def test_without_its_guards_the_papers_low_engine_is_explained():
    # the engine makes 10 N m less and the paper's engine loop lags behind; with the no-kill
    # guards off (stall_guard_horizon 0) the engine falls below its minimum and every sample
    # below says why
    codes, lowest = _no_kill_codes(PAPER, {"stall_guard_horizon": 0.0})
    assert lowest < 80.0
    assert codes.count(NO_KILL_OFF) > 2000
    assert NO_KILL_NONE in codes  # before it fell


def test_with_the_guards_no_law_lets_the_engine_below_its_minimum():
    for files in (PAPER, None):
        codes, lowest = _no_kill_codes(files, {})
        assert lowest >= 90.0
        assert set(codes) == {NO_KILL_NONE}


def test_the_report_says_for_how_long_and_why_the_engine_was_below_its_minimum():
    run = simulate("standard_launch", files=PAPER,
                   plant_overrides={"faults.actuator_offset.engine": -10.0},
                   controller_overrides={"stall_guard_horizon": 0.0})
    trace = dict(run.trace)
    assert np.count_nonzero(trace["engine_speed"] < 90.0) > 100
    trace["no_kill_limit"] = np.where(trace["engine_speed"] < 90.0, NO_KILL_OFF, 0)
    note = no_kill_note(trace, run.metrics)
    below = np.count_nonzero(trace["engine_speed"] < 90.0) * 1e-3
    assert note.startswith(f"engine below engine_speed_min (min "
                           f"{run.metrics.engine_speed_min:.1f} rad/s, {below:.2f} s): ")
    assert itf.NO_KILL_REASONS[NO_KILL_OFF] in note
    assert no_kill_note(simulate("standard_launch").trace,
                        simulate("standard_launch").metrics) is None


# ------------------------------------------------------------------ over DDS
@pytest.mark.ros
def test_observer_parameters_are_live_and_checked_over_dds(procs, probe):
    procs.start("controller", "clutch_controller", "controller_node")
    plant = PlantStandIn(probe)
    values = node_params("clutch_controller")
    model = controller()
    speeds = (98.0, 40.0, 40.0 / VEHICLE.ratio)
    for seq in range(100):
        got = plant.exchange(seq, speeds)
        want = model.step(seq * 1e-3, *speeds)
        assert got == pytest.approx((want.engine_torque[0], want.clutch_torque[0]), abs=1e-9)
    result = set_param(probe, "clutch_controller", "observer.engine_bandwidth", 10.0)
    assert result.successful, result.reason
    values["observer.engine_bandwidth"] = 10.0
    model.settings = Settings.from_values(values)
    for seq in range(100, 110):
        got = plant.exchange(seq, speeds)
        want = model.step(seq * 1e-3, *speeds)
        assert got == pytest.approx((want.engine_torque[0], want.clutch_torque[0]), abs=1e-9)
    for name, value in (("observer.engine_bandwidth", -1.0), ("law", "robust"),
                        ("slip_reference.shape", "cubic")):
        refused = set_param(probe, "clutch_controller", name, value)
        assert not refused.successful and refused.reason
    assert get_param(probe, "clutch_controller", "law") == "disturbance_observer"


@pytest.mark.ros
def test_the_controller_says_on_diagnostics_why_the_engine_is_below_its_minimum(procs, probe):
    from diagnostic_msgs.msg import DiagnosticArray

    messages: list = []
    probe.node.create_subscription(DiagnosticArray, itf.DIAGNOSTICS_TOPIC, messages.append, 10)
    procs.start("controller", "clutch_controller", "controller_node")
    plant = PlantStandIn(probe)

    def warned() -> bool:
        return any(s.name.startswith(itf.CONTROLLER_NODE) and s.level == s.WARN
                   and s.message.startswith("engine below engine_speed_min: ")
                   for m in messages for s in m.status)

    def values() -> dict[str, str]:  # the newest of each
        return {kv.key: kv.value for m in messages for s in m.status
                if s.name.startswith(itf.CONTROLLER_NODE) for kv in s.values}

    seq = 0
    # an engine at 80 rad/s, below the 90 it must hold: every sample counts (the 1 Hz
    # diagnostics may first come after only a few exchanges, so until one has 100)
    while not (warned() and int(values().get("engine_below_min", 0)) >= 100) and seq < 8000:
        plant.exchange(seq, (80.0, 40.0, 40.0 / VEHICLE.ratio))
        seq += 1
    assert warned(), [s.message for m in messages for s in m.status]
    assert values()["engine_below_min_reason"] in itf.NO_KILL_REASONS[1:]
    assert int(values()["engine_below_min"]) >= 100


def test_a_rolling_start_with_the_clutch_side_ahead_of_the_engine_engages_safely():
    # a restarted controller meets a moving car: engine 80 rad/s, clutch side 91 rad/s (a
    # negative slip); it waits with the clutch open while the engine runs ahead, then engages
    m = simulate("standard_launch", duration=4.0, plant_overrides={
        "initial_engine_speed": 80.0, "initial_vehicle_speed": 2.0}).metrics
    assert m.locked and m.t_lock <= 3.0 and not m.stalled
    assert m.engine_speed_min >= 80.0 - 1e-9


def test_a_late_sample_does_not_upset_the_observers():
    # realtime: a sample 60 ms after the last one (within feedback_timeout; the observer
    # takes it in 1.5 ms steps, one step of 60 ms would throw the estimates off)
    ctl = controller()  # with torque errors to estimate (a perfect model has nothing to upset)
    plant = Driveline.from_values([node_params("clutch_plant", None, {
        "faults.actuator_offset.engine": -10.0, "faults.friction_error": 0.3})])
    for k in range(560):
        if not 500 <= k < 559:  # 59 samples lost: the controller holds its command
            cmd = ctl.step(plant.time, plant.engine_speed, plant.clutch_speed,
                           plant.wheel_speed)
            estimate = ctl.commands[0, U.engine_disturbance]
            if k == 499:
                before = estimate
        plant.step(cmd.engine_torque, cmd.clutch_torque)
    assert abs(estimate - before) < 3.0, (before, estimate)  # one 60 ms step: 18.6 N m off
    assert abs(ctl.capacity[0] - cmd.clutch_torque[0]) < 10.0


@pytest.mark.parametrize(("scenario", "lurch"), [("realistic", 14.42), ("hill_start", 14.65)])
def test_the_papers_controller_sticks_once_in_the_stribeck_scenarios(scenario, lurch):
    m = simulate(scenario, files=PAPER).metrics
    assert m.stick_events == 1 and m.worst_lurch == m.lurch
    assert m.lurch == pytest.approx(lurch, rel=2e-3)
