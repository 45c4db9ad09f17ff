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
linearly with time because the plate angle does. The plant node runs it with
``model:=basic_two_plate`` (the engine-torque command is T_in), so the scenario runs offline
and over ROS 2 alike.
"""

from __future__ import annotations

import numpy as np

from clutch_msgs_config.params import TWO_PLATE
from clutch_msgs_config.schema import values_dataclass


@values_dataclass(TWO_PLATE, prefix="two_plate.")
class TwoPlateParams:
    """The model's plates and coupling (the ``two_plate.*`` parameters: inertias kg*m^2,
    viscous N*m*s/rad, Coulomb N*m, the plotted stiffness N*m/rad), then what the rig gives
    it: the input torque T_in (N*m) and the band of the Coulomb term's smooth sign (rad/s)."""

    input_torque: float = 29.45
    slip_band: float = 0.01


class TwoPlate:
    """The two-plate model with the plant node's stepping interface (like ``Driveline``):
    the engine-torque command is the input torque T_in, the clutch command is not used."""

    def __init__(self, params: TwoPlateParams, *, control_period: float = 0.01,
                 integration_step: float = 1e-3) -> None:
        self.p = params
        self.control_period = control_period
        self.substeps = max(1, int(round(control_period / integration_step)))
        self.dt = control_period / self.substeps
        self.state = np.zeros(4)  # theta_1, theta_2, w_1, w_2
        self.input_torque = 0.0
        self.periods = 0

    @property
    def time(self) -> float:
        return self.periods * self.control_period

    @property
    def engine_speed(self) -> np.ndarray:
        return self.state[2:3]

    def coupling_torque(self, state: np.ndarray | None = None) -> float:
        _, _, w1, w2 = self.state if state is None else state
        return float(self.p.viscous * (w1 - w2)
                     + self.p.coulomb * np.tanh((w1 - w2) / self.p.slip_band))

    def _derivative(self, state: np.ndarray) -> np.ndarray:
        _, _, w1, w2 = state
        friction = self.coupling_torque(state)
        return np.array([w1, w2,
                         (self.input_torque - self.p.viscous * w1 - friction)
                         / self.p.driver_inertia,
                         (friction - self.p.viscous * w2) / self.p.driven_inertia])

    def step(self, engine_torque, clutch_capacity=0.0) -> None:
        """Hold the input torque (N*m) for one control period (RK4 substeps)."""
        torque = float(np.asarray(engine_torque, float).reshape(-1)[0])
        self.input_torque = torque if np.isfinite(torque) else 0.0
        dt = self.dt
        for _ in range(self.substeps):
            s = self.state
            k1 = self._derivative(s)
            k2 = self._derivative(s + 0.5 * dt * k1)
            k3 = self._derivative(s + 0.5 * dt * k2)
            k4 = self._derivative(s + dt * k3)
            self.state = s + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        self.periods += 1

    def sample(self):
        from clutch_plant.driveline import Sample

        theta1, _, w1, w2 = self.state
        return Sample(time=self.time, engine_speed=float(w1), clutch_speed=float(w2),
                      gearbox_speed=float(w2), wheel_speed=float(w2),
                      slip_speed=float(w1 - w2), clutch_torque=self.coupling_torque(),
                      wheel_torque=float(self.p.stiffness * theta1),
                      engine_torque=self.input_torque, clutch_capacity=0.0,
                      clutch_stuck=False, engine_stalled=False,
                      # not part of this model (no thermal state, never sticks)
                      plate_temperature=np.nan, slip_rate_at_lock=np.nan,
                      friction_coefficient=np.nan)


def simulate_two_plate(p: TwoPlateParams, duration: float = 15.0,
                       control_period: float = 0.01,
                       integration_step: float = 1e-3) -> dict[str, np.ndarray]:
    """From rest with T_in held; speeds in rad/s, torques in N*m (the plant node's loop)."""
    model = TwoPlate(p, control_period=control_period, integration_step=integration_step)
    rows = []
    for _ in range(int(round(duration / control_period)) + 1):
        s = model.sample()
        rows.append((s.time, s.engine_speed, s.clutch_speed, s.clutch_torque, s.wheel_torque,
                     p.stiffness * model.state[1]))
        model.step(p.input_torque)
    time, w1, w2, coupling, plate1, plate2 = (np.array(c) for c in zip(*rows, strict=True))
    return {"time": time, "driver_speed": w1, "driven_speed": w2,
            "coupling_torque": coupling, "driver_plate_torque": plate1,
            "driven_plate_torque": plate2}
