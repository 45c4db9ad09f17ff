"""Decoupling clutch-engagement controllers of SPEC §3 (no ROS imports): the paper's law
(``law = decoupling``, the ``paper`` preset) and the disturbance-observer law
(``law = disturbance_observer``, the default; docs/robustness.md has its design and what it
achieves).

Rigid slipping model: J_e dw_e/dt = T_e - T_cl, J_1 dw_c/dt = T_cl - T_L. With the virtual
inputs v1 = desired dw_e/dt (engine-speed loop) and v2 = desired d(slip)/dt (slip loop),

    T_cl = T_L + J_1 (v1 - v2)
    T_e  = T_L + (J_e + J_1) v1 - J_1 v2      (+ b_e w_e when engine drag is compensated)

decouple the two loops. v1 = PID_e(w_e,ref - w_e), v2 = PID_sl(w_sl,ref - w_sl) + dw_sl,ref/dt,
with w_sl,ref = w_sl0 exp(-gamma t) from the slip measured when the engagement starts.

Limits, in order of priority (no-kill over engagement time):
1. T_e is saturated to the engine's [T_min, T_max]. When it saturates, T_cl is recomputed so
   the engine still follows v1 (T_cl = T_e,sat - b_e w_e - J_e v1): the slip loop slows down
   instead of the engine speed dropping.
2. T_cl is kept in [0, T_cl,max].
3. The loops are told what they really got (``pid_track``) so their integrators do not wind up.
4. No-kill guard: when the measured engine speed, extrapolated ``stall_guard_horizon`` ahead,
   falls below ``engine_speed_min``, the clutch torque is backed off by a share of the
   measured acceleration deficit every step: it works even where the engine model is wrong.
5. Clutch rise rate: while slipping the capacity rises at most ``clutch_rate_max``.
6. Reference governor: where the limits deliver only part of the demanded slip rate, the
   reference's clock runs at that fraction (a ratio of commands, not of measurements).
After lock-up (|slip| < lock_slip_threshold once the reference is near its end) the slip loop
stops, the capacity ramps to T_cl,max at ``clamp_rate`` (the clutch is clamped shut) and the
engine loop drives the now rigid driveline, T_e = T_L + (J_e + J_1) v1.

Disturbance observer (``_observer_law``; the same decoupling on estimates):
- engine observer, J_e dw_e/dt = T_e - b_e w_e - T_cl + d_e, from the measured engine speed
  and the commands as the model's actuators would have applied them (first-order lags
  ``observer.engine_lag``/``clutch_lag``): the engine speed and d_e (and its rate with
  ``observer.ramp``), bandwidth ``observer.engine_bandwidth``. A clutch torque error is in
  d_e at once (the engine carries the same torque);
- whole-driveline observer on the momentum speed (J_e w_e + J_1 w_cs)/(J_e + J_1), with w_cs
  = ((J_c + J_g) w_c + J_w/i w_w)/J_1: the spring torques inside cancel, the driveline's
  modes are not in it, and T_cl cancels too, so it holds through lock-up. It gives the
  driveline's error S; the clutch side's is d_c = S - d_e;
- T_cl = T_L - d_c + J_1 (v1 - v2), T_e = T_cl + b_e w_e + J_e v1 - d_e, v1 on the
  estimated engine speed, v2 on the rigid slip (engine minus clutch-side momentum speed,
  mode-free); the slip reference ``slip_reference.shape`` (``smooth``: slope and curvature 0
  at the start) towards -``undershoot``; the clutch command through two low-pass stages;
  engine priority at both torque limits; the engine follows the clutch side where the clutch
  is at its floor; the reference waits only for a clutch held back;
- terminal phase (slip reference below ``observer.terminal_slip``, or the measured disc slip
  there within ``TERMINAL_LOOKAHEAD``): the clutch torque moves to a hold value within one
  period of the first driveline mode (its rate falling linearly: the mode is not excited) and
  holds; the engine closes the slip (the engine cannot excite the disc). A slip observer on
  the measured disc slip (``observer.terminal_bandwidth``) estimates the slip and the slip
  rate the plan misses (torque errors, the clutch side's acceleration, lags); the engine
  closes the slip towards -undershoot at gamma_t (continuing the reference's slope) from
  the *observed* slip, v2 = -gamma_t (s + undershoot) - e, so the slip reaches zero at
  gamma_t undershoot whatever went before; d_e enters the engine torque low-passed
  (``observer.terminal_engine_filter``). Lock-up when the observed slip stays inside
  ``lock_slip_threshold`` for ``lock_dwell`` (nothing pulls a clutch that seems stuck open
  meanwhile). The slip observer's model lets a closing slip stick at zero (the prediction is
  held there, the error estimate is not learnt meanwhile), so a stuck disc reads zero slip
  and lock-up follows the sticking by the dwell. The observer starts, also mid-phase (a law
  switch, retuning), on the low-passed disc slip and its rate. The engine torque does not
  step at lock-up (the step fades with ``ENGINE_STEP_FADE``); after lock-up the
  engine and car go on at the hold's acceleration, fading (``DRIVE_AWAY_FADE``). With
  ``observer.terminal_bandwidth`` 0 a PI on the blended rigid/disc slip against an
  exponential reference closes it instead (the design before the slip observer);
- an engagement that starts with less slip than ``WAIT_SLIP_FACTOR`` terminal_slip (a
  rolling car, a restart) first waits, clutch open, until the engine is that far ahead;
- the no-kill guard acts on the estimated engine speed and acceleration; a late sample is
  taken in ``OBSERVER_STEP`` observer steps. Both laws report why the engine is below its
  minimum (``U_NO_KILL_LIMIT``, ``clutch_msgs_config.interface.NO_KILL_REASONS``).

Rules for bad input (per rig; rigs of a batch never affect each other):
- the first sample of an engagement (after construction or ``reset``) starts it from the
  measured slip with dt = 0: no loop integrates, the capacity is set to the decoupled demand
  (T_L at rest is 0) without the rise-rate limit;
- a later sample whose time does not advance (dt <= 0) is ignored: nothing is updated and the
  previous command stands (``ignored`` counts them);
- a sample with a non-finite time or speed is refused the same way (``rejected`` counts it);
- PID rules (dt, NaN, saturation, anti-windup) are those of ``clutch_controller.pid``.

The numerics are numba-compiled over plain float arrays, one step for a batch of N rigs
(``control_batch``; N = 1 in the node, thousands in sweeps) built on a per-rig step
(``control_rig``) that other compiled code can call (e.g. a whole offline run with
``clutch_plant.driveline.advance_rig``). ``DecouplingController`` is the Python wrapper. With
``NUMBA_DISABLE_JIT=1`` the same source runs interpreted: the readable reference.

Array layout (one row per rig; all float64; flags are 0.0/1.0):
- parameters ``C_*`` (``N_CONTROL_PARAMS``): the controller's model of the rig (its belief,
  which may differ from the plant), the settings, then the engine- and slip-loop gains as two
  ``pid`` gain blocks at ``C_ENGINE_GAINS`` and ``C_SLIP_GAINS`` (``pid.G_*`` inside).
  ``C_LAW`` selects the control law (``CONTROL_LAWS``); the observer law's settings and
  model values are appended after the gain blocks.
- state ``X_*`` (``N_CONTROL_STATE``): engagement state, then the two ``pid`` state blocks at
  ``X_ENGINE_PID`` and ``X_SLIP_PID`` (``pid.PID_*`` inside).
- command ``U_*`` (``N_CONTROL_OUT``): what the last step commanded and why.
- measured speeds ``M_*`` (``N_MEASURED``) of the batch step, rad/s.
The observer law's state slots follow the paper law's; both share the limits below
(``_clutch_limits``, ``_engine_torque``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from clutch_controller.pid import (
    N_GAINS,
    N_PID_STATE,
    PID_REJECTED,
    Gains,
    Pid,
    kernel,
    pid_reset,
    pid_step,
    pid_track,
)
from clutch_msgs_config.interface import NO_KILL_REASONS
from clutch_msgs_config.numba_cache import stamp_module_kernels
from clutch_msgs_config.vehicle import GRAVITY, ROAD_FIELDS, VehicleParams, road_load, stacked

# lock-up is declared only once the slip reference is below this many lock thresholds
LOCK_REFERENCE_FACTOR = 10.0
ENGINE_RATE_FILTER = 0.02  # s, low-pass on the engine acceleration the stall guard uses
STALL_GUARD_GAIN = 0.1     # fraction of the torque deficit taken off per control step
HOLD_ADAPT = 0.1           # s, how fast the terminal hold takes over what the engine cannot
TERMINAL_LOOKAHEAD = 0.1   # s: the terminal phase begins when the disc's slip would be in range
HOLD_ACCEL_MIN, HOLD_ACCEL_MAX = 0.5, 2.0  # the terminal hold's clutch-side acceleration range
DRIVE_AWAY_FADE = 0.5      # s, after lock-up the drive-away acceleration fades with this
OBSERVER_STEP = 1.5e-3     # s, longest observer update (w_o dt well inside its stable range)
MAX_SPEED = 2000.0         # rad/s (19,000 rpm): a speed sample beyond is refused as a glitch
WAIT_SLIP_FACTOR = 2.0     # an engagement starts from at least this many terminal_slip
ENGINE_STEP_FADE = 0.2     # s, the engine torque's step at lock-up fades with this

CONTROL_LAWS = ("decoupling", "disturbance_observer")
LAW_DECOUPLING, LAW_DISTURBANCE_OBSERVER = range(len(CONTROL_LAWS))
REFERENCE_SHAPES = ("exponential", "smooth")
SHAPE_EXPONENTIAL, SHAPE_SMOOTH = range(len(REFERENCE_SHAPES))

# ---------------------------------------------------------------- parameters, one row per rig
# the controller's model of the rig (SI units)
(C_ENGINE_INERTIA,        # J_e, kg*m^2
 C_REFLECTED_INERTIA,     # J_1 of the engaged gear, kg*m^2
 C_ENGINE_DAMPING,        # b_e, N*m*s
 C_RATIO,                 # i = i_gear * i_final
 C_ENGINE_TORQUE_MAX,     # N*m
 C_ENGINE_TORQUE_MIN,     # N*m
 C_CLUTCH_TORQUE_MAX,     # N*m
 C_MASS,                  # kg
 C_WHEEL_RADIUS,          # m
 C_ROLLING_RESISTANCE,    # 1
 C_ROAD_GRADE,            # rad
 C_ROLLING_SPEED_BAND,    # m/s
 C_AIR_DENSITY,           # kg/m^3
 C_DRAG_AREA,             # m^2
 # settings (the fields of ``Settings``)
 C_LAW,                   # index into CONTROL_LAWS
 C_GAMMA,                 # 1/s
 C_FEEDFORWARD,           # flag
 C_ENGINE_SPEED_REFERENCE,  # rad/s
 C_ENGINE_SPEED_MIN,      # rad/s
 C_ENGINE_DRAG_COMPENSATION,  # flag
 C_LOCK_SLIP_THRESHOLD,   # rad/s
 C_CLAMP_RATE,            # N*m/s
 C_CLUTCH_RATE_MAX,       # N*m/s
 C_STALL_GUARD_HORIZON,   # s (0: off)
 C_ENABLED,               # flag
 ) = range(25)
C_ENGINE_GAINS = 25                        # pid gain block of the engine-speed loop
C_SLIP_GAINS = C_ENGINE_GAINS + N_GAINS    # pid gain block of the slip loop
# appended: the settings of the disturbance-observer law (the slip reference's shape and
# undershoot and the lock-up dwell are the paper law's too; their defaults keep it as it was)
(C_SLIP_UNDERSHOOT,           # rad/s, the slip reference decays towards -undershoot
 C_LOCK_DWELL,                # s the slip must stay inside the lock band before lock-up
 C_REFERENCE_SHAPE,           # index into REFERENCE_SHAPES
 C_OBSERVER_ENGINE_BANDWIDTH,  # rad/s, engine observer (0: off)
 C_OBSERVER_DRIVELINE_BANDWIDTH,  # rad/s, whole-driveline observer (0: off)
 C_OBSERVER_DAMPING,          # 1, damping ratio of the observers' error dynamics
 C_OBSERVER_RAMP,             # flag: the engine observer also estimates its error's rate
 C_OBSERVER_ENGINE_LAG,       # s, engine torque lag the observers assume
 C_OBSERVER_CLUTCH_LAG,       # s, clutch actuator lag the observers assume
 C_CLUTCH_COMMAND_FILTER,     # s, time constant of each of two low-pass stages on T_cl
 C_OBSERVER_SLIP_FILTER,      # s, low-pass on the measured disc slip (lock-up; the terminal
                              # phase's slip observer starts from it)
 C_TERMINAL_SLIP,             # rad/s, slip below which the terminal phase begins (0: never)
 C_DRIVE_AWAY_ACCELERATION,   # rad/s^2, clutch-side acceleration the terminal hold aims at
 C_OBSERVER_TERMINAL_BANDWIDTH,  # rad/s, terminal phase's slip observer (0: off)
 C_OBSERVER_TERMINAL_ENGINE_FILTER,  # s, low-pass on d_e in the terminal phase
 # the controller's model, derived from the vehicle (not settings)
 C_CLUTCH_SIDE_WEIGHT,        # 1, (J_c + J_g) / J_1: the disc's share of the clutch side
 C_MODE_PERIOD,               # s, period of the slipping driveline's first mode
 ) = range(C_SLIP_GAINS + N_GAINS, C_SLIP_GAINS + N_GAINS + 17)
N_CONTROL_PARAMS = C_MODE_PERIOD + 1

# vehicle fields of the model columns, in column order (``ratio`` / ``reflected_inertia``
# are VehicleParams properties)
MODEL_FIELDS = ("engine_inertia", "reflected_inertia", "engine_damping", "ratio",
                "engine_torque_max", "engine_torque_min", "clutch_torque_max", "mass",
                "wheel_radius", "rolling_resistance", "road_grade", "rolling_speed_band",
                "air_density", "drag_area")

# ---------------------------------------------------------------- state, one row per rig
(X_STARTED,            # flag: an engagement is running (its first sample was taken)
 X_PREV_TIME,          # s, time of the last accepted sample
 X_SLIP_REF,           # rad/s, slip reference
 X_REFERENCE_RATE,     # 1, speed of the reference's clock (governor)
 X_ENGINE_RATE,        # rad/s^2, filtered measured engine acceleration
 X_PREV_ENGINE_SPEED,  # rad/s
 X_STALL_GUARD,        # flag: the no-kill guard acted in the last step
 X_LOCKED,             # flag: lock-up declared (latched until reset)
 X_CAPACITY,           # N*m, last clutch capacity command
 X_REJECTED,           # count of samples refused (non-finite time or speed)
 X_IGNORED,            # count of samples ignored (time did not advance)
 ) = range(11)
X_ENGINE_PID = 11                          # pid state block of the engine-speed loop
X_SLIP_PID = X_ENGINE_PID + N_PID_STATE    # pid state block of the slip loop
# appended: the disturbance-observer law's state (X_LOCK_TIMER, X_NO_KILL_LIMIT,
# X_REF_CLOCK and X_SLIP_START serve the paper law too)
(X_LOCK_TIMER,              # s the slip has stayed inside the lock band
 X_NO_KILL_LIMIT,           # code: why the engine is below engine_speed_min (NO_KILL_*)
 X_REF_CLOCK,               # s, the reference's clock (runs at the governor's rate)
 X_SLIP_START,              # rad/s, slip when the engagement started
 X_OBS_READY,               # flag: the observers have been started
 X_OBS_ENGINE_SPEED,        # rad/s, estimated engine speed
 X_OBS_ENGINE_DISTURBANCE,  # N*m, estimated engine-side torque error d_e
 X_OBS_ENGINE_DRIFT,        # N*m/s, estimated rate of d_e (ramp model)
 X_OBS_DRIVELINE_SPEED,     # rad/s, estimated momentum speed of the whole driveline
 X_OBS_DRIVELINE_DISTURBANCE,  # N*m, estimated torque error S of the whole driveline
 X_OBS_ENGINE_INPUT,        # N*m, produced engine torque as the observers model it
 X_OBS_CLUTCH_INPUT,        # N*m, applied clutch capacity as the observers model it
 X_CLUTCH_FILTER_1,         # N*m, first low-pass stage of the clutch command
 X_CLUTCH_FILTER_2,         # N*m, second stage: the command sent
 X_LOCK_SLIP,               # rad/s, low-passed measured disc slip
 X_LOCK_SLIP_RATE,          # rad/s^2, low-passed rate of X_LOCK_SLIP
 X_ENGINE_REF,              # rad/s, engine speed reference (drive-away after lock-up)
 X_TERMINAL,                # flag: the terminal phase (clutch holds, engine closes the slip)
 X_TERMINAL_TIME,           # s since the terminal phase began
 X_TERMINAL_GAMMA,          # 1/s, decay rate of the terminal phase's exponential reference
 X_HOLD_START,              # N*m, clutch torque when the terminal phase began
 X_HOLD_RATE,               # N*m/s, its rate then
 X_HOLD_LOAD,               # N*m, T_L - d_c then
 X_HOLD_TORQUE,             # N*m, clutch torque the terminal phase holds
 X_HOLD_ACCEL,              # rad/s^2, clutch-side acceleration it gives (and the drive-away)
 X_PREV_DRIVELINE_SPEED,    # rad/s, measured driveline momentum speed of the last sample
 X_WAITING,                 # flag: clutch open until the engine is WAIT_SLIP_FACTOR ahead
 X_TERMINAL_SLIP,           # rad/s, terminal slip observer: the disc's slip
 X_TERMINAL_SLIP_ERROR,     # rad/s^2, its estimate of the slip rate the plan misses
 X_TERMINAL_PLANNED_RATE,   # rad/s^2, the planned slip rate through the engine's lag
 X_TERMINAL_ENGINE_ERROR,   # N*m, d_e low-passed (the terminal phase's engine torque)
 X_ENGINE_STEP,             # N*m, the engine torque's step at lock-up (a change of law),
                            # carried over and fading
 X_TERMINAL_OBSERVING,      # flag: the slip observer has been started in this phase
 X_PREV_CLUTCH_SPEED,       # rad/s, measured disc speed of the last sample
 ) = range(X_SLIP_PID + N_PID_STATE, X_SLIP_PID + N_PID_STATE + 34)
N_CONTROL_STATE = X_PREV_CLUTCH_SPEED + 1

# ---------------------------------------------------------------- command, one row per rig
N_CONTROL_OUT = 11
(U_ENGINE_TORQUE,   # N*m, saturated engine torque command
 U_CLUTCH_TORQUE,   # N*m, clutch capacity command >= 0
 U_SLIP_REF,        # rad/s
 U_ENGINE_REF,      # rad/s
 U_V1,              # rad/s^2, engine-loop virtual input
 U_V2,              # rad/s^2, slip-loop virtual input (0 after lock-up)
 U_LOCKED,          # flag
 U_STALL_GUARD,     # flag
 U_ENGINE_DISTURBANCE,  # N*m, estimated engine-side torque error (0 without observer)
 U_CLUTCH_DISTURBANCE,  # N*m, estimated clutch-side torque error (0 without observer)
 U_NO_KILL_LIMIT,   # code (NO_KILL_*): why the engine is below engine_speed_min, 0 if not
 ) = range(N_CONTROL_OUT)

# why the engine runs below engine_speed_min during an engagement (U_NO_KILL_LIMIT; the
# texts are the interface's, the codes go out on the controller status)
NO_KILL_NONE, NO_KILL_ENGINE_LIMIT, NO_KILL_CLUTCH_OPEN, NO_KILL_RECOVERING, NO_KILL_OFF = \
    range(len(NO_KILL_REASONS))

# ---------------------------------------------------------------- measured speeds (batch step)
N_MEASURED = 3
M_ENGINE_SPEED, M_CLUTCH_SPEED, M_WHEEL_SPEED = range(N_MEASURED)


@kernel
def _load_torque(c, wheel_speed):
    """T_L: road load reflected to the clutch (N*m) at ``wheel_speed`` (rad/s); the same
    formula as ``clutch_msgs_config.vehicle.road_load``."""
    radius = c[C_WHEEL_RADIUS]
    speed = radius * wheel_speed
    weight = c[C_MASS] * GRAVITY
    rolling = (weight * c[C_ROLLING_RESISTANCE] * math.cos(c[C_ROAD_GRADE])
               * math.tanh(speed / c[C_ROLLING_SPEED_BAND]))
    grade = weight * math.sin(c[C_ROAD_GRADE])
    aero = 0.5 * c[C_AIR_DENSITY] * c[C_DRAG_AREA] * speed * abs(speed)
    return radius * (rolling + grade + aero) / c[C_RATIO]


@kernel
def control_reset(x, u):
    """Forget the engagement of one rig: its next sample starts a new one from the measured
    slip. The refused/ignored counters stay."""
    for i in range(X_REJECTED):
        x[i] = 0.0
    for i in range(X_LOCK_TIMER, N_CONTROL_STATE):
        x[i] = 0.0
    x[X_REFERENCE_RATE] = 1.0
    pid_reset(x, X_ENGINE_PID)
    pid_reset(x, X_SLIP_PID)
    for i in range(N_CONTROL_OUT):
        u[i] = 0.0


@kernel
def _stall_guard(c, x, engine_speed, dt, enabled):
    """No-kill guard: updates the filtered engine acceleration; returns the acceleration
    deficit (rad/s^2) to take out of the clutch torque, 0 when the guard does not act."""
    if dt > 0.0:
        raw = (engine_speed - x[X_PREV_ENGINE_SPEED]) / dt
        x[X_ENGINE_RATE] = x[X_ENGINE_RATE] + (dt / (ENGINE_RATE_FILTER + dt)) * (
            raw - x[X_ENGINE_RATE])
    x[X_PREV_ENGINE_SPEED] = engine_speed
    return _guard_deficit(c, x, engine_speed, enabled)


@kernel
def _guard_deficit(c, x, engine_speed, enabled):
    """The guard's decision from the engine speed and ``x[X_ENGINE_RATE]`` (rad/s, rad/s^2)."""
    horizon = c[C_STALL_GUARD_HORIZON]
    rate = x[X_ENGINE_RATE]
    speed_min = c[C_ENGINE_SPEED_MIN]
    guarded = horizon > 0.0 and x[X_LOCKED] < 0.5 and enabled
    predicted = engine_speed + rate * horizon
    # acceleration that would bring the engine back to its limit within the horizon, against
    # the one measured (the engine is assumed at its limit; its model may be wrong, the
    # measurement is not)
    needed = (speed_min - engine_speed) / horizon if horizon > 0.0 else 0.0
    deficit = needed - rate
    acting = guarded and predicted < speed_min and deficit > 0.0
    x[X_STALL_GUARD] = 1.0 if acting else 0.0
    return deficit if acting else 0.0


@kernel
def _clutch_limits(c, x, demand, v1, drag, deficit, dt, enabled):
    """The clutch capacity command (N*m) from the decoupled demand: engine priority, no-kill
    guard, rise rate, [0, T_cl,max], clamp-shut after lock-up; stored as the capacity."""
    capacity = x[X_CAPACITY]
    torque_max = c[C_CLUTCH_TORQUE_MAX]
    # engine priority: the engine must still be able to follow v1 with its maximum torque
    torque = min(demand, c[C_ENGINE_TORQUE_MAX] - drag - c[C_ENGINE_INERTIA] * v1)
    if x[X_STALL_GUARD] > 0.5:
        torque = min(torque, capacity - c[C_ENGINE_INERTIA] * deficit * STALL_GUARD_GAIN)
    if dt > 0.0:
        torque = min(torque, capacity + c[C_CLUTCH_RATE_MAX] * dt)
    torque = min(max(torque, 0.0), torque_max)
    if x[X_LOCKED] > 0.5:
        torque = min(max(capacity, torque) + c[C_CLAMP_RATE] * dt, torque_max)
    elif not enabled:
        torque = 0.0
    x[X_CAPACITY] = torque
    return torque


@kernel
def _engine_torque(c, x, clutch_torque, load, v1, drag):
    """Saturated engine torque command (N*m) and the v1 it delivers (rad/s^2)."""
    je, j1 = c[C_ENGINE_INERTIA], c[C_REFLECTED_INERTIA]
    if x[X_LOCKED] > 0.5:
        torque = load + (je + j1) * v1 + drag
    else:
        torque = clutch_torque + drag + je * v1
    saturated = min(max(torque, c[C_ENGINE_TORQUE_MIN]), c[C_ENGINE_TORQUE_MAX])
    if x[X_LOCKED] > 0.5:
        v1_applied = (saturated - drag - load) / (je + j1)
    else:
        v1_applied = (saturated - drag - clutch_torque) / je
    return saturated, v1_applied


@kernel
def _governor(x, v2, v2_applied, slipping):
    """Reference governor: the slip reference's clock runs at the fraction of the demanded
    slip rate that the limits delivered."""
    if slipping and abs(v2) > 1e-9:
        x[X_REFERENCE_RATE] = min(max(v2_applied / v2, 0.0), 1.0)
    else:
        x[X_REFERENCE_RATE] = 1.0



@kernel
def _write_command(x, u, engine_torque, clutch_torque, slip_ref, engine_ref, v1, v2):
    """Both laws' command row ``u`` of a step (N*m, rad/s, rad/s^2) and the slip reference
    kept in ``x``; each law adds its own estimates and the no-kill report."""
    x[X_SLIP_REF] = slip_ref
    u[U_ENGINE_TORQUE] = engine_torque
    u[U_CLUTCH_TORQUE] = clutch_torque
    u[U_SLIP_REF] = slip_ref
    u[U_ENGINE_REF] = engine_ref
    u[U_V1] = v1
    u[U_V2] = v2
    u[U_LOCKED] = x[X_LOCKED]
    u[U_STALL_GUARD] = x[X_STALL_GUARD]

@kernel
def _decoupling_law(c, x, u, dt, engine_speed, clutch_speed, wheel_speed):
    enabled = c[C_ENABLED] > 0.5
    slip = engine_speed - clutch_speed
    slip_ref, slip_ref_slope = _slip_reference(c, x, dt)
    engine_ref = max(c[C_ENGINE_SPEED_REFERENCE], c[C_ENGINE_SPEED_MIN])
    at_end = abs(slip_ref) < LOCK_REFERENCE_FACTOR * c[C_LOCK_SLIP_THRESHOLD]
    locked = _lock_up(c, x, slip, at_end, dt, enabled)

    v1 = pid_step(c, C_ENGINE_GAINS, x, X_ENGINE_PID, engine_ref - engine_speed, dt, 0.0)
    v2 = pid_step(c, C_SLIP_GAINS, x, X_SLIP_PID, slip_ref - slip, dt, slip_ref_slope)
    if locked:
        v2 = 0.0
    load = _load_torque(c, wheel_speed)
    drag = c[C_ENGINE_DAMPING] * engine_speed if c[C_ENGINE_DRAG_COMPENSATION] > 0.5 else 0.0
    j1 = c[C_REFLECTED_INERTIA]

    deficit = _stall_guard(c, x, engine_speed, dt, enabled)
    clutch_torque = _clutch_limits(c, x, load + j1 * (v1 - v2), v1, drag, deficit, dt,
                                   enabled)
    engine_torque, v1_applied = _engine_torque(c, x, clutch_torque, load, v1, drag)

    # tell the loops what the limits left of their demand (anti-windup)
    slipping = enabled and not locked
    v2_applied = v1_applied - (clutch_torque - load) / j1
    pid_track(c, C_ENGINE_GAINS, x, X_ENGINE_PID, v1_applied)
    if slipping:
        pid_track(c, C_SLIP_GAINS, x, X_SLIP_PID, v2_applied)
    _governor(x, v2, v2_applied, slipping)
    _write_command(x, u, engine_torque, clutch_torque, slip_ref, engine_ref, v1, v2)
    _no_kill_report(c, x, u, engine_speed, enabled)


@kernel
def _slip_reference(c, x, dt):
    """The slip reference (rad/s) after ``dt`` and its slope (rad/s^2, 0 without
    feed-forward): (w_sl0 + delta) exp(-gamma t) - delta, delta = ``C_SLIP_UNDERSHOOT``
    (0: the paper's w_sl0 exp(-gamma t)), its clock at the governor's rate."""
    undershoot = c[C_SLIP_UNDERSHOOT]
    gamma = c[C_GAMMA]
    if x[X_TERMINAL] > 0.5:  # the terminal phase closes the slip exponentially, gently
        gamma = x[X_TERMINAL_GAMMA]
    elif c[C_REFERENCE_SHAPE] == SHAPE_SMOOTH:
        # the step response of three equal first-order lags: slope and curvature start at 0
        # (the clutch torque rises without a step of its rate), the tail decays as
        # (gamma t)^2 exp(-gamma t) (the clutch torque settles slowly onto T_L)
        x[X_REF_CLOCK] += x[X_REFERENCE_RATE] * dt
        phase = gamma * x[X_REF_CLOCK]
        decay = math.exp(-phase)
        span = x[X_SLIP_START] + undershoot
        slip_ref = span * decay * (1.0 + phase + 0.5 * phase * phase) - undershoot
        slope = -span * gamma * 0.5 * phase * phase * decay
        return slip_ref, slope if c[C_FEEDFORWARD] > 0.5 else 0.0
    slip_ref = (x[X_SLIP_REF] + undershoot) * math.exp(-gamma * x[X_REFERENCE_RATE] * dt) \
        - undershoot
    slope = -gamma * (slip_ref + undershoot) if c[C_FEEDFORWARD] > 0.5 else 0.0
    return slip_ref, slope


@kernel
def _lock_up(c, x, slip, at_end, dt, enabled):
    """Lock-up, latched: the slip (rad/s) has stayed inside the band for ``C_LOCK_DWELL``
    s while ``at_end`` (the paper's law: at the end of the reference; a light disc touching
    the engine speed early while the driveline winds up is not a lock-up there). Returns
    whether the clutch is locked."""
    threshold = c[C_LOCK_SLIP_THRESHOLD]
    inside = enabled and abs(slip) < threshold and at_end
    x[X_LOCK_TIMER] = x[X_LOCK_TIMER] + dt if inside else 0.0
    if inside and x[X_LOCK_TIMER] >= c[C_LOCK_DWELL]:
        x[X_LOCKED] = 1.0
    return x[X_LOCKED] > 0.5


@kernel
def _no_kill_report(c, x, u, engine_speed, enabled):
    """Why the engine (speed in rad/s) runs below engine_speed_min while engaging
    (``U_NO_KILL_LIMIT``, ``NO_KILL_*``); 0 when it does not."""
    code = NO_KILL_NONE
    if enabled and x[X_LOCKED] < 0.5 and engine_speed < c[C_ENGINE_SPEED_MIN]:
        if u[U_ENGINE_TORQUE] >= c[C_ENGINE_TORQUE_MAX]:
            code = NO_KILL_ENGINE_LIMIT
        elif u[U_CLUTCH_TORQUE] <= 0.0:
            code = NO_KILL_CLUTCH_OPEN
        elif c[C_STALL_GUARD_HORIZON] <= 0.0:
            code = NO_KILL_OFF
        else:
            code = NO_KILL_RECOVERING
    x[X_NO_KILL_LIMIT] = code
    u[U_NO_KILL_LIMIT] = code


@kernel
def _observer_step(x, speed_slot, disturbance_slot, drift_slot, torque, inertia, bandwidth,
                   damping, ramp, measured, dt, estimate_disturbance):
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
        if estimate_disturbance:
            x[disturbance_slot] += dt * (x[drift_slot] + inertia * gain * w * w * error)
            x[drift_slot] += inertia * w * w * w * dt * error
    else:
        x[speed_slot] = predicted + 2.0 * damping * w * dt * error
        if estimate_disturbance:
            x[disturbance_slot] += inertia * w * w * dt * error


@kernel
def _lagged(value, command, lag, dt):
    """A first-order lag of ``lag`` s after ``dt`` s of a held ``command`` (exact)."""
    if lag <= 0.0:
        return command
    return command + (value - command) * math.exp(-dt / lag)


@kernel
def _terminal_torque(c, x):
    """The terminal phase's clutch torque (N*m) at ``X_TERMINAL_TIME``: from the start value
    and rate to ``X_HOLD_TORQUE`` in one mode period (cubic Hermite; with the default hold,
    T0 + R Tm / 2, the rate falls linearly), then the hold value."""
    period = c[C_MODE_PERIOD]
    if not period > 0.0 or x[X_TERMINAL_TIME] >= period:
        return x[X_HOLD_TORQUE]
    s = x[X_TERMINAL_TIME] / period
    return ((2.0 * s ** 3 - 3.0 * s ** 2 + 1.0) * x[X_HOLD_START]
            + (s ** 3 - 2.0 * s ** 2 + s) * period * x[X_HOLD_RATE]
            + (3.0 * s ** 2 - 2.0 * s ** 3) * x[X_HOLD_TORQUE])


@kernel
def _terminal_observer(c, x, slip_before, measured_slip, dt):
    """One update of the terminal phase's slip observer from the measured disc slip (rad/s;
    ``slip_before`` at the last sample): ds/dt = planned rate + e, e constant (everything the
    plan misses: torque errors, the clutch side's acceleration, lags), error dynamics
    s^2 + 2 zeta w s + w^2 with w = ``observer.terminal_bandwidth``; a late sample in steps
    of at most OBSERVER_STEP against the slip interpolated since the last one."""
    w = c[C_OBSERVER_TERMINAL_BANDWIDTH]
    gain = 2.0 * c[C_OBSERVER_DAMPING] * w
    steps = max(int(math.ceil(dt / OBSERVER_STEP - 1e-9)), 1)
    h = dt / steps
    for k in range(1, steps + 1):
        rate = x[X_TERMINAL_PLANNED_RATE] + x[X_TERMINAL_SLIP_ERROR]
        predicted = x[X_TERMINAL_SLIP] + h * rate
        # a closing slip sticks at zero, it does not run through it: the prediction is held
        # at zero (or where it is below it), and the error estimate is not learnt then (the
        # plan's closing rate cannot be met by a stuck disc)
        held = rate < 0.0 and predicted < min(x[X_TERMINAL_SLIP], 0.0)
        if held:
            predicted = min(x[X_TERMINAL_SLIP], 0.0)
        error = slip_before + (k / steps) * (measured_slip - slip_before) - predicted
        x[X_TERMINAL_SLIP] = predicted + gain * h * error
        if not held:
            x[X_TERMINAL_SLIP_ERROR] += w * w * h * error


@kernel
def _terminal_observer_start(x, slope, engine_error):
    """Start the slip observer on the filtered disc slip, moving as it is measured to (the
    plan: the reference's ``slope``, rad/s^2; the rest is the error), and the low-pass of the
    engine's torque error (N*m) on its present value."""
    x[X_TERMINAL_ENGINE_ERROR] = engine_error
    x[X_TERMINAL_SLIP] = x[X_LOCK_SLIP]
    x[X_TERMINAL_PLANNED_RATE] = slope
    x[X_TERMINAL_SLIP_ERROR] = x[X_LOCK_SLIP_RATE] - slope
    x[X_TERMINAL_OBSERVING] = 1.0


@kernel
def starting_sample(x):
    """The observer law has not taken a sample of this engagement yet."""
    return x[X_OBS_READY] < 0.5


@kernel
def _observer_law(c, x, u, dt, engine_speed, clutch_speed, wheel_speed):
    """The decoupling law on observer estimates (module docstring, "Disturbance observer")."""
    enabled = c[C_ENABLED] > 0.5
    je, j1 = c[C_ENGINE_INERTIA], c[C_REFLECTED_INERTIA]
    jt = je + j1
    ratio = c[C_RATIO]
    weight = c[C_CLUTCH_SIDE_WEIGHT]
    # terminal phase: as the slip reference closes below C_TERMINAL_SLIP the observers slow
    # down and the command filter lengthens (the errors change slowly there, and what the
    # sensors' noise does to the clutch torque at lock-up is the lurch)
    closing = 0.0
    if c[C_TERMINAL_SLIP] > 0.0 and not starting_sample(x):
        closing = min(max(1.0 - x[X_SLIP_REF] / c[C_TERMINAL_SLIP], 0.0), 1.0)
    engine_bw = c[C_OBSERVER_ENGINE_BANDWIDTH]
    driveline_bw = c[C_OBSERVER_DRIVELINE_BANDWIDTH]
    zeta = c[C_OBSERVER_DAMPING]
    drag_gain = c[C_ENGINE_DAMPING]
    # the clutch side's momentum over J_1, and the whole driveline's over J_e + J_1: the
    # internal spring torques cancel in both, so they obey the rigid models through the
    # driveline's modes (the driveline's also through lock-up: the clutch torque cancels)
    side_speed = weight * clutch_speed + (1.0 - weight) * ratio * wheel_speed
    driveline_speed = (je * engine_speed + j1 * side_speed) / jt
    locked_before = x[X_LOCKED] > 0.5
    starting = x[X_OBS_READY] < 0.5
    if starting:  # first sample of an engagement (or of this law)
        x[X_OBS_READY] = 1.0
        x[X_OBS_ENGINE_SPEED] = engine_speed
        x[X_OBS_DRIVELINE_SPEED] = driveline_speed
        x[X_PREV_ENGINE_SPEED] = engine_speed
        x[X_PREV_CLUTCH_SPEED] = clutch_speed
        x[X_PREV_DRIVELINE_SPEED] = driveline_speed
        x[X_OBS_ENGINE_DISTURBANCE] = 0.0
        x[X_OBS_DRIVELINE_DISTURBANCE] = 0.0
        x[X_OBS_ENGINE_DRIFT] = 0.0
        x[X_LOCK_SLIP] = engine_speed - clutch_speed
        x[X_OBS_ENGINE_INPUT] = u[U_ENGINE_TORQUE]
        x[X_OBS_CLUTCH_INPUT] = u[U_CLUTCH_TORQUE]
    elif dt > 0.0:
        # the actuators as the model has them: the commands held over the last period,
        # through the assumed lags; the mean torque of the period drives the predictions
        engine_before, clutch_before = x[X_OBS_ENGINE_INPUT], x[X_OBS_CLUTCH_INPUT]
        x[X_OBS_ENGINE_INPUT] = _lagged(engine_before, u[U_ENGINE_TORQUE],
                                        c[C_OBSERVER_ENGINE_LAG], dt)
        x[X_OBS_CLUTCH_INPUT] = _lagged(clutch_before, u[U_CLUTCH_TORQUE],
                                        c[C_OBSERVER_CLUTCH_LAG], dt)
        engine_mean = 0.5 * (engine_before + x[X_OBS_ENGINE_INPUT])
        clutch_mean = 0.5 * (clutch_before + x[X_OBS_CLUTCH_INPUT])
        side_before = (jt * x[X_OBS_DRIVELINE_SPEED] - je * x[X_OBS_ENGINE_SPEED]) / j1
        load_before = _load_torque(c, (x[X_OBS_DRIVELINE_SPEED] if locked_before
                                       else side_before) / ratio)
        drag_before = drag_gain * x[X_OBS_ENGINE_SPEED]
        # a late sample (realtime) is taken in steps of at most OBSERVER_STEP against the
        # speeds interpolated since the last one: the explicit update stays stable
        steps = max(int(math.ceil(dt / OBSERVER_STEP - 1e-9)), 1)
        h = dt / steps
        for k in range(1, steps + 1):
            share = k / steps
            engine_at = engine_speed if k == steps else x[X_PREV_ENGINE_SPEED] + share * (
                engine_speed - x[X_PREV_ENGINE_SPEED])
            driveline_at = driveline_speed if k == steps else x[X_PREV_DRIVELINE_SPEED] + \
                share * (driveline_speed - x[X_PREV_DRIVELINE_SPEED])
            _observer_step(x, X_OBS_DRIVELINE_SPEED, X_OBS_DRIVELINE_DISTURBANCE,
                           X_OBS_DRIVELINE_DISTURBANCE,
                           engine_mean - drag_before - load_before, jt, driveline_bw, zeta,
                           False, driveline_at, h, True)
            if locked_before:  # the engine is the rigid driveline now
                x[X_OBS_ENGINE_SPEED] = x[X_OBS_DRIVELINE_SPEED]
            else:
                _observer_step(x, X_OBS_ENGINE_SPEED, X_OBS_ENGINE_DISTURBANCE,
                               X_OBS_ENGINE_DRIFT, engine_mean - drag_before - clutch_mean, je,
                               engine_bw, zeta, c[C_OBSERVER_RAMP] > 0.5, engine_at, h, True)
        before = x[X_LOCK_SLIP]
        x[X_LOCK_SLIP] += dt / (c[C_OBSERVER_SLIP_FILTER] + dt) * (
            x[X_OBS_ENGINE_SPEED] - clutch_speed - x[X_LOCK_SLIP])
        x[X_LOCK_SLIP_RATE] += dt / (TERMINAL_LOOKAHEAD + dt) * (
            (x[X_LOCK_SLIP] - before) / dt - x[X_LOCK_SLIP_RATE])
    if engine_bw <= 0.0:  # observer off: the measurement, no estimate
        x[X_OBS_ENGINE_SPEED] = engine_speed
        x[X_OBS_ENGINE_DISTURBANCE] = 0.0
        x[X_OBS_ENGINE_DRIFT] = 0.0
    if driveline_bw <= 0.0:
        x[X_OBS_DRIVELINE_SPEED] = driveline_speed
        x[X_OBS_DRIVELINE_DISTURBANCE] = 0.0
    engine_est = x[X_OBS_ENGINE_SPEED]
    side_est = (jt * x[X_OBS_DRIVELINE_SPEED] - je * engine_est) / j1
    # the torque errors: d_e on the engine (a clutch torque error is seen here first: it is
    # the same torque), d_c = S - d_e on the clutch side, S on the whole driveline
    engine_error = x[X_OBS_ENGINE_DISTURBANCE]
    clutch_error = x[X_OBS_DRIVELINE_DISTURBANCE] - engine_error
    # the loop closes on the rigid slip (engine against the momentum speed: the first mode
    # is not fed back); lock-up is judged on the disc's slip, which sticks (X_LOCK_SLIP, or
    # in the terminal phase the slip observer's X_TERMINAL_SLIP)
    slip = engine_est - side_est

    slip_ref, slip_ref_slope = _slip_reference(c, x, dt)
    hold = max(c[C_ENGINE_SPEED_REFERENCE], c[C_ENGINE_SPEED_MIN])
    # an engagement that starts with little or negative slip (a rolling car, a restart)
    # first waits with the clutch open while the engine runs up to the clutch side plus
    # WAIT_SLIP_FACTOR terminal_slip; then it engages from there
    engage_from = WAIT_SLIP_FACTOR * c[C_TERMINAL_SLIP]
    if starting:
        x[X_ENGINE_REF] = hold
        x[X_WAITING] = 1.0 if x[X_SLIP_START] < engage_from else 0.0
    waiting = x[X_WAITING] > 0.5 and enabled
    if waiting:
        if x[X_LOCK_SLIP] >= engage_from:
            waiting = False
            x[X_WAITING] = 0.0
            x[X_SLIP_START] = x[X_LOCK_SLIP]
            x[X_REF_CLOCK] = 0.0
            slip_ref, slip_ref_slope = x[X_LOCK_SLIP], 0.0
            x[X_ENGINE_REF] = max(engine_est, hold)
            pid_reset(x, X_SLIP_PID)
        else:
            slip_ref, slip_ref_slope = x[X_LOCK_SLIP], 0.0
            x[X_ENGINE_REF] = max(hold, side_est + 1.5 * engage_from)
    # a disc that stays on the engine speed for the dwell has stuck, whatever the
    # reference says (errors may close the slip early: then lock-up is early, not undone)
    # in the terminal phase the slip observer judges it (its estimate is the quieter)
    observed = (x[X_TERMINAL] > 0.5 and not locked_before and not starting
                and c[C_OBSERVER_TERMINAL_BANDWIDTH] > 0.0)
    if not observed:
        x[X_TERMINAL_OBSERVING] = 0.0
    elif x[X_TERMINAL_OBSERVING] < 0.5:  # it starts mid-phase (a law switch, retuning)
        _terminal_observer_start(x, slip_ref_slope, x[X_OBS_ENGINE_DISTURBANCE])
    elif dt > 0.0:
        _terminal_observer(c, x, x[X_PREV_ENGINE_SPEED] - x[X_PREV_CLUTCH_SPEED],
                           engine_speed - clutch_speed, dt)
    engine_torque_before = u[U_ENGINE_TORQUE]
    locked = _lock_up(c, x, x[X_TERMINAL_SLIP] if observed else x[X_LOCK_SLIP], True, dt,
                      enabled and not waiting)
    if locked:  # one rigid driveline: its speed and its torque error
        engine_est = x[X_OBS_DRIVELINE_SPEED]
        engine_error = x[X_OBS_DRIVELINE_DISTURBANCE]
        clutch_error = 0.0
        if not locked_before:  # drive-away: the engine loop starts afresh at this speed
            x[X_ENGINE_REF] = max(engine_est, hold)
            pid_reset(x, X_ENGINE_PID)
        # the drive-away: the acceleration of lock-up, fading (the engine speed then holds)
        x[X_HOLD_ACCEL] *= math.exp(-dt / DRIVE_AWAY_FADE)
        x[X_ENGINE_REF] += x[X_HOLD_ACCEL] * dt
        engine_ref_rate = x[X_HOLD_ACCEL]
    else:
        engine_ref_rate = 0.0
    engine_ref = x[X_ENGINE_REF]
    terminal = x[X_TERMINAL] > 0.5 and not locked
    # the slip the loop closes: the rigid slip (mode-free) while the clutch closes it; the
    # disc's own, measured, once the engine does (the engine cannot excite the disc)
    if terminal:
        slip = (1.0 - closing) * slip + closing * x[X_LOCK_SLIP]

    v1 = pid_step(c, C_ENGINE_GAINS, x, X_ENGINE_PID, engine_ref - engine_est, dt,
                  engine_ref_rate)
    v2 = pid_step(c, C_SLIP_GAINS, x, X_SLIP_PID, slip_ref - slip, dt, slip_ref_slope)
    if terminal and observed:
        # the slip closes towards -undershoot at gamma_t from where it *is* (not from where
        # a clock says it should be): the rate at which it reaches zero is gamma_t
        # undershoot whatever went before; the observer's error estimate is made up
        v2 = (-x[X_TERMINAL_GAMMA] * (x[X_TERMINAL_SLIP] + c[C_SLIP_UNDERSHOOT])
              - x[X_TERMINAL_SLIP_ERROR])
    if locked:
        v2 = 0.0
    elif x[X_LOCK_TIMER] > 0.0:  # stuck, it seems: nothing may pull the slip open again
        v2 = min(v2, 0.0)
    load = _load_torque(c, (engine_est if locked else side_est) / ratio)
    drag = drag_gain * engine_est if c[C_ENGINE_DRAG_COMPENSATION] > 0.5 else 0.0
    # the estimated torque errors enter where the model's torques do
    load_eff = load - clutch_error
    drag_eff = drag - engine_error

    # no-kill guard on the estimated engine speed and acceleration (no differentiation)
    if locked_before:
        x[X_ENGINE_RATE] = (x[X_OBS_ENGINE_INPUT] - drag_gain * engine_est - load
                            + x[X_OBS_DRIVELINE_DISTURBANCE]) / jt
    else:
        x[X_ENGINE_RATE] = (x[X_OBS_ENGINE_INPUT] - drag_gain * engine_est
                            - x[X_OBS_CLUTCH_INPUT] + engine_error) / je
    x[X_PREV_ENGINE_SPEED] = engine_speed
    x[X_PREV_CLUTCH_SPEED] = clutch_speed
    x[X_PREV_DRIVELINE_SPEED] = driveline_speed
    deficit = _guard_deficit(c, x, engine_est, enabled)
    if waiting:
        demand = 0.0
    elif terminal:
        # the clutch's torque goes from its value and rate at the start of the terminal
        # phase to the hold value with a rate falling linearly over one period of the first
        # driveline mode (that ramp of the rate does not excite the mode), then holds (the
        # no-kill guard still cuts it in _clutch_limits)
        x[X_TERMINAL_TIME] += dt
        demand = _terminal_torque(c, x)
    else:
        demand = load_eff + j1 * (v1 - v2)
        # engine priority at its minimum torque too: an engine stronger than it is told
        # (at its minimum and still too fast) is held by the clutch, which closes the slip
        demand = max(demand, c[C_ENGINE_TORQUE_MIN] - drag_eff - je * v1)
    if x[X_LOCK_TIMER] > 0.0 and not locked:  # stuck, it seems: do not let it break free
        demand = max(demand, x[X_CAPACITY])
    limited = _clutch_limits(c, x, demand, v1, drag_eff, deficit, dt, enabled)
    at_floor = (demand < 0.0 and x[X_SLIP_REF] < 0.5 * x[X_SLIP_START]
                and x[X_LOCK_TIMER] <= 0.0)
    # the disc's slip (measured) would be inside the terminal range soon: it runs ahead
    closing_fast = (x[X_LOCK_SLIP] + TERMINAL_LOOKAHEAD * min(x[X_LOCK_SLIP_RATE], 0.0)
                    < c[C_TERMINAL_SLIP] and x[X_SLIP_REF] < 0.5 * x[X_SLIP_START])
    entering = (enabled and not locked and not waiting and not x[X_TERMINAL] > 0.5
                and dt > 0.0
                and (x[X_SLIP_REF] < c[C_TERMINAL_SLIP] or closing_fast or at_floor))
    if entering:
        # the terminal phase begins (also early, at the clutch's floor once the slip is
        # half closed: a clutch stronger than it is told cannot close the slip gently): the
        # clutch settles and holds, at least at T_L + J_1 drive_away; the engine closes the
        # slip
        x[X_TERMINAL] = 1.0
        x[X_TERMINAL_TIME] = 0.0
        x[X_HOLD_START] = x[X_CLUTCH_FILTER_2]
        x[X_HOLD_RATE] = (x[X_CLUTCH_FILTER_1] - x[X_CLUTCH_FILTER_2]) / max(
            c[C_CLUTCH_COMMAND_FILTER], dt)
        x[X_HOLD_LOAD] = load_eff
        # the hold: where the torque's rate, falling linearly over the mode period, ends,
        # kept to a clutch-side acceleration within [HOLD_ACCEL_MIN, HOLD_ACCEL_MAX] times
        # drive_away (the engine and the car go on at it after lock-up, fading)
        drive_away = c[C_DRIVE_AWAY_ACCELERATION]
        x[X_HOLD_TORQUE] = max(min(x[X_HOLD_START] + 0.5 * x[X_HOLD_RATE] * c[C_MODE_PERIOD],
                                   load_eff + HOLD_ACCEL_MAX * j1 * drive_away),
                               load_eff + HOLD_ACCEL_MIN * j1 * drive_away, 0.0)
        x[X_HOLD_ACCEL] = (x[X_HOLD_TORQUE] - load_eff) / j1
        # from here the reference is (s + delta) exp(-gamma_t t) - delta with the rate
        # gamma_t that continues its slope (at most gamma)
        x[X_TERMINAL_GAMMA] = min(max(-slip_ref_slope / max(slip_ref + c[C_SLIP_UNDERSHOOT],
                                                            1e-6), 0.1), c[C_GAMMA])
        limited = _terminal_torque(c, x)
        x[X_CAPACITY] = limited
        if c[C_OBSERVER_TERMINAL_BANDWIDTH] > 0.0:
            _terminal_observer_start(x, slip_ref_slope, engine_error)
    # two low-pass stages: no step of the command reaches the light disc (J_c on the damper);
    # the terminal phase's torque is smooth by construction and goes out as it is
    if starting or not dt > 0.0 or (x[X_TERMINAL] > 0.5 and not locked):
        x[X_CLUTCH_FILTER_1] = limited
        x[X_CLUTCH_FILTER_2] = limited
    else:
        share = dt / (c[C_CLUTCH_COMMAND_FILTER] + dt)
        x[X_CLUTCH_FILTER_1] += share * (limited - x[X_CLUTCH_FILTER_1])
        x[X_CLUTCH_FILTER_2] += share * (x[X_CLUTCH_FILTER_1] - x[X_CLUTCH_FILTER_2])
    clutch_torque = x[X_CLUTCH_FILTER_2] if enabled else 0.0
    # the engine's acceleration: its own loop's (v1), or, in the terminal phase, the clutch
    # side's (as planned: no noise) plus v2, so that d(slip)/dt = v2
    terminal = x[X_TERMINAL] > 0.5 and not locked and enabled
    if terminal:
        side_rate = (clutch_torque - x[X_HOLD_LOAD]) / j1
        v1 = v2 + side_rate
    else:
        side_rate = (limited - load_eff) / j1
    if terminal and observed:
        # the engine's torque error low-passed: its observer's noise would be the engine's
        # torque, and the slip rate at lock-up; the slip observer makes up the lag
        x[X_TERMINAL_ENGINE_ERROR] += dt / (c[C_OBSERVER_TERMINAL_ENGINE_FILTER] + dt) * (
            engine_error - x[X_TERMINAL_ENGINE_ERROR])
        drag_eff = drag - x[X_TERMINAL_ENGINE_ERROR]
    engine_torque, v1_applied = _engine_torque(c, x, clutch_torque, load_eff, v1, drag_eff)
    # bumpless: the engine torque does not step at lock-up, where its law changes (the laws'
    # views of the load differ, by 2-7 N*m in the box; a lock-up declared on a disc still
    # slipping a little must not grab it); the step fades
    if not dt > 0.0:  # nothing to carry over at an engagement's first sample
        x[X_ENGINE_STEP] = 0.0
    elif locked and not locked_before:
        x[X_ENGINE_STEP] = engine_torque_before - engine_torque
    else:
        x[X_ENGINE_STEP] *= math.exp(-dt / ENGINE_STEP_FADE)
    engine_torque = min(max(engine_torque + x[X_ENGINE_STEP], c[C_ENGINE_TORQUE_MIN]),
                        c[C_ENGINE_TORQUE_MAX])
    if locked:  # the engine loop is told the acceleration the torque sent gives
        v1_applied = (engine_torque - drag_eff - load_eff) / jt
    if terminal and abs(v1_applied - v1) > 1e-9:
        # the engine at a torque limit cannot close the slip alone: the clutch's hold
        # moves (time constant HOLD_ADAPT) by the torque that makes up the missing slip rate
        reduced = je * j1 / jt
        x[X_HOLD_TORQUE] += dt / HOLD_ADAPT * reduced * (v1_applied - v1)
        x[X_HOLD_TORQUE] = max(x[X_HOLD_TORQUE], 0.0)

    # anti-windup and governor on what the limits left (the filter is a delay, not a limit)
    slipping = enabled and not locked
    v2_applied = v1_applied - side_rate
    if terminal:  # what the slip observer's model expects next, through the engine's lag
        x[X_TERMINAL_PLANNED_RATE] = _lagged(x[X_TERMINAL_PLANNED_RATE], v2_applied,
                                             c[C_OBSERVER_ENGINE_LAG], dt)
    if not terminal:
        pid_track(c, C_ENGINE_GAINS, x, X_ENGINE_PID, v1_applied)
    if slipping:
        pid_track(c, C_SLIP_GAINS, x, X_SLIP_PID, v2_applied)
    # the reference waits only for a clutch held back (rise rate, engine priority, guard):
    # a clutch at its floor closes the slip faster than asked, not slower
    if slipping and not terminal and demand - limited > 1e-9 and v2 < -1e-9:
        x[X_REFERENCE_RATE] = min(max(v2_applied / v2, 0.0), 1.0)
    else:
        x[X_REFERENCE_RATE] = 1.0
    _write_command(x, u, engine_torque, clutch_torque, slip_ref, engine_ref, v1, v2)
    u[U_ENGINE_DISTURBANCE] = engine_error
    u[U_CLUTCH_DISTURBANCE] = clutch_error
    _no_kill_report(c, x, u, engine_est, enabled)


@kernel
def control_rig(time, engine_speed, clutch_speed, wheel_speed, c, x, u):
    """One control step of one rig: speeds (rad/s) measured at ``time`` (s); parameters
    ``c``, state ``x`` (updated) and command ``u`` (written) are its rows (layout above).
    Returns True when the sample was used, False when refused or ignored (``u`` unchanged)."""
    if not (np.isfinite(time) and abs(engine_speed) <= MAX_SPEED
            and abs(clutch_speed) <= MAX_SPEED and abs(wheel_speed) <= MAX_SPEED):
        x[X_REJECTED] += 1.0  # NaN, inf, or a glitch no rig has (its observers would blow up)
        return False
    if x[X_STARTED] < 0.5:  # a new engagement starts from the measured slip
        x[X_STARTED] = 1.0
        x[X_PREV_TIME] = time
        x[X_SLIP_REF] = engine_speed - clutch_speed
        x[X_SLIP_START] = engine_speed - clutch_speed
        x[X_PREV_ENGINE_SPEED] = engine_speed
        x[X_PREV_CLUTCH_SPEED] = clutch_speed
        dt = 0.0
    else:
        dt = time - x[X_PREV_TIME]
        if not dt > 0.0:
            x[X_IGNORED] += 1.0
            return False
    x[X_PREV_TIME] = time
    if c[C_LAW] == LAW_DISTURBANCE_OBSERVER:
        _observer_law(c, x, u, dt, engine_speed, clutch_speed, wheel_speed)
    else:
        x[X_OBS_READY] = 0.0  # a later switch to the observer law starts it afresh
        x[X_TERMINAL_OBSERVING] = 0.0
        _decoupling_law(c, x, u, dt, engine_speed, clutch_speed, wheel_speed)
    return True


@kernel
def control_batch(time, speeds, c, x, u):
    """``control_rig`` for every rig: ``speeds`` (N, N_MEASURED) in rad/s at ``time`` (s)."""
    for r in range(speeds.shape[0]):
        control_rig(time, speeds[r, M_ENGINE_SPEED], speeds[r, M_CLUTCH_SPEED],
                    speeds[r, M_WHEEL_SPEED], c[r], x[r], u[r])


@kernel
def control_reset_batch(x, u):
    for r in range(x.shape[0]):
        control_reset(x[r], u[r])


# the cached kernels bake in pid.py's code and both files' layout constants
stamp_module_kernels(globals(), ("clutch_controller.pid", "clutch_msgs_config.vehicle",
                                 "clutch_msgs_config.interface"))


def clutch_side_model(vehicle: VehicleParams) -> tuple[np.ndarray, np.ndarray]:
    """The slipping clutch side of SPEC §2 linearised, (A, B) (states: disc speed, damper
    twist, gearbox speed, driveshaft twist, wheel speed; input: the clutch torque, N*m)."""
    v = vehicle
    jw = v.mass * v.wheel_radius ** 2 + v.wheel_inertia
    jc, jg, k1, c1, k2, c2, i = (v.clutch_inertia, v.gearbox_inertia, v.damper_stiffness,
                                 v.damper_damping, v.driveshaft_stiffness,
                                 v.driveshaft_damping, v.ratio)
    a = np.array([
        [-c1 / jc, -k1 / jc, c1 / jc, 0.0, 0.0],
        [1.0, 0.0, -1.0, 0.0, 0.0],
        [c1 / jg, k1 / jg, -(c1 + c2 / i ** 2) / jg, -k2 / (i * jg), c2 / (i * jg)],
        [0.0, 0.0, 1.0 / i, 0.0, -1.0],
        [0.0, 0.0, c2 / (i * jw), k2 / jw, -c2 / jw]])
    return a, np.array([1.0 / jc, 0.0, 0.0, 0.0, 0.0])


def first_mode_period(vehicle: VehicleParams) -> float:
    """Period (s) of the first mode of the slipping driveline of SPEC §2 (the clutch side,
    the clutch torque an input), from the eigenvalues of its linearisation
    (7.38 Hz, 0.136 s with the defaults)."""
    a, _ = clutch_side_model(vehicle)
    modes = [abs(e.imag) for e in np.linalg.eigvals(a) if abs(e.imag) > 1e-9]
    return float(2.0 * np.pi / min(modes)) if modes else 0.0


@dataclass(frozen=True)
class Settings:
    """Reference and limit settings (fields may be (N,) arrays for a batch)."""

    gamma: Any = 5.0                      # 1/s
    feedforward: Any = True
    engine_speed_reference: Any = 100.0   # rad/s
    engine_speed_min: Any = 90.0          # rad/s
    engine_drag_compensation: Any = True
    lock_slip_threshold: Any = 0.3        # rad/s
    clamp_rate: Any = 500.0               # N*m/s
    clutch_rate_max: Any = 120.0          # N*m/s, rise rate of the capacity while slipping
    stall_guard_horizon: Any = 0.1        # s, 0: off
    enabled: Any = True
    law: Any = "decoupling"               # one of CONTROL_LAWS
    undershoot: Any = 0.0                 # rad/s, the slip reference decays towards -this
    lock_dwell: Any = 0.0                 # s inside the lock band before lock-up
    observer_engine_bandwidth: Any = 20.0  # rad/s (disturbance_observer law)
    observer_driveline_bandwidth: Any = 5.0  # rad/s
    observer_damping: Any = 0.7           # 1
    observer_slip_filter: Any = 0.01      # s
    clutch_command_filter: Any = 0.0      # s
    reference_shape: Any = "exponential"  # one of REFERENCE_SHAPES
    observer_engine_lag: Any = 0.0        # s
    observer_clutch_lag: Any = 0.0        # s
    observer_ramp: Any = False            # estimate the disturbances' rates too
    drive_away_acceleration: Any = 0.0    # rad/s^2
    terminal_slip: Any = 0.0              # rad/s (0: no terminal phase)
    observer_terminal_bandwidth: Any = 0.0  # rad/s (0: the terminal phase's PI on the slip)
    observer_terminal_engine_filter: Any = 0.05  # s

    @classmethod
    def from_values(cls, values: Mapping[str, Any]) -> Settings:
        keys = {"gamma": "slip_reference.gamma", "feedforward": "slip_reference.feedforward",
                "undershoot": "slip_reference.undershoot",
                "observer_engine_bandwidth": "observer.engine_bandwidth",
                "observer_driveline_bandwidth": "observer.driveline_bandwidth",
                "observer_damping": "observer.damping",
                "observer_slip_filter": "observer.slip_filter",
                "clutch_command_filter": "observer.clutch_command_filter",
                "reference_shape": "slip_reference.shape",
                "observer_engine_lag": "observer.engine_lag",
                "observer_clutch_lag": "observer.clutch_lag",
                "observer_ramp": "observer.ramp",
                "terminal_slip": "observer.terminal_slip",
                "observer_terminal_bandwidth": "observer.terminal_bandwidth",
                "observer_terminal_engine_filter": "observer.terminal_engine_filter"}
        kwargs = {}
        for name in cls.__dataclass_fields__:
            key = keys.get(name, name)
            if key in values:
                kwargs[name] = values[key]
        return cls(**kwargs)

    def validate(self) -> str | None:
        """Why these settings are unusable, or None when they are fine."""
        for name, choices in _CHOICES.items():
            value = getattr(self, name)
            given = [value] if isinstance(value, str) else list(np.ravel(value))
            unknown = [v for v in given if v not in choices]
            if unknown:
                return f"{name} must be one of {', '.join(choices)}, got {unknown[0]!r}"
        return None

    def as_columns(self, size: int) -> dict[int, float | np.ndarray]:
        """{C_* column: a number (every rig) or (size,) values}."""
        out = {}
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name in _CHOICES:
                names = [value] if isinstance(value, str) else list(np.ravel(value))
                value = [_CHOICES[f.name].index(name) for name in names]
            # a number stays one (assigning it broadcasts; np.broadcast_to costs ~5 us a
            # field, most of a controller's construction)
            out[_SETTING_COLUMNS[f.name]] = (
                float(value) if isinstance(value, int | float)
                else np.broadcast_to(np.asarray(value, dtype=float), (size,)))
        return out


_CHOICES = {"law": CONTROL_LAWS, "reference_shape": REFERENCE_SHAPES}
_SETTING_COLUMNS = {
    "gamma": C_GAMMA, "feedforward": C_FEEDFORWARD,
    "engine_speed_reference": C_ENGINE_SPEED_REFERENCE, "engine_speed_min": C_ENGINE_SPEED_MIN,
    "engine_drag_compensation": C_ENGINE_DRAG_COMPENSATION,
    "lock_slip_threshold": C_LOCK_SLIP_THRESHOLD, "clamp_rate": C_CLAMP_RATE,
    "clutch_rate_max": C_CLUTCH_RATE_MAX, "stall_guard_horizon": C_STALL_GUARD_HORIZON,
    "enabled": C_ENABLED, "law": C_LAW, "undershoot": C_SLIP_UNDERSHOOT,
    "lock_dwell": C_LOCK_DWELL, "observer_engine_bandwidth": C_OBSERVER_ENGINE_BANDWIDTH,
    "observer_driveline_bandwidth": C_OBSERVER_DRIVELINE_BANDWIDTH,
    "observer_damping": C_OBSERVER_DAMPING, "observer_slip_filter": C_OBSERVER_SLIP_FILTER,
    "clutch_command_filter": C_CLUTCH_COMMAND_FILTER, "reference_shape": C_REFERENCE_SHAPE,
    "observer_engine_lag": C_OBSERVER_ENGINE_LAG,
    "observer_clutch_lag": C_OBSERVER_CLUTCH_LAG, "observer_ramp": C_OBSERVER_RAMP,
    "drive_away_acceleration": C_DRIVE_AWAY_ACCELERATION, "terminal_slip": C_TERMINAL_SLIP,
    "observer_terminal_bandwidth": C_OBSERVER_TERMINAL_BANDWIDTH,
    "observer_terminal_engine_filter": C_OBSERVER_TERMINAL_ENGINE_FILTER,
}


@dataclass(slots=True)
class Command:
    """One control step's output (arrays of the batch shape; a fresh copy every step)."""

    engine_torque: np.ndarray      # N*m
    clutch_torque: np.ndarray      # N*m, capacity demand >= 0
    slip_speed_ref: np.ndarray     # rad/s
    engine_speed_ref: np.ndarray   # rad/s
    v1: np.ndarray                 # rad/s^2
    v2: np.ndarray                 # rad/s^2
    locked: np.ndarray             # bool
    engine_disturbance: np.ndarray  # N*m, estimated engine-side torque error (observer law)
    clutch_disturbance: np.ndarray  # N*m, estimated clutch-side torque error (observer law)
    no_kill_limit: np.ndarray      # int code into NO_KILL_REASONS (0: engine not below min)


class DecouplingController:
    """Engine- and slip-speed loops decoupled through the rigid driveline model; a batch of
    independent rigs (one per vehicle) stepped by the compiled ``control_batch``."""

    def __init__(
        self,
        vehicles: VehicleParams | Sequence[VehicleParams],
        settings: Settings,
        engine_gains: Gains,
        slip_gains: Gains,
        *,
        batch: int = 1,
    ) -> None:
        if isinstance(vehicles, VehicleParams):
            vehicles = [vehicles] * batch
        vehicles = list(vehicles)
        n = len(vehicles)
        self.shape = (n,)
        self.params = np.zeros((n, N_CONTROL_PARAMS))
        self.state = np.zeros((n, N_CONTROL_STATE))
        self.commands = np.zeros((n, N_CONTROL_OUT))
        self._speeds = np.zeros((n, N_MEASURED))
        for column, name in enumerate(MODEL_FIELDS):
            self.params[:, column] = stacked(vehicles, name)
        self.params[:, C_CLUTCH_SIDE_WEIGHT] = [
            (v.clutch_inertia + v.gearbox_inertia) / v.reflected_inertia for v in vehicles]
        self.params[:, C_MODE_PERIOD] = [first_mode_period(v) for v in vehicles]
        self._road = {name: stacked(vehicles, name) for name in ROAD_FIELDS}
        self.settings = settings
        self.engine_pid = Pid(engine_gains, self.shape,
                              storage=(self.params, C_ENGINE_GAINS, self.state, X_ENGINE_PID))
        self.slip_pid = Pid(slip_gains, self.shape,
                            storage=(self.params, C_SLIP_GAINS, self.state, X_SLIP_PID))
        self.reset()
        # compile (or load from numba's cache) the step now rather than at the first sample
        control_batch(0.0, self._speeds[:0], self.params[:0], self.state[:0], self.commands[:0])

    @property
    def settings(self) -> Settings:
        return self._settings

    @settings.setter
    def settings(self, settings: Settings) -> None:
        """New settings act at the next step (the engagement state is kept)."""
        reason = settings.validate()
        if reason:
            raise ValueError(reason)
        for column, values in settings.as_columns(self.shape[0]).items():
            self.params[:, column] = values
        self._settings = settings

    def reset(self) -> None:
        """Forget the engagement: the next step starts a new one from the measured slip."""
        control_reset_batch(self.state, self.commands)
        self.last: Command | None = None

    def set_gains(self, engine_gains: Gains | None = None,
                  slip_gains: Gains | None = None) -> None:
        """New gains act at the next step; the stored integral terms are kept (bumpless)."""
        if engine_gains is not None:
            self.engine_pid.set_gains(engine_gains)
        if slip_gains is not None:
            self.slip_pid.set_gains(slip_gains)

    def load_torque(self, wheel_speed) -> np.ndarray:
        """T_L: road load reflected to the clutch (N*m) at wheel speed (rad/s)."""
        return road_load(wheel_speed, **self._road) / self.params[:, C_RATIO]

    def step(self, time: float, engine_speed, clutch_speed, wheel_speed) -> Command:
        """Commands from speeds (rad/s, scalars or (N,) arrays) measured at ``time`` (s); see
        the module docstring for refused and ignored samples."""
        speeds = self._speeds
        speeds[:, M_ENGINE_SPEED] = engine_speed
        speeds[:, M_CLUTCH_SPEED] = clutch_speed
        speeds[:, M_WHEEL_SPEED] = wheel_speed
        control_batch(float(time), speeds, self.params, self.state, self.commands)
        u = self.commands.T.copy()  # one copy; the fields are rows of it
        self.last = Command(
            engine_torque=u[U_ENGINE_TORQUE], clutch_torque=u[U_CLUTCH_TORQUE],
            slip_speed_ref=u[U_SLIP_REF], engine_speed_ref=u[U_ENGINE_REF], v1=u[U_V1],
            v2=u[U_V2], locked=u[U_LOCKED] > 0.5,
            engine_disturbance=u[U_ENGINE_DISTURBANCE],
            clutch_disturbance=u[U_CLUTCH_DISTURBANCE],
            no_kill_limit=u[U_NO_KILL_LIMIT].astype(int))
        return self.last

    def _flag(self, column: int) -> np.ndarray:
        return self.state[:, column] > 0.5

    @property
    def locked(self) -> np.ndarray:
        """Lock-up declared (bool per rig)."""
        return self._flag(X_LOCKED)

    @property
    def stall_guard(self) -> np.ndarray:
        """The no-kill guard acted in the last step (bool per rig)."""
        return self._flag(X_STALL_GUARD)

    @property
    def capacity(self) -> np.ndarray:
        """Last clutch capacity command, N*m."""
        return self.state[:, X_CAPACITY].copy()

    @property
    def slip_ref(self) -> np.ndarray:
        return self.state[:, X_SLIP_REF].copy()

    @property
    def rejected(self) -> int:
        """Samples refused for a non-finite time or speed (all rigs)."""
        return int(self.state[:, X_REJECTED].sum())

    @property
    def ignored(self) -> int:
        """Samples ignored because their time did not advance (all rigs)."""
        return int(self.state[:, X_IGNORED].sum())

    @property
    def pid_rejected(self) -> int:
        """Non-finite inputs refused by the two loops."""
        return int(self.state[:, X_ENGINE_PID + PID_REJECTED].sum()
                   + self.state[:, X_SLIP_PID + PID_REJECTED].sum())
