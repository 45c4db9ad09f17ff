"""The observer law's estimators (numba kernels, no ROS imports; docs/controllers.md): the
engine observer, the whole-driveline observer on the momentum speed, the low-passed disc slip,
the terminal phase's slip observer and the clutch command's compensation for the believed
friction curve."""

from __future__ import annotations

import math

from clutch_controller.layout import (
    KERNEL_BASE,
    N_HISTORY,
    C,
    U,
    X,
    step_part,
)
from clutch_controller.limits import lagged, load_torque
from clutch_controller.pid import kernel
from clutch_msgs_config.numba_cache import stamp_module_kernels

OBSERVER_STEP = 1.5e-3     # s, longest observer update (w_o dt well inside its stable range)
HISTORY_TOLERANCE = 1e-7   # s, a delay this close to a command's start is taken as that start
TERMINAL_LOOKAHEAD = 0.1   # s, low-pass on the disc slip's rate; how far ahead it is judged
STEEPEST_FALL = 1.0 / math.sqrt(2.0)  # slip / omega_s where the believed curve falls fastest


@kernel
def believed_friction(c, slip):
    """mu(slip)/mu_k as the controller believes it (``slip`` in rad/s): 1 + (mu_s/mu_k - 1)
    exp(-(slip/omega_s)^2), exactly 1 without a believed Stribeck curve."""
    speed = c[C.friction_belief_stribeck_speed]
    if not speed > 0.0:
        return 1.0
    return 1.0 + (c[C.friction_ratio] - 1.0) * math.exp(-(slip / speed) ** 2)


@kernel
def terminal_undershoot(c):
    """The undershoot (rad/s) the terminal phase closes the slip towards: with a believed
    Stribeck curve friction_belief.terminal_undershoot, else slip_reference.undershoot."""
    if c[C.friction_belief_stribeck_speed] > 0.0:
        return c[C.friction_belief_terminal_undershoot]
    return c[C.slip_reference_undershoot]


@kernel
def terminal_closing_limit(c):
    """The fastest closing rate (rad/s^2, > 0) the terminal phase plans: with a believed
    Stribeck curve friction_belief.terminal_rate times its speed (the curve's steepest torque
    rise per second, ~0.86 (mu_s/mu_k - 1) T rate / omega_s, the same on every curve), else
    none (inf)."""
    speed = c[C.friction_belief_stribeck_speed]
    rate = c[C.friction_belief_terminal_rate]
    if speed > 0.0 and rate > 0.0:
        return rate * speed
    return math.inf


@kernel
def believed_friction_fall(c, slip):
    """-d(mu/mu_k)/d|slip| of the believed curve at ``slip`` (s/rad, >= 0 when mu falls)."""
    speed = c[C.friction_belief_stribeck_speed]
    if not speed > 0.0:
        return 0.0
    share = abs(slip) / speed
    return (c[C.friction_ratio] - 1.0) * 2.0 * share / speed * math.exp(-share * share)


@kernel
def friction_share(c, x):
    """The believed mu(slip)/mu_k the clutch command is compensated for, at the low-passed
    disc slip, with the share let go while the clutch seems stuck taken out (1: none)."""
    return 1.0 + (1.0 - x[X.friction_released]) * (believed_friction(c, x[X.lock_slip]) - 1.0)


@kernel
def compensated_friction(c, slip):
    """The believed mu(slip)/mu_k the clutch command is divided by: the curve up to mu_s/mu_k
    over (1 + static_margin) (a clutch that sticks does so with its static capacity that
    much above the torque it carried)."""
    return min(believed_friction(c, slip),
               c[C.friction_ratio] / (1.0 + c[C.friction_belief_static_margin]))


@kernel
def believed_transmitted(c, x, torque):
    """The clutch torque (N*m) the controller believes the compensated command for
    ``torque`` (N*m) transmits at the low-passed disc slip: up to (1 + static_margin) times
    it as the slip closes (the engine carries that too); ``torque`` without a curve."""
    if not c[C.friction_belief_stribeck_speed] > 0.0:
        return torque
    slip = x[X.lock_slip]
    return torque * believed_friction(c, slip) / compensated_friction(c, slip)


@kernel
def friction_command(c, x, transmitted, measured_slip, stuck, dt):
    """The capacity command (N*m) under which the clutch transmits ``transmitted`` (N*m) at
    the believed friction curve: divided by mu(slip)/mu_k at the low-passed disc slip, plus
    damping_gain times the believed fall of the transmitted torque per rad/s of slip, on the
    measured slip's (rad/s) deviation from that low-pass (it damps the disc where the curve
    undamps it). While the clutch seems ``stuck`` (and once locked) the compensation is let
    go (time constant stick_release), so the static capacity rises to mu_s/mu_k times the
    torque carried; unchanged without a believed curve."""
    if not c[C.friction_belief_stribeck_speed] > 0.0:
        return transmitted
    if dt > 0.0:
        target = 1.0 if stuck else 0.0
        x[X.friction_released] += dt / (c[C.friction_belief_stick_release] + dt) * (
            target - x[X.friction_released])
    mean = x[X.lock_slip]
    factor = compensated_friction(c, mean)
    sign = 1.0 if mean >= 0.0 else -1.0
    # the steepest fall from there up: the judder the slipping phase excites is damped
    # before the slip reaches the steep part of the curve
    steepest = min(abs(mean), c[C.friction_belief_stribeck_speed] * STEEPEST_FALL)
    damping = c[C.friction_belief_damping_gain] * transmitted * sign * \
        believed_friction_fall(c, steepest) / (factor * factor) * (measured_slip - mean)
    keep = 1.0 - x[X.friction_released]
    return max(transmitted + keep * (transmitted / factor + damping - transmitted), 0.0)


@kernel
def observer_step(x, speed_slot, disturbance_slot, drift_slot, torque, inertia, bandwidth,
                  damping, ramp, measured, dt):
    """One step of the speed / disturbance observer of J dw/dt = u + d (rad/s, N*m): the
    model predicts the speed over ``dt`` from the model torque u (``torque``) and the
    estimate of d; the prediction error corrects them. Constant-d model: error dynamics
    s^2 + 2 zeta w_o s + w_o^2; ramp model (d and its rate estimated, a ramp is tracked
    without lag): (s + w_o)(s^2 + 2 zeta w_o s + w_o^2) (w_o = ``bandwidth``)."""
    predicted = x[speed_slot] + dt * (torque + x[disturbance_slot]) / inertia
    error = measured - predicted
    w = bandwidth
    if ramp:
        gain = 1.0 + 2.0 * damping
        x[speed_slot] = predicted + gain * w * dt * error
        x[disturbance_slot] += dt * (x[drift_slot] + inertia * gain * w * w * error)
        x[drift_slot] += inertia * w * w * w * dt * error
    else:
        x[speed_slot] = predicted + 2.0 * damping * w * dt * error
        x[disturbance_slot] += inertia * w * w * dt * error


@kernel
def driveline_momentum_speed(c, engine_speed, clutch_speed, wheel_speed):
    """(J_e w_e + J_1 w_cs)/(J_e + J_1) (rad/s), w_cs the clutch side's momentum speed: the
    internal spring torques and the clutch torque cancel in it."""
    je, j1 = c[C.engine_inertia], c[C.reflected_inertia]
    weight = c[C.clutch_side_weight]
    side_speed = weight * clutch_speed + (1.0 - weight) * c[C.ratio] * wheel_speed
    return (je * engine_speed + j1 * side_speed) / (je + j1)


@kernel
def start_observers(x, u, engine_speed, clutch_speed, driveline_speed):
    """The observers start on the measured speeds (rad/s) and the last commands (N*m)."""
    x[X.observers_started] = 1.0
    x[X.obs_engine_speed] = engine_speed
    x[X.obs_driveline_speed] = driveline_speed
    x[X.prev_engine_speed] = engine_speed
    x[X.prev_clutch_speed] = clutch_speed
    x[X.prev_driveline_speed] = driveline_speed
    x[X.obs_engine_disturbance] = 0.0
    x[X.obs_driveline_disturbance] = 0.0
    x[X.obs_engine_drift] = 0.0
    x[X.lock_slip] = engine_speed - clutch_speed
    x[X.obs_engine_input] = u[U.engine_torque]
    x[X.obs_clutch_input] = u[U.clutch_torque]
    x[X.history_count] = 0.0
    x[X.history_start_engine] = u[U.engine_torque]
    x[X.history_start_clutch] = u[U.clutch_torque]
    x[X.ahead_engine] = 0.0
    x[X.ahead_side] = 0.0
    x[X.prev_ahead_slip] = 0.0
    x[X.late_slip] = engine_speed - clutch_speed


@kernel
def remember_commands(x, dt, engine_command, clutch_command):
    """Add the commands (N*m) held over the last ``dt`` s to the history ring."""
    head = int(x[X.history_head]) + 1
    if head >= N_HISTORY:
        head = 0
    x[X.history_head] = head
    x[X.history_dt + head] = dt
    x[X.history_engine + head] = engine_command
    x[X.history_clutch + head] = clutch_command
    x[X.history_count] = min(x[X.history_count] + 1.0, N_HISTORY)


@kernel
def history_slot(x, back):
    """The ring slot of the entry ``back`` entries before the newest."""
    slot = int(x[X.history_head]) - back
    return slot + N_HISTORY if slot < 0 else slot


@kernel
def delayed_commands(x, delay):
    """The engine and clutch commands (N*m) that were in force ``delay`` s ago: those the
    speeds measured now answer (before the history: the engagement's first)."""
    age = 0.0
    for back in range(int(x[X.history_count])):
        slot = history_slot(x, back)
        age += x[X.history_dt + slot]
        if age > delay + HISTORY_TOLERANCE:
            return x[X.history_engine + slot], x[X.history_clutch + slot]
    return x[X.history_start_engine], x[X.history_start_clutch]


@kernel
def predict_ahead(c, x, delay, locked):
    """Carry the estimates (of the speeds ``delay`` s ago) forward to now with the commands
    sent since, through the assumed lags, and the estimated torque errors held: writes the
    engine speed's and the clutch side's changes (rad/s) to ``ahead_engine``, ``ahead_side``
    (a Smith predictor on the observers' model)."""
    je, j1 = c[C.engine_inertia], c[C.reflected_inertia]
    jt = je + j1
    engine, driveline = x[X.obs_engine_speed], x[X.obs_driveline_speed]
    side = (jt * driveline - je * engine) / j1
    load = load_torque(c, (driveline if locked else side) / c[C.ratio])
    engine_input, clutch_input = x[X.obs_engine_input], x[X.obs_clutch_input]
    # the entries inside the delay, oldest first; before the history: the first commands
    count, covered = 0, 0.0
    while count < int(x[X.history_count]) and covered < delay - HISTORY_TOLERANCE:
        covered += x[X.history_dt + history_slot(x, count)]
        count += 1
    span = max(delay - covered, 0.0)
    for back in range(count, -1, -1):
        if back == count:
            h, engine_command = span, x[X.history_start_engine]
            clutch_command = x[X.history_start_clutch]
        else:
            slot = history_slot(x, back)
            h = x[X.history_dt + slot]
            if back == count - 1:  # the oldest one only partly inside the delay
                h -= max(covered - delay, 0.0)
            engine_command = x[X.history_engine + slot]
            clutch_command = x[X.history_clutch + slot]
        if h <= 0.0:
            continue
        engine_after = lagged(engine_input, engine_command, c[C.observer_engine_lag], h)
        clutch_after = lagged(clutch_input, clutch_command, c[C.observer_clutch_lag], h)
        engine_mean = 0.5 * (engine_input + engine_after)
        clutch_mean = 0.5 * (clutch_input + clutch_after)
        engine_input, clutch_input = engine_after, clutch_after
        drag = c[C.engine_damping] * engine
        driveline += h * (engine_mean - drag - load + x[X.obs_driveline_disturbance]) / jt
        if locked:
            engine = driveline
        else:
            engine += h * (engine_mean - drag - clutch_mean
                           + x[X.obs_engine_disturbance]) / je
    x[X.ahead_engine] = engine - x[X.obs_engine_speed]
    x[X.ahead_side] = (jt * (driveline - x[X.obs_driveline_speed])
                       - je * x[X.ahead_engine]) / j1


@step_part
def update_observers(c, x, u, dt, engine_speed, clutch_speed, driveline_speed, locked):
    """The engine and driveline observers after ``dt`` s, then the low-passed disc slip. The
    actuators as the model has them: the commands held over the period through the assumed
    lags, their mean torque driving the predictions; a late sample in steps of at most
    OBSERVER_STEP against the speeds interpolated since the last one (the explicit update
    stays stable). A ``locked`` engine is the rigid driveline."""
    je, j1 = c[C.engine_inertia], c[C.reflected_inertia]
    jt = je + j1
    delay = c[C.observer_sensor_delay]
    engine_command, clutch_command = u[U.engine_torque], u[U.clutch_torque]
    if delay > 0.0:  # the speeds measured now answer the commands of delay s ago
        remember_commands(x, dt, engine_command, clutch_command)
        engine_command, clutch_command = delayed_commands(x, delay)
    engine_before, clutch_before = x[X.obs_engine_input], x[X.obs_clutch_input]
    x[X.obs_engine_input] = lagged(engine_before, engine_command, c[C.observer_engine_lag], dt)
    x[X.obs_clutch_input] = lagged(clutch_before, clutch_command, c[C.observer_clutch_lag], dt)
    engine_mean = 0.5 * (engine_before + x[X.obs_engine_input])
    # the torque the applied capacity transmits at the believed friction of the slip now
    clutch_mean = 0.5 * (clutch_before + x[X.obs_clutch_input]) * friction_share(c, x)
    side_before = (jt * x[X.obs_driveline_speed] - je * x[X.obs_engine_speed]) / j1
    load_before = load_torque(c, (x[X.obs_driveline_speed] if locked else side_before)
                              / c[C.ratio])
    drag_before = c[C.engine_damping] * x[X.obs_engine_speed]
    zeta = c[C.observer_damping]
    steps = max(int(math.ceil(dt / OBSERVER_STEP - 1e-9)), 1)
    h = dt / steps
    for k in range(1, steps + 1):
        share = k / steps
        engine_at = engine_speed if k == steps else x[X.prev_engine_speed] + share * (
            engine_speed - x[X.prev_engine_speed])
        driveline_at = driveline_speed if k == steps else x[X.prev_driveline_speed] + \
            share * (driveline_speed - x[X.prev_driveline_speed])
        observer_step(x, X.obs_driveline_speed, X.obs_driveline_disturbance,
                      X.obs_driveline_disturbance, engine_mean - drag_before - load_before,
                      jt, c[C.observer_driveline_bandwidth], zeta, False, driveline_at, h)
        if locked:
            x[X.obs_engine_speed] = x[X.obs_driveline_speed]
        else:
            observer_step(x, X.obs_engine_speed, X.obs_engine_disturbance, X.obs_engine_drift,
                          engine_mean - drag_before - clutch_mean, je,
                          c[C.observer_engine_bandwidth], zeta, c[C.observer_ramp] > 0.5,
                          engine_at, h)
    if delay > 0.0:
        predict_ahead(c, x, delay, locked)
    else:
        x[X.ahead_engine] = 0.0
        x[X.ahead_side] = 0.0
    # the disc slip now: the disc moves with the clutch side over the delay
    before = x[X.lock_slip]
    x[X.lock_slip] += dt / (c[C.observer_slip_filter] + dt) * (
        x[X.obs_engine_speed] + x[X.ahead_engine] - (clutch_speed + x[X.ahead_side])
        - x[X.lock_slip])
    x[X.lock_slip_rate] += dt / (TERMINAL_LOOKAHEAD + dt) * (
        (x[X.lock_slip] - before) / dt - x[X.lock_slip_rate])
    x[X.late_slip] += dt / (c[C.observer_slip_filter] + dt) * (
        engine_speed - clutch_speed - x[X.late_slip])


@step_part
def estimates(c, x, u, dt, engine_speed, clutch_speed, wheel_speed, starting, locked):
    """The observers after this sample (speeds in rad/s): the estimated engine speed, the
    clutch side's momentum speed (rad/s), the engine's and the clutch side's torque errors
    d_e and d_c = S - d_e (N*m), and the measured driveline momentum speed (rad/s)."""
    driveline_speed = driveline_momentum_speed(c, engine_speed, clutch_speed, wheel_speed)
    if starting:
        start_observers(x, u, engine_speed, clutch_speed, driveline_speed)
    elif dt > 0.0:
        update_observers(c, x, u, dt, engine_speed, clutch_speed, driveline_speed, locked)
    if c[C.observer_engine_bandwidth] <= 0.0:  # observer off: the measurement, no estimate
        x[X.obs_engine_speed] = engine_speed
        x[X.obs_engine_disturbance] = 0.0
        x[X.obs_engine_drift] = 0.0
    if c[C.observer_driveline_bandwidth] <= 0.0:
        x[X.obs_driveline_speed] = driveline_speed
        x[X.obs_driveline_disturbance] = 0.0
    je, j1 = c[C.engine_inertia], c[C.reflected_inertia]
    engine_now = x[X.obs_engine_speed]
    side_est = ((je + j1) * x[X.obs_driveline_speed] - je * engine_now) / j1 + x[X.ahead_side]
    engine_est = engine_now + x[X.ahead_engine]
    engine_error = x[X.obs_engine_disturbance]
    clutch_error = x[X.obs_driveline_disturbance] - engine_error
    return engine_est, side_est, engine_error, clutch_error, driveline_speed


@kernel
def slip_observer_on(c):
    """The terminal phase runs its slip observer (else a PI on the blended slip)."""
    return c[C.observer_terminal_bandwidth] > 0.0


@kernel
def slip_observer_start(x, slope, engine_error):
    """Start the slip observer on the filtered disc slip, moving as it is measured to (the
    plan: the reference's ``slope``, rad/s^2; the rest is the error), and the low-pass of the
    engine's torque error (N*m) on its present value."""
    x[X.terminal_engine_error] = engine_error
    x[X.slip_estimate] = x[X.lock_slip]
    x[X.planned_slip_rate] = slope
    x[X.slip_rate_error] = x[X.lock_slip_rate] - slope
    x[X.slip_observer_started] = 1.0


@kernel
def slip_observer_update(c, x, slip_before, measured_slip, dt):
    """One update of the slip observer from the measured disc slip (rad/s; ``slip_before``
    at the last sample): ds/dt = planned rate + e, e constant (everything the plan misses:
    torque errors, the clutch side's acceleration, lags), error dynamics s^2 + 2 zeta w s +
    w^2; a late sample in steps of at most OBSERVER_STEP against the slip interpolated since
    the last one."""
    w = c[C.observer_terminal_bandwidth]
    gain = 2.0 * c[C.observer_damping] * w
    steps = max(int(math.ceil(dt / OBSERVER_STEP - 1e-9)), 1)
    h = dt / steps
    for k in range(1, steps + 1):
        rate = x[X.planned_slip_rate] + x[X.slip_rate_error]
        predicted = x[X.slip_estimate] + h * rate
        # a closing slip sticks at zero, it does not run through it: the prediction is held
        # at zero (or where it is below it), and the error estimate is not learnt then (the
        # plan's closing rate cannot be met by a stuck disc)
        held = rate < 0.0 and predicted < min(x[X.slip_estimate], 0.0)
        if held:
            predicted = min(x[X.slip_estimate], 0.0)
        error = slip_before + (k / steps) * (measured_slip - slip_before) - predicted
        x[X.slip_estimate] = predicted + gain * h * error
        if not held:
            x[X.slip_rate_error] += w * w * h * error


@kernel
def observe_slip(c, x, dt, observed, slope, engine_speed, clutch_speed):
    """The slip observer in the terminal phase (``observed``): started on its first sample
    there (also mid-phase: a law switch, retuning), updated on the measured speeds (rad/s)
    after; stopped outside it."""
    if not observed:
        x[X.slip_observer_started] = 0.0
    elif x[X.slip_observer_started] < 0.5:
        slip_observer_start(x, slope, x[X.obs_engine_disturbance])
    elif dt > 0.0:  # the measured slip carried over the believed delay
        slip_observer_update(c, x, x[X.prev_engine_speed] - x[X.prev_clutch_speed]
                             + x[X.prev_ahead_slip], engine_speed - clutch_speed
                             + x[X.ahead_engine] - x[X.ahead_side], dt)


stamp_module_kernels(globals(), (*KERNEL_BASE, "clutch_controller.limits",
                                 "clutch_msgs_config.vehicle"))
