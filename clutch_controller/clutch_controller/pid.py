"""PID with output and integral clamps, anti-windup and a filtered derivative (no ROS imports).

Works on scalars and on numpy arrays (a batch of independent loops, as the sweep runs them).
Rules, stated once:
- ``dt <= 0`` or a non-finite ``dt``: nothing is updated and the previous output is returned.
- a non-finite error or feed-forward: same, and ``rejected`` counts it.
- the integral term is stored as ``sum(i * e * dt)`` (not as the error integral), so a change
  of the i gain does not make the output jump (bumpless retuning).
- the derivative acts on the error, low-pass filtered with ``d_filter_time_constant``; the
  first step after a reset has no derivative (no kick).
- anti-windup ``none``: the integral is limited by its clamp only; ``conditional_integration``:
  the integral does not move further into a saturation (own output clamp or the limit reported
  by ``track``); ``back_calculation``: the integral is pulled back by
  ``(u_applied - u_unsaturated) * dt / tracking_time_constant``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

ANTIWINDUP_STRATEGIES = ("none", "back_calculation", "conditional_integration")


@dataclass(frozen=True)
class Gains:
    """PID gains and limits. Units follow the loop: here error in rad/s, output in rad/s^2."""

    p: float = 0.0
    i: float = 0.0
    d: float = 0.0
    i_clamp_min: float = -math.inf
    i_clamp_max: float = math.inf
    u_clamp_min: float = -math.inf
    u_clamp_max: float = math.inf
    antiwindup_strategy: str = "conditional_integration"
    tracking_time_constant: float = 0.05
    d_filter_time_constant: float = 0.0

    def validate(self) -> str | None:
        """Why these gains are unusable, or None when they are fine."""
        for name in ("p", "i", "d"):
            value = getattr(self, name)
            if not np.all(np.isfinite(value)) or np.any(np.asarray(value) < 0):
                return f"gain {name} must be finite and >= 0, got {value}"
        for lo, hi in (("i_clamp_min", "i_clamp_max"), ("u_clamp_min", "u_clamp_max")):
            a, b = getattr(self, lo), getattr(self, hi)
            if np.any(np.isnan(a)) or np.any(np.isnan(b)) or not np.all(np.asarray(a) < b):
                return f"{lo} ({a}) must be below {hi} ({b})"
        if self.antiwindup_strategy not in ANTIWINDUP_STRATEGIES:
            return (f"antiwindup_strategy must be one of {', '.join(ANTIWINDUP_STRATEGIES)}, "
                    f"got {self.antiwindup_strategy!r}")
        if not np.all(np.asarray(self.tracking_time_constant) > 0):
            return "tracking_time_constant must be > 0"
        if not np.all(np.asarray(self.d_filter_time_constant) >= 0):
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


class Pid:
    """One PID loop (or a batch of them, ``shape``)."""

    def __init__(self, gains: Gains, shape: tuple[int, ...] = ()) -> None:
        reason = gains.validate()
        if reason:
            raise ValueError(reason)
        self.gains = gains
        self.shape = shape
        self.rejected = 0
        self.reset()

    def reset(self) -> None:
        zeros = np.zeros(self.shape)
        self.i_term = zeros.copy()
        self.d_state = zeros.copy()
        self.prev_error = np.full(self.shape, np.nan)
        self.output = zeros.copy()
        self.unsaturated = zeros.copy()
        self._last_increment = zeros.copy()
        self._last_dt = 0.0

    def set_gains(self, gains: Gains) -> None:
        """Take new gains at the next step; the stored integral term is kept (bumpless)."""
        reason = gains.validate()
        if reason:
            raise ValueError(reason)
        self.gains = gains
        self.i_term = np.clip(self.i_term, gains.i_clamp_min, gains.i_clamp_max)

    def step(self, error, dt: float, feedforward=0.0) -> np.ndarray:
        """Output for ``error`` after ``dt`` seconds; see the module docstring for the rules."""
        g = self.gains
        error = np.asarray(error, dtype=float)
        feedforward = np.asarray(feedforward, dtype=float)
        if not (dt > 0 and math.isfinite(dt)):
            self._last_dt = 0.0
            return self.output
        bad = ~(np.isfinite(error) & np.isfinite(feedforward))
        if np.any(bad):
            self.rejected += int(np.count_nonzero(bad))
            if bad.all():
                self._last_dt = 0.0
                return self.output
        error_ok = np.where(bad, 0.0, error)
        # derivative of the error, filtered; none on the first step
        raw = np.where(np.isnan(self.prev_error), 0.0, (error_ok - self.prev_error) / dt)
        alpha = dt / (g.d_filter_time_constant + dt)
        d_state = self.d_state + alpha * (raw - self.d_state)
        increment = g.i * error_ok * dt
        i_term = np.clip(self.i_term + increment, g.i_clamp_min, g.i_clamp_max)
        unsat = g.p * error_ok + i_term + g.d * d_state + feedforward
        output = np.clip(unsat, g.u_clamp_min, g.u_clamp_max)
        if g.antiwindup_strategy == "conditional_integration":
            winding = ((unsat > g.u_clamp_max) & (increment > 0)) | (
                (unsat < g.u_clamp_min) & (increment < 0))
            i_term = np.where(winding, self.i_term, i_term)
        elif g.antiwindup_strategy == "back_calculation":
            i_term = np.clip(i_term + (output - unsat) * dt / g.tracking_time_constant,
                             g.i_clamp_min, g.i_clamp_max)
        keep = bad
        new_i_term = np.where(keep, self.i_term, i_term)
        self._last_increment = new_i_term - self.i_term
        self.i_term = new_i_term
        self.d_state = np.where(keep, self.d_state, d_state)
        self.prev_error = np.where(keep, self.prev_error, error_ok)
        self.unsaturated = np.where(keep, self.unsaturated, unsat)
        self.output = np.where(keep, self.output, output)
        self._last_dt = dt
        return self.output

    def track(self, applied) -> None:
        """Report the output the actuator really got after this step's ``step`` (external
        saturation); the anti-windup strategy then acts on the difference."""
        applied = np.asarray(applied, dtype=float)
        g = self.gains
        dt = self._last_dt
        if dt <= 0:
            return
        limited = np.isfinite(applied) & (np.abs(applied - self.output) > 1e-12)
        if not np.any(limited):
            return
        if g.antiwindup_strategy == "conditional_integration":
            # undo this step's integration where it pushed further into the limit
            pushing = limited & (np.sign(self._last_increment)
                                 == np.sign(self.output - applied))
            self.i_term = np.where(pushing, self.i_term - self._last_increment, self.i_term)
        elif g.antiwindup_strategy == "back_calculation":
            correction = (applied - self.output) * dt / g.tracking_time_constant
            self.i_term = np.where(limited, self.i_term + correction, self.i_term)
        self.i_term = np.clip(self.i_term, g.i_clamp_min, g.i_clamp_max)
