"""What the tests judge by, written apart from the code under test: the slipping driveline's
first mode from its mass, stiffness and damping matrices, and the default controller's
targets (SPEC §4b)."""

from __future__ import annotations

import numpy as np

from clutch_msgs_config.vehicle import VehicleParams
from clutch_sim import robustness


def slipping_first_mode(vehicle: VehicleParams) -> float:
    """Damped first mode (Hz) of disc, gearbox and vehicle on their springs, clutch slipping."""
    i2 = vehicle.ratio ** 2
    mass = np.diag([vehicle.clutch_inertia, vehicle.gearbox_inertia, vehicle.vehicle_inertia / i2])

    def chain(a: float, b: float) -> np.ndarray:
        return np.array([[a, -a, 0.0], [-a, a + b, -b], [0.0, -b, b]])

    stiffness = chain(vehicle.damper_stiffness, vehicle.driveshaft_stiffness / i2)
    damping = chain(vehicle.damper_damping, vehicle.driveshaft_damping / i2)
    system = np.block([[np.zeros((3, 3)), np.eye(3)],
                       [-np.linalg.solve(mass, stiffness), -np.linalg.solve(mass, damping)]])
    frequencies = np.abs(np.linalg.eigvals(system).imag) / (2 * np.pi)
    return float(np.min(frequencies[frequencies > 1e-3]))


def targets_met(m, lurch: bool = True) -> bool:
    """Launch metrics ``m`` meet the targets: locked within robustness.LOCK_WITHIN (s), no
    stall, the engine never below 90 rad/s, and (with ``lurch``) no lurch."""
    return (m.locked and m.t_lock <= robustness.LOCK_WITHIN and not m.stalled
            and m.engine_speed_min >= 90.0 and (bool(m.no_lurch) or not lurch))
