"""Decoupling clutch-engagement controller of SPEC §3 (no ROS imports).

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
3. The loops are told what they really got (``Pid.track``) so their integrators do not wind up.
4. No-kill guard: when the measured engine speed, extrapolated ``stall_guard_horizon`` ahead,
   falls below ``engine_speed_min``, the clutch torque is backed off by a share of the
   measured acceleration deficit every step: it works even where the engine model is wrong.
After lock-up (|slip| < lock_slip_threshold) the slip loop stops, the capacity ramps to
T_cl,max at ``clamp_rate`` (the clutch is clamped shut) and the engine loop drives the now
rigid driveline, T_e = T_L + (J_e + J_1) v1.

Everything works on a batch of rigs: inputs and settings may be (N,) arrays.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from clutch_controller.pid import Gains, Pid
from clutch_msgs_config.vehicle import ROAD_FIELDS, VehicleParams, road_load, stacked

# lock-up is declared only once the slip reference is below this many lock thresholds
LOCK_REFERENCE_FACTOR = 10.0
ENGINE_RATE_FILTER = 0.02  # s, low-pass on the engine acceleration the stall guard uses
STALL_GUARD_GAIN = 0.1     # fraction of the torque deficit taken off per control step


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

    @classmethod
    def from_values(cls, values: Mapping[str, Any]) -> Settings:
        keys = {"gamma": "slip_reference.gamma", "feedforward": "slip_reference.feedforward"}
        kwargs = {}
        for name in cls.__dataclass_fields__:
            key = keys.get(name, name)
            if key in values:
                kwargs[name] = values[key]
        return cls(**kwargs)


@dataclass(frozen=True)
class Command:
    """One control step's output (arrays of the batch shape)."""

    engine_torque: np.ndarray      # N*m
    clutch_torque: np.ndarray      # N*m, capacity demand >= 0
    slip_speed_ref: np.ndarray     # rad/s
    engine_speed_ref: np.ndarray   # rad/s
    v1: np.ndarray                 # rad/s^2
    v2: np.ndarray                 # rad/s^2
    locked: np.ndarray             # bool


class DecouplingController:
    """Engine- and slip-speed loops decoupled through the rigid driveline model."""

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
        self.shape = (len(vehicles),)
        self.engine_inertia = stacked(vehicles, "engine_inertia")
        self.reflected_inertia = stacked(vehicles, "reflected_inertia")
        self.engine_damping = stacked(vehicles, "engine_damping")
        self.ratio = stacked(vehicles, "ratio")
        self.engine_torque_max = stacked(vehicles, "engine_torque_max")
        self.engine_torque_min = stacked(vehicles, "engine_torque_min")
        self.clutch_torque_max = stacked(vehicles, "clutch_torque_max")
        self._road = {name: stacked(vehicles, name) for name in ROAD_FIELDS}
        self.settings = settings
        self.engine_pid = Pid(engine_gains, self.shape)
        self.slip_pid = Pid(slip_gains, self.shape)
        self.reset()

    def reset(self) -> None:
        """Forget the engagement: the next step starts a new one from the measured slip."""
        self.engine_pid.reset()
        self.slip_pid.reset()
        self.prev_time: float | None = None
        self.slip_ref = np.zeros(self.shape)
        self.reference_rate = np.ones(self.shape)
        self.engine_rate = np.zeros(self.shape)
        self.prev_engine_speed = np.zeros(self.shape)
        self.stall_guard = np.zeros(self.shape, dtype=bool)
        self.locked = np.zeros(self.shape, dtype=bool)
        self.capacity = np.zeros(self.shape)
        self.last: Command | None = None

    def set_gains(self, engine_gains: Gains | None = None,
                  slip_gains: Gains | None = None) -> None:
        if engine_gains is not None:
            self.engine_pid.set_gains(engine_gains)
        if slip_gains is not None:
            self.slip_pid.set_gains(slip_gains)

    def load_torque(self, wheel_speed) -> np.ndarray:
        """T_L: road load reflected to the clutch (N*m) at wheel speed (rad/s)."""
        return road_load(wheel_speed, **self._road) / self.ratio

    def step(self, time: float, engine_speed, clutch_speed, wheel_speed) -> Command:
        """Commands from speeds (rad/s) measured at ``time`` (s)."""
        s = self.settings
        engine_speed = np.broadcast_to(np.asarray(engine_speed, float), self.shape)
        clutch_speed = np.broadcast_to(np.asarray(clutch_speed, float), self.shape)
        wheel_speed = np.broadcast_to(np.asarray(wheel_speed, float), self.shape)
        slip = engine_speed - clutch_speed
        if self.prev_time is None:  # a new engagement starts from the measured slip
            self.prev_time = time
            self.slip_ref = slip.copy()
            self.prev_engine_speed = engine_speed.copy()
        dt = time - self.prev_time
        self.prev_time = time
        enabled = np.broadcast_to(np.asarray(s.enabled, bool), self.shape)

        slip_ref = self.slip_ref * np.exp(-np.asarray(s.gamma) * self.reference_rate
                                          * max(dt, 0.0))
        slip_ref_slope = np.where(s.feedforward, -np.asarray(s.gamma) * slip_ref, 0.0)
        engine_ref = np.broadcast_to(
            np.maximum(s.engine_speed_reference, s.engine_speed_min), self.shape)
        # lock-up: slip inside the band at the end of the reference (a light disc touching the
        # engine speed early while the driveline winds up is not a lock-up)
        self.locked = self.locked | (enabled & (np.abs(slip) < s.lock_slip_threshold)
                                     & (np.abs(slip_ref) < LOCK_REFERENCE_FACTOR
                                        * np.asarray(s.lock_slip_threshold)))

        je, j1 = self.engine_inertia, self.reflected_inertia
        v1 = self.engine_pid.step(engine_ref - engine_speed, dt)
        v2 = self.slip_pid.step(slip_ref - slip, dt, feedforward=slip_ref_slope)
        v2 = np.where(self.locked, 0.0, v2)
        load = self.load_torque(wheel_speed)
        drag = np.where(s.engine_drag_compensation, self.engine_damping * engine_speed, 0.0)

        # clutch first: decoupled demand, then its limits (no-kill: the engine must still be
        # able to follow v1 with its maximum torque), then the engine torque that goes with it
        clutch_torque = load + j1 * (v1 - v2)
        # no-kill guard: extrapolate the engine speed; if it would fall below the limit, the
        # clutch torque is backed off until the engine recovers (ahead of engagement time)
        horizon = np.asarray(s.stall_guard_horizon, float)
        if dt > 0:
            raw = (engine_speed - self.prev_engine_speed) / dt
            self.engine_rate = self.engine_rate + (dt / (ENGINE_RATE_FILTER + dt)) * (
                raw - self.engine_rate)
        self.prev_engine_speed = engine_speed.copy()
        guarded = (horizon > 0) & ~self.locked & enabled
        predicted = engine_speed + self.engine_rate * horizon
        # acceleration that would bring the engine back to its limit within the horizon,
        # against the one measured: the deficit comes out of the clutch torque (the engine is
        # assumed at its limit; its model may be wrong, the measurement is not)
        needed = np.divide(np.asarray(s.engine_speed_min) - engine_speed, horizon,
                           out=np.zeros(self.shape), where=horizon > 0)
        deficit = needed - self.engine_rate
        self.stall_guard = guarded & (predicted < s.engine_speed_min) & (deficit > 0)
        clutch_torque = np.minimum(clutch_torque, self.engine_torque_max - drag - je * v1)
        clutch_torque = np.where(self.stall_guard, np.minimum(
            clutch_torque, self.capacity - je * deficit * STALL_GUARD_GAIN), clutch_torque)
        if dt > 0:
            clutch_torque = np.minimum(clutch_torque, self.capacity + s.clutch_rate_max * dt)
        clutch_torque = np.clip(clutch_torque, 0.0, self.clutch_torque_max)
        clamp = np.minimum(np.maximum(self.capacity, clutch_torque) + s.clamp_rate * max(dt, 0.0),
                           self.clutch_torque_max)
        clutch_torque = np.where(self.locked, clamp, np.where(enabled, clutch_torque, 0.0))
        self.capacity = clutch_torque

        engine_torque = np.where(self.locked, load + (je + j1) * v1 + drag,
                                 np.where(enabled, clutch_torque, 0.0) + drag + je * v1)
        engine_sat = np.clip(engine_torque, self.engine_torque_min, self.engine_torque_max)

        # tell the loops what the limits left of their demand (anti-windup)
        slipping = enabled & ~self.locked
        v1_applied = np.where(self.locked, (engine_sat - drag - load) / (je + j1),
                              (engine_sat - drag - np.where(enabled, clutch_torque, 0.0)) / je)
        v2_applied = v1_applied - (clutch_torque - load) / j1
        self.engine_pid.track(v1_applied)
        self.slip_pid.track(np.where(slipping, v2_applied, self.slip_pid.output))
        # reference governor: where the limits deliver only part of the demanded slip rate,
        # the reference's clock runs at that fraction, so it waits for the clutch instead of
        # running away from it (a ratio of commands, not of noisy measurements)
        demanded = np.abs(v2) > 1e-9
        fraction = np.clip(np.divide(v2_applied, v2, out=np.ones(self.shape), where=demanded),
                           0.0, 1.0)
        self.reference_rate = np.where(slipping & demanded, fraction, 1.0)
        self.slip_ref = slip_ref

        self.last = Command(engine_torque=engine_sat, clutch_torque=clutch_torque,
                            slip_speed_ref=slip_ref, engine_speed_ref=engine_ref,
                            v1=v1, v2=v2, locked=self.locked.copy())
        return self.last
