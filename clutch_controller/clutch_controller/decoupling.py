"""Decoupling clutch-engagement controllers of SPEC §3 (no ROS imports): the paper's law and
the disturbance-observer law, the default, for a batch of independent rigs.

``control_rig`` is one numba-compiled step of one rig over its rows of the arrays of
``layout`` (other compiled code calls it: the offline simulator's whole run),
``control_batch`` the step of a batch (N = 1 in the node, thousands in sweeps), and
``DecouplingController`` the Python wrapper. With ``NUMBA_DISABLE_JIT=1`` the same source
runs interpreted: the readable reference. docs/controllers.md describes the laws, their
phases, the limits and the rules for bad input.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from clutch_controller.layout import (
    CONTROL_LAWS,
    ENGINE_PID,
    KERNEL_BASE,
    LAW_DISTURBANCE_OBSERVER,
    LOCKED,
    MODEL_FIELDS,
    N_CONTROL_OUT,
    N_CONTROL_PARAMS,
    N_CONTROL_STATE,
    N_MEASURED,
    NEW,
    PHASES,
    REFERENCE_SHAPES,
    SETTING_FIELDS,
    SLIP_PID,
    C,
    M,
    U,
    X,
)
from clutch_controller.observer_law import observer_law
from clutch_controller.paper_law import paper_law
from clutch_controller.phases import begin_engagement
from clutch_controller.pid import PID_STATE, Gains, Pid, kernel, pid_reset
from clutch_controller.settings import Settings
from clutch_msgs_config.numba_cache import stamp_module_kernels
from clutch_msgs_config.vehicle import (
    VehicleParams,
    road_load_terms,
    road_load_torque,
    stacked,
)

__all__ = ["CONTROLLER_SOURCES", "CONTROL_LAWS", "MAX_SAMPLE_GAP", "MAX_SPEED", "N_CONTROL_OUT",
           "N_CONTROL_PARAMS",
           "N_CONTROL_STATE", "N_MEASURED", "PHASES", "REFERENCE_SHAPES", "C", "Command",
           "DecouplingController", "M", "Settings", "U", "X", "clutch_side_model",
           "control_batch", "control_reset", "control_reset_batch", "control_rig",
           "first_mode_period", "setting_columns"]

MAX_SPEED = 2000.0  # rad/s (19,000 rpm): a speed sample beyond is refused as a glitch
# s: a later sample further than this from the last one starts a new engagement (ten periods
# at the slowest control rate; the observers would take a step per OBSERVER_STEP of it)
MAX_SAMPLE_GAP = 1.0
# every module whose code or values the compiled step bakes in (its numba cache stamp)
CONTROLLER_SOURCES = (*KERNEL_BASE, "clutch_controller.limits", "clutch_controller.observers",
                      "clutch_controller.phases", "clutch_controller.gear_schedule",
                      "clutch_controller.paper_law",
                      "clutch_controller.observer_law", "clutch_controller.decoupling",
                      "clutch_msgs_config.vehicle")


@kernel
def control_reset(x, u):
    """Forget the engagement of one rig: its next sample starts a new one from the measured
    slip. The refused/ignored counters stay."""
    for i in range(X.phase, N_CONTROL_STATE):
        x[i] = 0.0
    x[X.reference_rate] = 1.0
    pid_reset(x, ENGINE_PID)
    pid_reset(x, SLIP_PID)
    for i in range(N_CONTROL_OUT):
        u[i] = 0.0


@kernel
def control_rig(time, engine_speed, clutch_speed, wheel_speed, c, x, u):
    """One control step of one rig: speeds (rad/s) measured at ``time`` (s); parameters
    ``c``, state ``x`` (updated) and command ``u`` (written) are its rows (``layout``).
    Returns True when the sample was used, False when refused or ignored (``u`` unchanged).
    The work is bounded whatever the sample says: a sample more than MAX_SAMPLE_GAP after
    the last one starts a new engagement (counted in ``X.jumps``)."""
    if not (np.isfinite(time) and abs(engine_speed) <= MAX_SPEED
            and abs(clutch_speed) <= MAX_SPEED and abs(wheel_speed) <= MAX_SPEED):
        x[X.rejected] += 1.0  # NaN, inf, or a glitch no rig has (its observers would blow up)
        return False
    if x[X.phase] != NEW and time - x[X.prev_time] > MAX_SAMPLE_GAP:
        x[X.jumps] += 1.0  # nothing the loops know holds across it: start again from here
        control_reset(x, u)
    if x[X.phase] == NEW:  # a new engagement starts from the measured slip
        begin_engagement(x, time, engine_speed, clutch_speed)
        dt = 0.0
    else:
        dt = time - x[X.prev_time]
        if not dt > 0.0:
            x[X.ignored] += 1.0
            return False
    x[X.prev_time] = time
    if c[C.law] == LAW_DISTURBANCE_OBSERVER:
        observer_law(c, x, u, dt, engine_speed, clutch_speed, wheel_speed)
    else:
        x[X.observers_started] = 0.0  # a later switch to the observer law starts it afresh
        x[X.slip_observer_started] = 0.0
        paper_law(c, x, u, dt, engine_speed, clutch_speed, wheel_speed)
    return True


@kernel
def control_batch(time, speeds, c, x, u):
    """``control_rig`` for every rig: ``speeds`` (N, N_MEASURED) in rad/s at ``time`` (s)."""
    for r in range(speeds.shape[0]):
        control_rig(time, speeds[r, M.engine_speed], speeds[r, M.clutch_speed],
                    speeds[r, M.wheel_speed], c[r], x[r], u[r])


@kernel
def control_reset_batch(x, u):
    for r in range(x.shape[0]):
        control_reset(x[r], u[r])


stamp_module_kernels(globals(), CONTROLLER_SOURCES)


def clutch_side_model(vehicle: VehicleParams) -> tuple[np.ndarray, np.ndarray]:
    """The slipping clutch side of SPEC §2 linearised, (A, B) (states: disc speed, damper
    twist, gearbox speed, driveshaft twist, wheel speed; input: the clutch torque, N*m)."""
    v = vehicle
    jw = v.mass * v.wheel_radius ** 2 + v.wheel_inertia
    jc, jg, k1, c1, k2, c2, i = (v.clutch_inertia, v.gearbox_inertia, v.damper_stiffness,
                                 v.damper_damping, v.driveshaft_stiffness,
                                 v.driveshaft_damping, v.ratio)
    a = np.array([
        [-c1 / jc, -k1 / jc, c1 / jc, 0.0, 0.0],
        [1.0, 0.0, -1.0, 0.0, 0.0],
        [c1 / jg, k1 / jg, -(c1 + c2 / i ** 2) / jg, -k2 / (i * jg), c2 / (i * jg)],
        [0.0, 0.0, 1.0 / i, 0.0, -1.0],
        [0.0, 0.0, c2 / (i * jw), k2 / jw, -c2 / jw]])
    return a, np.array([1.0 / jc, 0.0, 0.0, 0.0, 0.0])


def first_mode_period(vehicle: VehicleParams) -> float:
    """Period (s) of the first mode of the slipping driveline of SPEC §2 (the clutch side,
    the clutch torque an input), from the eigenvalues of its linearisation
    (7.38 Hz, 0.136 s with the defaults)."""
    a, _ = clutch_side_model(vehicle)
    modes = [abs(e.imag) for e in np.linalg.eigvals(a) if abs(e.imag) > 1e-9]
    return float(2.0 * np.pi / min(modes)) if modes else 0.0


def setting_columns(settings: Settings, size: int) -> dict[int, float | np.ndarray]:
    """{C slot: a number (every rig) or (size,) values} of ``settings``; a choice as its
    index."""
    out = {}
    for name in SETTING_FIELDS:
        value = settings.choice_index(name) if settings.SPECS[name].choices \
            else getattr(settings, name)
        # a number stays one: assigning it broadcasts, cheaper than np.broadcast_to
        out[getattr(C, name)] = (
            float(value) if isinstance(value, int | float)
            else np.broadcast_to(np.asarray(value, dtype=float), (size,)))
    return out


@dataclass(slots=True)
class Command:
    """One control step's output (arrays of the batch shape; a fresh copy every step)."""

    engine_torque: np.ndarray      # N*m
    clutch_torque: np.ndarray      # N*m, capacity demand >= 0
    slip_speed_ref: np.ndarray     # rad/s
    engine_speed_ref: np.ndarray   # rad/s
    v1: np.ndarray                 # rad/s^2
    v2: np.ndarray                 # rad/s^2
    locked: np.ndarray             # bool
    engine_disturbance: np.ndarray  # N*m, estimated engine-side torque error (observer law)
    clutch_disturbance: np.ndarray  # N*m, estimated clutch-side torque error (observer law)
    no_kill_limit: np.ndarray      # int code into NO_KILL_REASONS (0: engine not below min)


class DecouplingController:
    """Engine- and slip-speed loops decoupled through the rigid driveline model; a batch of
    independent rigs (one per vehicle) stepped by the compiled ``control_batch``."""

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
        n = len(vehicles)
        self.shape = (n,)
        self.params = np.zeros((n, N_CONTROL_PARAMS))
        self.state = np.zeros((n, N_CONTROL_STATE))
        self.commands = np.zeros((n, N_CONTROL_OUT))
        self._speeds = np.zeros((n, N_MEASURED))
        self.set_vehicle(vehicles)
        self.settings = settings
        self.engine_pid = Pid(engine_gains, self.shape,
                              storage=(self.params, C.engine_gains, self.state, X.engine_pid))
        self.slip_pid = Pid(slip_gains, self.shape,
                            storage=(self.params, C.slip_gains, self.state, X.slip_pid))
        self.reset()
        # compile (or load from numba's cache) the step now rather than at the first sample
        control_batch(0.0, self._speeds[:0], self.params[:0], self.state[:0], self.commands[:0])

    def set_vehicle(self, vehicles: VehicleParams | Sequence[VehicleParams]) -> None:
        """Plan with another model of the vehicle (one, or one per rig) from the next step
        on; the engagement state is kept (``reset`` starts a new one)."""
        if isinstance(vehicles, VehicleParams):
            vehicles = [vehicles] * self.shape[0]
        vehicles = list(vehicles)
        if len(vehicles) != self.shape[0]:
            raise ValueError(f"{len(vehicles)} vehicles for {self.shape[0]} rigs")
        for name in MODEL_FIELDS:
            self.params[:, getattr(C, name)] = stacked(vehicles, name)
        self.params[:, C.clutch_side_weight] = [
            (v.clutch_inertia + v.gearbox_inertia) / v.reflected_inertia for v in vehicles]
        self.params[:, C.mode_period] = [first_mode_period(v) for v in vehicles]
        self._road_radius = stacked(vehicles, "wheel_radius")
        self._road_terms = road_load_terms(*(stacked(vehicles, name) for name in (
            "mass", "rolling_resistance", "road_grade", "rolling_speed_band", "air_density",
            "drag_area")))

    @property
    def settings(self) -> Settings:
        return self._settings

    @settings.setter
    def settings(self, settings: Settings) -> None:
        """New settings act at the next step (the engagement state is kept)."""
        reason = settings.validate()
        if reason:
            raise ValueError(reason)
        for column, values in setting_columns(settings, self.shape[0]).items():
            self.params[:, column] = values
        self._settings = settings

    def reset(self) -> None:
        """Forget the engagement: the next step starts a new one from the measured slip."""
        control_reset_batch(self.state, self.commands)
        self.last: Command | None = None

    def set_gains(self, engine_gains: Gains | None = None,
                  slip_gains: Gains | None = None) -> None:
        """New gains act at the next step; the stored integral terms are kept (bumpless)."""
        if engine_gains is not None:
            self.engine_pid.set_gains(engine_gains)
        if slip_gains is not None:
            self.slip_pid.set_gains(slip_gains)

    def load_torque(self, wheel_speed) -> np.ndarray:
        """T_L: road load reflected to the clutch (N*m) at wheel speed (rad/s)."""
        return road_load_torque(np.asarray(wheel_speed, dtype=float), self._road_radius,
                                *self._road_terms) / self.params[:, C.ratio]

    def step(self, time: float, engine_speed, clutch_speed, wheel_speed) -> Command:
        """Commands from speeds (rad/s, scalars or (N,) arrays) measured at ``time`` (s); see
        docs/controllers.md for refused and ignored samples."""
        speeds = self._speeds
        speeds[:, M.engine_speed] = engine_speed
        speeds[:, M.clutch_speed] = clutch_speed
        speeds[:, M.wheel_speed] = wheel_speed
        control_batch(float(time), speeds, self.params, self.state, self.commands)
        u = self.commands.T.copy()  # one copy; the fields are rows of it
        self.last = Command(
            engine_torque=u[U.engine_torque], clutch_torque=u[U.clutch_torque],
            slip_speed_ref=u[U.slip_speed_ref], engine_speed_ref=u[U.engine_speed_ref], v1=u[U.v1],
            v2=u[U.v2], locked=u[U.locked] > 0.5,
            engine_disturbance=u[U.engine_disturbance],
            clutch_disturbance=u[U.clutch_disturbance],
            no_kill_limit=u[U.no_kill_limit].astype(int))
        return self.last

    @property
    def phase(self) -> np.ndarray:
        """The engagement's phase per rig (an index into PHASES)."""
        return self.state[:, X.phase].astype(int)

    @property
    def locked(self) -> np.ndarray:
        """Lock-up declared (bool per rig)."""
        return self.state[:, X.phase] == LOCKED

    @property
    def stall_guard(self) -> np.ndarray:
        """The no-kill guard acted in the last step (bool per rig)."""
        return self.state[:, X.stall_guard] > 0.5

    @property
    def capacity(self) -> np.ndarray:
        """Last clutch capacity command, N*m."""
        return self.state[:, X.capacity].copy()

    @property
    def slip_ref(self) -> np.ndarray:
        return self.state[:, X.slip_ref].copy()

    @property
    def rejected(self) -> int:
        """Samples refused for a non-finite time or speed (all rigs)."""
        return int(self.state[:, X.rejected].sum())

    @property
    def ignored(self) -> int:
        """Samples ignored because their time did not advance (all rigs)."""
        return int(self.state[:, X.ignored].sum())

    @property
    def jumps(self) -> int:
        """Engagements restarted by a sample more than MAX_SAMPLE_GAP after the last one
        (all rigs)."""
        return int(self.state[:, X.jumps].sum())

    @property
    def pid_rejected(self) -> int:
        """Non-finite inputs refused by the two loops."""
        return int(self.state[:, X.engine_pid + PID_STATE.rejected].sum()
                   + self.state[:, X.slip_pid + PID_STATE.rejected].sum())
