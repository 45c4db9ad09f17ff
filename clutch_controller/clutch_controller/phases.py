"""The engagement's phase machine (numba kernels, no ROS imports): the slip reference each
phase follows and every transition of ``X.phase`` with its entry actions.

    new --first sample--> slipping                     (both laws)
    slipping --observer law's first sample, slip < WAIT_SLIP_FACTOR terminal slip--> waiting
    waiting --engine that far ahead--> slipping         (the reference starts from there)
    slipping --reference, or the disc slip soon, below the terminal slip, or the clutch at
               its floor with the slip half closed--> terminal   (observer law)
    slipping | terminal --slip inside the lock band for the dwell--> locked   (latched)

A reset goes back to new. docs/controllers.md draws it and gives each phase's law.
"""

from __future__ import annotations

import math

from clutch_controller.gear_schedule import hold_ceiling, reference_gamma
from clutch_controller.layout import (
    ENGINE_PID,
    KERNEL_BASE,
    LOCKED,
    SHAPE_SMOOTH,
    SLIP_PID,
    SLIPPING,
    TERMINAL,
    WAITING,
    C,
    X,
    step_part,
)
from clutch_controller.observers import (
    TERMINAL_LOOKAHEAD,
    slip_observer_on,
    slip_observer_start,
    terminal_undershoot,
)
from clutch_controller.pid import kernel, pid_reset
from clutch_msgs_config.numba_cache import stamp_module_kernels

LOCK_REFERENCE_FACTOR = 10.0  # the paper law locks once the reference is this many bands
WAIT_SLIP_FACTOR = 2.0     # an engagement starts from at least this many terminal slips
HOLD_ACCEL_MIN, HOLD_ACCEL_MAX = 0.5, 2.0  # the terminal hold's share of the drive-away


@kernel
def begin_engagement(x, time, engine_speed, clutch_speed):
    """new -> slipping: the engagement starts from the slip measured at ``time`` (s; speeds
    in rad/s)."""
    x[X.phase] = SLIPPING
    x[X.prev_time] = time
    x[X.slip_ref] = engine_speed - clutch_speed
    x[X.slip_start] = engine_speed - clutch_speed
    x[X.prev_engine_speed] = engine_speed
    x[X.prev_clutch_speed] = clutch_speed


@kernel
def slip_reference(c, x, dt):
    """The slip reference (rad/s) after ``dt`` and its slope (rad/s^2, 0 without
    feed-forward): (w_sl0 + delta) exp(-gamma t) - delta, delta the undershoot (0: the
    paper's w_sl0 exp(-gamma t)), or the smooth shape, its clock at the governor's rate; from
    the terminal phase on, the exponential at the terminal rate."""
    undershoot = c[C.slip_reference_undershoot]
    gamma = reference_gamma(c)
    if x[X.terminal_gamma] > 0.0:  # the terminal phase closes the slip exponentially, gently
        gamma = x[X.terminal_gamma]
        undershoot = terminal_undershoot(c)
    elif c[C.slip_reference_shape] == SHAPE_SMOOTH:
        # the step response of three equal first-order lags: slope and curvature start at 0
        # (the clutch torque rises without a step of its rate), the tail decays as
        # (gamma t)^2 exp(-gamma t) (the clutch torque settles slowly onto T_L)
        x[X.ref_clock] += x[X.reference_rate] * dt
        phase = gamma * x[X.ref_clock]
        decay = math.exp(-phase)
        span = x[X.slip_start] + undershoot
        slip_ref = span * decay * (1.0 + phase + 0.5 * phase * phase) - undershoot
        slope = -span * gamma * 0.5 * phase * phase * decay
        return slip_ref, slope if c[C.slip_reference_feedforward] > 0.5 else 0.0
    slip_ref = (x[X.slip_ref] + undershoot) * math.exp(-gamma * x[X.reference_rate] * dt) \
        - undershoot
    slope = -gamma * (slip_ref + undershoot) if c[C.slip_reference_feedforward] > 0.5 else 0.0
    return slip_ref, slope


@kernel
def begin_observing(c, x, hold):
    """The observer law's first sample of an engagement (or after a switch of law): the
    engine reference holds ``hold`` (rad/s); slipping -> waiting while the engagement began
    with less slip than WAIT_SLIP_FACTOR terminal slips (a rolling car, a restart)."""
    engage_from = WAIT_SLIP_FACTOR * c[C.observer_terminal_slip]
    x[X.engine_ref] = hold
    if x[X.phase] == SLIPPING or x[X.phase] == WAITING:
        x[X.phase] = WAITING if x[X.slip_start] < engage_from else SLIPPING


@kernel
def wait_or_engage(c, x, engine_est, side_est, hold):
    """The waiting phase's step: the clutch stays open while the engine (estimated speed,
    rad/s) runs up to the clutch side's plus WAIT_SLIP_FACTOR terminal slips; then waiting
    -> slipping from the slip reached. Returns whether it still waits, and the slip
    reference (rad/s) and slope (rad/s^2) of this step."""
    engage_from = WAIT_SLIP_FACTOR * c[C.observer_terminal_slip]
    if x[X.lock_slip] >= engage_from:
        x[X.phase] = SLIPPING
        x[X.slip_start] = x[X.lock_slip]
        x[X.ref_clock] = 0.0
        x[X.engine_ref] = max(engine_est, hold)
        pid_reset(x, SLIP_PID)
        return False, x[X.lock_slip], 0.0
    x[X.engine_ref] = max(hold, side_est + 1.5 * engage_from)
    return True, x[X.lock_slip], 0.0


@kernel
def lock_up(c, x, slip, slip_ref, at_reference_end, dt, enabled):
    """slipping | terminal -> locked (latched until a reset) once the slip (rad/s) has stayed
    inside the lock band for the dwell; with ``at_reference_end`` (the paper's law) only
    while the reference (rad/s) is within LOCK_REFERENCE_FACTOR bands of its end (a light
    disc touching the engine speed early while the driveline winds up is not a lock-up
    there). Returns whether the clutch is locked."""
    threshold = c[C.lock_slip_threshold]
    at_end = not at_reference_end or abs(slip_ref) < LOCK_REFERENCE_FACTOR * threshold
    inside = enabled and abs(slip) < threshold and at_end
    x[X.lock_timer] = x[X.lock_timer] + dt if inside else 0.0
    if inside and x[X.lock_timer] >= c[C.lock_dwell]:
        x[X.phase] = LOCKED
    return x[X.phase] == LOCKED


@kernel
def begin_drive_away(x, hold):
    """Entry into locked, observer law: the engine loop starts afresh from the driveline's
    estimated speed (at least ``hold``, rad/s)."""
    x[X.engine_ref] = max(x[X.obs_driveline_speed], hold)
    pid_reset(x, ENGINE_PID)


@kernel
def terminal_due(c, x, demand, dt, enabled):
    """slipping -> terminal is due: the slip reference is below the terminal slip, or the
    disc's slip would be there within TERMINAL_LOOKAHEAD, or the clutch is at its floor
    (``demand`` < 0 N*m) once the slip is half closed (a clutch stronger than it is told
    cannot close the slip gently)."""
    if not (enabled and x[X.phase] == SLIPPING and dt > 0.0):
        return False
    half_closed = x[X.slip_ref] < 0.5 * x[X.slip_start]
    at_floor = demand < 0.0 and half_closed and x[X.lock_timer] <= 0.0
    closing_fast = (x[X.lock_slip] + TERMINAL_LOOKAHEAD * min(x[X.lock_slip_rate], 0.0)
                    < c[C.observer_terminal_slip] and half_closed)
    return x[X.slip_ref] < c[C.observer_terminal_slip] or closing_fast or at_floor


@kernel
def terminal_torque(c, x):
    """The terminal phase's clutch torque (N*m) at ``X.terminal_time``: from the start value
    and rate to ``X.hold_torque`` in one mode period (cubic Hermite; with the default hold,
    T0 + R Tm / 2, the rate falls linearly), then the hold value."""
    period = c[C.mode_period]
    if not period > 0.0 or x[X.terminal_time] >= period:
        return x[X.hold_torque]
    s = x[X.terminal_time] / period
    return ((2.0 * s ** 3 - 3.0 * s ** 2 + 1.0) * x[X.hold_start]
            + (s ** 3 - 2.0 * s ** 2 + s) * period * x[X.hold_rate]
            + (3.0 * s ** 2 - 2.0 * s ** 3) * x[X.hold_torque])


@step_part
def begin_terminal(c, x, slip_ref, slope, load, engine_error, dt):
    """slipping -> terminal: the clutch torque is planned from its value and rate to a hold
    (at least T_L + J_1 times the drive-away acceleration's lower share, ``load`` = T_L - d_c
    in N*m), the reference continues its ``slope`` (rad/s^2) at the terminal rate, the slip
    observer starts. Returns the clutch capacity (N*m) of this step."""
    x[X.phase] = TERMINAL
    x[X.terminal_time] = 0.0
    x[X.hold_start] = x[X.clutch_filter_2]
    x[X.hold_rate] = (x[X.clutch_filter_1] - x[X.clutch_filter_2]) / max(
        c[C.observer_clutch_command_filter], dt)
    x[X.hold_load] = load
    # the hold: where the torque's rate, falling linearly over the mode period, ends, kept
    # to a clutch-side acceleration within [HOLD_ACCEL_MIN, HOLD_ACCEL_MAX] times the
    # drive-away (the engine and the car go on at it after lock-up, fading)
    j1 = c[C.reflected_inertia]
    drive_away = c[C.drive_away_acceleration]
    x[X.hold_torque] = max(min(x[X.hold_start] + 0.5 * x[X.hold_rate] * c[C.mode_period],
                               load + HOLD_ACCEL_MAX * j1 * drive_away),
                           load + HOLD_ACCEL_MIN * j1 * drive_away, 0.0)
    # and within what the engine of this gear carries with a reserve
    x[X.hold_torque] = hold_ceiling(c, x, x[X.hold_torque], load, engine_error)
    x[X.hold_accel] = (x[X.hold_torque] - load) / j1
    # from here the reference is (s + delta) exp(-gamma_t t) - delta with the rate gamma_t
    # that continues its slope (at most gamma)
    undershoot = terminal_undershoot(c)
    x[X.terminal_gamma] = min(max(-slope / max(slip_ref + undershoot, 1e-6), 0.1),
                              reference_gamma(c))
    capacity = terminal_torque(c, x)
    x[X.capacity] = capacity
    if slip_observer_on(c):
        slip_observer_start(x, slope, engine_error)
    return capacity


stamp_module_kernels(globals(), (*KERNEL_BASE, "clutch_controller.observers",
                                 "clutch_controller.gear_schedule",
                                 "clutch_controller.limits", "clutch_msgs_config.vehicle"))
