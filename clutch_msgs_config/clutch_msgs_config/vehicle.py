"""Vehicle data and the quantities both the plant and the controller derive from it (SI units).

No ROS imports. The values classes are generated from the parameter blocks of ``params``
(``schema.values_dataclass``: one field per parameter, its default and type there, nowhere
else): ``VehicleParams`` from ``params.VEHICLE``, ``PlantParams`` (what only the plant
simulates beyond the vehicle: friction curve, plate temperature, actuator dynamics and the
actuator-side model mismatch) from ``params.CLUTCH_ENGINE + params.ACTUATOR_FAULTS``. Both
build from ROS parameter values with ``from_values``. ``kernel_parameters`` turns them into
the compiled plant kernel's parameter vector (``KERNEL_LAYOUT`` slots), in one place for the
node, the offline simulator and the sweep. ``road_load_terms`` / ``road_load_torque`` are the
one road-load formula of the rig (plant kernel, controller kernel, analysis).
``minimum_lock_time`` / ``lock_time_bound`` are the physics floor of a gear's lock-up time
and the lock-up target derived from it (docs/model.md, "Lock-up time bound").
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from clutch_msgs_config.params import ACTUATOR_FAULTS, CLUTCH_ENGINE, VEHICLE
from clutch_msgs_config.schema import kernel_layout, layout_size, values_dataclass

GRAVITY = 9.81  # m/s^2
FIRST_GEAR_LOCK_TIME = 3.0  # s: the lock-up target of first gear (the paper's launch, kept)
LOCK_TIME_FACTOR = 2.0      # target over the physics floor (``lock_time_bound``)
LOCK_TIME_GRID = 4001       # points of the quadrature of ``minimum_lock_time``


@values_dataclass(VEHICLE, prefix="vehicle.")
class VehicleParams:
    """The vehicle and driveline of SPEC 2 (the ``vehicle.*`` parameters, SI units)."""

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
        return road_load_torque(wheel_speed, self.wheel_radius, *road_load_terms(
            self.mass, self.rolling_resistance, self.road_grade, self.rolling_speed_band,
            self.air_density, self.drag_area))

    def load_torque_at_clutch(self, wheel_speed):
        """T_L: road load reflected to the clutch, N*m."""
        return self.road_load_torque(wheel_speed) / self.ratio

    def as_array(self, plant: PlantParams | None = None) -> np.ndarray:
        """The compiled kernel's whole parameter vector (``KERNEL_FIELDS`` order) for this
        vehicle and ``plant`` (default: ``PlantParams()``, the SPEC 2 clutch and engine)."""
        return kernel_parameters(self, plant)


def road_load_terms(mass, rolling_resistance, road_grade, rolling_speed_band, air_density,
                    drag_area):
    """The constant factors of ``road_load_torque`` for one vehicle: (weight m g in N,
    c_rr cos(theta), sin(theta), rho C_d A / 2 in kg/m, 1 / rolling_speed_band in s/m).
    Plain arithmetic on numpy functions: numba compiles it as it is (``njit(road_load_terms)``)
    and numpy evaluates it on (N,) arrays."""
    return (mass * GRAVITY, rolling_resistance * np.cos(road_grade), np.sin(road_grade),
            0.5 * air_density * drag_area, 1.0 / rolling_speed_band)


def road_load_torque(wheel_speed, wheel_radius, weight, rolling, climbing, drag, inv_band):
    """r_w * F_road(omega_w) in N*m at the wheel speed ``wheel_speed`` (rad/s), the other
    arguments ``wheel_radius`` (m) and ``road_load_terms``; scalars or (N,) arrays. A kernel
    module compiles an uncached twin (``njit(road_load_torque)``) into its cached kernels.

    F_road = m g (c_rr cos(theta) s(v) + sin(theta)) + 1/2 rho C_d A v|v|, with s(v) a smooth
    sign (tanh over ``rolling_speed_band``) so a car at rest with no drive torque stays at rest
    instead of being pushed backwards by its rolling resistance.
    """
    speed = wheel_radius * wheel_speed
    return wheel_radius * (weight * (rolling * np.tanh(speed * inv_band) + climbing)
                           + drag * speed * abs(speed))


@values_dataclass(CLUTCH_ENGINE + ACTUATOR_FAULTS, prefix=("clutch.", "faults."))
class PlantParams:
    """Clutch friction, plate temperature, actuator dynamics and actuator-side model mismatch
    of the plant (SI units, temperatures in degC). The defaults give the SPEC 2 model: flat
    friction, no fade, no lags, no mismatch (``params.PLANT`` documents each)."""

    def as_array(self) -> np.ndarray:
        return np.array([getattr(self, name) for name in PLANT_KERNEL_FIELDS], dtype=float)


# The plant kernel's parameter vector: every number of the vehicle (the engaged gear as its
# total ratio), then every field of PlantParams.
VEHICLE_KERNEL_FIELDS: tuple[str, ...] = (
    *(name for name, spec in VehicleParams.SPECS.items() if spec.kind is float), "ratio")
PLANT_KERNEL_FIELDS: tuple[str, ...] = tuple(PlantParams.SPECS)
KERNEL_FIELDS: tuple[str, ...] = VEHICLE_KERNEL_FIELDS + PLANT_KERNEL_FIELDS
KERNEL_LAYOUT = kernel_layout("PlantKernelParameters", KERNEL_FIELDS)
N_KERNEL_PARAMS = layout_size(KERNEL_LAYOUT)


def kernel_parameters(vehicle: VehicleParams, plant: PlantParams | None = None) -> np.ndarray:
    """One rig's parameter vector for the compiled kernel (``KERNEL_FIELDS`` order)."""
    own = [getattr(vehicle, name) for name in VEHICLE_KERNEL_FIELDS]
    return np.concatenate([np.array(own, dtype=float), (plant or PlantParams()).as_array()])


def stacked(vehicles: list[VehicleParams], name: str) -> np.ndarray:
    """One field (or derived property) of each vehicle of a batch, as an (N,) array."""
    return np.array([getattr(v, name) for v in vehicles], dtype=float)


def minimum_lock_time(vehicle: VehicleParams, engine_speed: float) -> float:
    """t_min in s: the least time the rigid slipping driveline (SPEC 3) needs to bring the
    vehicle side from rest to ``engine_speed`` (rad/s, the engine held there): all the
    engine's full-load torque that does not turn the engine goes through the clutch,
    T_cl = T_max - b_e w_e, and accelerates J_1 against the road load T_L,

        t_min = integral_0^w_e J_1 dw / (T_max - b_e w_e - T_L(w)),  T_L(w) = r_w F_road(w/i)/i,

    trapezoids over ``LOCK_TIME_GRID`` points; ``inf`` when the load reaches the engine's
    surplus torque before the vehicle side reaches ``engine_speed`` (the car cannot be
    launched in this gear). Rigid: the damper and driveshaft compliance and the clutch
    capacity limit are left out, so are actuator lags (docs/model.md)."""
    return _minimum_lock_time(*_lock_time_inputs(vehicle, engine_speed))


def _lock_time_inputs(vehicle: VehicleParams, engine_speed: float) -> tuple:
    """(w_e rad/s, J_1 kg*m^2, T_max - b_e w_e N*m, i, r_w m, ``road_load_terms``): what the
    lock-up time floor of ``vehicle`` to ``engine_speed`` depends on."""
    return (float(engine_speed), vehicle.reflected_inertia,
            vehicle.engine_torque_max - vehicle.engine_damping * float(engine_speed),
            vehicle.ratio, vehicle.wheel_radius,
            road_load_terms(vehicle.mass, vehicle.rolling_resistance, vehicle.road_grade,
                            vehicle.rolling_speed_band, vehicle.air_density, vehicle.drag_area))


def _net_torque(speed, surplus: float, ratio: float, wheel_radius: float, terms: tuple):
    """N*m left to accelerate J_1 at the clutch-side ``speed`` (rad/s, scalar or array)."""
    return surplus - road_load_torque(speed / ratio, wheel_radius, *terms) / ratio


@lru_cache(maxsize=256)
def _minimum_lock_time(engine_speed: float, inertia: float, surplus: float, ratio: float,
                       wheel_radius: float, terms: tuple) -> float:
    if engine_speed <= 0.0:
        return 0.0
    speed = np.linspace(0.0, engine_speed, LOCK_TIME_GRID)  # clutch side, rad/s
    net = _net_torque(speed, surplus, ratio, wheel_radius, terms)
    if np.any(net <= 0.0):
        return math.inf
    rate = inertia / net  # s per rad/s of clutch-side speed
    return float(np.sum(0.5 * (rate[1:] + rate[:-1]) * np.diff(speed)))


def _floor_is_short(engine_speed: float, inertia: float, surplus: float, ratio: float,
                    wheel_radius: float, terms: tuple) -> bool:
    """True when ``LOCK_TIME_FACTOR * minimum_lock_time`` cannot exceed
    ``FIRST_GEAR_LOCK_TIME``, known without the quadrature (``_lock_time_inputs``): with a
    road load that does not fall with speed (weight, rolling resistance, drag and 1/band not
    negative) the integrand J_1 / net(w) grows with w, so every trapezoid of the quadrature is
    at most its right end's value and the sum at most w_e J_1 / net(w_e). A sweep's lower
    gears (t_min ~0.4 s in first) skip the 4001-point quadrature; the bound is the same
    number either way."""
    if engine_speed <= 0.0:
        return True
    if not all(term >= 0.0 for term in (terms[0], terms[1], terms[3], terms[4])):
        return False  # a load that may fall with speed: the quadrature decides
    net = _net_torque(engine_speed, surplus, ratio, wheel_radius, terms)
    if not net > 0.0:
        return False
    most = engine_speed * inertia / net  # s, over the quadrature's sum
    return LOCK_TIME_FACTOR * most <= FIRST_GEAR_LOCK_TIME * (1.0 - 1e-9)


def lock_time_bound(vehicle: VehicleParams, engine_speed_min: float) -> float | None:
    """The lock-up target of ``vehicle``'s gear in s: max(FIRST_GEAR_LOCK_TIME,
    LOCK_TIME_FACTOR * t_min) with t_min the ``minimum_lock_time`` to ``engine_speed_min``
    (the controller's no-kill bound, the lowest speed it may lock at); None when t_min is
    infinite (no launch possible). The factor 2 is the time a lock-up with no lurch needs
    at the same peak torque: the clutch-side acceleration falling linearly from its full
    value to zero at lock-up (d slip/dt -> 0) gains half the speed of a constant one."""
    inputs = _lock_time_inputs(vehicle, engine_speed_min)
    if _floor_is_short(*inputs):
        return FIRST_GEAR_LOCK_TIME
    floor = _minimum_lock_time(*inputs)
    if not math.isfinite(floor):
        return None
    return max(FIRST_GEAR_LOCK_TIME, LOCK_TIME_FACTOR * floor)
