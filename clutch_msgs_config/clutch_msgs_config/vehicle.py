"""Vehicle data and the quantities both the plant and the controller derive from it (SI units).

No ROS imports. ``VehicleParams.from_values`` takes the ``vehicle.*`` parameter values of
``params.VEHICLE`` (a ROS node's parameters or an offline override dict).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

GRAVITY = 9.81  # m/s^2


@dataclass(frozen=True)
class VehicleParams:
    engine_inertia: float = 0.2
    clutch_inertia: float = 0.01
    gearbox_inertia: float = 0.01
    engine_damping: float = 0.03
    damper_stiffness: float = 1000.0
    damper_damping: float = 1.0
    gear_ratios: tuple[float, ...] = (3.5, 2.1, 1.4, 1.0, 0.8)
    final_drive: float = 3.9
    gear: int = 1
    driveshaft_stiffness: float = 8000.0
    driveshaft_damping: float = 50.0
    mass: float = 1200.0
    wheel_radius: float = 0.3
    wheel_inertia: float = 4.0
    rolling_resistance: float = 0.013
    drag_area: float = 0.7
    air_density: float = 1.2
    road_grade: float = 0.0
    rolling_speed_band: float = 0.01
    friction_ratio: float = 1.2
    stick_band: float = 0.1
    clutch_torque_max: float = 400.0
    engine_torque_max: float = 150.0
    engine_torque_min: float = 0.0
    engine_stall_speed: float = 50.0

    @classmethod
    def from_values(cls, values: Mapping[str, Any]) -> VehicleParams:
        """Build from ``{'vehicle.mass': ...}`` (missing keys keep their defaults)."""
        kwargs: dict[str, Any] = {}
        for f in fields(cls):
            key = f"vehicle.{f.name}"
            if key in values:
                value = values[key]
                kwargs[f.name] = tuple(float(v) for v in value) if f.name == "gear_ratios" \
                    else value
        return cls(**kwargs)

    @property
    def ratio(self) -> float:
        """Total ratio i = i_gear * i_final of the engaged gear (gearbox speed / wheel speed)."""
        return self.gear_ratios[self.gear - 1] * self.final_drive

    @property
    def vehicle_inertia(self) -> float:
        """J_w: vehicle mass at the wheel radius plus the wheels, kg*m^2."""
        return self.mass * self.wheel_radius**2 + self.wheel_inertia

    @property
    def reflected_inertia(self) -> float:
        """J_1: everything downstream of the clutch reflected to the clutch disc, kg*m^2."""
        return self.clutch_inertia + self.gearbox_inertia + self.vehicle_inertia / self.ratio**2

    def road_load_torque(self, wheel_speed):
        """Road load at the wheels r_w*F_road(omega_w), N*m (array-friendly)."""
        return road_load(wheel_speed, **{name: getattr(self, name) for name in ROAD_FIELDS})

    def load_torque_at_clutch(self, wheel_speed):
        """T_L: road load reflected to the clutch, N*m."""
        return self.road_load_torque(wheel_speed) / self.ratio

    def as_array(self) -> np.ndarray:
        """The numbers the compiled kernel needs, in ``KERNEL_FIELDS`` order."""
        return np.array([getattr(self, name) if name != "ratio" else self.ratio
                         for name in KERNEL_FIELDS], dtype=float)


ROAD_FIELDS = ("mass", "wheel_radius", "rolling_resistance", "road_grade",
               "rolling_speed_band", "air_density", "drag_area")


def road_load(wheel_speed, *, mass, wheel_radius, rolling_resistance, road_grade,
              rolling_speed_band, air_density, drag_area):
    """r_w * F_road(omega_w) in N*m; arguments may be scalars or (N,) arrays.

    F_road = m g (c_rr cos(theta) s(v) + sin(theta)) + 1/2 rho C_d A v|v|, with s(v) a smooth
    sign (tanh over ``rolling_speed_band``) so a car at rest with no drive torque stays at rest
    instead of being pushed backwards by its rolling resistance.
    """
    speed = wheel_radius * np.asarray(wheel_speed, dtype=float)
    rolling = (mass * GRAVITY * rolling_resistance * np.cos(road_grade)
               * np.tanh(speed / rolling_speed_band))
    grade = mass * GRAVITY * np.sin(road_grade)
    aero = 0.5 * air_density * drag_area * speed * np.abs(speed)
    return wheel_radius * (rolling + grade + aero)


# Order of the parameter vector handed to the compiled plant kernel.
KERNEL_FIELDS: tuple[str, ...] = (
    "engine_inertia", "clutch_inertia", "gearbox_inertia", "engine_damping",
    "damper_stiffness", "damper_damping", "ratio", "driveshaft_stiffness",
    "driveshaft_damping", "mass", "wheel_radius", "wheel_inertia", "rolling_resistance",
    "drag_area", "air_density", "road_grade", "rolling_speed_band", "friction_ratio",
    "stick_band", "clutch_torque_max", "engine_torque_max", "engine_torque_min",
    "engine_stall_speed",
)


def stacked(vehicles: list[VehicleParams], name: str) -> np.ndarray:
    """One field (or derived property) of each vehicle of a batch, as an (N,) array."""
    return np.array([getattr(v, name) for v in vehicles], dtype=float)
