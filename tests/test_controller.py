"""Compiled decoupling controller: rules per rig, batch == single runs, compiled == interpreted.

The offline physics is in test_sweep / test_rig_faults; these tests feed the controller speeds
directly (no plant) where a rule is checked, and run closed loops where the whole path is.
The rules are the paper's law's (the ``paper`` preset); the disturbance-observer law, the
default, has its own tests in test_observer_law.py and shares the compiled == interpreted check.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from clutch_controller.decoupling import PHASES, C, DecouplingController, Settings, U, X
from clutch_controller.layout import MODEL_FIELDS
from clutch_controller.pid import GAINS, Gains
from clutch_msgs_config.config import node_params, paper_files
from clutch_msgs_config.params import CONTROLLER
from clutch_msgs_config.vehicle import VehicleParams

RATIO_1 = VehicleParams().ratio
PAPER = paper_files()
COMMAND_FIELDS = ("engine_torque", "clutch_torque", "slip_speed_ref", "engine_speed_ref",
                  "v1", "v2", "locked")


def controller(overrides: dict | None = None, vehicle: VehicleParams | None = None,
               ) -> DecouplingController:
    values = node_params("clutch_controller", PAPER, overrides or {})
    return DecouplingController(vehicle or VehicleParams.from_values(values),
                                Settings.from_values(values),
                                Gains.from_values(values, "engine_pid"),
                                Gains.from_values(values, "slip_pid"))


def engagement_state(ctl: DecouplingController) -> np.ndarray:
    """The controller's state without its refused/ignored counters."""
    return np.delete(ctl.state, [X.rejected, X.ignored], axis=1)


def stacked(items: list) -> object:
    """One dataclass (Settings, Gains) whose fields are the items' values as arrays."""
    return replace(items[0], **{name: np.array([getattr(i, name) for i in items])
                                for name in items[0].__dataclass_fields__})


def speeds_at(k: int, rig: int = 0) -> tuple[float, float, float]:
    """Synthetic measured speeds (rad/s) of an engagement: the engine sags then recovers,
    the clutch disc catches up and locks; ``rig`` shifts the pattern."""
    engine = 100.0 - 4.0 * math.sin(k / 150.0 + rig) * math.exp(-k / 900.0)
    clutch = min(engine, 0.045 * k * (1.0 + 0.1 * rig))
    return engine, clutch, clutch / RATIO_1


def drive(ctl: DecouplingController, steps: int, events: dict | None = None,
          rigs: int = 1) -> dict[str, np.ndarray]:
    """Step ``ctl`` over synthetic speeds; ``events[k](ctl)`` runs before step k and may
    return replacement (time, speeds) for that step. Returns {field: (steps, rigs)}."""
    rows: dict[str, list] = {name: [] for name in COMMAND_FIELDS}
    for k in range(steps):
        speeds = np.array([speeds_at(k, r) for r in range(rigs)]).T
        time = k * 1e-3
        event = (events or {}).get(k)
        if event is not None:
            replaced = event(ctl)
            if replaced is not None:
                time, speeds = replaced
        cmd = ctl.step(time, *speeds)
        for name in COMMAND_FIELDS:
            rows[name].append(np.array(getattr(cmd, name), dtype=float))
    return {name: np.array(v) for name, v in rows.items()}


# ------------------------------------------------------------------ rules of one rig
def test_first_sample_starts_the_engagement_from_the_measured_slip():
    ctl = controller()
    cmd = ctl.step(3.0, 100.0, 20.0, 20.0 / RATIO_1)
    assert cmd.slip_speed_ref[0] == 80.0 and cmd.v1[0] == 0.0 and cmd.v2[0] == 0.0
    # no loop has integrated (dt = 0): the clutch gets the decoupled demand T_L and the
    # engine that torque plus its drag b_e * w_e
    load = float(ctl.load_torque(20.0 / RATIO_1)[0])
    assert load > 0.0
    assert cmd.clutch_torque[0] == pytest.approx(load, rel=1e-12)
    assert cmd.engine_torque[0] == pytest.approx(load + 0.03 * 100.0, rel=1e-12)


FEEDFORWARD_ONLY = {"slip_pid.p": 0.0, "slip_pid.i": 0.0, "slip_pid.d": 0.0,
                    "clutch_rate_max": 1e6}


def test_slip_reference_decays_at_gamma_while_the_limits_deliver():
    ctl = controller(FEEDFORWARD_ONLY)
    first = ctl.step(0.0, 100.0, 90.0, 0.0).slip_speed_ref[0]
    refs = [ctl.step(k * 1e-3, 100.0, 90.0, 0.0).slip_speed_ref[0] for k in range(1, 101)]
    # v2 = the reference slope alone, within every limit (delivered in full):
    # w_sl,ref = w_sl0 exp(-gamma t)
    assert first == 10.0
    assert refs[-1] == pytest.approx(10.0 * math.exp(-5.0 * 0.1), rel=1e-9)


def test_repeated_time_is_ignored_and_the_command_stands():
    plain = drive(controller(), 400)
    ctl = controller()
    repeated = drive(ctl, 401, {200: lambda c: (199 * 1e-3, np.array(speeds_at(200)))})
    # the step at k = 200 repeats the time of k = 199: the command of 199 stands, and the
    # run goes on as if that sample had not come (then one step behind)
    for name in COMMAND_FIELDS:
        assert repeated[name][200] == repeated[name][199]
        np.testing.assert_array_equal(repeated[name][:200], plain[name][:200])
    assert ctl.ignored == 1


def test_backwards_time_is_ignored():
    ctl = controller()
    ctl.step(0.0, 100.0, 10.0, 0.5)
    ctl.step(0.001, 100.0, 10.1, 0.5)
    before = engagement_state(ctl)
    cmd = ctl.step(0.0005, 90.0, 50.0, 3.0)
    np.testing.assert_array_equal(engagement_state(ctl), before)
    assert cmd.clutch_torque[0] == ctl.capacity[0] and ctl.ignored == 1


@pytest.mark.parametrize("which", [0, 1, 2, 3])
def test_non_finite_sample_is_refused_without_touching_the_state(which):
    ctl = controller()
    for k in range(100):
        ctl.step(k * 1e-3, *speeds_at(k))
    state = engagement_state(ctl)
    last = ctl.last
    values = [100 * 1e-3, *speeds_at(100)]
    values[which] = math.nan
    cmd = ctl.step(*values)
    np.testing.assert_array_equal(engagement_state(ctl), state)
    assert cmd.clutch_torque[0] == last.clutch_torque[0]
    assert cmd.engine_torque[0] == last.engine_torque[0]
    assert ctl.rejected == 1
    # the next good sample is taken as if the refused one had never come
    good = ctl.step(101 * 1e-3, *speeds_at(101))
    assert np.isfinite(good.clutch_torque[0]) and np.isfinite(good.engine_torque[0])


def test_disabled_controller_keeps_the_clutch_open():
    run = drive(controller({"enabled": False}), 500)
    assert np.all(run["clutch_torque"] == 0.0) and not run["locked"].any()


def test_locks_latches_and_clamps_shut_at_clamp_rate():
    ctl = controller()
    run = drive(ctl, 3500)
    locked = run["locked"][:, 0] > 0.5
    assert locked.any() and locked[-1]
    at = int(np.argmax(locked))
    assert locked[at:].all(), "lock-up is latched until reset"
    assert np.all(run["v2"][at:] == 0.0), "the slip loop stops after lock-up"
    ramp = np.diff(run["clutch_torque"][at:, 0])
    assert ramp.max() <= 500.0 * 1e-3 + 1e-9  # clamp_rate 500 N*m/s at 1 kHz
    assert run["clutch_torque"][-1, 0] == 400.0  # clutch_torque_max


def test_clutch_capacity_rises_at_most_clutch_rate_max_while_slipping():
    ctl = controller({"slip_pid.p": 50.0})  # a slip loop that asks for far more
    run = drive(ctl, 600)
    rise = np.diff(run["clutch_torque"][:, 0])
    assert rise.max() == pytest.approx(120.0 * 1e-3, rel=1e-9)


def test_stall_guard_backs_the_clutch_off_when_the_engine_would_fall_below_its_minimum():
    guarded, free = controller(), controller({"stall_guard_horizon": 0.0})
    acted, torque = [], []
    for k in range(400):
        engine = 100.0 - 0.05 * k  # the engine sags 50 rad/s^2: at 0.1 s ahead below 90
        torque.append(guarded.step(k * 1e-3, engine, 20.0, 20.0 / RATIO_1).clutch_torque[0])
        unguarded = free.step(k * 1e-3, engine, 20.0, 20.0 / RATIO_1).clutch_torque[0]
        acted.append(bool(guarded.stall_guard[0]))
    assert not free.stall_guard[0]
    first = acted.index(True)
    # from the first warning (the engine 0.1 s ahead below 90 rad/s) the capacity is down:
    # the measured supervisor, looking the believed actuator lag further, may cut it first
    peak = max(torque[:first + 1])
    assert 100 <= first <= 110 and all(acted[first:])
    assert torque[-1] < 0.5 * peak and unguarded > max(torque[first:])


def test_live_gain_change_acts_at_the_next_sample_and_keeps_the_integral():
    ctl = controller()
    twin = controller()
    for k in range(300):
        ctl.step(k * 1e-3, 95.0, 40.0, 40.0 / RATIO_1)
        twin.step(k * 1e-3, 95.0, 40.0, 40.0 / RATIO_1)
    stored = ctl.engine_pid.i_term[0]
    values = node_params("clutch_controller", PAPER, {"engine_pid.i": 3.0})
    ctl.set_gains(engine_gains=Gains.from_values(values, "engine_pid"))
    assert ctl.engine_pid.i_term[0] == stored, "bumpless: the stored term is kept"
    new = ctl.step(0.3, 95.0, 40.0, 40.0 / RATIO_1).v1[0]
    old = twin.step(0.3, 95.0, 40.0, 40.0 / RATIO_1).v1[0]
    # only this step's increment is weighed by the new gain: (3.0 - 0.012) * e * dt
    assert new - old == pytest.approx((3.0 - 0.012) * 5.0 * 1e-3, rel=1e-9)


def test_live_settings_change_acts_at_the_next_sample():
    ctl = controller(FEEDFORWARD_ONLY)
    for k in range(100):
        ctl.step(k * 1e-3, 100.0, 90.0, 0.0)
    ref = ctl.last.slip_speed_ref[0]
    values = node_params("clutch_controller", PAPER, {**FEEDFORWARD_ONLY,
                                                      "slip_reference.gamma": 20.0})
    ctl.settings = Settings.from_values(values)
    assert ctl.params[0, C.slip_reference_gamma] == 20.0
    nxt = ctl.step(0.1, 100.0, 90.0, 0.0).slip_speed_ref[0]
    assert nxt == pytest.approx(ref * math.exp(-20.0 * 1e-3), rel=1e-9)


def test_reset_starts_a_new_engagement():
    ctl = controller()
    drive(ctl, 2000)
    ctl.reset()
    again = drive(ctl, 500)
    fresh = drive(controller(), 500)
    for name in COMMAND_FIELDS:
        np.testing.assert_array_equal(again[name], fresh[name])


def test_unknown_law_is_refused():
    assert "law must be one of" in Settings(law="robust").validate()
    with pytest.raises(ValueError, match="law"):
        controller().settings = Settings(law="robust")


# ------------------------------------------------------------------ phases, layouts, schema
def phases_of_a_launch(files, plant_overrides: dict | None = None, seconds: float = 2.5
                       ) -> list[str]:
    """The phases the controller went through, in order, closed with the plant."""
    from clutch_plant.driveline import Driveline

    values = node_params("clutch_controller", files, {})
    ctl = DecouplingController(VehicleParams.from_values(values), Settings.from_values(values),
                               Gains.from_values(values, "engine_pid"),
                               Gains.from_values(values, "slip_pid"))
    plant = Driveline.from_values([node_params("clutch_plant", None, plant_overrides or {})])
    seen: list[str] = []
    for _ in range(int(round(seconds * 1000))):
        cmd = ctl.step(plant.time, plant.engine_speed, plant.clutch_speed, plant.wheel_speed)
        if not seen or seen[-1] != PHASES[ctl.phase[0]]:
            seen.append(PHASES[ctl.phase[0]])
        plant.step(cmd.engine_torque, cmd.clutch_torque)
    return seen


def test_each_law_goes_through_its_phases_in_order():
    assert phases_of_a_launch(PAPER) == ["slipping", "locked"]
    assert phases_of_a_launch(None) == ["slipping", "terminal", "locked"]
    # the car rolling faster than the engine turns: the observer law waits, clutch open
    rolling = {"initial_engine_speed": 80.0, "initial_vehicle_speed": 2.0}
    assert phases_of_a_launch(None, rolling, 4.0) == ["waiting", "slipping", "terminal",
                                                      "locked"]
    assert phases_of_a_launch(PAPER, rolling, 0.1) == ["slipping"]


def test_the_law_settings_are_the_schemas_and_land_in_their_slots():
    # one field per control-law parameter, its default the schema's; each in its C slot (a
    # choice as its index among the parameter's choices)
    schema = {s.name: s for s in CONTROLLER}
    ctl = DecouplingController(VehicleParams(), Settings(), Gains(), Gains())
    for name, spec in Settings.SPECS.items():
        assert schema[spec.name] is spec
        assert getattr(Settings(), name) == spec.default
        slot = ctl.params[0, getattr(C, name)]
        assert slot == (spec.choices.index(spec.default) if spec.choices else spec.default), name


def test_docs_name_every_state_and_command_slot_and_phase():
    text = (Path(__file__).resolve().parents[1] / "docs" / "controllers.md").read_text()
    names = (*X._fields, *U._fields, *MODEL_FIELDS, "clutch_side_weight", "mode_period")
    assert [n for n in names if f"`{n}`" not in text] == []
    assert all(phase in text for phase in PHASES)


# ------------------------------------------------------------------ batches
BATCH_VARIANTS = (
    ({}, VehicleParams()),
    ({"engine_pid.p": 2.0, "slip_pid.i": 0.5}, VehicleParams(gear=2)),
    ({"slip_pid.antiwindup_strategy": "back_calculation", "slip_pid.u_clamp_max": 5.0,
      "slip_pid.u_clamp_min": -5.0}, VehicleParams(mass=1500.0)),
    ({"engine_pid.antiwindup_strategy": "none", "slip_reference.gamma": 8.0,
      "slip_reference.feedforward": False}, VehicleParams(gear=3)),
    ({"stall_guard_horizon": 0.0, "engine_drag_compensation": False,
      "clutch_rate_max": 400.0}, VehicleParams(road_grade=0.05)),
    ({"enabled": False}, VehicleParams()),
)


def batch_controller() -> DecouplingController:
    values = [node_params("clutch_controller", PAPER, o) for o, _ in BATCH_VARIANTS]
    return DecouplingController([v for _, v in BATCH_VARIANTS],
                                stacked([Settings.from_values(v) for v in values]),
                                stacked([Gains.from_values(v, "engine_pid") for v in values]),
                                stacked([Gains.from_values(v, "slip_pid") for v in values]))


def test_gains_and_settings_land_in_their_columns():
    ctl = batch_controller()
    assert ctl.params[1, C.engine_gains + GAINS.p] == 2.0
    assert ctl.params[1, C.slip_gains + GAINS.i] == 0.5
    assert ctl.params[2, C.slip_gains + GAINS.antiwindup_strategy] == 1  # back_calculation
    assert ctl.params[3, C.engine_gains + GAINS.antiwindup_strategy] == 0  # none
    assert ctl.params[3, C.slip_reference_gamma] == 8.0
    assert ctl.params[1, C.reflected_inertia] == VehicleParams(gear=2).reflected_inertia


def test_batch_equals_single_runs():
    rigs = len(BATCH_VARIANTS)
    batch = drive(batch_controller(), 2500, rigs=rigs)
    for r, (overrides, vehicle) in enumerate(BATCH_VARIANTS):
        single = controller(overrides, vehicle)
        rows: dict[str, list] = {name: [] for name in COMMAND_FIELDS}
        for k in range(2500):
            cmd = single.step(k * 1e-3, *speeds_at(k, r))
            for name in COMMAND_FIELDS:
                rows[name].append(float(getattr(cmd, name)[0]))
        for name in COMMAND_FIELDS:
            # the same compiled step per rig: bit for bit
            np.testing.assert_array_equal(batch[name][:, r], rows[name], err_msg=name)


def uniform_batch(size: int, overrides: dict | None = None, files=PAPER
                  ) -> DecouplingController:
    values = node_params("clutch_controller", files, overrides or {})
    return DecouplingController(VehicleParams(), Settings.from_values(values),
                                Gains.from_values(values, "engine_pid"),
                                Gains.from_values(values, "slip_pid"), batch=size)


def test_a_refused_rig_does_not_disturb_the_others():
    def nan_rig0(ctl):
        speeds = np.array([speeds_at(300, r) for r in range(3)]).T
        speeds[0, 0] = math.nan
        return 300 * 1e-3, speeds

    clean = drive(uniform_batch(3), 600, rigs=3)
    faulty_ctl = uniform_batch(3)
    faulty = drive(faulty_ctl, 600, {300: nan_rig0}, rigs=3)
    for name in COMMAND_FIELDS:
        np.testing.assert_array_equal(faulty[name][:, 1:], clean[name][:, 1:])
        assert faulty[name][300, 0] == faulty[name][299, 0]
    assert faulty_ctl.rejected == 1


# ------------------------------------------------------------------ compiled == interpreted
def scenario_traces() -> dict[str, list]:
    """Traces the compiled and the interpreted (NUMBA_DISABLE_JIT=1) code must agree on:
    closed loops of the paper's law (standard launch through lock-up, a weak engine with the
    stall guard acting, a batch of differing rigs) and of the observer law (a launch with
    torque errors, lags and noise through its terminal phase and lock-up), and the
    controller alone through every rule, both laws."""
    from clutch_sim.closed_loop import simulate_batch

    out: dict[str, list] = {}

    def closed(tag, plant, control, duration, files=PAPER):
        pv = [node_params("clutch_plant", None, p) for p in plant]
        cv = [node_params("clutch_controller", files, c) for c in control]
        trace = simulate_batch(pv, cv, duration)
        for name in ("engine_speed", "clutch_speed", "wheel_speed", "engine_torque_cmd",
                     "clutch_torque_cmd", "slip_speed_ref", "locked"):
            out[f"{tag}.{name}"] = trace[name].tolist()

    closed("standard", [{}], [{}], 1.8)
    weak = {"vehicle.engine_torque_max": 40.0}
    closed("stall_guard", [weak], [{}], 1.0)
    closed("batch", [{}, {"vehicle.gear": 2}, {}],
           [{"slip_pid.p": 2.0}, {"vehicle.gear": 2}, {"slip_reference.gamma": 8.0}], 1.2)
    errors = {"faults.actuator_offset.engine": -6.0, "faults.actuator_offset.clutch": 4.0,
              "faults.friction_error": 0.2, "faults.actuator_lag": 0.03,
              "faults.noise.engine_speed": 0.3, "faults.noise.clutch_speed": 0.3,
              "faults.noise.wheel_speed": 0.075, "faults.seed": 5}
    closed("observer", [errors], [{}], 1.8, files=None)

    def retune(ctl):
        values = node_params("clutch_controller", ctl.files, {
            "slip_pid.i": 2.0, "engine_pid.p": 3.0})
        ctl.set_gains(Gains.from_values(values, "engine_pid"),
                      Gains.from_values(values, "slip_pid"))

    def resettle(ctl):
        ctl.settings = Settings.from_values(node_params(
            "clutch_controller", ctl.files, {"slip_reference.gamma": 9.0,
                                             "engine_speed_min": 99.0,
                                             "observer.engine_bandwidth": 25.0}))

    def bad_sample(ctl):
        return 700 * 1e-3, np.array([[math.nan, 1.0, 2.0]] * 3).T

    def same_time(ctl):  # at 799 and 800: the second is ignored
        return 800 * 1e-3, np.array([speeds_at(800, r) for r in range(3)]).T

    events = {600: retune, 700: bad_sample, 799: same_time, 800: same_time,
              1000: resettle, 1500: lambda c: c.reset()}
    for strategy in ("none", "back_calculation", "conditional_integration"):
        overrides = {"engine_pid.antiwindup_strategy": strategy,
                     "slip_pid.antiwindup_strategy": strategy,
                     "slip_pid.u_clamp_max": 8.0, "slip_pid.u_clamp_min": -8.0}
        for law, files in (("paper", PAPER), ("observer", None)):
            ctl = uniform_batch(3, overrides, files)
            ctl.files = files
            run = drive(ctl, 2000, events, rigs=3)
            for name, values_ in run.items():
                out[f"direct_{law}_{strategy}.{name}"] = values_.tolist()
    return out


def test_compiled_equals_interpreted():
    code = ("import json, sys, numba; assert numba.config.DISABLE_JIT; "
            "sys.path.insert(0, sys.argv[1]); "
            "from test_controller import scenario_traces; "
            "print(json.dumps(scenario_traces()))")
    result = subprocess.run([sys.executable, "-c", code, str(Path(__file__).parent)],
                            capture_output=True, text=True, timeout=300,
                            env={**os.environ, "NUMBA_DISABLE_JIT": "1"})
    assert result.returncode == 0, result.stderr
    interpreted = json.loads(result.stdout)
    compiled = scenario_traces()
    assert interpreted.keys() == compiled.keys()
    for name, values in compiled.items():
        np.testing.assert_allclose(interpreted[name], values, rtol=0, atol=1e-9,
                                   err_msg=name)


# ------------------------------------------------------------------ composition
def test_per_rig_steps_compose_into_one_compiled_run():
    """``control_rig`` and the plant's ``advance_rig`` called from one compiled loop (what a
    whole-run offline simulator does) give the trace of the Python closed loop."""
    from numba import njit

    from clutch_controller.decoupling import U, control_rig
    from clutch_plant.driveline import Driveline, X, advance_rig
    from clutch_sim.closed_loop import simulate_batch

    CLUTCH, ENGINE, WHEEL = X.clutch_speed, X.engine_speed, X.wheel_speed

    @njit
    def run(periods, period, x, status, p, h, substeps, out, c, xc, u, engine_speed):
        for r in range(x.shape[0]):
            for k in range(periods):
                engine_speed[r, k] = x[r, ENGINE]
                control_rig(k * period, x[r, ENGINE], x[r, CLUTCH], x[r, WHEEL], c[r], xc[r],
                            u[r])
                advance_rig(x[r], status[r], u[r, U.engine_torque], u[r, U.clutch_torque],
                            p[r], h, substeps, out[r])

    plant_overrides = ({}, {"vehicle.gear": 2})
    controller_overrides = ({}, {"vehicle.gear": 2, "slip_pid.p": 2.0})
    pv = [node_params("clutch_plant", None, o) for o in plant_overrides]
    cv = [node_params("clutch_controller", None, o) for o in controller_overrides]
    reference = simulate_batch(pv, cv, 2.0)
    plant = Driveline([VehicleParams.from_values(v) for v in pv])
    ctl = DecouplingController([VehicleParams.from_values(v) for v in cv],
                               stacked([Settings.from_values(v) for v in cv]),
                               stacked([Gains.from_values(v, "engine_pid") for v in cv]),
                               stacked([Gains.from_values(v, "slip_pid") for v in cv]))
    periods = reference["engine_speed"].shape[1]
    engine_speed = np.zeros((2, periods))
    run(periods, 1e-3, plant.x, plant.status, plant.params, plant.integration_step,
        plant.substeps, plant.out, ctl.params, ctl.state, ctl.commands, engine_speed)
    np.testing.assert_allclose(engine_speed, reference["engine_speed"], rtol=0, atol=1e-9)
    np.testing.assert_array_equal(ctl.locked, reference["locked"][:, -1] > 0.5)
    assert ctl.locked[0]
