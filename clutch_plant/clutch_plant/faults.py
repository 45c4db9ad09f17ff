"""Fault injection between the simulated driveline and the rig's interface (no ROS imports).

Sensor side (what the controller gets): white noise per speed signal (sigma, rad/s), a pure
delay (s), dropped samples (probability), a frozen sensor (the speeds stop changing).
Actuator side (what the driveline gets): a first-order lag (time constant, s) and an offset
(N*m) on each torque. Works on a batch: values are (N,) arrays.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass, fields
from functools import cached_property
from typing import Any

import numpy as np

FAULT_PARAMS = {  # ROS parameter name -> FaultSettings field
    "faults.noise.engine_speed": "noise_engine_speed",
    "faults.noise.clutch_speed": "noise_clutch_speed",
    "faults.noise.wheel_speed": "noise_wheel_speed",
    "faults.sensor_delay": "sensor_delay",
    "faults.drop_rate": "drop_rate",
    "faults.frozen": "frozen",
    "faults.actuator_lag": "actuator_lag",
    "faults.actuator_offset.engine": "engine_torque_offset",
    "faults.actuator_offset.clutch": "clutch_torque_offset",
    "faults.seed": "seed",
}


@dataclass(frozen=True)
class FaultSettings:
    noise_engine_speed: float = 0.0     # rad/s (sigma)
    noise_clutch_speed: float = 0.0     # rad/s
    noise_wheel_speed: float = 0.0      # rad/s
    sensor_delay: float = 0.0           # s
    drop_rate: float = 0.0              # probability a sample is lost
    frozen: bool = False                # speeds stuck at their value when it was set
    actuator_lag: float = 0.0           # s, first-order time constant on both torques
    engine_torque_offset: float = 0.0   # N*m added to the engine torque command
    clutch_torque_offset: float = 0.0   # N*m added to the clutch capacity command
    seed: int = 0

    @classmethod
    def from_values(cls, values: Mapping[str, Any]) -> FaultSettings:
        return cls(**{f: values[p] for p, f in FAULT_PARAMS.items() if p in values})

    @cached_property
    def active(self) -> bool:  # asked every control period: computed once
        return any(getattr(self, f.name) for f in fields(self) if f.name != "seed")


class FaultInjector:
    """Applies ``FaultSettings`` every control period of ``period`` seconds."""

    def __init__(self, settings: FaultSettings, period: float, size: int = 1) -> None:
        self.period = period
        self.size = size
        self.rng = np.random.default_rng(settings.seed)
        self.history: deque[np.ndarray] = deque()
        self.frozen_value: np.ndarray | None = None
        self.engine_applied: np.ndarray | None = None
        self.clutch_applied: np.ndarray | None = None
        self.dropped = 0
        self.settings = settings

    def update(self, settings: FaultSettings) -> None:
        """New settings, live; the lag state and the delay line are kept."""
        if not settings.frozen:
            self.frozen_value = None
        self.settings = settings

    def measure(self, engine, clutch, wheel, *, allow_drop: bool = True
                ) -> tuple[np.ndarray, np.ndarray] | None:
        """Measured (engine, clutch, wheel) speeds as a (3, N) array and a kept mask; None
        when every sample of the batch is dropped (never with ``allow_drop=False``)."""
        s = self.settings
        true = np.vstack([np.broadcast_to(np.asarray(v, float), (self.size,))
                          for v in (engine, clutch, wheel)])
        delay = int(round(s.sensor_delay / self.period))
        self.history.append(true)
        while len(self.history) > delay + 1:
            self.history.popleft()
        value = self.history[0].copy()
        if s.frozen:
            if self.frozen_value is None:
                self.frozen_value = value.copy()
            value = self.frozen_value.copy()
        sigma = np.array([s.noise_engine_speed, s.noise_clutch_speed, s.noise_wheel_speed])
        if np.any(sigma > 0):
            value += sigma[:, None] * self.rng.standard_normal(value.shape)
        kept = np.ones(self.size, dtype=bool)
        if s.drop_rate > 0 and allow_drop:
            kept = self.rng.random(self.size) >= s.drop_rate
            self.dropped += int(np.count_nonzero(~kept))
            if not kept.any():
                return None
        return value, kept

    def actuate(self, engine_cmd, clutch_cmd) -> tuple[np.ndarray, np.ndarray]:
        """Torques (N*m) the driveline gets for commands held over the coming period."""
        s = self.settings
        engine = np.asarray(engine_cmd, float) + s.engine_torque_offset
        clutch = np.asarray(clutch_cmd, float) + s.clutch_torque_offset
        if self.engine_applied is None or s.actuator_lag <= 0:
            self.engine_applied, self.clutch_applied = engine, clutch
        else:
            alpha = self.period / (s.actuator_lag + self.period)
            self.engine_applied = self.engine_applied + alpha * (engine - self.engine_applied)
            self.clutch_applied = self.clutch_applied + alpha * (clutch - self.clutch_applied)
        return self.engine_applied, self.clutch_applied
