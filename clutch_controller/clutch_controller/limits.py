"""Limits and filters both control laws share (numba kernels, no ROS imports): the road load,
the no-kill guard, the clutch and engine torque limits, the reference governor, a first-order
lag, the command row and the no-kill report. Their priority order is in docs/controllers.md.
"""

from __future__ import annotations

import math

from numba import njit

from clutch_controller.layout import (
    KERNEL_BASE,
    LOCKED,
    NO_KILL_CLUTCH_OPEN,
    NO_KILL_ENGINE_LIMIT,
    NO_KILL_NONE,
    NO_KILL_OFF,
    NO_KILL_RECOVERING,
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
        torque = min(max(capacity, torque) + c[C.clamp_rate] * dt, torque_max)
    elif not enabled:
        torque = 0.0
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
    saturated = min(max(torque, c[C.engine_torque_min]), c[C.engine_torque_max])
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
    u[U.stall_guard] = x[X.stall_guard]


@kernel
def no_kill_report(c, x, u, engine_speed, enabled):
    """Why the engine (speed in rad/s) runs below engine_speed_min while engaging
    (``U.no_kill_limit``, ``NO_KILL_*``); 0 when it does not."""
    code = NO_KILL_NONE
    if enabled and x[X.phase] != LOCKED and engine_speed < c[C.engine_speed_min]:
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


stamp_module_kernels(globals(), (*KERNEL_BASE, "clutch_msgs_config.vehicle"))
