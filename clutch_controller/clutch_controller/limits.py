"""Limits and filters both control laws share (numba kernels, no ROS imports): the road load,
the no-kill guards (the laws' own, and the supervisor on the measured engine speed above them
all), the clutch and engine torque limits, the reference governor, a first-order lag, the
command row and the no-kill report. Their priority order is in docs/controllers.md and
docs/safety.md.
"""

from __future__ import annotations

import math

from numba import njit

from clutch_controller.gear_schedule import clamp_rate
from clutch_controller.layout import (
    KERNEL_BASE,
    LAW_DISTURBANCE_OBSERVER,
    LOCKED,
    NO_KILL_CLUTCH_OPEN,
    NO_KILL_ENGINE_LIMIT,
    NO_KILL_NONE,
    NO_KILL_OFF,
    NO_KILL_RECOVERING,
    SLIPPING,
    C,
    U,
    X,
)
from clutch_controller.pid import kernel
from clutch_msgs_config.numba_cache import stamp_module_kernels
from clutch_msgs_config.vehicle import road_load_terms, road_load_torque

# the rig's one road-load formula compiled into these kernels (not cached on its own: its
# code is linked into the cached kernels that call it)
_road_load_terms = njit(_nrt=False, error_model="numpy")(road_load_terms)
_road_load_torque = njit(_nrt=False, error_model="numpy")(road_load_torque)

ENGINE_RATE_FILTER = 0.02  # s, low-pass on the measured engine acceleration (paper law's guard)
STALL_GUARD_GAIN = 0.1     # fraction of the torque deficit taken off per control step
GUARD_RELEASE = 0.2        # s, the supervisor's engine torque floor fades with this


@kernel
def load_torque(c, wheel_speed):
    """T_L: road load reflected to the clutch (N*m) at ``wheel_speed`` (rad/s)."""
    return _road_load_torque(wheel_speed, c[C.wheel_radius], *_road_load_terms(
        c[C.mass], c[C.rolling_resistance], c[C.road_grade], c[C.rolling_speed_band],
        c[C.air_density], c[C.drag_area])) / c[C.ratio]


@kernel
def lagged(value, command, lag, dt):
    """A first-order lag of ``lag`` s after ``dt`` s of a held ``command`` (exact)."""
    if lag <= 0.0:
        return command
    return command + (value - command) * math.exp(-dt / lag)


@kernel
def stall_guard(c, x, engine_speed, dt, enabled):
    """No-kill guard on the measured engine speed (rad/s): updates the filtered engine
    acceleration; returns the acceleration deficit (rad/s^2) to take out of the clutch
    torque, 0 when the guard does not act."""
    if dt > 0.0:
        raw = (engine_speed - x[X.prev_engine_speed]) / dt
        x[X.engine_rate] = x[X.engine_rate] + (dt / (ENGINE_RATE_FILTER + dt)) * (
            raw - x[X.engine_rate])
    x[X.prev_engine_speed] = engine_speed
    return guard_deficit(c, x, engine_speed, enabled)


@kernel
def guard_deficit(c, x, engine_speed, enabled):
    """The guard's decision from the engine speed and ``x[X.engine_rate]`` (rad/s, rad/s^2):
    the acceleration deficit (rad/s^2) while the engine, extrapolated over the guard's
    horizon, falls below its minimum, else 0."""
    horizon = c[C.stall_guard_horizon]
    rate = x[X.engine_rate]
    speed_min = c[C.engine_speed_min]
    guarded = horizon > 0.0 and x[X.phase] != LOCKED and enabled
    predicted = engine_speed + rate * horizon
    # acceleration that would bring the engine back to its limit within the horizon, against
    # the one measured (the engine is assumed at its limit; its model may be wrong, the
    # measurement is not)
    needed = (speed_min - engine_speed) / horizon if horizon > 0.0 else 0.0
    deficit = needed - rate
    acting = guarded and predicted < speed_min and deficit > 0.0
    x[X.stall_guard] = 1.0 if acting else 0.0
    return deficit if acting else 0.0


@kernel
def headroom_credit(c, x, engine_sent):
    """How far (rad/s) the engine can still lift its own predicted speed (observer law): the
    share stall_guard.headroom of the acceleration its torque headroom gives, (T_e,max less
    ``engine_sent``, the engine torque last sent, N*m) / J_e, over the supervisor's
    prediction from the believed engine lag on; 0 for the paper's law."""
    share = c[C.stall_guard_headroom]
    if not share > 0.0 or c[C.law] != LAW_DISTURBANCE_OBSERVER or x[X.phase] != SLIPPING:
        return 0.0
    span = c[C.stall_guard_horizon] + c[C.observer_clutch_lag] - c[C.observer_engine_lag]
    headroom = max(c[C.engine_torque_max] - engine_sent, 0.0)
    return share * headroom / c[C.engine_inertia] * max(span, 0.0)


@kernel
def measured_guard(c, x, engine_speed, sent, engine_sent, dt, enabled):
    """The no-kill supervisor on the measured engine speed (rad/s) after ``dt`` s, whatever
    the law's model believes (``sent``, ``engine_sent``: the clutch capacity and engine torque
    commands of the last step, N*m):
    the speed low-passed, its rate, the prediction stall_guard_horizon plus the believed
    clutch lag ahead against the guard level engine_speed_min + stall_guard.margin. Below it
    by more than the engine's own headroom lifts it (``headroom_credit``) the supervisor takes
    over: the engine torque floor goes to engine_torque_max (with
    stall_guard.lift_floor, observer law, no believed sensor delay, a measured speed still a
    margin above the level and a prediction less than a margin below it: the torque that
    carries the clutch under the ceiling and lifts the prediction back to the level within the
    horizon), the clutch
    capacity goes under a ceiling that starts from the capacity the clutch applies (the sent
    command through the believed lag: what is still on its way is not let through) less the
    torque the measured deceleration says the engine lacks (J_e a), and that a PI on the
    predicted speed error moves (velocity form; a locked clutch from what the engine can carry
    at full torque, opened at clamp_rate while the engine still falls). It lets go once the
    engine is above the level and the ceiling above the law's own demand; the floor then
    fades (GUARD_RELEASE)."""
    lag = c[C.observer_clutch_lag]
    if dt > 0.0:
        before = x[X.guard_speed]
        x[X.guard_speed] = before + dt / (c[C.stall_guard_filter] + dt) * (
            engine_speed - before)
        x[X.guard_rate] += dt / (ENGINE_RATE_FILTER + dt) * (
            (x[X.guard_speed] - before) / dt - x[X.guard_rate])
        x[X.guard_applied] = lagged(x[X.guard_applied], sent, lag, dt)
    else:
        x[X.guard_speed] = engine_speed
        x[X.guard_rate] = 0.0
        x[X.guard_applied] = sent
    horizon = c[C.stall_guard_horizon]
    torque_max = c[C.engine_torque_max]
    level = c[C.engine_speed_min] + c[C.stall_guard_margin]
    rate = x[X.guard_rate]
    error = level - (x[X.guard_speed] + (horizon + lag) * rate)
    acting = x[X.guard_active] > 0.5
    if not (enabled and horizon > 0.0):
        acting = False
    elif not acting and error > 0.0 and (
            x[X.guard_speed] <= level + c[C.stall_guard_margin]
            or error > headroom_credit(c, x, engine_sent)):
        # a measured dip (within a margin of the level), or a predicted one the engine's own
        # torque headroom cannot stop: the supervisor takes over
        acting = True
        # from the clutch as it is applied, less the torque the engine's fall says it lacks
        x[X.guard_ceiling] = max(min(x[X.capacity], x[X.guard_applied])
                                 - c[C.engine_inertia] * max(-rate, 0.0), 0.0)
        if x[X.phase] == LOCKED:  # stuck: at most what the engine carries at full torque
            x[X.guard_ceiling] = min(x[X.capacity], max(
                torque_max - c[C.engine_damping] * x[X.guard_speed], 0.0))
        x[X.guard_error] = 0.0
    if acting:
        x[X.guard_ceiling] -= c[C.stall_guard_p] * (error - x[X.guard_error]) + \
            c[C.stall_guard_i] * error * dt
        if x[X.phase] == LOCKED and error > 0.0 and rate < 0.0:
            # a stuck clutch carries less than its capacity: the ceiling acts only once it
            # slips, so while the engine still falls it opens at the clamp rate
            x[X.guard_ceiling] -= c[C.clamp_rate] * dt
        x[X.guard_ceiling] = min(max(x[X.guard_ceiling], 0.0), c[C.clutch_torque_max])
        x[X.guard_engine_floor] = torque_max
        if (c[C.stall_guard_lift_floor] > 0.5 and c[C.law] == LAW_DISTURBANCE_OBSERVER
                and not c[C.observer_sensor_delay] > 0.0 and error < c[C.stall_guard_margin]
                and x[X.guard_speed] > level + c[C.stall_guard_margin]):
            # still a margin above the level, only predicted below it: the engine torque that
            # carries the clutch under the ceiling and lifts the prediction back to the level
            # within the horizon (its error d_e in), not full torque, which flares the engine
            # (a measured speed known to be late, observer.sensor_delay, is not trusted so)
            lift = c[C.engine_inertia] * max(error, 0.0) / max(horizon, 1e-3)
            x[X.guard_engine_floor] = min(torque_max, x[X.guard_ceiling] + c[C.engine_damping]
                                          * x[X.guard_speed] - x[X.obs_engine_disturbance]
                                          + lift)
        if error < 0.0 and x[X.guard_ceiling] >= x[X.guard_demand]:
            acting = False  # the law's own clutch no longer pulls the engine down
    elif dt > 0.0:
        x[X.guard_engine_floor] *= math.exp(-dt / GUARD_RELEASE)
    x[X.guard_error] = error
    x[X.guard_active] = 1.0 if acting else 0.0


@kernel
def guard_ceiling(x, torque):
    """The clutch capacity (N*m) under the supervisor's ceiling while it acts."""
    if x[X.guard_active] > 0.5:
        return min(torque, x[X.guard_ceiling])
    return torque


@kernel
def engine_floor(c, x):
    """The engine torque's lower limit (N*m): engine_torque_min, raised by the supervisor."""
    return min(max(c[C.engine_torque_min], x[X.guard_engine_floor]), c[C.engine_torque_max])


@kernel
def clutch_limits(c, x, demand, v1, drag, deficit, dt, enabled):
    """The clutch capacity command (N*m) from the demand (N*m): engine priority, no-kill
    guard, rise rate, [0, T_cl,max], clamp-shut once locked; stored as the capacity."""
    capacity = x[X.capacity]
    torque_max = c[C.clutch_torque_max]
    # engine priority: the engine must still be able to follow v1 with its maximum torque
    torque = min(demand, c[C.engine_torque_max] - drag - c[C.engine_inertia] * v1)
    if x[X.stall_guard] > 0.5:
        torque = min(torque, capacity - c[C.engine_inertia] * deficit * STALL_GUARD_GAIN)
    if dt > 0.0:
        torque = min(torque, capacity + c[C.clutch_rate_max] * dt)
    torque = min(max(torque, 0.0), torque_max)
    if x[X.phase] == LOCKED:
        torque = min(max(capacity, torque) + clamp_rate(c) * dt, torque_max)
    elif not enabled:
        torque = 0.0
    x[X.guard_demand] = torque
    torque = guard_ceiling(x, torque)
    x[X.capacity] = torque
    return torque


@kernel
def engine_torque(c, x, clutch_torque, load, v1, drag):
    """Saturated engine torque command (N*m) and the v1 it delivers (rad/s^2): the slipping
    engine carries the clutch torque, the locked one the whole driveline."""
    je, j1 = c[C.engine_inertia], c[C.reflected_inertia]
    locked = x[X.phase] == LOCKED
    if locked:
        torque = load + (je + j1) * v1 + drag
    else:
        torque = clutch_torque + drag + je * v1
    saturated = min(max(torque, engine_floor(c, x)), c[C.engine_torque_max])
    if locked:
        v1_applied = (saturated - drag - load) / (je + j1)
    else:
        v1_applied = (saturated - drag - clutch_torque) / je
    return saturated, v1_applied


@kernel
def governor(x, v2, v2_applied, slipping):
    """Reference governor: the slip reference's clock runs at the fraction of the demanded
    slip rate ``v2`` that the limits delivered (rad/s^2, while ``slipping``)."""
    if slipping and abs(v2) > 1e-9:
        x[X.reference_rate] = min(max(v2_applied / v2, 0.0), 1.0)
    else:
        x[X.reference_rate] = 1.0


@kernel
def write_command(x, u, engine, clutch, slip_ref, engine_ref, v1, v2):
    """Both laws' command row ``u`` of a step (N*m, rad/s, rad/s^2) and the slip reference
    kept in ``x``; each law adds its own estimates and the no-kill report."""
    x[X.slip_ref] = slip_ref
    u[U.engine_torque] = engine
    u[U.clutch_torque] = clutch
    u[U.slip_speed_ref] = slip_ref
    u[U.engine_speed_ref] = engine_ref
    u[U.v1] = v1
    u[U.v2] = v2
    u[U.locked] = 1.0 if x[X.phase] == LOCKED else 0.0
    u[U.stall_guard] = max(x[X.stall_guard], x[X.guard_active])


@kernel
def no_kill_report(c, x, u, enabled):
    """Why the engine runs below engine_speed_min (its low-passed measured speed, rad/s),
    slipping or locked (``U.no_kill_limit``, ``NO_KILL_*``); 0 when it does not."""
    code = NO_KILL_NONE
    if enabled and x[X.guard_speed] < c[C.engine_speed_min]:
        if u[U.engine_torque] >= c[C.engine_torque_max]:
            code = NO_KILL_ENGINE_LIMIT
        elif u[U.clutch_torque] <= 0.0:
            code = NO_KILL_CLUTCH_OPEN
        elif c[C.stall_guard_horizon] <= 0.0:
            code = NO_KILL_OFF
        else:
            code = NO_KILL_RECOVERING
    x[X.no_kill_limit] = code
    u[U.no_kill_limit] = code


stamp_module_kernels(globals(), (*KERNEL_BASE, "clutch_controller.gear_schedule",
                                 "clutch_msgs_config.vehicle"))
