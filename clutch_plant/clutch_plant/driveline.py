"""Driveline plant of SPEC §2: four inertias, two compliances, Karnopp stick-slip clutch,
with the realistic clutch and engine of SPEC §4a (friction curve, plate temperature, actuator
dynamics, actuator-side model mismatch).

No ROS imports. The numerical core is one numba-compiled kernel that advances a *batch* of
independent rigs by one control period with a fixed RK4 step; the plant node runs a batch of
one, the sweep runs thousands (the same source compiled with threads). With
``NUMBA_DISABLE_JIT=1`` the same code runs interpreted: the tests' scalar reference.

States per rig (twists, not absolute angles), SI units, integrated by RK4:
    0 engine_speed      omega_e             rad/s
    1 clutch_speed      omega_c             rad/s
    2 damper_twist      phi_c - phi_g       rad
    3 gearbox_speed     omega_g             rad/s
    4 shaft_twist       phi_g / i - phi_w   rad
    5 wheel_speed       omega_w             rad/s
    6 plate_temperature T                   degC, C_th dT/dt = |T_cl slip| - (T - T_amb)/R_th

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

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from numba import njit, prange

from clutch_msgs_config.numba_cache import stamp_module_kernels
from clutch_msgs_config.vehicle import (
    GRAVITY,
    KERNEL_FIELDS,
    PlantParams,
    VehicleParams,
    kernel_parameters,
)

N_STATES = 7
ENGINE, CLUTCH, DAMPER, GEARBOX, SHAFT, WHEEL, TEMPERATURE = range(N_STATES)
# status columns: stuck flag, stalled flag, slip at the start of the last step (of its
# slipping part), broke-free flag (set at a breakaway, cleared once the slip leaves the band
# or the clutch sticks), slip rate of the last slipping step before the clutch last stuck,
# produced engine torque and applied capacity (the actuators' states), the time the last
# step slipped (s)
N_STATUS = 8
(STUCK, STALLED, LAST_SLIP, BROKE_FREE, SLIP_RATE_AT_LOCK, ENGINE_APPLIED,
 CAPACITY_APPLIED, SLIP_SPAN) = range(N_STATUS)
# output columns: transmitted clutch torque, wheel torque, produced engine torque, applied
# capacity, actual friction coefficient
N_OUT = 5
OUT_CLUTCH_TORQUE, OUT_WHEEL_TORQUE, OUT_ENGINE_TORQUE, OUT_CAPACITY, OUT_FRICTION = \
    range(N_OUT)

N_PARAMS = len(KERNEL_FIELDS)
_P = {name: i for i, name in enumerate(KERNEL_FIELDS)}
(P_JE, P_JC, P_JG, P_BE, P_K1, P_C1, P_RATIO, P_K2, P_C2, P_MASS, P_RW, P_JWHEEL, P_CRR,
 P_CDA, P_RHO, P_GRADE, P_VBAND, P_MURATIO, P_DV, P_TCLMAX, P_TEMAX, P_TEMIN,
 P_STALL, P_MUK, P_WS, P_SIGMA, P_FADE, P_TREF, P_CTH, P_RTH, P_TAMB, P_TINIT, P_ENGLAG,
 P_CLLAG, P_RISE, P_FALL, P_FAULTLAG, P_ENGOFF, P_CLOFF, P_ENGERR,
 P_FRICERR) = (_P[n] for n in KERNEL_FIELDS)


@njit(cache=True, _nrt=False)
def _thermal_factor(temperature, p):
    return 1.0 + p[P_FADE] * (temperature - p[P_TREF])


@njit(cache=True, _nrt=False)
def _kinetic_factor(abs_slip, temperature, p):
    """mu(slip, T) / mu_k while slipping (exactly 1 with the default parameters)."""
    mu_k = p[P_MUK]
    mu = mu_k + p[P_SIGMA] * abs_slip
    if p[P_WS] > 0.0:
        mu += (p[P_MURATIO] - 1.0) * mu_k * np.exp(-(abs_slip / p[P_WS]) ** 2)
    mu *= _thermal_factor(temperature, p)
    return max(mu, 0.0) * (1.0 + p[P_FRICERR]) / mu_k


@njit(cache=True, _nrt=False)
def _static_factor(temperature, p):
    """mu(0, T) / mu_k: the static capacity over the commanded one (friction_ratio by
    default)."""
    return p[P_MURATIO] * max(_thermal_factor(temperature, p), 0.0) * (1.0 + p[P_FRICERR])


@njit(cache=True, _nrt=False)
def _road_terms(p):
    """The rig's constant factors, computed once per period: (1/J_w, m g,
    c_rr cos(theta), sin(theta), rho C_d A / 2) of the road load, then the reciprocals
    1/J_e, 1/J_c, 1/J_g, 1/i, 1/v_band, 1/R_th, 1/C_th, 1/(J_e + J_c). The derivatives
    multiply by them instead of dividing 13 times per evaluation (a division has several
    times a multiplication's latency): the sweep's kernel took 9-16 % less CPU (2.08 ->
    1.75-1.90 ms a 3 s launch, one core); results move by round-off only."""
    return (1.0 / (p[P_MASS] * p[P_RW] ** 2 + p[P_JWHEEL]), p[P_MASS] * GRAVITY,
            p[P_CRR] * np.cos(p[P_GRADE]), np.sin(p[P_GRADE]), 0.5 * p[P_RHO] * p[P_CDA],
            1.0 / p[P_JE], 1.0 / p[P_JC], 1.0 / p[P_JG], 1.0 / p[P_RATIO], 1.0 / p[P_VBAND],
            1.0 / p[P_RTH], 1.0 / p[P_CTH], 1.0 / (p[P_JE] + p[P_JC]))


@njit(cache=True, _nrt=False)
def _derivatives(x, p, road_terms, engine_torque, capacity, stuck, direction, dx):
    """Time derivatives of one rig's state for a fixed clutch mode; returns T_cl (N*m).
    ``road_terms`` is ``_road_terms(p)``."""
    je, jc = p[P_JE], p[P_JC]
    inv_jw, weight, rolling, climbing, drag, inv_je, inv_jc, inv_jg, inv_ratio, inv_vband, \
        inv_rth, inv_cth, inv_locked = road_terms
    t1 = p[P_K1] * x[DAMPER] + p[P_C1] * (x[CLUTCH] - x[GEARBOX])
    shaft_rate = x[GEARBOX] * inv_ratio - x[WHEEL]
    tw = p[P_K2] * x[SHAFT] + p[P_C2] * shaft_rate
    speed = p[P_RW] * x[WHEEL]
    road = p[P_RW] * (weight * (rolling * np.tanh(speed * inv_vband) + climbing)
                      + drag * speed * abs(speed))
    te_net = engine_torque - p[P_BE] * x[ENGINE]
    slip = x[ENGINE] - x[CLUTCH]
    if stuck:
        tcl = (jc * te_net + je * t1) * inv_locked
        heat = 0.0
    else:
        tcl = capacity * _kinetic_factor(abs(slip), x[TEMPERATURE], p) * direction
        heat = abs(tcl * slip)
    dx[ENGINE] = (te_net - tcl) * inv_je
    dx[CLUTCH] = (tcl - t1) * inv_jc
    dx[DAMPER] = x[CLUTCH] - x[GEARBOX]
    dx[GEARBOX] = (t1 - tw * inv_ratio) * inv_jg
    dx[SHAFT] = shaft_rate
    dx[WHEEL] = (tw - road) * inv_jw
    dx[TEMPERATURE] = (heat - (x[TEMPERATURE] - p[P_TAMB]) * inv_rth) * inv_cth
    return tcl


@njit(cache=True, _nrt=False)
def _stick_torque(x, p, engine_torque):
    je, jc = p[P_JE], p[P_JC]
    t1 = p[P_K1] * x[DAMPER] + p[P_C1] * (x[CLUTCH] - x[GEARBOX])
    return (jc * (engine_torque - p[P_BE] * x[ENGINE]) + je * t1) * (1.0 / (je + jc))


@njit(cache=True, _nrt=False)
def _sign(value):
    return 1.0 if value > 0.0 else (-1.0 if value < 0.0 else 0.0)


@njit(cache=True, _nrt=False)
def _direction(slip, t_stick, broke_free, band):
    """Sign of the slipping friction torque on the clutch disc."""
    if abs(slip) >= band or (broke_free and slip != 0.0):
        return _sign(slip)
    return _sign(t_stick)


@njit(cache=True, _nrt=False)
def _lag_decay(time_constant, dt):
    """exp(-dt / time_constant); 0 for no lag."""
    return np.exp(-dt / time_constant) if time_constant > 0.0 else 0.0


@njit(cache=True, _nrt=False)
def _follow(value, target, decay, rise, fall):
    """A first-order lag (decay = exp(-dt/tau)) towards ``target``, its change limited to
    [-fall, rise] (N*m per step); exactly ``target`` when neither acts."""
    step = target - value
    change = min(max(step * (1.0 - decay), -fall), rise)
    return target if change == step else value + change


@njit(cache=True, _nrt=False)
def _rk4(xr, p, road, engine_torque, capacity, stuck, direction, h, k1, k2, k3, k4, tmp):
    """One classical Runge-Kutta step of ``h`` seconds in a fixed clutch mode (in place)."""
    _derivatives(xr, p, road, engine_torque, capacity, stuck, direction, k1)
    for i in range(N_STATES):
        tmp[i] = xr[i] + 0.5 * h * k1[i]
    _derivatives(tmp, p, road, engine_torque, capacity, stuck, direction, k2)
    for i in range(N_STATES):
        tmp[i] = xr[i] + 0.5 * h * k2[i]
    _derivatives(tmp, p, road, engine_torque, capacity, stuck, direction, k3)
    for i in range(N_STATES):
        tmp[i] = xr[i] + h * k3[i]
    _derivatives(tmp, p, road, engine_torque, capacity, stuck, direction, k4)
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


@njit(cache=True, _nrt=False)
def _try_stick(xr, status_r, p, t_stick, static_capacity):
    """The stick rule of a slipping clutch (module docstring); on sticking the speeds are
    merged (momentum conserved) and the slip rate at lock-up is recorded. True if stuck."""
    slip = xr[ENGINE] - xr[CLUTCH]
    band = p[P_DV]
    if abs(slip) >= band:
        status_r[BROKE_FREE] = 0.0
    crossed = slip * status_r[LAST_SLIP] < 0.0
    may_stick = crossed or (abs(slip) < band and status_r[BROKE_FREE] < 0.5)
    if not (may_stick and abs(t_stick) <= static_capacity):
        return False
    status_r[SLIP_RATE_AT_LOCK] = (slip - status_r[LAST_SLIP]) / status_r[SLIP_SPAN]
    status_r[BROKE_FREE] = 0.0
    je, jc = p[P_JE], p[P_JC]
    common = (je * xr[ENGINE] + jc * xr[CLUTCH]) / (je + jc)
    xr[ENGINE] = common
    xr[CLUTCH] = common
    return True


@njit(cache=True, _nrt=False)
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
    capacity_target = min(max(capacity_target, 0.0), p[P_TCLMAX])
    demand = demand_cmd
    if not np.isfinite(demand):
        demand = 0.0
    demand = min(max(demand, p[P_TEMIN]), p[P_TEMAX])
    engine_target = (1.0 + p[P_ENGERR]) * demand + p[P_ENGOFF]
    engine_target = min(max(engine_target, p[P_TEMIN]), p[P_TEMAX])
    capacity_target = min(max(capacity_target + p[P_CLOFF], 0.0), p[P_TCLMAX])
    engine_decay = _lag_decay(p[P_ENGLAG] + p[P_FAULTLAG], dt)
    engine_half = _lag_decay(p[P_ENGLAG] + p[P_FAULTLAG], 0.5 * dt)
    clutch_decay = _lag_decay(p[P_CLLAG] + p[P_FAULTLAG], dt)
    clutch_half = _lag_decay(p[P_CLLAG] + p[P_FAULTLAG], 0.5 * dt)
    rise = p[P_RISE] * dt if p[P_RISE] > 0.0 else np.inf
    fall = p[P_FALL] * dt if p[P_FALL] > 0.0 else np.inf
    band = p[P_DV]
    road = _road_terms(p)
    for _ in range(substeps):
        if status_r[STALLED] > 0.5:
            engine_torque = 0.0
            status_r[ENGINE_APPLIED] = 0.0
        else:
            produced = status_r[ENGINE_APPLIED]
            engine_torque = _follow(produced, engine_target, engine_half, np.inf, np.inf)
            status_r[ENGINE_APPLIED] = _follow(produced, engine_target, engine_decay, np.inf,
                                               np.inf)
        applied = status_r[CAPACITY_APPLIED]
        capacity = _follow(applied, capacity_target, clutch_half, 0.5 * rise, 0.5 * fall)
        status_r[CAPACITY_APPLIED] = _follow(applied, capacity_target, clutch_decay, rise,
                                             fall)
        t_stick = _stick_torque(xr, p, engine_torque)
        static_capacity = capacity * _static_factor(xr[TEMPERATURE], p)
        stuck = status_r[STUCK] > 0.5
        if stuck:
            if abs(t_stick) > static_capacity:
                stuck = False
                status_r[BROKE_FREE] = 1.0
        else:
            stuck = _try_stick(xr, status_r, p, t_stick, static_capacity)
        slip = xr[ENGINE] - xr[CLUTCH]
        direction = _direction(slip, t_stick, status_r[BROKE_FREE] > 0.5, band)
        status_r[STUCK] = 1.0 if stuck else 0.0
        status_r[LAST_SLIP] = slip
        status_r[SLIP_SPAN] = dt
        if stuck:
            for i in range(N_STATES):
                start[i] = xr[i]
            _rk4(xr, p, road, engine_torque, capacity, stuck, direction, dt, k1, k2, k3, k4,
                 tmp)
            xr[CLUTCH] = xr[ENGINE]  # exact in theory; remove round-off drift
            excess = (abs(_stick_torque(xr, p, engine_torque))
                      - capacity * _static_factor(xr[TEMPERATURE], p))
            if excess > 0.0:
                # it broke free during this step: locate the instant (linear in the excess
                # of |T_stick| over the static capacity), stick up to it, slip after it
                theta = (abs(t_stick) - static_capacity) / (abs(t_stick) - static_capacity
                                                            - excess)
                for i in range(N_STATES):
                    xr[i] = start[i]
                _rk4(xr, p, road, engine_torque, capacity, stuck, direction, theta * dt, k1, k2,
                     k3, k4, tmp)
                xr[CLUTCH] = xr[ENGINE]
                direction = _sign(_stick_torque(xr, p, engine_torque))
                _rk4(xr, p, road, engine_torque, capacity, not stuck, direction,
                     (1.0 - theta) * dt, k1, k2, k3, k4, tmp)
                status_r[STUCK] = 0.0
                status_r[BROKE_FREE] = 1.0
                status_r[SLIP_SPAN] = (1.0 - theta) * dt  # LAST_SLIP = 0: slip at the break
        else:
            _rk4(xr, p, road, engine_torque, capacity, stuck, direction, dt, k1, k2, k3, k4,
                 tmp)
        xr[ENGINE] = max(xr[ENGINE], 0.0)  # the engine cannot turn backwards
        if xr[ENGINE] < p[P_STALL]:
            status_r[STALLED] = 1.0
    if status_r[STALLED] > 0.5:
        status_r[ENGINE_APPLIED] = 0.0
    engine_torque = status_r[ENGINE_APPLIED]
    capacity = status_r[CAPACITY_APPLIED]
    stuck = status_r[STUCK] > 0.5
    if not stuck:
        # the sample at the period's end obeys the stick rule too (with this period's
        # torques): a clutch whose slip entered the band in the last step is published
        # stuck, not one sample late
        stuck = _try_stick(xr, status_r, p, _stick_torque(xr, p, engine_torque),
                           capacity * _static_factor(xr[TEMPERATURE], p))
        status_r[STUCK] = 1.0 if stuck else 0.0
    slip = xr[ENGINE] - xr[CLUTCH]
    direction = _direction(slip, _stick_torque(xr, p, engine_torque),
                           status_r[BROKE_FREE] > 0.5, band)
    out_r[OUT_CLUTCH_TORQUE] = _derivatives(xr, p, road, engine_torque, capacity, stuck,
                                            direction, k1)
    out_r[OUT_WHEEL_TORQUE] = (p[P_K2] * xr[SHAFT]
                               + p[P_C2] * (xr[GEARBOX] / p[P_RATIO] - xr[WHEEL]))
    out_r[OUT_ENGINE_TORQUE] = engine_torque
    out_r[OUT_CAPACITY] = capacity
    factor = _static_factor(xr[TEMPERATURE], p) if stuck else \
        _kinetic_factor(abs(slip), xr[TEMPERATURE], p)
    out_r[OUT_FRICTION] = p[P_MUK] * factor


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
# the cached kernels bake in vehicle.py's parameter layout (KERNEL_FIELDS indices)
stamp_module_kernels(globals(), ("clutch_msgs_config.vehicle",))


@dataclass(frozen=True)
class Sample:
    """One plant sample (SI units, temperature in degC); the fields of
    interface.STATE_FIELDS after seq/time (commands_stale is the node's)."""

    time: float
    engine_speed: float
    clutch_speed: float
    gearbox_speed: float
    wheel_speed: float
    slip_speed: float
    clutch_torque: float
    wheel_torque: float
    engine_torque: float
    clutch_capacity: float
    clutch_stuck: bool
    engine_stalled: bool
    plate_temperature: float
    slip_rate_at_lock: float
    friction_coefficient: float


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
        substeps = control_period / integration_step
        if control_period <= 0 or integration_step <= 0 or abs(substeps - round(substeps)) > 1e-6:
            raise ValueError(f"integration_step {integration_step} s must divide the control "
                             f"period {control_period} s into a whole number of steps")
        self.control_period = control_period
        self.integration_step = integration_step
        self.substeps = int(round(substeps))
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
        self.status[:, LAST_SLIP] = np.nan  # no step taken yet
        self.status[:, SLIP_RATE_AT_LOCK] = np.nan  # not stuck yet
        self.status[:, SLIP_SPAN] = np.nan
        self.out[:] = 0.0
        for r, v in enumerate(self.vehicles):
            wheel = float(np.broadcast_to(vehicle_speed, (self.size,))[r]) / v.wheel_radius
            shaft_torque = float(v.road_load_torque(wheel))
            self.x[r] = (
                float(np.broadcast_to(engine_speed, (self.size,))[r]),
                wheel * v.ratio,
                shaft_torque / v.ratio / v.damper_stiffness,
                wheel * v.ratio,
                shaft_torque / v.driveshaft_stiffness,
                wheel,
                self.plants[r].initial_temperature,
            )
            self.out[r, OUT_WHEEL_TORQUE] = shaft_torque
            slip = self.x[r, ENGINE] - self.x[r, CLUTCH]
            self.out[r, OUT_FRICTION] = self.params[r, P_MUK] * _kinetic_factor(
                abs(slip), self.x[r, TEMPERATURE], self.params[r])

    def step(self, engine_torque, clutch_capacity, *, kernel=None) -> None:
        """Hold the commands (N*m, scalars or (N,) arrays) for one control period."""
        n = self.size
        if kernel is None:
            kernel = advance_parallel if n >= PARALLEL_FROM else advance
        # fresh writable arrays: a read-only broadcast view costs numba ~1 ms per call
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
        return self.x[:, ENGINE]

    @property
    def clutch_speed(self) -> np.ndarray:
        return self.x[:, CLUTCH]

    @property
    def gearbox_speed(self) -> np.ndarray:
        return self.x[:, GEARBOX]

    @property
    def wheel_speed(self) -> np.ndarray:
        return self.x[:, WHEEL]

    @property
    def slip_speed(self) -> np.ndarray:
        return self.x[:, ENGINE] - self.x[:, CLUTCH]

    @property
    def plate_temperature(self) -> np.ndarray:
        """Lumped plate temperature, degC."""
        return self.x[:, TEMPERATURE]

    @property
    def clutch_torque(self) -> np.ndarray:
        return self.out[:, OUT_CLUTCH_TORQUE]

    @property
    def wheel_torque(self) -> np.ndarray:
        return self.out[:, OUT_WHEEL_TORQUE]

    @property
    def engine_torque(self) -> np.ndarray:
        """Torque the engine produces (after its lag, errors and limits), N*m."""
        return self.out[:, OUT_ENGINE_TORQUE]

    @property
    def clutch_capacity(self) -> np.ndarray:
        """Capacity the actuator applies (after its dynamics and offset), N*m at mu_k."""
        return self.out[:, OUT_CAPACITY]

    @property
    def friction_coefficient(self) -> np.ndarray:
        """Actual friction coefficient at the current slip and temperature (the static one
        while stuck)."""
        return self.out[:, OUT_FRICTION]

    @property
    def slip_rate_at_lock(self) -> np.ndarray:
        """d(slip)/dt of the last slipping step before the clutch last stuck, rad/s^2."""
        return self.status[:, SLIP_RATE_AT_LOCK]

    @property
    def stuck(self) -> np.ndarray:
        return self.status[:, STUCK] > 0.5

    @property
    def stalled(self) -> np.ndarray:
        return self.status[:, STALLED] > 0.5

    def sample(self, rig: int = 0) -> Sample:
        """The published quantities of one rig."""
        x, out, status = self.x[rig], self.out[rig], self.status[rig]
        return Sample(
            time=self.time,
            engine_speed=float(x[ENGINE]),
            clutch_speed=float(x[CLUTCH]),
            gearbox_speed=float(x[GEARBOX]),
            wheel_speed=float(x[WHEEL]),
            slip_speed=float(x[ENGINE] - x[CLUTCH]),
            clutch_torque=float(out[OUT_CLUTCH_TORQUE]),
            wheel_torque=float(out[OUT_WHEEL_TORQUE]),
            engine_torque=float(out[OUT_ENGINE_TORQUE]),
            clutch_capacity=float(out[OUT_CAPACITY]),
            clutch_stuck=bool(status[STUCK] > 0.5),
            engine_stalled=bool(status[STALLED] > 0.5),
            plate_temperature=float(x[TEMPERATURE]),
            slip_rate_at_lock=float(status[SLIP_RATE_AT_LOCK]),
            friction_coefficient=float(out[OUT_FRICTION]),
        )
