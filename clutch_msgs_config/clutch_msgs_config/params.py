"""The rig's parameters, declared once (no ROS imports).

Each parameter is a ``schema.ParamSpec`` (name, default, description, unit, range, choices,
read-only) in one table per block: ``VEHICLE``; the plant's ``TWO_PLATE``,
``SENSOR_FAULTS``, ``ACTUATOR_FAULTS`` and ``CLUTCH_ENGINE`` inside ``PLANT``; ``CONTROLLER``;
``CAN_BRIDGE``; ``PROCESS``; ``FOXGLOVE``. From these tables come the nodes' ROS descriptors
and checks (``ros_params``), the typed values (``vehicle.VehicleParams`` / ``PlantParams``,
``clutch_plant.faults.FaultSettings``, ``clutch_plant.two_plate.TwoPlateParams``), the plant
kernel's parameter layout (``vehicle.KERNEL_LAYOUT``), docs/parameters.md and the shipped
parameter files (``python -m clutch_msgs_config.params [yaml DIR]``).

A value is checked by ``schema.check_value`` (type, choices, range), a set of values by the
``CROSS_RULES`` (``check_consistency``): the nodes for every set request, the offline
simulator and the sweep for their overrides (``validate_overrides``).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping
from typing import Any

from clutch_msgs_config.schema import (
    ParameterError,
    ParamSpec,
    ParamValue,
    check_value,
    coerce,
    order_reason,
)
from clutch_msgs_config.schema import spec as _spec

__all__ = ["ParamSpec", "ParamValue", "ParameterError", "check_value"]


# --------------------------------------------------------------------------- vehicle model
# Defaults: SPEC §2 (Glielmo-Vasca / Bemporad benchmark, SAE 2000-01-0837; typical car).
# Read-only everywhere: changing an inertia or a ratio under a running integrator is unsafe.
VEHICLE: tuple[ParamSpec, ...] = tuple(
    _spec(f"vehicle.{n}", d, desc, u, min=lo, max=hi, read_only=True)
    for n, d, desc, u, lo, hi in (
        ("engine_inertia", 0.2, "engine and flywheel inertia J_e", "kg*m^2", 1e-4, 100.0),
        ("clutch_inertia", 0.01, "clutch disc inertia J_c", "kg*m^2", 1e-5, 100.0),
        ("gearbox_inertia", 0.01, "gearbox input inertia J_g", "kg*m^2", 1e-5, 100.0),
        ("engine_damping", 0.03, "engine viscous friction b_e", "N*m*s/rad", 0.0, 100.0),
        ("damper_stiffness", 1000.0, "clutch damper spring k_1", "N*m/rad", 1.0, 1e7),
        ("damper_damping", 1.0, "clutch damper damping c_1", "N*m*s/rad", 0.0, 1e4),
        ("gear_ratios", [3.5, 2.1, 1.4, 1.0, 0.8], "gearbox ratios of gears 1..n", "1", 0.1, 20.0),
        ("final_drive", 3.9, "final drive ratio", "1", 0.1, 20.0),
        ("gear", 1, "engaged gear (1-based index into gear_ratios)", "1", 1, 10),
        ("driveshaft_stiffness", 8000.0, "driveshaft spring k_2", "N*m/rad", 1.0, 1e8),
        ("driveshaft_damping", 50.0, "driveshaft damping c_2", "N*m*s/rad", 0.0, 1e5),
        ("mass", 1200.0, "vehicle mass m", "kg", 1.0, 1e5),
        ("wheel_radius", 0.3, "rolling radius r_w", "m", 0.05, 2.0),
        ("wheel_inertia", 4.0, "inertia of all wheels together (4 x 1)", "kg*m^2", 0.0, 1e3),
        ("rolling_resistance", 0.013, "rolling resistance coefficient c_rr", "1", 0.0, 0.5),
        ("drag_area", 0.7, "aerodynamic drag area C_d*A", "m^2", 0.0, 20.0),
        ("air_density", 1.2, "air density rho", "kg/m^3", 0.0, 5.0),
        ("road_grade", 0.0, "road grade angle theta (uphill > 0)", "rad", -0.5, 0.5),
        ("rolling_speed_band", 0.01, "vehicle speed over which rolling resistance builds up "
         "(smooth sign, keeps a car at rest at rest)", "m/s", 1e-5, 1.0),
        ("friction_ratio", 1.2, "static over kinetic friction mu_s/mu_k", "1", 1.0, 3.0),
        ("stick_band", 0.1, "Karnopp band DV: |slip| below which the clutch may stick",
         "rad/s", 1e-6, 10.0),
        ("clutch_torque_max", 400.0, "clutch actuator capacity limit", "N*m", 0.0, 1e4),
        ("engine_torque_max", 150.0, "engine full-load torque (flat curve)", "N*m", 0.0, 1e4),
        ("engine_torque_min", 0.0, "engine minimum torque (flat curve)", "N*m", -1e4, 1e4),
        ("engine_stall_speed", 50.0, "engine stalls below this speed", "rad/s", 0.0, 1000.0),
    )
)

# --------------------------------------------------------------------------- plant node
# The paper's basic two-plate model (clutch_plant.two_plate.TwoPlateParams)
TWO_PLATE: tuple[ParamSpec, ...] = tuple(
    _spec(f"two_plate.{n}", d, desc, u, min=lo, max=hi, read_only=True)
    for n, d, desc, u, lo, hi in (
        ("driver_inertia", 1.0, "two-plate model: driver plate inertia J_1", "kg*m^2",
         1e-4, 1e3),
        ("driven_inertia", 1.0, "two-plate model: driven plate inertia J_2", "kg*m^2",
         1e-4, 1e3),
        ("viscous", 0.6, "two-plate model: viscous friction (each plate, and coupling)",
         "N*m*s/rad", 0.0, 1e3),
        ("coulomb", 0.4, "two-plate model: Coulomb friction of the coupling", "N*m", 0.0,
         1e3),
        ("stiffness", 2000.0, "two-plate model: K of the plotted plate torque K*theta",
         "N*m/rad", 0.0, 1e7),
    )
)

# Sensor faults between the driveline and the interface (live; clutch_plant.faults.FaultSettings)
SENSOR_FAULTS: tuple[ParamSpec, ...] = (
    _spec("faults.noise.engine_speed", 0.0, "white noise on the measured engine speed (sigma)",
          "rad/s", min=0.0, max=100.0),
    _spec("faults.noise.clutch_speed", 0.0, "white noise on the measured clutch speed (sigma)",
          "rad/s", min=0.0, max=100.0),
    _spec("faults.noise.wheel_speed", 0.0, "white noise on the measured wheel speed (sigma)",
          "rad/s", min=0.0, max=100.0),
    _spec("faults.sensor_delay", 0.0, "pure delay of the measured speeds", "s", min=0.0,
          max=1.0),
    _spec("faults.drop_rate", 0.0, "probability that a state sample is not published "
          "(realtime only)", "1", min=0.0, max=1.0),
    _spec("faults.frozen", False, "the measured speeds stop changing (a dead sensor)"),
    _spec("faults.seed", 0, "seed of the noise and drop generator", "1", min=0, max=2**31 - 1,
          read_only=True),
)

# Actuator side and model mismatch (live), simulated inside the plant kernel (PlantParams)
ACTUATOR_FAULTS: tuple[ParamSpec, ...] = (
    _spec("faults.actuator_lag", 0.0, "extra first-order lag of both torque actuators, added "
          "to engine.torque_lag and clutch.actuator_lag", "s", min=0.0, max=5.0),
    _spec("faults.actuator_offset.engine", 0.0, "offset added to the demanded engine torque "
          "(absolute engine torque error)", "N*m", min=-500.0, max=500.0,
          field="engine_torque_offset"),
    _spec("faults.actuator_offset.clutch", 0.0, "offset added to the commanded clutch "
          "capacity", "N*m", min=-500.0, max=500.0, field="clutch_torque_offset"),
    _spec("faults.engine_torque_error", 0.0, "relative engine torque error: the engine "
          "produces (1 + this) * demand + actuator_offset.engine, within its limits", "1",
          min=-0.9, max=1.0),
    _spec("faults.friction_error", 0.0, "actual over believed friction coefficient minus 1 "
          "(e.g. -0.2: the clutch transmits 20 % less than commanded)", "1", min=-0.9,
          max=2.0),
)

# Realistic clutch and engine of SPEC 4a (PlantParams); the defaults keep the SPEC 2 model
# exactly. The field names of PlantParams say which actuator a lag or rate belongs to.
_CLUTCH_ENGINE_FIELDS = {"engine.torque_lag": "engine_torque_lag",
                         "clutch.actuator_lag": "clutch_actuator_lag",
                         "clutch.actuator_rise_rate": "clutch_rise_rate",
                         "clutch.actuator_fall_rate": "clutch_fall_rate"}
CLUTCH_ENGINE: tuple[ParamSpec, ...] = tuple(
    _spec(n, d, desc, u, min=lo, max=hi, read_only=True, field=_CLUTCH_ENGINE_FIELDS.get(n, ""))
    for n, d, desc, u, lo, hi in (
        ("clutch.mu_kinetic", 0.35, "kinetic friction coefficient mu_k at the reference "
         "temperature; the controller's capacity command assumes it (mu_nominal); "
         "mu_s = vehicle.friction_ratio * mu_k", "1", 0.01, 2.0),
        ("clutch.stribeck_speed", 0.0, "slip speed omega_s over which mu falls from mu_s "
         "to mu_k (exp(-(|slip|/omega_s)^2); 0: a step at breakaway, the Karnopp clutch; "
         "else at least 1, steeper curves need a finer integration_step)", "rad/s", 0.0,
         1000.0),
        ("clutch.friction_slope", 0.0, "slope sigma of mu over |slip| (a negative slope "
         "excites judder of the first driveline mode)", "s/rad", -0.01, 0.01),
        ("clutch.fade_coefficient", 0.0, "relative change of mu per kelvin of plate "
         "temperature above clutch.reference_temperature (fade: < 0)", "1/K", -0.01,
         0.01),
        ("clutch.reference_temperature", 20.0, "plate temperature at which mu has its "
         "nominal value", "degC", -50.0, 500.0),
        ("clutch.thermal_capacity", 3000.0, "heat capacity C_th of the lumped plates "
         "(pressure plate and flywheel face)", "J/K", 10.0, 1e6),
        ("clutch.thermal_resistance", 0.2, "thermal resistance R_th from the plates to the "
         "bell housing air (R_th * C_th >= 0.01 s, far above an integration step)", "K/W",
         1e-3, 1e6),
        ("clutch.ambient_temperature", 20.0, "bell housing air temperature T_amb", "degC",
         -50.0, 200.0),
        ("clutch.initial_temperature", 20.0, "plate temperature at start", "degC", -50.0,
         500.0),
        ("engine.torque_lag", 0.0, "first-order time constant from demanded to produced "
         "engine torque (manifold filling; 0: none)", "s", 0.0, 5.0),
        ("clutch.actuator_lag", 0.0, "first-order time constant from commanded to applied "
         "clutch capacity (0: none)", "s", 0.0, 5.0),
        ("clutch.actuator_rise_rate", 0.0, "rise rate limit of the applied capacity "
         "(0: none)", "N*m/s", 0.0, 1e6),
        ("clutch.actuator_fall_rate", 0.0, "fall rate limit of the applied capacity "
         "(0: none)", "N*m/s", 0.0, 1e6),
    )
)

PLANT: tuple[ParamSpec, ...] = (
    _spec("model", "driveline", "plant model: the driveline of SPEC 2, or the paper's basic "
          "two-plate model (section III; its engine-torque command is the input torque)",
          read_only=True, choices=("driveline", "basic_two_plate")),
    *TWO_PLATE,
    _spec("time_mode", "realtime", "realtime: step on the wall clock; lockstep: publish /clock "
          "and advance only when the controller has answered", read_only=True,
          choices=("realtime", "lockstep")),
    _spec("control_rate", 1000.0, "rate of state samples (one control period each)", "Hz",
          min=10.0, max=10000.0, read_only=True),
    _spec("integration_step", 2.5e-4, "fixed internal integration step (RK4); must divide the "
          "control period", "s", min=1e-6, max=0.01, read_only=True),
    _spec("initial_engine_speed", 100.0, "engine speed at start", "rad/s", min=0.0, max=1000.0,
          read_only=True),
    _spec("initial_vehicle_speed", 0.0, "vehicle speed at start (clutch side follows it)",
          "m/s", min=0.0, max=100.0, read_only=True),
    _spec("stop_time", 0.0, "simulation time at which the plant stops (0: never)", "s",
          min=0.0, max=1e6),
    _spec("lockstep_timeout", 0.5, "lockstep: re-send an unanswered state after this wall time",
          "s", min=0.01, max=60.0),
    _spec("command_timeout", 0.1, "realtime: commands older than this make the plant open the "
          "clutch and hold idle (0: off)", "s", min=0.0, max=10.0),
    _spec("safe_clutch_ramp", 2000.0, "rate at which the capacity falls to 0 when commands are "
          "stale", "N*m/s", min=1.0, max=1e6),
    _spec("idle_speed", 80.0, "engine speed the idle governor holds when commands are stale",
          "rad/s", min=0.0, max=500.0),
    _spec("idle_gain", 2.0, "idle governor gain", "N*m*s/rad", min=0.0, max=1000.0),
    _spec("wait_for_subscribers", 0, "hold simulated time at 0 until the state topic has this "
          "many subscribers and (if > 0) a controller has sent its greeting, a safe command "
          "with seq -1 once its state reader has found the plant (the launcher waits for the "
          "controller and the recorder)", "1",
          min=0, max=100, read_only=True),
    _spec("wait_for_recorder", False, "hold simulated time at 0 until a recorder reports that "
          "it has matched every plant topic it records and each plant topic has its "
          "subscribers matched; in lockstep also stay at most record_lead_max samples ahead "
          "of what the recorder has written (a complete bag at any load)", read_only=True),
    _spec("record_lead_max", 500, "lockstep with wait_for_recorder: samples the plant may run "
          "ahead of the last sample the recorder wrote (below the writers' history of 1000)",
          "1", min=1, max=900, read_only=True),
    *SENSOR_FAULTS,
    *ACTUATOR_FAULTS,
    *CLUTCH_ENGINE,
    _spec("publish_signals", True, "also publish every signal as its own Float64/Bool topic",
          read_only=True),
    _spec("signal_rate", 100.0, "rate of the per-signal topics (plots, dashboards); the state "
          "topic always carries every sample (0: every sample)", "Hz", min=0.0, max=10000.0,
          read_only=True),
)

# --------------------------------------------------------------------------- controller node
ANTIWINDUP = ("none", "back_calculation", "conditional_integration")


def _pid_specs(prefix: str, p: float, i: float, d: float, u_max: float,
               i_max: float, what: str) -> tuple[ParamSpec, ...]:
    return (
        _spec(f"{prefix}.p", p, f"{what} proportional gain", "1/s", min=0.0, max=1e4),
        _spec(f"{prefix}.i", i, f"{what} integral gain", "1/s^2", min=0.0, max=1e4),
        _spec(f"{prefix}.d", d, f"{what} derivative gain", "1", min=0.0, max=1e4),
        _spec(f"{prefix}.i_clamp_min", -i_max, f"{what} integral term lower clamp", "rad/s^2",
              min=-1e6, max=1e6),
        _spec(f"{prefix}.i_clamp_max", i_max, f"{what} integral term upper clamp", "rad/s^2",
              min=-1e6, max=1e6),
        _spec(f"{prefix}.u_clamp_min", -u_max, f"{what} output lower clamp", "rad/s^2",
              min=-1e6, max=1e6),
        _spec(f"{prefix}.u_clamp_max", u_max, f"{what} output upper clamp", "rad/s^2",
              min=-1e6, max=1e6),
        _spec(f"{prefix}.antiwindup_strategy", "conditional_integration",
              f"{what} anti-windup", choices=ANTIWINDUP),
        _spec(f"{prefix}.tracking_time_constant", 0.05, f"{what} back-calculation tracking "
              "time constant", "s", min=1e-4, max=100.0),
        _spec(f"{prefix}.d_filter_time_constant", 0.005, f"{what} derivative low-pass time "
              "constant (0: unfiltered)", "s", min=0.0, max=10.0),
    )


# The controller's belief about the vehicle, wrong on purpose (a named model mismatch): the
# controller's model is the vehicle (its own vehicle.* parameters, or the plant's published
# vehicle when they differ) with these errors applied (clutch_controller.belief).
MODEL_ERROR: tuple[ParamSpec, ...] = (
    _spec("model_error.gear", 0, "the gear the controller believes engaged (0: the vehicle's "
          "own vehicle.gear)", "1", min=0, max=10, read_only=True),
    *(_spec(f"model_error.{n}", 0.0, f"relative error of the believed {what}: the "
            f"controller's model has (1 + this) * vehicle.{n}", "1", min=-0.9, max=2.0,
            read_only=True)
      for n, what in (("mass", "vehicle mass"), ("engine_inertia", "engine inertia J_e"),
                      ("clutch_inertia", "clutch disc inertia J_c"),
                      ("gearbox_inertia", "gearbox input inertia J_g"))),
)

# Defaults: the disturbance-observer law of docs/robustness.md. The paper's controller
# (section V: engine 0.875/0.012/0.017, slip 1.52/0.0085/0.018, gamma 5) is the preset
# config/paper.yaml.
OBSERVER_LAW = "disturbance_observer: "
CONTROLLER: tuple[ParamSpec, ...] = (
    _spec("law", "disturbance_observer", "control law: decoupling (the paper's, on the "
          "measured speeds and the model torques) or disturbance_observer (the same "
          "decoupling on observer estimates of the speeds and of the engine-side and "
          "whole-driveline torque errors, with a terminal phase in which the engine closes "
          "the slip); acts at the next sample, a switch to the observer law starts its "
          "observers from the measured speeds", choices=("decoupling", "disturbance_observer")),
    *_pid_specs("engine_pid", 8.0, 16.0, 0.0, 1000.0, 200.0, "engine-speed loop v1"),
    *_pid_specs("slip_pid", 9.0, 16.0, 0.0, 2000.0, 500.0, "slip-speed loop v2"),
    _spec("slip_reference.shape", "smooth", "exponential: the paper's (slip0 + undershoot) "
          "exp(-gamma t) - undershoot; smooth: (slip0 + undershoot) exp(-gamma t) (1 + gamma t "
          "+ (gamma t)^2/2) - undershoot, the step response of three equal lags (its slope and "
          "curvature start at 0: the clutch torque rises without a step of its rate)",
          choices=("exponential", "smooth")),
    _spec("slip_reference.gamma", 6.4, "decay rate gamma of the slip reference", "1/s",
          min=0.01, max=100.0),
    _spec("slip_reference.undershoot", 0.5, "the slip reference decays towards -undershoot, "
          "so it crosses 0 in finite time (0: the paper's slip0 exp(-gamma t), which only "
          "approaches it)", "rad/s", min=0.0, max=50.0),
    _spec("slip_reference.feedforward", True, "add the reference slope to v2"),
    _spec("slip_reference.tail_torque_rate", 150.0, OBSERVER_LAW + "gamma is lowered in a "
          "gear whose reflected inertia J_1 would make the clutch torque fall faster than this "
          "as the slip closes: gamma_g = min(gamma, sqrt(rate / (J_1 (observer.terminal_slip "
          "+ undershoot)))) (first gear of the shipped vehicle: 140 N*m/s at gamma 6.4, "
          "unchanged; 0: gamma in every gear)", "N*m/s", min=0.0, max=1e5),
    _spec("engine_speed_reference", 100.0, "engine speed to hold during the engagement",
          "rad/s", min=0.0, max=1000.0),
    _spec("engine_speed_min", 90.0, "lower limit of the engine-speed command (no-kill)",
          "rad/s", min=0.0, max=1000.0),
    _spec("engine_drag_compensation", True, "add the model's engine friction b_e*omega_e "
          "to T_e"),
    _spec("lock_slip_threshold", 0.15, "|slip| below which the controller treats the clutch "
          "as stuck (lock_dwell long: locked, then it clamps it); the disturbance_observer "
          "law judges the low-passed disc slip, in its terminal phase the observed slip",
          "rad/s", min=1e-4, max=50.0),
    _spec("lock_dwell", 0.1, "the slip must stay below lock_slip_threshold this long before "
          "the controller declares lock-up and clamps the clutch (0: at once)", "s",
          min=0.0, max=1.0),
    _spec("clutch_rate_max", 300.0, "rise rate limit of the capacity while slipping (actuator "
          "rate; a faster rise kicks the 7-8 Hz driveline mode)", "N*m/s", min=1.0, max=1e6),
    _spec("clamp_rate", 500.0, "capacity ramp after lock-up, towards clutch_torque_max",
          "N*m/s", min=1.0, max=1e6),
    _spec("clamp_reference_ratio", 13.65, OBSERVER_LAW + "below this total ratio (gear "
          "times final drive) the capacity's ramp after lock-up is clamp_rate scaled by the "
          "gear's ratio over this, as the lurch bound is (0: clamp_rate in every gear; the "
          "default is the shipped vehicle's first gear)", "1", min=0.0, max=100.0),
    _spec("stall_guard_horizon", 0.1, "no-kill guard: if the engine speed, extrapolated this "
          "far ahead, falls below engine_speed_min, the clutch torque is cut so the engine "
          "can recover (0: off)", "s", min=0.0, max=2.0),
    _spec("stall_guard.margin", 2.0, "no-kill supervisor on the measured engine speed: it "
          "acts once the low-passed measured speed, extrapolated stall_guard_horizon + "
          "observer.clutch_lag (the believed actuator lag) ahead, falls below "
          "engine_speed_min + this (engine torque to engine_torque_max, the clutch capacity "
          "under a PI ceiling on that speed; also a locked clutch)", "rad/s",
          min=0.0, max=50.0),
    _spec("stall_guard.lift_floor", False, OBSERVER_LAW + "no-kill supervisor: while the "
          "low-passed measured engine speed is still stall_guard.margin above the guard level "
          "and only its prediction is below it (by less than stall_guard.margin), the engine "
          "torque floor is the torque that carries the clutch under the ceiling and lifts the "
          "prediction back to the level within stall_guard_horizon, not engine_torque_max "
          "(which flares the engine on a dip it need not catch); not with an "
          "observer.sensor_delay, whose measured speed is known to be late; off by default: "
          "with a lower gear believed than engaged it keeps the car from locking, "
          "docs/controllers.md)"),
    _spec("stall_guard.headroom", 0.1, OBSERVER_LAW + "no-kill supervisor: the share of the "
          "engine's torque headroom (engine_torque_max less the engine torque last sent, "
          "over the engine inertia, from observer.engine_lag on) its prediction credits "
          "before it takes over: a dip the engine can still stop by itself is the law's, "
          "not a rescue (0: the prediction on the measured rate alone)", "1",
          min=0.0, max=1.0),
    _spec("stall_guard.p", 15.0, "no-kill supervisor: proportional gain of its clutch "
          "capacity ceiling on the predicted engine speed below the guard level",
          "N*m*s/rad", min=0.0, max=100.0),
    _spec("stall_guard.i", 20.0, "no-kill supervisor: integral gain of its clutch capacity "
          "ceiling (the ceiling moves this fast per rad/s of error; it also releases the "
          "clutch again at this rate once the engine is above the guard level)", "N*m/rad",
          min=0.0, max=1000.0),
    _spec("stall_guard.filter", 0.02, "no-kill supervisor: time constant of the low-pass on "
          "the measured engine speed (sensor noise)", "s", min=0.0, max=0.2),
    _spec("observer.engine_bandwidth", 40.0, OBSERVER_LAW + "bandwidth w_o of the engine "
          "observer (engine speed and its torque error d_e, which a clutch torque error "
          "enters first; 0: off, the measured speed, no estimate)", "rad/s", min=0.0,
          max=200.0),
    _spec("observer.driveline_bandwidth", 5.0, OBSERVER_LAW + "bandwidth of the observer "
          "of the whole driveline's momentum speed (J_e w_e + J_1 w_cs)/(J_e + J_1) and its "
          "torque error S; the clutch side's error is S - d_e (0: off, S = 0)", "rad/s",
          min=0.0, max=200.0),
    _spec("observer.damping", 0.7, OBSERVER_LAW + "damping ratio zeta of the observers' "
          "error dynamics", "1", min=0.1, max=5.0),
    _spec("observer.ramp", True, OBSERVER_LAW + "the engine observer also estimates the rate "
          "of d_e, so an error growing with the clutch torque (a friction error) is tracked "
          "without lag; error dynamics (s + w_o)(s^2 + 2 zeta w_o s + w_o^2)"),
    _spec("observer.engine_lag", 0.025, OBSERVER_LAW + "first-order lag from the engine "
          "torque command to the produced torque that the observers assume", "s", min=0.0,
          max=1.0),
    _spec("observer.clutch_lag", 0.025, OBSERVER_LAW + "first-order lag from the clutch "
          "command to the applied capacity that the observers assume", "s", min=0.0,
          max=1.0),
    _spec("observer.sensor_delay", 0.0, OBSERVER_LAW + "the believed transport delay of the "
          "speed measurements: the observers run on the measured speeds with the commands "
          "that were in force that long ago, and their estimates are carried forward over it "
          "with the commands sent since (a Smith predictor; the no-kill supervisor stays on "
          "the measured speed as it comes); 0: no delay", "s", min=0.0, max=0.06),
    _spec("observer.late_lock", True, OBSERVER_LAW + "with an observer.sensor_delay, "
          "lock-up is declared only once the measured disc slip itself (late, not carried "
          "forward) is inside the lock band too: a prediction off by an actuator lag the "
          "model does not have cannot clamp a disc still slipping"),
    _spec("observer.clutch_command_filter", 0.01, OBSERVER_LAW + "time constant of each of "
          "two low-pass stages on the clutch capacity command (0: none)", "s", min=0.0,
          max=0.2),
    _spec("observer.slip_filter", 0.02, OBSERVER_LAW + "time constant of the low-pass on "
          "the disc slip (estimated engine speed minus measured disc speed): lock-up is judged "
          "on it outside the terminal phase, the terminal phase's slip observer starts from "
          "it (with observer.terminal_bandwidth 0 the terminal phase's PI closes a blend of it "
          "and the rigid slip, and lock-up is judged on it there too)", "s", min=0.0,
          max=1.0),
    _spec("observer.terminal_slip", 5.0, OBSERVER_LAW + "the terminal phase begins when the "
          "slip reference, or the measured disc slip 0.1 s ahead, is below this (or the "
          "clutch is at its floor with the slip half closed): the clutch torque settles "
          "within one period of the first driveline mode and holds, the engine closes the "
          "slip (on the observed disc slip, see observer.terminal_bandwidth; 0: never)",
          "rad/s", min=0.0, max=1000.0),
    _spec("observer.terminal_catch_up", 5.0, OBSERVER_LAW + "in a gear above first (total "
          "ratio below clamp_reference_ratio) whose slip_reference.tail_torque_rate lowers "
          "gamma: while the terminal phase's observed slip lags its reference by more than "
          "observer.terminal_catch_up_margin (a clutch weaker than it is told, the slip "
          "stalling), the terminal decay rate rises at this rate, up to the gear's gamma_g "
          "(0: it keeps the rate it began with)",
          "1/s^2", min=0.0, max=1000.0),
    _spec("observer.terminal_catch_up_margin", 1.0, OBSERVER_LAW + "the lag of the observed "
          "slip behind the terminal reference above which observer.terminal_catch_up acts",
          "rad/s", min=0.0, max=100.0),
    _spec("observer.terminal_bandwidth", 8.0, OBSERVER_LAW + "bandwidth of the terminal "
          "phase's slip observer (the measured disc slip and the slip rate the plan misses); "
          "the engine then closes the slip towards -undershoot from the observed slip, and "
          "lock-up is judged on it (0: a PI on the blended rigid and low-passed disc slip "
          "against an exponential reference, lock-up judged on the low-passed disc slip)",
          "rad/s", min=0.0, max=100.0),
    _spec("observer.terminal_engine_filter", 0.05, OBSERVER_LAW + "time constant of the "
          "low-pass on the engine's torque error d_e in the terminal phase's engine torque "
          "(the slip observer makes up its lag; only with observer.terminal_bandwidth > 0)",
          "s", min=1e-3, max=1.0),
    _spec("friction_belief.stribeck_speed", 0.0, OBSERVER_LAW + "the slip speed over which "
          "the controller believes the friction coefficient falls from mu_s = "
          "vehicle.friction_ratio * mu_k at zero slip to mu_k, mu(slip) = mu_k (1 + "
          "(friction_ratio - 1) exp(-(slip/this)^2)) (the plant's clutch.stribeck_speed): the "
          "clutch command is divided by the believed mu(slip)/mu_k so the transmitted torque "
          "follows the law's, the observers model the torque it transmits, and the stuck "
          "clutch gets its static margin back (0: mu = mu_k, nothing is compensated)",
          "rad/s", min=0.0, max=100.0),
    _spec("friction_belief.damping_gain", 4.0, OBSERVER_LAW + "with a believed Stribeck "
          "curve: the clutch command also moves with the disc slip's deviation from its "
          "low-pass (observer.slip_filter), by this multiple of the believed fall of the "
          "transmitted torque per rad/s of slip, so the disc's slip is damped where the "
          "friction's negative slope undamps the first driveline mode (0: off)", "1",
          min=0.0, max=20.0),
    _spec("friction_belief.static_margin", 0.03, OBSERVER_LAW + "with a believed Stribeck "
          "curve: the compensation stops at mu_s/mu_k over (1 + this), so the clutch sticks "
          "with its static capacity this share above the torque it carried", "1", min=0.0,
          max=1.0),
    _spec("friction_belief.stick_release", 0.1, OBSERVER_LAW + "with a believed Stribeck "
          "curve: once the slip is inside the lock band (it seems stuck) the compensation "
          "fades out with this time constant, so the static capacity rises to friction_ratio "
          "times the torque the clutch carries and it does not break free", "s",
          min=1e-3, max=1.0),
    _spec("friction_belief.terminal_undershoot", 0.1, OBSERVER_LAW + "with a believed "
          "Stribeck curve: the undershoot the terminal phase closes the slip towards (in "
          "place of slip_reference.undershoot), so the disc reaches the stick band slowly: "
          "its first contact there breaks free and the disc sticks again at the rate it "
          "closes with (docs/controllers.md, \"Friction compensation\")", "rad/s", min=0.0,
          max=100.0),
    _spec("friction_belief.terminal_rate", 2.5, OBSERVER_LAW + "with a believed Stribeck "
          "curve: the terminal phase closes the slip no faster than this times "
          "friction_belief.stribeck_speed (rad/s^2): the believed curve's torque rise per "
          "second, T (-dmu/dslip)/mu_k times the closing rate, is then the same on a steep "
          "curve as on a flat one, so the engine follows it (docs/controllers.md, \"Friction "
          "compensation\"; 0: no limit)", "1/s", min=0.0, max=100.0),
    _spec("observer.hold_engine_reserve", 30.0, OBSERVER_LAW + "the terminal hold is kept "
          "to the clutch torque at which the engine, at its full torque less J_e times this, "
          "carries the clutch side's acceleration in the engaged gear (J_1 from the gear): "
          "the engine keeps this acceleration in reserve to close the slip (0: no ceiling)",
          "rad/s^2", min=0.0, max=500.0),
    _spec("observer.hold_clutch_margin", 0.6, OBSERVER_LAW + "the terminal hold's ceiling "
          "(observer.hold_engine_reserve > 0) allows for a clutch that transmits this share "
          "more than the command's rise above the hold's start, where the torque errors were "
          "learnt (a friction error scales the torque with the command; 0: the errors held "
          "as they were at the start)", "1", min=0.0, max=5.0),
    _spec("drive_away_acceleration", 20.0, OBSERVER_LAW + "the clutch-side acceleration the "
          "terminal hold aims at, kept within [0.5, 2] times this; the engine and the car go "
          "on at that acceleration through lock-up, fading with a 0.5 s time constant after it",
          "rad/s^2", min=0.0, max=200.0),
    _spec("feedback_timeout", 0.1, "feedback older than this makes the controller command "
          "safe torques (0: off)", "s", min=0.0, max=10.0),
    _spec("frozen_feedback_timeout", 0.5, "bit-identical speeds for this long, while the "
          "plant reports torque on a slipping clutch, count as stale feedback (a frozen "
          "sensor; 0: off)", "s", min=0.0, max=10.0),
    *MODEL_ERROR,
    _spec("vehicle_mismatch", "adopt", "reaction when the plant's published vehicle "
          "(/clutch_rig/vehicle) differs from this node's vehicle.* values (a warning naming "
          "each difference and a /diagnostics status while it lasts, either way): adopt (plan "
          "with the plant's vehicle, model_error.* on top, from the next sample) or refuse "
          "(clutch open, engine held at engine_speed_reference, /diagnostics ERROR, until "
          "they agree)", choices=("adopt", "refuse")),
    _spec("enabled", True, "false: command the clutch open and the engine to hold"),
    _spec("open_loop.enabled", False, "answer every sample with the fixed torques below "
          "instead of the decoupling controller (paper VI.2 open-loop runs)"),
    _spec("open_loop.engine_torque", 60.0, "fixed engine torque in open loop", "N*m",
          min=-1e4, max=1e4),
    _spec("open_loop.clutch_torque", 50.0, "fixed clutch torque in open loop", "N*m",
          min=0.0, max=1e4),
)

# --------------------------------------------------------------------------- node process
# Real-time settings of a node's process (both nodes), applied once at start to every thread
# of the process; each falls back gracefully (logged once, shown on /diagnostics).
PROCESS: tuple[ParamSpec, ...] = (
    _spec("process.sched_priority", 0, "SCHED_FIFO priority of the node's threads (0: normal "
          "scheduling; the rig uses 80 in realtime mode)", "1", min=0, max=98, read_only=True),
    _spec("process.cpus", "", "CPUs the node's threads may run on, e.g. '1' or '0,1' (empty: "
          "any)", read_only=True),
    _spec("process.lock_memory", False, "mlockall(MCL_CURRENT | MCL_FUTURE): no page faults "
          "to disk in the loop", read_only=True),
    _spec("process.cpu_dma_latency", -1, "PM QoS request on /dev/cpu_dma_latency held while "
          "the node runs: the CPUs avoid idle states slower to wake than this (0: poll; "
          "-1: leave as the system sets it; the rig uses 0 in realtime mode)", "us", min=-1,
          max=100000, read_only=True),
    _spec("process.gc", "default", "Python garbage collector: default; freeze (start-up "
          "objects frozen, young collections only); disable (frozen and off in the callbacks, "
          "collected once a second by the diagnostics timer)", read_only=True,
          choices=("default", "freeze", "disable")),
)

# --------------------------------------------------------------------------- live view node
# The Foxglove bridge (clutch_foxglove) is not a rig node: it has no vehicle values and is
# not in SCHEMAS; its few settings are fixed at start.
FOXGLOVE: tuple[ParamSpec, ...] = (
    _spec("address", "127.0.0.1", "address the Foxglove WebSocket server binds to (this host "
          "only by default; 0.0.0.0 opens it to the network)", read_only=True),
    _spec("port", 8765, "port of the Foxglove WebSocket server (0: any free port, printed at "
          "start)", "1", min=0, max=65535, read_only=True),
    _spec("nodes", "clutch_plant,clutch_controller", "comma-separated nodes whose parameters "
          "are shown and set through their parameter services", read_only=True),
    _spec("topics", "/clutch_rig/,/diagnostics,/clock,/rosout,/parameter_events",
          "comma-separated topics served (an entry ending in / serves every topic under it); "
          "they are looked up on the ROS graph once a second", read_only=True),
    _spec("set_timeout", 1.0, "how long a parameter set from a client waits for the node's "
          "answer before it is refused as not answered (the node may still take the value); "
          "the wait holds that client's SDK thread, which also carries its data", "s",
          min=0.01, max=60.0, read_only=True),
)

# --------------------------------------------------------------------------- CAN bridge node
# The bridge between the rig's topics and a bench on CAN (clutch_can.bridge_node, docs/can.md);
# its vehicle.* values are the bench's vehicle it publishes on /clutch_rig/vehicle.
CAN_BRIDGE: tuple[ParamSpec, ...] = (
    _spec("can.interface", "socketcan", "python-can interface of the bench's bus (socketcan, "
          "pcan, vector, kvaser, virtual, ...: any of python-can's known interfaces, checked "
          "at start)", read_only=True),
    _spec("can.channel", "can0", "python-can channel on that interface (socketcan: the "
          "network device; virtual: any name shared by the processes' buses)", read_only=True),
    _spec("can.bitrate", 1000000, "bit rate the bus is opened with (the rig's DBC: 1 Mbit/s; "
          "socketcan takes its rate from `ip link` instead)", "bit/s", min=10000,
          max=1000000, read_only=True),
    _spec("can.dbc", "", "DBC file of the bench's frames (empty: the shipped clutch_rig.dbc; "
          "`clutch-can-dbc` prints its path)", read_only=True),
    _spec("bench_period", 0.001, "the bench's sample period: a state's time is its unwrapped "
          "SampleIndex times this, and the safe command goes out at this cycle", "s",
          min=1e-4, max=1.0, read_only=True),
    _spec("command_timeout", 0.1, "no valid command for this long makes the bridge send the "
          "safe command (mode safe, torques 0) at the bench cycle until commands come back "
          "(0: off)", "s", min=0.0, max=10.0),
    _spec("feedback_timeout", 0.1, "no bench frame for this long: /diagnostics WARN bench "
          "silent (the bridge publishes no state it did not receive; 0: off)", "s", min=0.0,
          max=10.0),
    _spec("enabled", True, "false: the bridge sends the safe command at the bench cycle "
          "instead of the controller's commands"),
    _spec("publish_clock", False, "publish /clock (the state's time) just before each state, "
          "for use_sim_time nodes of a lockstep run (the recorder)", read_only=True),
)

SCHEMAS: dict[str, tuple[ParamSpec, ...]] = {
    "clutch_plant": VEHICLE + PLANT + PROCESS,
    "clutch_controller": VEHICLE + CONTROLLER + PROCESS,
    "clutch_can_bridge": VEHICLE + CAN_BRIDGE + PROCESS,
}


def specs_by_name(specs: Iterable[ParamSpec]) -> dict[str, ParamSpec]:
    return {s.name: s for s in specs}


def defaults(specs: Iterable[ParamSpec]) -> dict[str, ParamValue]:
    return {s.name: (list(s.default) if isinstance(s.default, list) else s.default)
            for s in specs}


def integration_step_reason(control_period: float, integration_step: float) -> str | None:
    """Why ``integration_step`` (s) does not divide ``control_period`` (s) into a whole
    number of RK4 steps, or None."""
    substeps = control_period / integration_step if integration_step > 0 else 0.0
    if control_period <= 0 or abs(substeps - round(substeps)) > 1e-6 or round(substeps) < 1:
        return (f"integration_step {integration_step} s must divide the control period "
                f"{control_period} s into a whole number of steps")
    return None


def _ordered(low: str, high: str) -> tuple[tuple[str, ...], Callable[..., str | None]]:
    return (low, high), lambda a, b: order_reason(low, a, high, b)


def _gear_reason(ratios: list[float], gear: int) -> str | None:
    if not 1 <= gear <= len(ratios):
        return f"vehicle.gear {gear} does not exist (gear_ratios has {len(ratios)} gears)"
    return None


def _believed_gear_reason(ratios: list[float], gear: int) -> str | None:
    if gear > len(ratios):
        return (f"model_error.gear {gear} does not exist (gear_ratios has {len(ratios)} "
                "gears)")
    return None


def _stribeck_reason(speed: float) -> str | None:
    if 0.0 < speed < 1.0:
        return (f"clutch.stribeck_speed {speed} rad/s must be 0 (off) or at least 1 rad/s "
                "(a steeper friction curve is stiffer than the integration step)")
    return None


# Rules between parameters, in the order they are checked: the names each one reads and the
# reason it gives (None: fine). A rule is checked when every name it reads has a value.
CROSS_RULES: tuple[tuple[tuple[str, ...], Callable[..., str | None]], ...] = (
    *(_ordered(f"{loop}.{kind}_clamp_min", f"{loop}.{kind}_clamp_max")
      for loop in ("engine_pid", "slip_pid") for kind in ("i", "u")),
    _ordered("vehicle.engine_torque_min", "vehicle.engine_torque_max"),
    (("vehicle.gear_ratios", "vehicle.gear"), _gear_reason),
    (("vehicle.gear_ratios", "model_error.gear"), _believed_gear_reason),
    (("clutch.stribeck_speed",), _stribeck_reason),
    (("control_rate", "integration_step"),
     lambda rate, step: integration_step_reason(1.0 / rate, step)),
)


def check_consistency(values: Mapping[str, Any]) -> str | None:
    """The first ``CROSS_RULES`` reason on a set of values; None when consistent."""
    for names, rule in CROSS_RULES:
        args = [values.get(name) for name in names]
        if all(arg is not None for arg in args):
            reason = rule(*args)
            if reason:
                return reason
    return None


def validate_overrides(schema: str, overrides: Mapping[str, Any]) -> dict[str, ParamValue]:
    """Defaults of ``schema`` with ``overrides`` applied; ParameterError names what is wrong."""
    specs = specs_by_name(SCHEMAS[schema])
    values = defaults(specs.values())
    for name, value in overrides.items():
        spec = specs.get(name)
        if spec is None:
            raise ParameterError(f"unknown parameter {name!r} for {schema}")
        value = coerce(spec, value)
        reason = check_value(spec, value)
        if reason:
            raise ParameterError(reason)
        values[name] = value
    reason = check_consistency(values)
    if reason:
        raise ParameterError(reason)
    return values


def markdown_reference() -> str:
    """The parameter reference of both nodes as Markdown tables (docs/parameters.md)."""
    lines = ["# Parameter reference", "",
             "Generated from `clutch_msgs_config/params.py` by "
             "`python -m clutch_msgs_config.params > docs/parameters.md`; a test keeps it current.",
             "Read-only parameters can only be set at start (parameter file or `-p`).", ""]
    groups = (("Vehicle (every rig node, read-only)", VEHICLE),
              ("Plant node `clutch_plant`", PLANT),
              ("Controller node `clutch_controller`", CONTROLLER),
              ("CAN bridge node `clutch_can_bridge` (with the vehicle and process blocks)",
               CAN_BRIDGE),
              ("Node process, every rig node (real time)", PROCESS),
              ("Foxglove live view `clutch_foxglove`", FOXGLOVE))
    for title, specs in groups:
        lines += [f"## {title}", "", "| name | default | unit | range | live | description |",
                  "|---|---|---|---|---|---|"]
        for s in specs:
            rng = (f"{', '.join(s.choices)}" if s.choices else
                   f"[{s.min:g}, {s.max:g}]" if s.min is not None else "")
            lines.append(f"| `{s.name}` | {s.default} | {s.unit} | {rng} | "
                         f"{'no' if s.read_only else 'yes'} | {s.description} |")
        lines.append("")
    return "\n".join(lines)


# --------------------------------------------------------------------------- parameter files
# The shipped parameter files (config/): every parameter of the block, at its default, in
# the ``--params-file`` layout. Generated from the tables above; a test keeps them current.
PARAMETER_FILES: dict[str, tuple[str, tuple[ParamSpec, ...], str]] = {
    "vehicle.yaml": ("/**", VEHICLE, "Vehicle and driveline of the rig (SPEC 2 defaults) for "
                     "every node (/**): the plant\nsimulates it, the controller uses it as its "
                     "model (J_1, T_L, limits)."),
    "plant.yaml": ("clutch_plant", PLANT, "Plant node (clutch_plant): model, time, watchdog, "
                   "faults, clutch and engine."),
    "controller.yaml": ("clutch_controller", CONTROLLER, "Controller node (clutch_controller): "
                        "the disturbance-observer law by default\n(docs/robustness.md); the "
                        "paper's controller is the preset paper.yaml."),
}


def _yaml_scalar(value: ParamValue) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, list):
        return "[" + ", ".join(_yaml_scalar(v) for v in value) + "]"
    if isinstance(value, str):
        plain = value.replace("_", "").isalnum() and value.islower()
        return value if plain else "'" + value.replace("'", "''") + "'"
    return repr(value)


def parameter_file(name: str) -> str:
    """The text of the shipped parameter file ``name`` (a key of ``PARAMETER_FILES``): the
    block's parameters nested by their dotted names, each group where it first appears."""
    section, specs, about = PARAMETER_FILES[name]
    tree: dict[str, Any] = {}
    for s in specs:
        *groups, leaf = s.name.split(".")
        node = tree
        for group in groups:
            node = node.setdefault(group, {})
        node[leaf] = s
    lines = [f"# {line}" for line in about.split("\n")]
    lines += ["# Generated from clutch_msgs_config/params.py by `python -m clutch_msgs_config."
              "params yaml DIR`;", "# a test keeps it current (docs/parameters.md describes "
              "each parameter).", f"{section}:", "  ros__parameters:"]

    def emit(node: dict[str, Any], depth: int) -> None:
        for key, item in node.items():
            if isinstance(item, dict):
                lines.append(f"{'  ' * depth}{key}:")
                emit(item, depth + 1)
            else:
                unit = f"  # {item.unit}" if item.unit and item.unit != "1" else ""
                lines.append(f"{'  ' * depth}{key}: {_yaml_scalar(item.default)}{unit}")

    emit(tree, 2)
    return "\n".join(lines) + "\n"


def _main(args: list[str]) -> None:  # pragma: no cover - the generators' command line
    """``python -m clutch_msgs_config.params``: docs/parameters.md on stdout; with ``yaml
    DIR``: the shipped parameter files written into DIR."""
    if args[:1] == ["yaml"] and len(args) == 2:
        from pathlib import Path

        for name in PARAMETER_FILES:
            (Path(args[1]) / name).write_text(parameter_file(name), encoding="utf-8")
    elif not args:
        print(markdown_reference())
    else:
        raise SystemExit("usage: python -m clutch_msgs_config.params [yaml DIR]")


if __name__ == "__main__":  # pragma: no cover
    import sys

    _main(sys.argv[1:])
