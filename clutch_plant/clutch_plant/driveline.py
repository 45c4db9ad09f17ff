"""Driveline plant of SPEC §2: four inertias, two compliances, Karnopp stick-slip clutch,
with the realistic clutch and engine of SPEC §4a (friction curve, plate temperature, actuator
dynamics, actuator-side model mismatch).

No ROS imports. The numerical core is one numba-compiled kernel that advances a *batch* of
independent rigs by one control period with a fixed RK4 step; the plant node runs a batch of
one, the sweep runs thousands (the same source compiled with threads). With
``NUMBA_DISABLE_JIT=1`` the same code runs interpreted: the tests' scalar reference.

States per rig (twists, not absolute angles), SI units, integrated by RK4 (layout ``X``):
    engine_speed      omega_e             rad/s
    clutch_speed      omega_c             rad/s
    gearbox_speed     omega_g             rad/s
    wheel_speed       omega_w             rad/s
    plate_temperature T                   degC, C_th dT/dt = |T_cl slip| - (T - T_amb)/R_th
    damper_twist      phi_c - phi_g       rad
    shaft_twist       phi_g / i - phi_w   rad

Actuators (once per integration step, before it; exact for a first-order lag):
- engine: the demand T_d (limited to [T_min, T_max]) becomes the target
  (1 + engine_torque_error) T_d + actuator_offset.engine, limited to [T_min, T_max]; the
  produced torque follows it with the time constant engine.torque_lag + faults.actuator_lag.
  A stalled engine produces nothing.
- clutch: the commanded capacity plus actuator_offset.clutch, limited to [0, T_cap,max], is
  the target; the applied capacity follows it with the time constant clutch.actuator_lag +
  faults.actuator_lag, its change limited to the rise / fall rates (0: no limit).
  Each step uses the actuators' values at its midpoint; with no lag they equal the targets.

Friction. The capacity is the controller's belief mu_nominal F_n r n with mu_nominal = mu_k;
the clutch transmits with the actual coefficient
    mu(slip, T) = (1 + friction_error) [mu_k + (mu_s - mu_k) exp(-(|slip|/omega_s)^2)
                                        + sigma |slip|] (1 + alpha_T (T - T_0)),  >= 0
with mu_s = friction_ratio * mu_k, i.e. T_cl = T_cap mu(slip, T) / mu_k while slipping, and
the static capacity mu(0, T) / mu_k * T_cap (= friction_ratio * T_cap with the defaults).
omega_s = 0 drops the Stribeck term while slipping (mu steps from mu_s to mu_k at breakaway,
the classic Karnopp clutch). With the defaults (sigma = alpha_T = errors = 0) the factor is
exactly 1: the model of SPEC §2.

Karnopp clutch, decided once per integration step (so RK4 never sees the switch):
- stuck: T_cl = T_stick = (J_c T_e' + J_e T_1) / (J_e + J_c), T_e' = T_e - b_e omega_e;
  it stays stuck while |T_stick| <= the static capacity, else it breaks free. A break during
  a stuck step (|T_stick| above the static capacity at its end) is located inside it, linear
  in the excess g = |T_stick| - static capacity between the step's ends: the step is redone,
  stuck up to theta dt, theta = g_start / (g_start - g_end), and slipping after it (two RK4
  steps, neither across the switch). A break at a command change acts at the step start.
- slipping: T_cl = T_cap mu/mu_k sign(slip); inside the band |slip| < DV the direction is
  sign(T_stick) (the side it is about to slip to), or sign(slip) once a clutch that broke free
  has slipped.
- a slipping clutch sticks, if |T_stick| <= the static capacity, when its slip changed sign
  during the last step, or when |slip| < DV -- except after a breakaway: a clutch that broke
  free sticks again only by a sign change of its slip, or after it has left the band once. So
  a breakaway is final until the slip really comes back: it cannot flicker while the slip is
  still inside the band (the transmitted torque drops from the static to the kinetic level at
  the break, so the torque balance alone would let it re-stick at once). On sticking the two
  speeds are merged with momentum conserved, so the stuck state carries no residual slip.
  The rule is applied at each step's start and once more at the period's end (with that
  period's torques), so a sample whose slip entered the band is published stuck, not one
  sample late.
- ``slip_rate_at_lock`` (rad/s^2): when the clutch sticks, (slip before the merge - slip at
  the start of the step) / dt, the mean d(slip)/dt of the last slipping integration step (of
  its slipping part, (1 - theta) dt, if the clutch broke free inside that very step); NaN
  until the clutch has stuck once after a reset (or if it sticks on the very first step).
Engine: T_e saturated to [T_min, T_max]; below the stall speed the engine stalls (latched,
no torque); it cannot turn backwards (omega_e >= 0).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import make_dataclass

import numpy as np
from numba import njit, prange

from clutch_msgs_config.interface import STATE_FIELDS, state_labels_from
from clutch_msgs_config.numba_cache import stamp_module_kernels
from clutch_msgs_config.params import integration_step_reason
from clutch_msgs_config.schema import kernel_layout, layout_size
from clutch_msgs_config.vehicle import (
    KERNEL_LAYOUT,
    N_KERNEL_PARAMS,
    PlantParams,
    VehicleParams,
    kernel_parameters,
    road_load_terms,
    road_load_torque,
)

# The kernel's vectors per rig, SI units: the state integrated by RK4 (the published speeds
# and plate temperature of interface.STATE_FIELDS, then the two twists), the status (the
# published flags and lock-up slip rate, then the stick-slip bookkeeping and the actuators'
# states) and the output (the published torques and friction coefficient)
X = kernel_layout("PlantState", (
    *state_labels_from("state"),
    "damper_twist",       # rad, phi_c - phi_g
    "shaft_twist",        # rad, phi_g / i - phi_w
))
STATUS = kernel_layout("PlantStatus", (
    *state_labels_from("status"),
    "last_slip",          # rad/s, slip at the start of the last step (of its slipping part)
    "broke_free",         # flag: set at a breakaway, cleared once the slip leaves the band
    #                       or the clutch sticks
    "engine_applied",     # N*m, produced engine torque (the engine actuator's state)
    "capacity_applied",   # N*m, applied capacity (the clutch actuator's state)
    "slip_span",          # s the last step slipped
))
OUT = kernel_layout("PlantOutput", state_labels_from("output"))
N_STATES, N_STATUS, N_OUT = layout_size(X), layout_size(STATUS), layout_size(OUT)
P = KERNEL_LAYOUT  # the rig's parameter vector (clutch_msgs_config.vehicle.KERNEL_FIELDS)
N_PARAMS = N_KERNEL_PARAMS
# the one road-load formula, compiled into the derivatives as if written there (numba inlines
# it before LLVM sees it)
_road_load_terms = njit(_nrt=False, inline="always", error_model="numpy")(road_load_terms)
_road_load_torque = njit(_nrt=False, inline="always", error_model="numpy")(road_load_torque)


@njit(cache=True, _nrt=False, error_model="numpy")
def _thermal_factor(temperature, p):
    return 1.0 + p[P.fade_coefficient] * (temperature - p[P.reference_temperature])


@njit(cache=True, _nrt=False, error_model="numpy")
def _kinetic_factor(abs_slip, temperature, p):
    """mu(slip, T) / mu_k while slipping (exactly 1 with the default parameters)."""
    mu_k = p[P.mu_kinetic]
    mu = mu_k + p[P.friction_slope] * abs_slip
    if p[P.stribeck_speed] > 0.0:
        mu += (p[P.friction_ratio] - 1.0) * mu_k * np.exp(-(abs_slip / p[P.stribeck_speed]) ** 2)
    mu *= _thermal_factor(temperature, p)
    return max(mu, 0.0) * (1.0 + p[P.friction_error]) / mu_k


@njit(cache=True, _nrt=False, error_model="numpy")
def _static_factor(temperature, p):
    """mu(0, T) / mu_k: the static capacity over the commanded one (friction_ratio by
    default)."""
    return (p[P.friction_ratio] * max(_thermal_factor(temperature, p), 0.0)
            * (1.0 + p[P.friction_error]))


@njit(cache=True, _nrt=False, error_model="numpy")
def _constants(p):
    """The rig's constant factors, computed once per period: 1/J_w and ``road_load_terms``,
    then the reciprocals 1/J_e, 1/J_c, 1/J_g, 1/i, 1/v_band (of the road load's terms), 1/R_th,
    1/C_th, 1/(J_e + J_c): the derivatives multiply by them (a division has several times a
    multiplication's latency)."""
    je, jc = p[P.engine_inertia], p[P.clutch_inertia]
    weight, rolling, climbing, drag, inv_band = _road_load_terms(
        p[P.mass], p[P.rolling_resistance], p[P.road_grade], p[P.rolling_speed_band],
        p[P.air_density], p[P.drag_area])
    return (1.0 / (p[P.mass] * p[P.wheel_radius] ** 2 + p[P.wheel_inertia]), weight, rolling,
            climbing, drag, 1.0 / je, 1.0 / jc, 1.0 / p[P.gearbox_inertia], 1.0 / p[P.ratio],
            inv_band, 1.0 / p[P.thermal_resistance], 1.0 / p[P.thermal_capacity],
            1.0 / (je + jc))


@njit(cache=True, _nrt=False, error_model="numpy")
def _derivatives(x, p, constants, engine_torque, capacity, stuck, direction, dx):
    """Time derivatives of one rig's state for a fixed clutch mode; returns T_cl (N*m).
    ``constants`` is ``_constants(p)``."""
    je, jc = p[P.engine_inertia], p[P.clutch_inertia]
    (inv_jw, weight, rolling, climbing, drag, inv_je, inv_jc, inv_jg, inv_ratio, inv_band,
     inv_rth, inv_cth, inv_locked) = constants
    t1 = p[P.damper_stiffness] * x[X.damper_twist] + p[P.damper_damping] * (
        x[X.clutch_speed] - x[X.gearbox_speed])
    shaft_rate = x[X.gearbox_speed] * inv_ratio - x[X.wheel_speed]
    tw = p[P.driveshaft_stiffness] * x[X.shaft_twist] + p[P.driveshaft_damping] * shaft_rate
    road = _road_load_torque(x[X.wheel_speed], p[P.wheel_radius], weight, rolling, climbing,
                             drag, inv_band)
    te_net = engine_torque - p[P.engine_damping] * x[X.engine_speed]
    slip = x[X.engine_speed] - x[X.clutch_speed]
    if stuck:
        tcl = (jc * te_net + je * t1) * inv_locked
        heat = 0.0
    else:
        tcl = capacity * _kinetic_factor(abs(slip), x[X.plate_temperature], p) * direction
        heat = abs(tcl * slip)
    dx[X.engine_speed] = (te_net - tcl) * inv_je
    dx[X.clutch_speed] = (tcl - t1) * inv_jc
    dx[X.damper_twist] = x[X.clutch_speed] - x[X.gearbox_speed]
    dx[X.gearbox_speed] = (t1 - tw * inv_ratio) * inv_jg
    dx[X.shaft_twist] = shaft_rate
    dx[X.wheel_speed] = (tw - road) * inv_jw
    dx[X.plate_temperature] = (heat - (x[X.plate_temperature] - p[P.ambient_temperature])
                               * inv_rth) * inv_cth
    return tcl


@njit(cache=True, _nrt=False, error_model="numpy")
def _stick_torque(x, p, engine_torque):
    je, jc = p[P.engine_inertia], p[P.clutch_inertia]
    t1 = p[P.damper_stiffness] * x[X.damper_twist] + p[P.damper_damping] * (
        x[X.clutch_speed] - x[X.gearbox_speed])
    return ((jc * (engine_torque - p[P.engine_damping] * x[X.engine_speed]) + je * t1)
            * (1.0 / (je + jc)))


@njit(cache=True, _nrt=False, error_model="numpy")
def _sign(value):
    return 1.0 if value > 0.0 else (-1.0 if value < 0.0 else 0.0)


@njit(cache=True, _nrt=False, error_model="numpy")
def _direction(slip, t_stick, broke_free, band):
    """Sign of the slipping friction torque on the clutch disc."""
    if abs(slip) >= band or (broke_free and slip != 0.0):
        return _sign(slip)
    return _sign(t_stick)


@njit(cache=True, _nrt=False, error_model="numpy")
def _lag_decay(time_constant, dt):
    """exp(-dt / time_constant); 0 for no lag."""
    return np.exp(-dt / time_constant) if time_constant > 0.0 else 0.0


@njit(cache=True, _nrt=False, error_model="numpy")
def _follow(value, target, decay, rise, fall):
    """A first-order lag (decay = exp(-dt/tau)) towards ``target``, its change limited to
    [-fall, rise] (N*m per step); exactly ``target`` when neither acts."""
    step = target - value
    change = min(max(step * (1.0 - decay), -fall), rise)
    return target if change == step else value + change


@njit(cache=True, _nrt=False, error_model="numpy")
def _rk4(xr, p, constants, engine_torque, capacity, stuck, direction, h, k1, k2, k3, k4, tmp):
    """One classical Runge-Kutta step of ``h`` seconds in a fixed clutch mode (in place)."""
    _derivatives(xr, p, constants, engine_torque, capacity, stuck, direction, k1)
    for i in range(N_STATES):
        tmp[i] = xr[i] + 0.5 * h * k1[i]
    _derivatives(tmp, p, constants, engine_torque, capacity, stuck, direction, k2)
    for i in range(N_STATES):
        tmp[i] = xr[i] + 0.5 * h * k2[i]
    _derivatives(tmp, p, constants, engine_torque, capacity, stuck, direction, k3)
    for i in range(N_STATES):
        tmp[i] = xr[i] + h * k3[i]
    _derivatives(tmp, p, constants, engine_torque, capacity, stuck, direction, k4)
    for i in range(N_STATES):
        xr[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])


N_SCRATCH = 6  # rows of the scratch array of ``advance_rig_into`` (RK4 stages, copies)


@njit(cache=True)
def advance_rig(xr, status_r, demand_cmd, capacity_cmd, p, dt, substeps, out_r):
    """Advance one rig by ``substeps`` RK4 steps of ``dt`` seconds (compiled; callable from
    other compiled code, e.g. a whole offline run).

    xr (N_STATES,), status_r (N_STATUS,) and out_r (N_OUT,) are updated in place (start them
    from ``Driveline.reset``); the commands (N*m: engine torque demand, clutch capacity) are
    held over the period (zero-order hold); p is the rig's parameter vector
    (``KERNEL_FIELDS`` order). Non-finite commands are treated as 0 N*m (the node refuses
    them before they get here).
    """
    advance_rig_into(xr, status_r, demand_cmd, capacity_cmd, p, dt, substeps, out_r,
                     np.empty((N_SCRATCH, N_STATES)))


@njit(cache=True, _nrt=False, error_model="numpy")
def _try_stick(xr, status_r, p, t_stick, static_capacity):
    """The stick rule of a slipping clutch (module docstring); on sticking the speeds are
    merged (momentum conserved) and the slip rate at lock-up is recorded. True if stuck."""
    slip = xr[X.engine_speed] - xr[X.clutch_speed]
    band = p[P.stick_band]
    if abs(slip) >= band:
        status_r[STATUS.broke_free] = 0.0
    crossed = slip * status_r[STATUS.last_slip] < 0.0
    may_stick = crossed or (abs(slip) < band and status_r[STATUS.broke_free] < 0.5)
    if not (may_stick and abs(t_stick) <= static_capacity):
        return False
    status_r[STATUS.slip_rate_at_lock] = ((slip - status_r[STATUS.last_slip])
                                          / status_r[STATUS.slip_span])
    status_r[STATUS.broke_free] = 0.0
    je, jc = p[P.engine_inertia], p[P.clutch_inertia]
    common = (je * xr[X.engine_speed] + jc * xr[X.clutch_speed]) / (je + jc)
    xr[X.engine_speed] = common
    xr[X.clutch_speed] = common
    return True


@njit(cache=True, _nrt=False, error_model="numpy")
def advance_rig_into(xr, status_r, demand_cmd, capacity_cmd, p, dt, substeps, out_r,
                     scratch):
    """``advance_rig`` with its working memory passed in: ``scratch`` (N_SCRATCH, N_STATES),
    any contents. A loop over many periods (the offline closed loop) allocates it once."""
    if (xr.shape[0] != N_STATES or status_r.shape[0] != N_STATUS or out_r.shape[0] != N_OUT
            or p.shape[0] != N_PARAMS or scratch.shape[0] < N_SCRATCH
            or scratch.shape[1] != N_STATES):
        # compiled code reads past a short array without a word: refuse older layouts
        raise ValueError("advance_rig: arrays must have N_STATES, N_STATUS, N_OUT and "
                         "len(KERNEL_FIELDS) entries (build them with Driveline)")
    k1 = scratch[0]
    k2 = scratch[1]
    k3 = scratch[2]
    k4 = scratch[3]
    tmp = scratch[4]
    start = scratch[5]
    capacity_target = capacity_cmd
    if not np.isfinite(capacity_target):
        capacity_target = 0.0
    capacity_target = min(max(capacity_target, 0.0), p[P.clutch_torque_max])
    demand = demand_cmd
    if not np.isfinite(demand):
        demand = 0.0
    demand = min(max(demand, p[P.engine_torque_min]), p[P.engine_torque_max])
    engine_target = (1.0 + p[P.engine_torque_error]) * demand + p[P.engine_torque_offset]
    engine_target = min(max(engine_target, p[P.engine_torque_min]), p[P.engine_torque_max])
    capacity_target = min(max(capacity_target + p[P.clutch_torque_offset], 0.0),
                          p[P.clutch_torque_max])
    engine_decay = _lag_decay(p[P.engine_torque_lag] + p[P.actuator_lag], dt)
    engine_half = _lag_decay(p[P.engine_torque_lag] + p[P.actuator_lag], 0.5 * dt)
    clutch_decay = _lag_decay(p[P.clutch_actuator_lag] + p[P.actuator_lag], dt)
    clutch_half = _lag_decay(p[P.clutch_actuator_lag] + p[P.actuator_lag], 0.5 * dt)
    rise = p[P.clutch_rise_rate] * dt if p[P.clutch_rise_rate] > 0.0 else np.inf
    fall = p[P.clutch_fall_rate] * dt if p[P.clutch_fall_rate] > 0.0 else np.inf
    band = p[P.stick_band]
    constants = _constants(p)
    for _ in range(substeps):
        if status_r[STATUS.engine_stalled] > 0.5:
            engine_torque = 0.0
            status_r[STATUS.engine_applied] = 0.0
        else:
            produced = status_r[STATUS.engine_applied]
            engine_torque = _follow(produced, engine_target, engine_half, np.inf, np.inf)
            status_r[STATUS.engine_applied] = _follow(produced, engine_target, engine_decay, np.inf,
                                               np.inf)
        applied = status_r[STATUS.capacity_applied]
        capacity = _follow(applied, capacity_target, clutch_half, 0.5 * rise, 0.5 * fall)
        status_r[STATUS.capacity_applied] = _follow(applied, capacity_target, clutch_decay, rise,
                                             fall)
        t_stick = _stick_torque(xr, p, engine_torque)
        static_capacity = capacity * _static_factor(xr[X.plate_temperature], p)
        stuck = status_r[STATUS.clutch_stuck] > 0.5
        if stuck:
            if abs(t_stick) > static_capacity:
                stuck = False
                status_r[STATUS.broke_free] = 1.0
        else:
            stuck = _try_stick(xr, status_r, p, t_stick, static_capacity)
        slip = xr[X.engine_speed] - xr[X.clutch_speed]
        direction = _direction(slip, t_stick, status_r[STATUS.broke_free] > 0.5, band)
        status_r[STATUS.clutch_stuck] = 1.0 if stuck else 0.0
        status_r[STATUS.last_slip] = slip
        status_r[STATUS.slip_span] = dt
        if stuck:
            for i in range(N_STATES):
                start[i] = xr[i]
            _rk4(xr, p, constants, engine_torque, capacity, stuck, direction, dt, k1, k2, k3, k4,
                 tmp)
            xr[X.clutch_speed] = xr[X.engine_speed]  # exact in theory; remove round-off drift
            excess = (abs(_stick_torque(xr, p, engine_torque))
                      - capacity * _static_factor(xr[X.plate_temperature], p))
            if excess > 0.0:
                # it broke free during this step: locate the instant (linear in the excess
                # of |T_stick| over the static capacity), stick up to it, slip after it
                theta = (abs(t_stick) - static_capacity) / (abs(t_stick) - static_capacity
                                                            - excess)
                for i in range(N_STATES):
                    xr[i] = start[i]
                _rk4(xr, p, constants, engine_torque, capacity, stuck, direction, theta * dt,
                     k1, k2, k3, k4, tmp)
                xr[X.clutch_speed] = xr[X.engine_speed]
                direction = _sign(_stick_torque(xr, p, engine_torque))
                _rk4(xr, p, constants, engine_torque, capacity, not stuck, direction,
                     (1.0 - theta) * dt, k1, k2, k3, k4, tmp)
                status_r[STATUS.clutch_stuck] = 0.0
                status_r[STATUS.broke_free] = 1.0
                # last_slip stays 0: the slip at the break
                status_r[STATUS.slip_span] = (1.0 - theta) * dt
        else:
            _rk4(xr, p, constants, engine_torque, capacity, stuck, direction, dt, k1, k2, k3, k4,
                 tmp)
        xr[X.engine_speed] = max(xr[X.engine_speed], 0.0)  # the engine cannot turn backwards
        if xr[X.engine_speed] < p[P.engine_stall_speed]:
            status_r[STATUS.engine_stalled] = 1.0
    if status_r[STATUS.engine_stalled] > 0.5:
        status_r[STATUS.engine_applied] = 0.0
    engine_torque = status_r[STATUS.engine_applied]
    capacity = status_r[STATUS.capacity_applied]
    stuck = status_r[STATUS.clutch_stuck] > 0.5
    if not stuck:
        # the sample at the period's end obeys the stick rule too (with this period's
        # torques): a clutch whose slip entered the band in the last step is published
        # stuck, not one sample late
        stuck = _try_stick(xr, status_r, p, _stick_torque(xr, p, engine_torque),
                           capacity * _static_factor(xr[X.plate_temperature], p))
        status_r[STATUS.clutch_stuck] = 1.0 if stuck else 0.0
    slip = xr[X.engine_speed] - xr[X.clutch_speed]
    direction = _direction(slip, _stick_torque(xr, p, engine_torque),
                           status_r[STATUS.broke_free] > 0.5, band)
    out_r[OUT.clutch_torque] = _derivatives(xr, p, constants, engine_torque, capacity, stuck,
                                            direction, k1)
    out_r[OUT.wheel_torque] = (p[P.driveshaft_stiffness] * xr[X.shaft_twist]
                               + p[P.driveshaft_damping] * (xr[X.gearbox_speed] / p[P.ratio]
                                                            - xr[X.wheel_speed]))
    out_r[OUT.engine_torque] = engine_torque
    out_r[OUT.clutch_capacity] = capacity
    factor = _static_factor(xr[X.plate_temperature], p) if stuck else \
        _kinetic_factor(abs(slip), xr[X.plate_temperature], p)
    out_r[OUT.friction_coefficient] = p[P.mu_kinetic] * factor


# two compilations: serial for the node's batch of one, threaded for sweeps. Two functions,
# not one source compiled twice: numba's cache keys an entry by the function and its
# signature, not by its options, so the two would load each other's machine code
@njit(cache=True)
def advance(x, status, engine_cmd, capacity_cmd, params, dt, substeps, out):
    """Advance every rig of the batch by one control period (``advance_rig`` per rig).

    x (N, N_STATES), status (N, N_STATUS), out (N, N_OUT) are updated in place;
    engine_cmd, capacity_cmd (N,) in N*m; params (N, len(KERNEL_FIELDS)).
    """
    scratch = np.empty((N_SCRATCH, N_STATES))
    for r in range(x.shape[0]):
        advance_rig_into(x[r], status[r], engine_cmd[r], capacity_cmd[r], params[r], dt,
                         substeps, out[r], scratch)


@njit(cache=True, parallel=True)
def advance_parallel(x, status, engine_cmd, capacity_cmd, params, dt, substeps, out):
    """``advance`` with the rigs spread over numba's threads."""
    for r in prange(x.shape[0]):
        advance_rig(x[r], status[r], engine_cmd[r], capacity_cmd[r], params[r], dt, substeps,
                    out[r])
PARALLEL_FROM = 64  # rigs in a batch from which the threaded kernel pays off
# the modules the compiled kernels bake in: this one, the layouts' slots (vehicle.py's
# parameters from params.py, the interface's state columns, schema.kernel_layout's
# numbering) and vehicle.py's road load
PLANT_SOURCES = ("clutch_plant.driveline", "clutch_msgs_config.vehicle",
                 "clutch_msgs_config.params", "clutch_msgs_config.interface",
                 "clutch_msgs_config.schema")
stamp_module_kernels(globals(), PLANT_SOURCES[1:])


# One plant sample (SI units, temperature in degC): the columns of interface.STATE_FIELDS
# but the node's own (seq, commands_stale), flags as bools
SAMPLE_FIELDS = tuple(f for f in STATE_FIELDS if f.source != "node")
Sample = make_dataclass("Sample", [(f.label, bool if f.unit == "bool" else float)
                                   for f in SAMPLE_FIELDS], frozen=True)
Sample.__module__ = __name__
Sample.__doc__ = ("One plant sample (SI units, temperature in degC): the columns of "
                  "interface.STATE_FIELDS but the node's own (seq, commands_stale).")
# where ``Driveline.sample`` reads a field: its slot in the rig's state, output and status
# vectors laid end to end (one list per sample); a derived field is computed from that list
_OFFSETS = {"state": 0, "output": N_STATES, "status": N_STATES + N_OUT}
_LAYOUTS = {"state": X, "output": OUT, "status": STATUS}
_DERIVED = {"slip_speed": lambda flat: flat[X.engine_speed] - flat[X.clutch_speed]}
_PLAIN, _FLAG, _DERIVED_FIELD = 0, 1, 2


def _reading(field) -> tuple[int, int, Callable | None]:
    """(kind, slot, function) of one sample field for ``Driveline.sample``."""
    if field.source == "derived":
        return _DERIVED_FIELD, -1, _DERIVED[field.label]
    slot = _OFFSETS[field.source] + getattr(_LAYOUTS[field.source], field.label)
    return (_FLAG if field.unit == "bool" else _PLAIN), slot, None


_SAMPLE_READINGS = tuple(_reading(f) for f in SAMPLE_FIELDS if f.source != "time")


def _per_rig(value, n: int, what: str) -> list:
    """A single object for every rig of a batch, or one per rig."""
    items = list(value) if isinstance(value, Sequence) and not isinstance(value, str) \
        else [value] * n
    if len(items) != n:
        raise ValueError(f"{len(items)} {what} for a batch of {n} rigs")
    return items


class Driveline:
    """A batch of driveline rigs advanced in fixed control periods.

    ``vehicles`` is one VehicleParams (a batch of ``batch`` identical rigs) or a sequence of
    them (one rig each); ``plant`` likewise one PlantParams for every rig or one per rig
    (default: ``PlantParams()``, the SPEC §2 clutch and engine). Speeds are in rad/s, torques
    in N*m, time in s, temperatures in degC. ``Driveline.from_values`` builds one from
    plant-node parameter values, as the node, the offline simulator and the sweep do.
    """

    def __init__(
        self,
        vehicles: VehicleParams | Sequence[VehicleParams],
        *,
        control_period: float = 1e-3,
        integration_step: float = 2.5e-4,
        initial_engine_speed: float | np.ndarray = 100.0,
        initial_vehicle_speed: float | np.ndarray = 0.0,
        batch: int = 1,
        plant: PlantParams | Sequence[PlantParams] | None = None,
    ) -> None:
        if isinstance(vehicles, VehicleParams):
            vehicles = [vehicles] * batch
        self.vehicles = list(vehicles)
        reason = integration_step_reason(control_period, integration_step)
        if reason:
            raise ValueError(reason)
        self.control_period = control_period
        self.integration_step = integration_step
        self.substeps = int(round(control_period / integration_step))
        n = len(self.vehicles)
        self.plants = _per_rig(plant if plant is not None else PlantParams(), n,
                               "plant parameter sets")
        self.params = np.array([kernel_parameters(v, pp)
                                for v, pp in zip(self.vehicles, self.plants, strict=True)])
        self.x = np.zeros((n, N_STATES))
        self.status = np.zeros((n, N_STATUS))
        self.out = np.zeros((n, N_OUT))
        self.periods = 0
        self.reset(initial_engine_speed, initial_vehicle_speed)

    @classmethod
    def from_values(cls, values: Mapping | Sequence[Mapping]) -> Driveline:
        """Rigs from validated plant-node parameter values (one mapping, or one per rig):
        ``vehicle.*``, ``clutch.*``, ``engine.*``, the actuator ``faults.*``,
        ``control_rate``, ``integration_step`` and the initial speeds."""
        rigs = [values] if isinstance(values, Mapping) else list(values)
        if not rigs:
            raise ValueError("no rigs")
        for key in ("control_rate", "integration_step"):
            if any(v[key] != rigs[0][key] for v in rigs):
                raise ValueError(f"{key} must be the same for every rig of a batch")
        return cls([VehicleParams.from_values(v) for v in rigs],
                   control_period=1.0 / float(rigs[0]["control_rate"]),
                   integration_step=float(rigs[0]["integration_step"]),
                   initial_engine_speed=np.array([float(v["initial_engine_speed"])
                                                  for v in rigs]),
                   initial_vehicle_speed=np.array([float(v["initial_vehicle_speed"])
                                                   for v in rigs]),
                   plant=[PlantParams.from_values(v) for v in rigs])

    def set_values(self, values: Mapping, rig: int | None = None) -> None:
        """Apply changed plant-node parameter values (the live ``faults.*``) from the next
        period on, to one rig or (None) to every rig. The vehicle stays as built."""
        rigs = range(self.size) if rig is None else (rig,)
        for r in rigs:
            self.plants[r] = PlantParams.from_values(values)
            self.params[r] = kernel_parameters(self.vehicles[r], self.plants[r])

    @property
    def size(self) -> int:
        return self.x.shape[0]

    @property
    def time(self) -> float:
        return self.periods * self.control_period

    def reset(self, engine_speed: float | np.ndarray = 100.0,
              vehicle_speed: float | np.ndarray = 0.0) -> None:
        """Engine at ``engine_speed`` (rad/s), clutch open, vehicle rolling at ``vehicle_speed``
        (m/s) with the driveline twisted to carry its road load, plates at their initial
        temperature, actuators at rest (no torque, no capacity)."""
        self.periods = 0
        self.status[:] = 0.0
        self.status[:, STATUS.last_slip] = np.nan  # no step taken yet
        self.status[:, STATUS.slip_rate_at_lock] = np.nan  # not stuck yet
        self.status[:, STATUS.slip_span] = np.nan
        self.out[:] = 0.0
        for r, v in enumerate(self.vehicles):
            wheel = float(np.broadcast_to(vehicle_speed, (self.size,))[r]) / v.wheel_radius
            shaft_torque = float(v.road_load_torque(wheel))
            xr = self.x[r]
            xr[X.engine_speed] = float(np.broadcast_to(engine_speed, (self.size,))[r])
            xr[X.clutch_speed] = xr[X.gearbox_speed] = wheel * v.ratio
            xr[X.damper_twist] = shaft_torque / v.ratio / v.damper_stiffness
            xr[X.shaft_twist] = shaft_torque / v.driveshaft_stiffness
            xr[X.wheel_speed] = wheel
            xr[X.plate_temperature] = self.plants[r].initial_temperature
            self.out[r, OUT.wheel_torque] = shaft_torque
            slip = xr[X.engine_speed] - xr[X.clutch_speed]
            self.out[r, OUT.friction_coefficient] = self.params[r, P.mu_kinetic] * (
                _kinetic_factor(abs(slip), xr[X.plate_temperature], self.params[r]))

    def step(self, engine_torque, clutch_capacity, *, kernel=None) -> None:
        """Hold the commands (N*m, scalars or (N,) arrays) for one control period."""
        n = self.size
        if kernel is None:
            kernel = advance_parallel if n >= PARALLEL_FROM else advance
        # fresh writable arrays: numba is slow to take a read-only broadcast view
        te = np.empty(n)
        te[:] = engine_torque
        tc = np.empty(n)
        tc[:] = clutch_capacity
        kernel(self.x, self.status, te, tc, self.params, self.integration_step,
               self.substeps, self.out)
        self.periods += 1

    # --- views on the batch (arrays of shape (N,))
    @property
    def engine_speed(self) -> np.ndarray:
        return self.x[:, X.engine_speed]

    @property
    def clutch_speed(self) -> np.ndarray:
        return self.x[:, X.clutch_speed]

    @property
    def gearbox_speed(self) -> np.ndarray:
        return self.x[:, X.gearbox_speed]

    @property
    def wheel_speed(self) -> np.ndarray:
        return self.x[:, X.wheel_speed]

    @property
    def slip_speed(self) -> np.ndarray:
        return self.x[:, X.engine_speed] - self.x[:, X.clutch_speed]

    @property
    def plate_temperature(self) -> np.ndarray:
        """Lumped plate temperature, degC."""
        return self.x[:, X.plate_temperature]

    @property
    def clutch_torque(self) -> np.ndarray:
        return self.out[:, OUT.clutch_torque]

    @property
    def wheel_torque(self) -> np.ndarray:
        return self.out[:, OUT.wheel_torque]

    @property
    def engine_torque(self) -> np.ndarray:
        """Torque the engine produces (after its lag, errors and limits), N*m."""
        return self.out[:, OUT.engine_torque]

    @property
    def clutch_capacity(self) -> np.ndarray:
        """Capacity the actuator applies (after its dynamics and offset), N*m at mu_k."""
        return self.out[:, OUT.clutch_capacity]

    @property
    def friction_coefficient(self) -> np.ndarray:
        """Actual friction coefficient at the current slip and temperature (the static one
        while stuck)."""
        return self.out[:, OUT.friction_coefficient]

    @property
    def slip_rate_at_lock(self) -> np.ndarray:
        """d(slip)/dt of the last slipping step before the clutch last stuck, rad/s^2."""
        return self.status[:, STATUS.slip_rate_at_lock]

    @property
    def stuck(self) -> np.ndarray:
        return self.status[:, STATUS.clutch_stuck] > 0.5

    @property
    def stalled(self) -> np.ndarray:
        return self.status[:, STATUS.engine_stalled] > 0.5

    def sample(self, rig: int = 0) -> Sample:
        """The published quantities of one rig."""
        flat = self.x[rig].tolist() + self.out[rig].tolist() + self.status[rig].tolist()
        return Sample(self.time, *[flat[slot] if kind == _PLAIN else flat[slot] > 0.5
                                   if kind == _FLAG else derive(flat)
                                   for kind, slot, derive in _SAMPLE_READINGS])
