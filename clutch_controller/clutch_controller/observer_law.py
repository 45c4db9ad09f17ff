"""The disturbance-observer law (``law = disturbance_observer``, the default; numba kernels, no
ROS imports): the decoupling of SPEC §3 on observer estimates, with a waiting and a terminal
phase (docs/controllers.md gives the law, docs/robustness.md its design and results)."""

from __future__ import annotations

import math

from clutch_controller.gear_schedule import reference_gamma
from clutch_controller.layout import (
    ENGINE_GAINS,
    ENGINE_PID,
    KERNEL_BASE,
    LOCKED,
    SLIP_GAINS,
    SLIP_PID,
    TERMINAL,
    WAITING,
    C,
    U,
    X,
    step_part,
)
from clutch_controller.limits import (
    clutch_limits,
    engine_floor,
    engine_torque,
    governor,
    guard_ceiling,
    guard_deficit,
    lagged,
    load_torque,
    measured_guard,
    no_kill_report,
    write_command,
)
from clutch_controller.observers import (
    believed_transmitted,
    estimates,
    friction_command,
    observe_slip,
    slip_observer_on,
    terminal_closing_limit,
    terminal_undershoot,
)
from clutch_controller.phases import (
    begin_drive_away,
    begin_observing,
    begin_terminal,
    lock_up,
    slip_reference,
    terminal_due,
    terminal_torque,
    wait_or_engage,
)
from clutch_controller.pid import kernel, pid_step, pid_track
from clutch_msgs_config.numba_cache import stamp_module_kernels

HOLD_ADAPT = 0.1           # s, how fast the terminal hold takes over what the engine cannot
DRIVE_AWAY_FADE = 0.5      # s, after lock-up the drive-away acceleration fades with this
ENGINE_STEP_FADE = 0.2     # s, the engine torque's step at lock-up fades with this


@kernel
def _closing_share(c, x, starting):
    """How far (0..1) the slip reference has closed through the terminal slip: the share of
    the measured disc slip in the slip the terminal phase's PI closes."""
    if c[C.observer_terminal_slip] > 0.0 and not starting:
        return min(max(1.0 - x[X.slip_ref] / c[C.observer_terminal_slip], 0.0), 1.0)
    return 0.0


@kernel
def _drive_away(x, dt):
    """The locked phase's engine reference: it goes on at the hold's acceleration, fading
    (then the engine speed holds). Returns the reference's rate (rad/s^2)."""
    x[X.hold_accel] *= math.exp(-dt / DRIVE_AWAY_FADE)
    x[X.engine_ref] += x[X.hold_accel] * dt
    return x[X.hold_accel]


@kernel
def _catch_up(c, x, dt):
    """The terminal phase's stalled slip: while the observed slip lags the reference by more
    than observer.terminal_catch_up_margin (rad/s), the terminal decay rate rises at
    observer.terminal_catch_up (1/s^2), up to the gear's reference rate, in a gear above first whose
    slip_reference.tail_torque_rate lowers gamma."""
    rate = c[C.observer_terminal_catch_up]
    ceiling = reference_gamma(c)
    lag = x[X.slip_estimate] - x[X.slip_ref]
    # only in a gear above clamp_reference_ratio's (first) whose tail limit lowers gamma
    above_first = c[C.ratio] < c[C.clamp_reference_ratio]
    if rate > 0.0 and above_first and ceiling < c[C.slip_reference_gamma] and \
            lag > c[C.observer_terminal_catch_up_margin]:
        x[X.terminal_gamma] = max(x[X.terminal_gamma],
                                  min(x[X.terminal_gamma] + rate * dt, ceiling))


@step_part
def _loops(c, x, dt, engine_est, slip, slip_ref, slope, engine_ref_rate, closing, observed):
    """The engine- and slip-loop virtual inputs v1, v2 (rad/s^2) of this phase. The slip
    loop closes the rigid slip (mode-free) while the clutch closes it; in the terminal phase
    the disc's own (the engine cannot excite the disc), from the slip observer when it runs.
    Locked: no slip loop; stuck, it seems: nothing may pull the slip open again."""
    terminal = x[X.phase] == TERMINAL
    if terminal:
        slip = (1.0 - closing) * slip + closing * x[X.lock_slip]
    v1 = pid_step(c, ENGINE_GAINS, x, ENGINE_PID, x[X.engine_ref] - engine_est, dt,
                  engine_ref_rate)
    v2 = pid_step(c, SLIP_GAINS, x, SLIP_PID, slip_ref - slip, dt, slope)
    if terminal and observed:
        _catch_up(c, x, dt)
        # the slip closes towards -undershoot at gamma_t from where it *is* (not from where
        # a clock says it should be): the rate at which it reaches zero is gamma_t
        # undershoot whatever went before; the observer's error estimate is made up
        v2 = -x[X.terminal_gamma] * (x[X.slip_estimate] + terminal_undershoot(c)) - \
            x[X.slip_rate_error]
        # on a believed curve: no faster than the engine follows the torque it brings
        v2 = max(v2, -terminal_closing_limit(c))
    if x[X.phase] == LOCKED:
        v2 = 0.0
    elif x[X.lock_timer] > 0.0:
        v2 = min(v2, 0.0)
    return v1, v2


@kernel
def _estimated_guard(c, x, engine_est, engine_error, load, locked_before, enabled):
    """The no-kill guard on the estimated engine speed (rad/s) and acceleration (from the
    model and the torque errors, N*m: no differentiation); returns its deficit (rad/s^2)."""
    je, j1 = c[C.engine_inertia], c[C.reflected_inertia]
    drag = c[C.engine_damping] * engine_est
    if locked_before:
        x[X.engine_rate] = (x[X.obs_engine_input] - drag - load
                            + x[X.obs_driveline_disturbance]) / (je + j1)
    else:
        x[X.engine_rate] = (x[X.obs_engine_input] - drag - x[X.obs_clutch_input]
                            + engine_error) / je
    return guard_deficit(c, x, engine_est, enabled)


@kernel
def _slipping_demand(c, load, drag, v1, v2):
    """The decoupled clutch torque T_L - d_c + J_1 (v1 - v2) (N*m; ``load`` and ``drag``
    with the torque errors in), with engine priority at its minimum torque too: an engine
    stronger than it is told (at its minimum and still too fast) is held by the clutch."""
    demand = load + c[C.reflected_inertia] * (v1 - v2)
    return max(demand, c[C.engine_torque_min] - drag - c[C.engine_inertia] * v1)


@kernel
def _terminal_demand(c, x, dt):
    """The terminal phase's clutch torque (N*m): to the hold value with a rate falling
    linearly over one period of the first driveline mode (that does not excite the mode),
    then the hold; the no-kill guard still cuts it in ``clutch_limits``."""
    x[X.terminal_time] += dt
    return terminal_torque(c, x)


@kernel
def _clutch_command(c, x, capacity, dt, starting, enabled):
    """The capacity (N*m) through two low-pass stages: no step of the command reaches the
    light disc (J_c on the damper); the terminal phase's torque is smooth by construction and
    goes out as it is. Returns the command sent (N*m)."""
    if starting or not dt > 0.0 or x[X.phase] == TERMINAL:
        x[X.clutch_filter_1] = capacity
        x[X.clutch_filter_2] = capacity
    else:
        share = dt / (c[C.observer_clutch_command_filter] + dt)
        x[X.clutch_filter_1] += share * (capacity - x[X.clutch_filter_1])
        x[X.clutch_filter_2] += share * (x[X.clutch_filter_1] - x[X.clutch_filter_2])
    return x[X.clutch_filter_2] if enabled else 0.0


@kernel
def _engine_command(c, x, clutch, load, v1, drag, dt, locked_before, torque_before,
                    terminal):
    """The engine torque (N*m) and the v1 it delivers (rad/s^2). Bumpless: the torque does
    not step at lock-up, where its law changes (the laws' views of the load differ; a lock-up
    declared on a disc still slipping a little must not grab it): the step fades. In the
    terminal phase an engine at a torque limit cannot close the slip alone: the clutch's hold
    moves (time constant HOLD_ADAPT) by the torque that makes up the missing slip rate."""
    je, j1 = c[C.engine_inertia], c[C.reflected_inertia]
    locked = x[X.phase] == LOCKED
    torque, v1_applied = engine_torque(c, x, clutch, load, v1, drag)
    if not dt > 0.0:  # nothing to carry over at an engagement's first sample
        x[X.engine_step] = 0.0
    elif locked and not locked_before:
        x[X.engine_step] = torque_before - torque
    else:
        x[X.engine_step] *= math.exp(-dt / ENGINE_STEP_FADE)
    torque = min(max(torque + x[X.engine_step], engine_floor(c, x)), c[C.engine_torque_max])
    if locked:  # the engine loop is told the acceleration the torque sent gives
        v1_applied = (torque - drag - load) / (je + j1)
    if terminal and abs(v1_applied - v1) > 1e-9:
        reduced = je * j1 / (je + j1)
        x[X.hold_torque] += dt / HOLD_ADAPT * reduced * (v1_applied - v1)
        x[X.hold_torque] = max(x[X.hold_torque], 0.0)
    return torque, v1_applied


@kernel
def observer_law(c, x, u, dt, engine_speed, clutch_speed, wheel_speed):
    """One step of the observer law from the measured speeds (rad/s) after ``dt`` s."""
    enabled = c[C.enabled] > 0.5
    j1 = c[C.reflected_inertia]
    starting = x[X.observers_started] < 0.5
    locked_before = x[X.phase] == LOCKED
    engine_est, side_est, engine_error, clutch_error, driveline_speed = estimates(
        c, x, u, dt, engine_speed, clutch_speed, wheel_speed, starting, locked_before)
    # the loop closes on the rigid slip: engine against the clutch side's momentum speed
    # (the first mode is not fed back)
    slip = engine_est - side_est
    slip_ref, slope = slip_reference(c, x, dt)
    observed = x[X.phase] == TERMINAL and not starting and slip_observer_on(c)
    observe_slip(c, x, dt, observed, slope, engine_speed, clutch_speed)

    # the phase before the demand: started, waiting, locked
    hold = max(c[C.engine_speed_reference], c[C.engine_speed_min])
    if starting:
        begin_observing(c, x, hold)
    waiting = x[X.phase] == WAITING and enabled
    if waiting:
        waiting, slip_ref, slope = wait_or_engage(c, x, engine_est, side_est, hold)
    # lock-up is judged on the disc's slip, which sticks: low-passed, or observed
    lock_slip = x[X.slip_estimate] if observed else x[X.lock_slip]
    if c[C.observer_sensor_delay] > 0.0 and c[C.observer_late_lock] > 0.5:
        # the clamp is not undone: the measured slip itself, late as it is, must be in the band
        lock_slip = max(abs(lock_slip), abs(x[X.late_slip]))
    locked = lock_up(c, x, lock_slip, slip_ref, False, dt, enabled and not waiting)
    engine_ref_rate = 0.0
    if locked:  # one rigid driveline: its speed and its torque error
        engine_est = x[X.obs_driveline_speed]
        engine_error = x[X.obs_driveline_disturbance]
        clutch_error = 0.0
        if not locked_before:
            begin_drive_away(x, hold)
        engine_ref_rate = _drive_away(x, dt)
    v1, v2 = _loops(c, x, dt, engine_est, slip, slip_ref, slope,
                    engine_ref_rate, _closing_share(c, x, starting), observed)
    load = load_torque(c, (engine_est if locked else side_est) / c[C.ratio])
    drag = c[C.engine_damping] * engine_est if c[C.engine_drag_compensation] > 0.5 else 0.0
    # the estimated torque errors enter where the model's torques do
    load_eff = load - clutch_error
    drag_eff = drag - engine_error
    deficit = _estimated_guard(c, x, engine_est, engine_error, load, locked_before, enabled)
    # on the measurement (and the clutch command sent last), not the model
    measured_guard(c, x, engine_speed, u[U.clutch_torque], u[U.engine_torque], dt,
                   enabled)
    x[X.prev_engine_speed] = engine_speed
    x[X.prev_clutch_speed] = clutch_speed
    x[X.prev_driveline_speed] = driveline_speed
    x[X.prev_ahead_slip] = x[X.ahead_engine] - x[X.ahead_side]

    # the clutch: this phase's demand, the limits, and the terminal phase when it is due
    if waiting:
        demand = 0.0
    elif x[X.phase] == TERMINAL:
        demand = _terminal_demand(c, x, dt)
    else:
        demand = _slipping_demand(c, load_eff, drag_eff, v1, v2)
    if x[X.lock_timer] > 0.0 and not locked:  # stuck, it seems: do not let it break free
        demand = max(demand, x[X.capacity])
    limited = clutch_limits(c, x, demand, v1, drag_eff, deficit, dt, enabled)
    if terminal_due(c, x, demand, dt, enabled):
        limited = begin_terminal(c, x, slip_ref, slope, load_eff, engine_error, dt)
    clutch = guard_ceiling(x, _clutch_command(c, x, limited, dt, starting, enabled))
    # the capacity that transmits it at the believed friction of the slip (the law goes on
    # with the torque transmitted)
    sent = guard_ceiling(x, friction_command(
        c, x, clutch, engine_speed - clutch_speed,
        x[X.lock_timer] > 0.0 or x[X.phase] == LOCKED, dt))

    # the engine: its own loop's acceleration (v1), or, in the terminal phase, the clutch
    # side's (as planned: no noise) plus v2, so that d(slip)/dt = v2
    terminal = x[X.phase] == TERMINAL and enabled
    clutch = believed_transmitted(c, x, clutch)
    if terminal:
        side_rate = (clutch - x[X.hold_load]) / j1
        v1 = v2 + side_rate
    else:
        side_rate = (limited - load_eff) / j1
    if terminal and observed:
        # the engine's torque error low-passed: its observer's noise would be the engine's
        # torque, and the slip rate at lock-up; the slip observer makes up the lag
        x[X.terminal_engine_error] += dt / (c[C.observer_terminal_engine_filter] + dt) * (
            engine_error - x[X.terminal_engine_error])
        drag_eff = drag - x[X.terminal_engine_error]
    torque, v1_applied = _engine_command(c, x, clutch, load_eff, v1, drag_eff, dt,
                                         locked_before, u[U.engine_torque], terminal)

    # anti-windup and governor on what the limits left (the filter is a delay, not a limit)
    slipping = enabled and not locked
    v2_applied = v1_applied - side_rate
    if terminal:  # what the slip observer's model expects next, through the engine's lag
        x[X.planned_slip_rate] = lagged(x[X.planned_slip_rate], v2_applied,
                                        c[C.observer_engine_lag], dt)
    else:
        pid_track(c, ENGINE_GAINS, x, ENGINE_PID, v1_applied)
    if slipping:
        pid_track(c, SLIP_GAINS, x, SLIP_PID, v2_applied)
    # the reference waits only for a clutch held back (rise rate, engine priority, guard):
    # a clutch at its floor closes the slip faster than asked, not slower
    governor(x, v2, v2_applied, slipping and not terminal and demand - limited > 1e-9
             and v2 < -1e-9)
    write_command(x, u, torque, sent, slip_ref, x[X.engine_ref], v1, v2)
    u[U.engine_disturbance] = engine_error
    u[U.clutch_disturbance] = clutch_error
    no_kill_report(c, x, u, enabled)


stamp_module_kernels(globals(), (*KERNEL_BASE, "clutch_controller.limits",
                                 "clutch_controller.observers", "clutch_controller.phases",
                                 "clutch_controller.gear_schedule",
                                 "clutch_msgs_config.vehicle"))
