"""The paper's basic two-plate clutch model (section III, results VI.1), as we reconstruct it.

No ROS imports. The paper's equations are garbled (a spring to ground on each plate would stop
them, yet its plates reach steady speeds), so this is a reconstruction, stated in
docs/paper_reproduction.md: a driver plate J_1 driven by T_in, a driven plate J_2, each with
viscous friction c to ground, coupled by the slipping friction interface with viscous c and
Coulomb F_c:

    J_1 dw_1/dt = T_in - c w_1 - T_f,    J_2 dw_2/dt = T_f - c w_2,
    T_f = c (w_1 - w_2) + F_c tanh((w_1 - w_2) / band)

With the paper's values (J = 1 kg m^2, c = 0.6, F_c = 0.4) and T_in = 29.45 N m (not given in
the paper; chosen so the driver plate settles at its reported 32.5 rad/s) the driven plate
settles at 16.6 rad/s (paper: about 17) after about 10 s (paper: about 10 s). The stiffness
K = 2000 N m/rad enters only the "plate torque" K * theta the paper plots, which grows
linearly with time because the plate angle does.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class TwoPlateParams:
    driver_inertia: float = 1.0      # kg*m^2
    driven_inertia: float = 1.0      # kg*m^2
    viscous: float = 0.6             # N*m*s/rad
    coulomb: float = 0.4             # N*m
    stiffness: float = 2000.0        # N*m/rad (plotted torque only)
    input_torque: float = 29.45      # N*m
    slip_band: float = 0.01          # rad/s, smooth sign of the Coulomb term


def simulate_two_plate(p: TwoPlateParams, duration: float = 15.0,
                       dt: float = 1e-3) -> dict[str, np.ndarray]:
    """RK4 from rest; speeds in rad/s, torques in N*m, angles in rad."""
    def derivative(state: np.ndarray) -> np.ndarray:
        _, _, w1, w2 = state
        friction = p.viscous * (w1 - w2) + p.coulomb * np.tanh((w1 - w2) / p.slip_band)
        return np.array([w1, w2, (p.input_torque - p.viscous * w1 - friction) / p.driver_inertia,
                         (friction - p.viscous * w2) / p.driven_inertia])

    steps = int(round(duration / dt))
    out = np.zeros((steps + 1, 4))
    state = np.zeros(4)
    for k in range(steps):
        out[k] = state
        k1 = derivative(state)
        k2 = derivative(state + 0.5 * dt * k1)
        k3 = derivative(state + 0.5 * dt * k2)
        k4 = derivative(state + dt * k3)
        state = state + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    out[steps] = state
    w1, w2 = out[:, 2], out[:, 3]
    return {
        "time": np.arange(steps + 1) * dt,
        "driver_speed": w1, "driven_speed": w2,
        "coupling_torque": p.viscous * (w1 - w2) + p.coulomb * np.tanh((w1 - w2) / p.slip_band),
        "driver_plate_torque": p.stiffness * out[:, 0],
        "driven_plate_torque": p.stiffness * out[:, 1],
    }
