"""Offline closed-loop simulation: the plant's, sensors' and controller's compiled code the
nodes run, no ROS.

The loop is the one the rig runs in lockstep: at every control period the plant's sample k
goes through the sensors to the controller, whose command the plant holds over [k, k+1]. A
whole run is one compiled call (``run_rig``: ``driveline.advance_rig_into``,
``faults.sense_rig``, ``decoupling.control_rig``, the trace signals into preallocated arrays);
a batch of rigs (a sweep) is one call too, its rigs spread over numba's threads
(``run_batch_parallel``); a single run is a batch of one. The controller is called through
its generic arrays (``C``, ``X``, ``U``), so every control law and anti-windup strategy
of ``decoupling`` works here unchanged, and may differ per rig. With ``NUMBA_DISABLE_JIT=1``
the same source runs interpreted (the readable reference the tests compare against).

Every plant-node parameter acts here as in the node: the model, vehicle, clutch, engine and
actuator-fault parameters through ``Driveline.from_values`` (the kernel the node runs), the
sensor faults through the node's sensor code (``faults.drop_rate`` drops samples as a
realtime node does; a lockstep node never drops), ``stop_time`` ends the run. The parameters
in ``NODE_ONLY`` govern how a node meets a live controller over DDS; in the lockstep loop this
simulator is they never change a sample (a lockstep node ignores the command watchdog, and a
re-sent or held-back state carries the same sample), so they are accepted and
``node_only_notes`` names any that is set away from its default.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields, replace
from typing import Any

import numpy as np
from numba import njit, parallel_chunksize, prange

from clutch_analysis.metrics import LaunchMetrics, launch_metrics
from clutch_controller.belief import believed_vehicle
from clutch_controller.decoupling import (
    CONTROLLER_SOURCES,
    N_CONTROL_OUT,
    N_CONTROL_PARAMS,
    N_CONTROL_STATE,
    DecouplingController,
    Settings,
    U,
    control_rig,
)
from clutch_controller.pid import Gains
from clutch_msgs_config.config import Scenario, load_scenario
from clutch_msgs_config.interface import CONTROLLER_NODE, PLANT_NODE
from clutch_msgs_config.numba_cache import stamp_with_sources
from clutch_msgs_config.params import PLANT, PROCESS, specs_by_name
from clutch_msgs_config.vehicle import VehicleParams
from clutch_plant.driveline import (
    N_SCRATCH,
    N_STATES,
    OUT,
    PLANT_SOURCES,
    STATUS,
    Driveline,
    X,
    advance_rig_into,
)
from clutch_plant.faults import FaultInjector, FaultSettings, sense_rig
from clutch_plant.two_plate import TwoPlateParams, simulate_two_plate

TRACE_SIGNALS: tuple[str, ...] = (
    "time", "engine_speed", "clutch_speed", "gearbox_speed", "wheel_speed", "slip_speed",
    "clutch_torque", "wheel_torque", "engine_torque", "clutch_capacity", "clutch_stuck",
    "engine_stalled", "plate_temperature", "slip_rate_at_lock", "friction_coefficient",
    "slip_speed_ref", "engine_speed_ref", "engine_torque_cmd", "clutch_torque_cmd", "locked",
)
RIGS_PER_CHUNK = 4  # rigs a thread takes at a time from a threaded batch
SIGNAL_CODES = {name: code for code, name in enumerate(TRACE_SIGNALS)}
(SIG_TIME, SIG_ENGINE_SPEED, SIG_CLUTCH_SPEED, SIG_GEARBOX_SPEED, SIG_WHEEL_SPEED,
 SIG_SLIP_SPEED, SIG_CLUTCH_TORQUE, SIG_WHEEL_TORQUE, SIG_ENGINE_TORQUE, SIG_CLUTCH_CAPACITY,
 SIG_CLUTCH_STUCK, SIG_ENGINE_STALLED, SIG_PLATE_TEMPERATURE, SIG_SLIP_RATE_AT_LOCK,
 SIG_FRICTION_COEFFICIENT, SIG_SLIP_SPEED_REF, SIG_ENGINE_SPEED_REF, SIG_ENGINE_TORQUE_CMD,
 SIG_CLUTCH_TORQUE_CMD, SIG_LOCKED) = range(len(TRACE_SIGNALS))

# plant-node parameters that only govern the node's meeting with a live controller over DDS
NODE_ONLY: dict[str, str] = {
    "time_mode": "offline is the lockstep loop (a realtime rig adds only transport delays)",
    "lockstep_timeout": "a re-sent state carries the same sample",
    "command_timeout": "offline the controller answers every sample in time (a lockstep node "
                       "ignores it too)",
    "safe_clutch_ramp": "acts only while commands are stale, which offline they never are",
    "idle_speed": "acts only while commands are stale, which offline they never are",
    "idle_gain": "acts only while commands are stale, which offline they never are",
    "wait_for_subscribers": "holds simulated time at 0 until subscribers appear: no sample "
                            "changes",
    "wait_for_recorder": "holds simulated time until a recorder keeps up: no sample changes",
    "record_lead_max": "holds simulated time until a recorder keeps up: no sample changes",
    "process.sched_priority": "scheduling of a node's process, not of the simulation",
    "process.cpus": "scheduling of a node's process, not of the simulation",
    "process.lock_memory": "memory of a node's process, not of the simulation",
    "process.gc": "memory of a node's process, not of the simulation",
    "process.cpu_dma_latency": "CPU idle states of a node's machine, not of the simulation",
    "publish_signals": "per-signal topics carry copies of the state",
    "signal_rate": "per-signal topics carry copies of the state",
}


def node_only_notes(plant_values: Mapping[str, Any]) -> list[str]:
    """One line per ``NODE_ONLY`` parameter set away from its default."""
    specs = specs_by_name(PLANT + PROCESS)
    return [f"{PLANT_NODE}:{name} = {plant_values[name]!r} does not change an offline run: "
            f"{why}" for name, why in NODE_ONLY.items()
            if name in plant_values and plant_values[name] != specs[name].default]


def batched_values(objects: Sequence[Any], cls: type) -> Any:
    """One dataclass whose fields are (N,) arrays where the batch differs, else scalars."""
    kwargs = {}
    for f in fields(cls):
        column = [getattr(o, f.name) for o in objects]
        if all(c == column[0] for c in column):
            kwargs[f.name] = column[0]
        else:  # names (anti-windup strategy, control law) too: the arrays take them per rig
            kwargs[f.name] = np.array(column)
    return cls(**kwargs)


def _uniform(values: Sequence[Mapping[str, Any]], key: str) -> Any:
    column = [v[key] for v in values]
    if any(c != column[0] for c in column):
        raise ValueError(f"{key} must be the same for every run of a batch")
    return column[0]


@njit(cache=True, inline="always", error_model="numpy")
def _signal(code, xr, status_r, out_r, u_r, stepped, engine_cmd, clutch_cmd):
    """The value of trace signal ``code`` (its index in TRACE_SIGNALS) now."""
    if code == SIG_ENGINE_SPEED:
        return xr[X.engine_speed]
    if code == SIG_CLUTCH_SPEED:
        return xr[X.clutch_speed]
    if code == SIG_GEARBOX_SPEED:
        return xr[X.gearbox_speed]
    if code == SIG_WHEEL_SPEED:
        return xr[X.wheel_speed]
    if code == SIG_SLIP_SPEED:
        return xr[X.engine_speed] - xr[X.clutch_speed]
    if code == SIG_CLUTCH_TORQUE:
        return out_r[OUT.clutch_torque]
    if code == SIG_WHEEL_TORQUE:
        return out_r[OUT.wheel_torque]
    if code == SIG_ENGINE_TORQUE:
        return out_r[OUT.engine_torque]
    if code == SIG_CLUTCH_CAPACITY:
        return out_r[OUT.clutch_capacity]
    if code == SIG_CLUTCH_STUCK:
        return 1.0 if status_r[STATUS.clutch_stuck] > 0.5 else 0.0
    if code == SIG_ENGINE_STALLED:
        return 1.0 if status_r[STATUS.engine_stalled] > 0.5 else 0.0
    if code == SIG_PLATE_TEMPERATURE:
        return xr[X.plate_temperature]
    if code == SIG_SLIP_RATE_AT_LOCK:
        return status_r[STATUS.slip_rate_at_lock]
    if code == SIG_FRICTION_COEFFICIENT:
        return out_r[OUT.friction_coefficient]
    if code == SIG_SLIP_SPEED_REF:
        return u_r[U.slip_speed_ref] if stepped else np.nan
    if code == SIG_ENGINE_SPEED_REF:
        return u_r[U.engine_speed_ref] if stepped else np.nan
    if code == SIG_ENGINE_TORQUE_CMD:
        return engine_cmd
    if code == SIG_CLUTCH_TORQUE_CMD:
        return clutch_cmd
    if code == SIG_LOCKED:
        return 1.0 if stepped and u_r[U.locked] > 0.5 else 0.0
    return np.nan


@njit(cache=True, _nrt=False, error_model="numpy")
def run_rig(r, x, status, out, plant_params, step, substeps, period, samples, closed,
            control_params, control_state, commands, open_engine, open_clutch, sensed,
            sensor_params, sensor_state, rings, codes, trace, scratch, measured):
    """The whole closed-loop run of rig ``r`` (compiled): ``samples`` control periods of
    ``period`` s, each the plant's sample k, its sensors (``sensed[r]``: the sensor faults
    of ``clutch_plant.faults``), the controller's ``control_rig`` (``closed``; else the
    fixed torques ``open_engine[r]``, ``open_clutch[r]``), the trace signals ``codes`` into
    ``trace[:, r, k]``, then the plant's ``advance_rig_into`` over the period with the
    command held. A dropped sample leaves the controller unstepped and its last command
    held, as in the plant node. ``scratch`` (N, N_SCRATCH, N_STATES) and ``measured``
    (N, 3) are working memory (compiled without the numba runtime: no allocation, no
    reference counting in the loop)."""
    scratch, measured = scratch[r], measured[r]
    xr, status_r, out_r, p = x[r], status[r], out[r], plant_params[r]
    c, xc, u = control_params[r], control_state[r], commands[r]
    f, s, ring = sensor_params[r], sensor_state[r], rings[r]
    faulty = sensed[r]
    engine_cmd = 0.0
    clutch_cmd = 0.0
    stepped = False
    for k in range(samples):
        time = k * period
        if closed:
            if faulty:
                kept = sense_rig(xr[X.engine_speed], xr[X.clutch_speed], xr[X.wheel_speed], f,
                                 s, ring, True, measured)
            else:
                kept = True
                measured[0] = xr[X.engine_speed]
                measured[1] = xr[X.clutch_speed]
                measured[2] = xr[X.wheel_speed]
            if kept:
                control_rig(time, measured[0], measured[1], measured[2], c, xc, u)
                stepped = True
                engine_cmd = u[U.engine_torque]
                clutch_cmd = u[U.clutch_torque]
        else:
            engine_cmd = open_engine[r]
            clutch_cmd = open_clutch[r]
        for j in range(codes.shape[0]):
            trace[j, r, k] = _signal(codes[j], xr, status_r, out_r, u, stepped, engine_cmd,
                                     clutch_cmd)
        advance_rig_into(xr, status_r, engine_cmd, clutch_cmd, p, step, substeps, out_r,
                         scratch)


# two compilations: serial for a single run, threads over rigs for a batch. Two functions,
# not one source compiled twice: numba's cache keys an entry by the function and its
# signature, not by its options, so the two would load each other's machine code
@njit(cache=True, nogil=True, error_model="numpy")
def run_batch(x, status, out, plant_params, step, substeps, period, samples, closed,
              control_params, control_state, commands, open_engine, open_clutch, sensed,
              sensor_params, sensor_state, rings, codes, trace, scratch, measured):
    """``run_rig`` for every rig of the batch, one after the other."""
    for r in range(x.shape[0]):
        run_rig(r, x, status, out, plant_params, step, substeps, period, samples, closed,
                control_params, control_state, commands, open_engine, open_clutch, sensed,
                sensor_params, sensor_state, rings, codes, trace, scratch, measured)


@njit(cache=True, parallel=True, nogil=True, error_model="numpy")
def run_batch_parallel(x, status, out, plant_params, step, substeps, period, samples, closed,
                       control_params, control_state, commands, open_engine, open_clutch,
                       sensed, sensor_params, sensor_state, rings, codes, trace, scratch,
                       measured):
    """``run_rig`` for every rig of the batch, rigs spread over numba's threads (rigs never
    affect each other, so the result is the serial one)."""
    for r in prange(x.shape[0]):
        run_rig(r, x, status, out, plant_params, step, substeps, period, samples, closed,
                control_params, control_state, commands, open_engine, open_clutch, sensed,
                sensor_params, sensor_state, rings, codes, trace, scratch, measured)


for _dispatcher in (run_rig, run_batch, run_batch_parallel):
    stamp_with_sources(_dispatcher, (*PLANT_SOURCES, "clutch_plant.faults",
                                      *CONTROLLER_SOURCES))


def simulate_batch(
    plant_values: Sequence[Mapping[str, Any]],
    controller_values: Sequence[Mapping[str, Any]] | None,
    duration: float,
    *,
    open_loop: Mapping[str, Any] | None = None,
    signals: Sequence[str] = TRACE_SIGNALS,
    faults: FaultSettings | None = None,
    parallel: bool | None = None,
) -> dict[str, np.ndarray]:
    """Run N rigs for ``duration`` s; returns {signal: (N, samples)} (time is (samples,)).

    ``plant_values`` / ``controller_values`` are validated parameter dicts of the two nodes
    (see ``clutch_msgs_config.config.node_params``); ``open_loop`` replaces the controller by
    fixed ``engine_torque`` and ``clutch_torque`` (N*m, scalars or (N,) arrays). The sensor
    faults of each rig's ``faults.*`` plant parameters (or ``faults`` for every rig) sit
    between plant and controller as in the plant node (the trace keeps the true values; a
    dropped sample leaves that rig's controller unstepped and its last command held). The
    plant stops at the smallest ``stop_time`` > 0 of the batch if that comes before
    ``duration``. The whole run is one compiled call (``run_batch``; threads over the rigs
    when ``parallel``, by default for more than one rig).
    """
    n = len(plant_values)
    rate = float(_uniform(plant_values, "control_rate"))
    unknown = [name for name in signals if name not in SIGNAL_CODES]
    if unknown:
        raise ValueError(f"unknown trace signals {unknown}; known: {', '.join(TRACE_SIGNALS)}")
    plant = Driveline.from_values(plant_values)
    stops = [float(v.get("stop_time", 0.0)) for v in plant_values if v.get("stop_time", 0.0)]
    if stops:
        duration = min(duration, min(stops))
    closed = open_loop is None
    if closed:
        if controller_values is None or len(controller_values) != n:
            raise ValueError("closed loop needs one controller parameter set per plant")
        controller = DecouplingController(
            [believed_vehicle(VehicleParams.from_values(v), v) for v in controller_values],
            batched_values([Settings.from_values(v) for v in controller_values], Settings),
            batched_values([Gains.from_values(v, "engine_pid") for v in controller_values], Gains),
            batched_values([Gains.from_values(v, "slip_pid") for v in controller_values], Gains),
        )
        control_params, control_state, commands = (controller.params, controller.state,
                                                   controller.commands)
        open_engine = open_clutch = np.zeros(n)
    else:
        control_params = np.zeros((n, N_CONTROL_PARAMS))
        control_state = np.zeros((n, N_CONTROL_STATE))
        commands = np.zeros((n, N_CONTROL_OUT))
        open_engine = np.array(np.broadcast_to(np.asarray(open_loop["engine_torque"], float),
                                               (n,)))
        open_clutch = np.array(np.broadcast_to(np.asarray(open_loop["clutch_torque"], float),
                                               (n,)))
    sensor = [faults] * n if faults is not None else \
        [FaultSettings.from_values(v) for v in plant_values]
    injector = FaultInjector(sensor, plant.control_period, n)
    sensed = np.array([s.active for s in sensor], dtype=np.bool_)
    samples = int(round(duration * rate)) + 1
    recorded = [name for name in signals if name != "time"]
    codes = np.array([SIGNAL_CODES[name] for name in recorded], dtype=np.int64)
    trace = np.empty((len(codes), n, samples))
    kernel = run_batch_parallel if (n > 1 if parallel is None else parallel) else run_batch
    # rigs handed to the threads a few at a time, not in two halves: a thread that the OS
    # holds back (other jobs on the cores) does not leave the other idle at the end
    with parallel_chunksize(RIGS_PER_CHUNK):
        kernel(plant.x, plant.status, plant.out, plant.params, plant.integration_step,
               plant.substeps, plant.control_period, samples, closed, control_params,
               control_state, commands, open_engine, open_clutch, sensed, injector.params,
               injector.state, injector.ring, codes, trace,
               np.empty((n, N_SCRATCH, N_STATES)), np.empty((n, 3)))
    result = {name: trace[j] for j, name in enumerate(recorded)}
    result["time"] = np.arange(samples) * plant.control_period
    return result


@dataclass
class Run:
    """One simulated scenario: its parameters, its trace and its metrics."""

    scenario: Scenario
    plant_values: dict[str, Any]
    controller_values: dict[str, Any]
    trace: dict[str, np.ndarray]
    metrics: LaunchMetrics


def simulate(
    scenario: Scenario | str = "standard_launch",
    *,
    files: Sequence[str] | None = None,
    plant_overrides: Mapping[str, Any] | None = None,
    controller_overrides: Mapping[str, Any] | None = None,
    duration: float | None = None,
) -> Run:
    """Simulate one scenario offline and judge it. The overrides are the run's own settings
    per node, with the meaning ``Scenario.resolve`` gives them (``vehicle.*`` of either node
    is the vehicle of both; two values are a ConfigError)."""
    if isinstance(scenario, str):
        scenario = load_scenario(scenario)
    values = scenario.resolve(files, {PLANT_NODE: plant_overrides or {},
                                      CONTROLLER_NODE: controller_overrides or {}})
    plant_values, controller_values = values[PLANT_NODE], values[CONTROLLER_NODE]
    if plant_values["model"] == "basic_two_plate":
        return _simulate_two_plate(scenario, plant_values, controller_values, duration)
    open_loop = scenario.open_loop
    if open_loop is None and controller_values["open_loop.enabled"]:
        open_loop = {"engine_torque": controller_values["open_loop.engine_torque"],
                     "clutch_torque": controller_values["open_loop.clutch_torque"]}
    batch = simulate_batch([plant_values], [controller_values],
                           duration if duration is not None else scenario.duration,
                           open_loop=open_loop)
    trace = {k: (v if v.ndim == 1 else v[0]) for k, v in batch.items()}
    metrics = launch_metrics(trace, VehicleParams.from_values(plant_values),
                             engine_speed_min=float(controller_values["engine_speed_min"]))
    return Run(scenario, plant_values, controller_values, trace, metrics)


def repeated_launches(
    scenario: Scenario | str = "hill_start",
    repeats: int = 10,
    pause: float = 20.0,
    *,
    files: Sequence[str] | None = None,
    plant_overrides: Mapping[str, Any] | None = None,
    controller_overrides: Mapping[str, Any] | None = None,
    duration: float | None = None,
) -> list[dict[str, Any]]:
    """A repeat-restart test: ``repeats`` launches of ``scenario``, the plates keeping their
    heat. Between launches the car is back at its start and the clutch open for ``pause`` s,
    so the plates cool exactly as the lumped model does with no slip power,
    T_amb + (T_end - T_amb) exp(-pause / (R_th C_th)). One dict per launch: its metrics, the
    plate temperature at its start, peak and end (degC) and the friction coefficient of its
    last slipping sample (``mu_at_lock``; None if it did not lock)."""
    if isinstance(scenario, str):
        scenario = load_scenario(scenario)
    overrides = dict(plant_overrides or {})
    temperature = None
    rows = []
    for k in range(repeats):
        if temperature is not None:
            overrides["clutch.initial_temperature"] = temperature
        run = simulate(scenario, files=files, plant_overrides=overrides,
                       controller_overrides=controller_overrides, duration=duration)
        trace, values = run.trace, run.plant_values
        stuck = trace["clutch_stuck"] > 0.5
        lock = run.metrics.t_lock
        last_slip = int(np.searchsorted(trace["time"], lock - 1e-9)) - 1 if lock else None
        end = float(trace["plate_temperature"][-1])
        rows.append({"launch": k + 1, **run.metrics.as_dict(),
                     "plate_temperature_start": float(trace["plate_temperature"][0]),
                     "plate_temperature_peak": float(np.max(trace["plate_temperature"])),
                     "plate_temperature_end": end,
                     "mu_at_lock": (float(trace["friction_coefficient"][last_slip])
                                    if last_slip is not None and not stuck[last_slip]
                                    else None)})
        ambient = float(values["clutch.ambient_temperature"])
        tau = float(values["clutch.thermal_resistance"]) * float(
            values["clutch.thermal_capacity"])
        temperature = ambient + (end - ambient) * float(np.exp(-pause / tau))
    return rows


def two_plate_params(plant_values: Mapping[str, Any],
                     controller_values: Mapping[str, Any]) -> TwoPlateParams:
    """The two-plate model's numbers from the plant's parameters; T_in is the open-loop
    engine-torque command, as on the rig."""
    return replace(TwoPlateParams.from_values(plant_values),
                   input_torque=float(controller_values["open_loop.engine_torque"]))


def _simulate_two_plate(scenario: Scenario, plant_values, controller_values,
                        duration: float | None) -> Run:
    """The paper's basic two-plate model (section III), stepped like the plant node does."""
    raw = simulate_two_plate(two_plate_params(plant_values, controller_values),
                             duration if duration is not None else scenario.duration,
                             control_period=1.0 / plant_values["control_rate"],
                             integration_step=plant_values["integration_step"])
    trace = {"engine_speed": raw["driver_speed"], "clutch_speed": raw["driven_speed"],
             "wheel_speed": raw["driven_speed"], "clutch_torque": raw["coupling_torque"],
             **raw}
    return Run(scenario, dict(plant_values), dict(controller_values), trace,
               launch_metrics(trace, engine_speed_min=0.0))
