"""PID with output and integral clamps, anti-windup and a filtered derivative (no ROS imports).

The numerics are numba-compiled functions over plain float arrays (``pid_step``,
``pid_track``, ``pid_reset``), callable from other compiled code; ``Pid`` is the Python
wrapper for one loop or a batch of independent loops. With ``NUMBA_DISABLE_JIT=1`` the same
source runs interpreted (the tests' reference).

Rules, stated once (per loop of a batch; loops never affect each other):
- ``dt <= 0`` or a non-finite ``dt``: nothing is updated and the previous output is returned.
- a non-finite error or feed-forward: same, and ``rejected`` counts it.
- the integral term is stored as ``sum(i * e * dt)`` (not as the error integral), so a change
  of the i gain does not make the output jump (bumpless retuning); new clamps clip it.
- the derivative acts on the error, low-pass filtered with ``d_filter_time_constant``; the
  first step after a reset has no derivative (no kick).
- saturation: the output is clamped to [u_clamp_min, u_clamp_max], the integral term to
  [i_clamp_min, i_clamp_max].
- anti-windup ``none``: the integral is limited by its clamp only; ``conditional_integration``:
  the integral does not move further into a saturation (own output clamp or the limit reported
  by ``track``); ``back_calculation``: the integral is pulled back by
  ``(u_applied - u_unsaturated) * dt / tracking_time_constant``.
- ``track(applied)`` after a step reports what the actuator really got (external saturation);
  it does nothing after a step that updated nothing, or when ``applied`` is non-finite or
  within 1e-12 of the output.

Array layout of one loop (index constants below; a batch is a 2-D array, one row per loop,
and a loop may live at an offset inside a longer row, as in the decoupling controller):
gains ``GAINS`` (the fields of ``Gains``, ``N_GAINS`` values), state ``PID_STATE``
(``N_PID_STATE`` values).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, fields
from typing import Any

import numpy as np
from numba import njit

from clutch_msgs_config.numba_cache import stamp_module_kernels
from clutch_msgs_config.params import ANTIWINDUP
from clutch_msgs_config.schema import choice_reason, kernel_layout, layout_size, order_reason

# Compiled without the numba runtime (NRT): nothing here allocates, and without it numba
# does not reference-count the array views passed at every call. IEEE division
# (error_model="numpy"), as numpy.
kernel = njit(cache=True, error_model="numpy", _nrt=False)

ANTIWINDUP_STRATEGIES = ANTIWINDUP
AW_NONE, AW_BACK_CALCULATION, AW_CONDITIONAL_INTEGRATION = (
    ANTIWINDUP.index(name) for name in ("none", "back_calculation", "conditional_integration"))


@dataclass(frozen=True)
class Gains:
    """PID gains and limits. Units follow the loop: here error in rad/s, output in rad/s^2.

    Any field may be an (N,) array for a batch (the strategy a sequence of names)."""

    p: float = 0.0
    i: float = 0.0
    d: float = 0.0
    i_clamp_min: float = -math.inf
    i_clamp_max: float = math.inf
    u_clamp_min: float = -math.inf
    u_clamp_max: float = math.inf
    antiwindup_strategy: str = "conditional_integration"
    tracking_time_constant: float = 0.05   # s
    d_filter_time_constant: float = 0.0    # s

    def validate(self) -> str | None:
        """Why these gains are unusable, or None when they are fine."""
        for name in ("p", "i", "d"):
            value = getattr(self, name)
            if not _all(value, lambda v: math.isfinite(v) and v >= 0, lambda v: np.isfinite(v)
                        & (v >= 0)):
                return f"gain {name} must be finite and >= 0, got {value}"
        for lo, hi in (("i_clamp_min", "i_clamp_max"), ("u_clamp_min", "u_clamp_max")):
            reason = order_reason(lo, getattr(self, lo), hi, getattr(self, hi), below=_below)
            if reason:
                return reason
        for name in _strategy_names(self.antiwindup_strategy):
            reason = choice_reason("antiwindup_strategy", ANTIWINDUP_STRATEGIES, name)
            if reason:
                return reason
        if not _all(self.tracking_time_constant, lambda v: v > 0, lambda v: v > 0):
            return "tracking_time_constant must be > 0"
        if not _all(self.d_filter_time_constant, lambda v: v >= 0, lambda v: v >= 0):
            return "d_filter_time_constant must be >= 0"
        return None

    @classmethod
    def from_values(cls, values, prefix: str) -> Gains:
        """Build from parameter values such as ``{'slip_pid.p': 1.52, ...}``."""
        kwargs = {}
        for name in cls.__dataclass_fields__:
            key = f"{prefix}.{name}"
            if key in values:
                kwargs[name] = values[key]
        return cls(**kwargs)

    def as_array(self, size: int) -> np.ndarray:
        """The gains of ``size`` loops as a (size, N_GAINS) array (``GAINS`` columns)."""
        out = np.empty((size, N_GAINS))
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name == "antiwindup_strategy":
                value = [ANTIWINDUP_STRATEGIES.index(s) for s in _strategy_names(value)]
            # a scalar or (size,) values, broadcast by the assignment (cheaper than
            # np.broadcast_to for every field)
            out[:, getattr(GAINS, f.name)] = value
        return out


# gains of one loop: the fields of ``Gains`` in order (the strategy as its index in
# ANTIWINDUP_STRATEGIES), as the parameters ``<loop>.<field>`` of params._pid_specs
GAINS = kernel_layout("PidGains", tuple(f.name for f in fields(Gains)))
N_GAINS = layout_size(GAINS)
# state of one loop
PID_STATE = kernel_layout("PidState", (
    "i_term",           # stored integral term sum(i*e*dt), output units
    "d_state",          # filtered error derivative, error units / s
    "prev_error",       # last accepted error (NaN after a reset: no derivative kick)
    "output",           # last output (clamped)
    "unsaturated",      # last output before the clamp
    "last_increment",   # change of the integral term in the last step
    "last_dt",          # dt of the last step, s (0: that step updated nothing)
    "rejected",         # count of non-finite inputs refused
))
N_PID_STATE = layout_size(PID_STATE)


@kernel
def _clip(value, lo, hi):
    return min(max(value, lo), hi)


@kernel
def _sign(value):
    return 1.0 if value > 0.0 else (-1.0 if value < 0.0 else 0.0)


@kernel
def pid_reset(s, so):
    """Forget the loop's history (state row ``s`` from offset ``so``); ``rejected`` stays."""
    s[so + PID_STATE.i_term] = 0.0
    s[so + PID_STATE.d_state] = 0.0
    s[so + PID_STATE.prev_error] = np.nan
    s[so + PID_STATE.output] = 0.0
    s[so + PID_STATE.unsaturated] = 0.0
    s[so + PID_STATE.last_increment] = 0.0
    s[so + PID_STATE.last_dt] = 0.0


@kernel
def pid_step(g, go, s, so, error, dt, feedforward):
    """One step of the loop whose gains start at ``g[go]`` and state at ``s[so]``; returns
    the output. Error and feed-forward in the loop's units, ``dt`` in s."""
    if not (dt > 0.0 and np.isfinite(dt)):
        s[so + PID_STATE.last_dt] = 0.0
        return s[so + PID_STATE.output]
    if not (np.isfinite(error) and np.isfinite(feedforward)):
        s[so + PID_STATE.rejected] += 1.0
        s[so + PID_STATE.last_dt] = 0.0
        return s[so + PID_STATE.output]
    prev_error = s[so + PID_STATE.prev_error]
    raw = 0.0 if np.isnan(prev_error) else (error - prev_error) / dt
    alpha = dt / (g[go + GAINS.d_filter_time_constant] + dt)
    d_state = s[so + PID_STATE.d_state] + alpha * (raw - s[so + PID_STATE.d_state])
    increment = g[go + GAINS.i] * error * dt
    i_old = s[so + PID_STATE.i_term]
    i_min, i_max = g[go + GAINS.i_clamp_min], g[go + GAINS.i_clamp_max]
    u_min, u_max = g[go + GAINS.u_clamp_min], g[go + GAINS.u_clamp_max]
    i_term = _clip(i_old + increment, i_min, i_max)
    unsaturated = g[go + GAINS.p] * error + i_term + g[go + GAINS.d] * d_state + feedforward
    output = _clip(unsaturated, u_min, u_max)
    strategy = g[go + GAINS.antiwindup_strategy]
    if strategy == AW_CONDITIONAL_INTEGRATION:
        if (unsaturated > u_max and increment > 0.0) or (
                unsaturated < u_min and increment < 0.0):
            i_term = i_old
    elif strategy == AW_BACK_CALCULATION:
        i_term = _clip(i_term + (output - unsaturated) * dt / g[go + GAINS.tracking_time_constant],
                       i_min, i_max)
    s[so + PID_STATE.last_increment] = i_term - i_old
    s[so + PID_STATE.i_term] = i_term
    s[so + PID_STATE.d_state] = d_state
    s[so + PID_STATE.prev_error] = error
    s[so + PID_STATE.unsaturated] = unsaturated
    s[so + PID_STATE.output] = output
    s[so + PID_STATE.last_dt] = dt
    return output


@kernel
def pid_track(g, go, s, so, applied):
    """Tell the loop the output the actuator really got after this step (anti-windup)."""
    dt = s[so + PID_STATE.last_dt]
    if dt <= 0.0:
        return
    output = s[so + PID_STATE.output]
    if not (np.isfinite(applied) and abs(applied - output) > 1e-12):
        return
    strategy = g[go + GAINS.antiwindup_strategy]
    i_term = s[so + PID_STATE.i_term]
    if strategy == AW_CONDITIONAL_INTEGRATION:
        # undo this step's integration where it pushed further into the limit
        increment = s[so + PID_STATE.last_increment]
        if _sign(increment) == _sign(output - applied):
            i_term = i_term - increment
    elif strategy == AW_BACK_CALCULATION:
        i_term = i_term + (applied - output) * dt / g[go + GAINS.tracking_time_constant]
    s[so + PID_STATE.i_term] = _clip(i_term, g[go + GAINS.i_clamp_min], g[go + GAINS.i_clamp_max])


@kernel
def pid_step_batch(g, go, s, so, error, dt, feedforward, out):
    """``pid_step`` for every row: error, feedforward and out are (N,) arrays."""
    for r in range(error.shape[0]):
        out[r] = pid_step(g[r], go, s[r], so, error[r], dt, feedforward[r])


@kernel
def pid_track_batch(g, go, s, so, applied):
    for r in range(applied.shape[0]):
        pid_track(g[r], go, s[r], so, applied[r])


@kernel
def pid_reset_batch(s, so):
    for r in range(s.shape[0]):
        pid_reset(s[r], so)


# the cached kernels bake in the layouts' slots (schema.kernel_layout) and the strategies'
# order (params.ANTIWINDUP)
stamp_module_kernels(globals(), ("clutch_msgs_config.params", "clutch_msgs_config.schema"))


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def _below(low: Any, high: Any) -> bool:
    """``low < high`` for numbers or, element by element, for a batch's arrays (a NaN is
    never below)."""
    if _is_number(low) and _is_number(high):
        return low < high
    low, high = np.asarray(low, dtype=float), np.asarray(high, dtype=float)
    return not (np.any(np.isnan(low)) or np.any(np.isnan(high))) and bool(np.all(low < high))


def _all(value: Any, scalar_rule: Callable[[float], bool],
         array_rule: Callable[[np.ndarray], np.ndarray]) -> bool:
    """``scalar_rule`` on a plain number (math, ~20x cheaper than numpy on a scalar), else
    ``array_rule`` on every element of the array."""
    if _is_number(value):
        return bool(scalar_rule(value))
    return bool(np.all(array_rule(np.asarray(value, dtype=float))))


def _strategy_names(value: str | Sequence[str] | Any) -> list[str]:
    if isinstance(value, str):
        return [value]
    return [str(s) for s in np.asarray(value).ravel()]


class Pid:
    """One PID loop (or a batch of them, ``shape``) around the compiled ``pid_step``.

    ``storage=(gains_rows, gains_offset, state_rows, state_offset)`` keeps the loop inside
    another owner's arrays (the decoupling controller's rows); by default it owns its own.
    """

    def __init__(self, gains: Gains, shape: tuple[int, ...] = (), *,
                 storage: tuple[np.ndarray, int, np.ndarray, int] | None = None) -> None:
        reason = gains.validate()
        if reason:
            raise ValueError(reason)
        self.shape = shape
        self.size = math.prod(shape)
        if storage is None:
            storage = (np.zeros((self.size, N_GAINS)), 0,
                       np.zeros((self.size, N_PID_STATE)), 0)
        self._g, self._go, self._s, self._so = storage
        self._error = np.zeros(self.size)
        self._feedforward = np.zeros(self.size)
        self._out = np.zeros(self.size)
        self._applied = np.zeros(self.size)
        self._put_gains(gains)
        self._s[:, self._so + PID_STATE.rejected] = 0.0
        self.reset()

    def _put_gains(self, gains: Gains) -> None:
        self.gains = gains
        self._g[:, self._go:self._go + N_GAINS] = gains.as_array(self.size)

    def _column(self, index: int) -> np.ndarray:
        return self._s[:, self._so + index].reshape(self.shape).copy()

    def reset(self) -> None:
        pid_reset_batch(self._s, self._so)

    def set_gains(self, gains: Gains) -> None:
        """Take new gains at the next step; the stored integral term is kept (bumpless),
        clipped into the new integral clamps."""
        reason = gains.validate()
        if reason:
            raise ValueError(reason)
        self._put_gains(gains)
        column = self._so + PID_STATE.i_term
        self._s[:, column] = np.clip(self._s[:, column],
                                     self._g[:, self._go + GAINS.i_clamp_min],
                                     self._g[:, self._go + GAINS.i_clamp_max])

    def step(self, error, dt: float, feedforward=0.0) -> np.ndarray:
        """Output for ``error`` after ``dt`` seconds; see the module docstring for the rules."""
        self._error[:] = np.ravel(np.broadcast_to(error, self.shape))
        self._feedforward[:] = np.ravel(np.broadcast_to(feedforward, self.shape))
        pid_step_batch(self._g, self._go, self._s, self._so, self._error, float(dt),
                       self._feedforward, self._out)
        return self._out.reshape(self.shape).copy()

    def track(self, applied) -> None:
        """Report the output the actuator really got after this step's ``step`` (external
        saturation); the anti-windup strategy then acts on the difference."""
        self._applied[:] = np.ravel(np.broadcast_to(applied, self.shape))
        pid_track_batch(self._g, self._go, self._s, self._so, self._applied)

    @property
    def rejected(self) -> int:
        """Non-finite inputs refused so far (all loops of the batch)."""
        return int(self._s[:, self._so + PID_STATE.rejected].sum())

    @property
    def i_term(self) -> np.ndarray:
        return self._column(PID_STATE.i_term)

    @property
    def d_state(self) -> np.ndarray:
        return self._column(PID_STATE.d_state)

    @property
    def prev_error(self) -> np.ndarray:
        return self._column(PID_STATE.prev_error)

    @property
    def output(self) -> np.ndarray:
        return self._column(PID_STATE.output)

    @property
    def unsaturated(self) -> np.ndarray:
        return self._column(PID_STATE.unsaturated)
