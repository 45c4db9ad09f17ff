"""Launch-quality metrics of one engagement from its trace (no ROS imports; docs/model.md).

A *trace* is a mapping of signal name to a 1-D numpy array sampled at the plant's control
rate, with the names of ``interface.STATE_LABELS`` (``time``, ``engine_speed``, ...). The
offline simulator and the bag reader both produce it, so one function judges both. Every
figure is taken at the instant it names; nothing is smoothed.

Slip rate at lock-up (rad/s^2). From the trace's ``slip_rate_at_lock`` column when it has
one (the plant's d(slip)/dt over its last slipping integration step, read at the lock-up
sample; source ``"plant"``). Otherwise (a trace without that column, e.g. measured data) the
backward difference over the last sample interval whose both ends slip, [t_k-2, t_k-1] with k
the lock-up sample
(source ``"sample interval"``): exact for a slip that closes at a constant rate, the mean
rate over that interval otherwise, blind to a command step inside the final, partial
interval. A quantised slip (speeds through a bus: 0.02 rad/s steps on the rig's DBC, a slip
whose changes over the last 50 samples are whole numbers of one step) resolves one sample's rate
only in steps of step/dt (20 rad/s^2 at 1 kHz): below ten such steps it is no estimate, and
the rate, the lurch and the no-lurch verdict are n/a with the source saying why.

Every stick, not only lock-up: a friction coefficient that falls with slip makes the disc
stick and break free again (stick-slip); each stick is a lock-up a driver feels.
``stick_events`` counts them (the last is lock-up when the run locks), ``worst_lurch`` is the
largest Δ over all of them with its time, and ``no_lurch`` holds only when every one is under
the bound (``lurch`` itself is lock-up's).

Lurch (the no-lurch condition of the decoupling design): Δ = J_e |ω̇_sl(t⁻)| / (J_e + J_1),
rad/s^2, the jump of the clutch-side acceleration at lock-up in the rigid two-inertia model
the controller is designed on (J_1 = everything downstream of the clutch reflected to it).
The rigid driveline turns it into a step of vehicle acceleration Δa = Δ r_w / i (i = gear
ratio × final drive).

Δ is the design model's figure, not a measurement of the vehicle: in the compliant driveline
the slip rate in the last steps before lock-up is mostly the light clutch disc (J_c) swinging
on the damper, and the torque step that reaches the driveline scales with J_c, not J_1, so a
large Δ can come with a small step of the vehicle (docs/paper_reproduction.md shows both for
the paper's controller). ``jerk_at_lock`` and ``accel_peak_to_peak`` are the vehicle side.

No-lurch bound C. The clutch-control literature we could read states the no-lurch condition
without a number: Glielmo & Vasca (SAE 2000-01-0837) and Bemporad et al. (ECC 2001) ask for
a smooth lock-up (ω̇_sl → 0 as the slip closes), Dassen (TU/e 2003.73, the paper's source)
for Δ ≤ C with C "a positive constant"; van Berkel et al. (Control Eng. Practice 22, 2014)
for an engagement "without a noticeable torque dip"; Della Gatta et al. (Mechatronics 55,
2018) survey these. We make "no lurch" mean "no perceptible step of vehicle acceleration":
the fore-aft (x-axis) threshold for whole-body linear acceleration,
``PERCEPTION_ACCELERATION`` = 0.063 m/s^2 (Benson, Spencer & Stott, Aviat. Space Environ.
Med. 57(11):1088-1096, 1986: direction detection at p = 0.67, mean of 24 subjects, 3 s
cosine-bell motions; shorter stimuli gave lower thresholds, so a sudden step is if anything
felt earlier). Converted to the
clutch side through the rigid driveline: C = 0.063 m/s^2 · i / r_w, in rad/s^2; first gear
of the shipped vehicle (i = 13.65, r_w = 0.3 m): C = 2.87 rad/s^2.

Lock-up time bound (s): ``t_lock_bound`` = ``vehicle.lock_time_bound`` of the run's vehicle and
no-kill bound, max(3 s, 2 t_min) with t_min the least lock-up time of the gear at full
engine torque in the rigid driveline (docs/model.md); None when the gear cannot launch the
car at all. A run locks in time when ``t_lock`` <= ``t_lock_bound``.

Vehicle acceleration and jerk (m/s^2, m/s^3). a = r_w ω̇_w from the wheel balance of the model,
J_w ω̇_w = T_w − r_w F_road(ω_w), with the ``wheel_torque`` of the trace: no differentiation
(it is the plant's own ω̇_w). Without ``wheel_torque`` the wheel speed is differentiated
(central differences). Jerk is the central difference of a at sample
resolution, unfiltered: its response is sin(2πf dt)/(2πf dt), -3 dB at 0.22/dt (221 Hz at
1 kHz); any smoothing wide enough to matter would spread the ~1 ms lock-up event over its
width and hide it. Noisy measured torque or speed must be filtered before this function.
Jerk at lock-up is the largest |jerk| within ±50 ms of t_lock, the peak jerk the largest
over the run, with its time.

Judder: the largest spectral peak of the wheel-speed oscillation in 5-15 Hz during slip
(Hann window over the longest run of slipping samples before lock-up, the engagement's first
0.1 s left out, so the stuck intervals of a stick-slip engagement are not in the spectrum
(nor, then, the stick-slip cycle itself: ``stick_events`` and ``worst_lurch`` report that);
quadratic trend removed from the wheel acceleration, amplitude scaled back to wheel speed by
1/(2πf)). Its amplitude is always reported, in rad/s and as vehicle acceleration r_w 2πf A
(m/s^2); a frequency only for a local maximum inside the band whose vehicle-acceleration
amplitude reaches ``JUDDER_FLOOR`` = the same 0.063 m/s^2 perception threshold: below it the
oscillation is not judder a driver feels (a smooth launch's numerical residue lies orders of
magnitude below it). The threshold was measured on slow transients; applying it at 5-15 Hz is
our choice, and the amplitude is reported either way so another criterion can be applied to
it. A
maximum on the band's edge is the leakage of the launch's trend, not a mode: no frequency,
and the amplitude is then only an upper bound.

These definitions are computed in one place, ``batch_metrics.batch_launch_metrics`` (a batch
of runs in one call); ``launch_metrics`` is that function on a batch of one run. The constants
and the ``LaunchMetrics`` record live in ``metric_definitions`` and are exported here too.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from clutch_analysis.batch_metrics import batch_launch_metrics, batch_vehicle_acceleration
from clutch_analysis.metric_definitions import (
    AFTER_LOCK_WINDOW,
    JUDDER_BAND,
    JUDDER_FLOOR,
    JUDDER_MIN_SLIP,
    JUDDER_SKIP,
    LOCK_JERK_WINDOW,
    METRIC_FIELDS,
    PERCEPTION_ACCELERATION,
    QUANTISED_RATE_MARGIN,
    QUANTISED_STEP_MIN,
    QUANTISED_WINDOW,
    SLIP_RATE_FROM_PLANT,
    SLIP_RATE_FROM_SAMPLES,
    STILL,
    LaunchMetrics,
)
from clutch_msgs_config.vehicle import VehicleParams

__all__ = [
    "AFTER_LOCK_WINDOW",
    "JUDDER_BAND",
    "JUDDER_FLOOR",
    "JUDDER_MIN_SLIP",
    "JUDDER_SKIP",
    "LOCK_JERK_WINDOW",
    "METRIC_FIELDS",
    "PERCEPTION_ACCELERATION",
    "QUANTISED_RATE_MARGIN",
    "QUANTISED_STEP_MIN",
    "QUANTISED_WINDOW",
    "SLIP_RATE_FROM_PLANT",
    "SLIP_RATE_FROM_SAMPLES",
    "STILL",
    "LaunchMetrics",
    "format_metrics",
    "index_runs",
    "launch_metrics",
    "vehicle_acceleration",
]


def launch_metrics(trace: Mapping[str, np.ndarray], vehicle: VehicleParams | None = None,
                   *, engine_speed_min: float = 90.0,
                   time_origin: float | None = None) -> LaunchMetrics:
    """Judge one engagement. ``vehicle`` gives J_e, J_1, i, r_w, J_w and the road load
    (defaults: the shipped vehicle); ``engine_speed_min`` (rad/s) is the no-kill bound.
    Times (t_lock, ...) count from ``time_origin`` (s of the trace's ``time``: the run's
    start; default its first sample, which a recording that missed the start lacks).
    The figures are ``batch_launch_metrics`` of the trace as a batch of one run (a sweep and
    the Monte Carlo judge their batches with the same call: tests/test_batch_metrics.py)."""
    return batch_launch_metrics(_one_run(trace), [vehicle or VehicleParams()],
                                [engine_speed_min], time_origin=time_origin)[0]


def vehicle_acceleration(trace: Mapping[str, np.ndarray], vehicle: VehicleParams) -> np.ndarray:
    """Vehicle acceleration r_w * d(omega_w)/dt in m/s^2 at every sample (module docstring)."""
    return batch_vehicle_acceleration(_one_run(trace), [vehicle])[0]


def _one_run(trace: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The trace's signals as float arrays, ``time`` (S,) and the others as rows of one run;
    a signal that is not one value per sample (an empty column) is left out, as absent."""
    time = np.asarray(trace["time"], dtype=float)
    run = {"time": time}
    for name, values in trace.items():
        values = np.asarray(values, dtype=float)
        if name != "time" and values.shape == time.shape:
            run[name] = values
    return run


def index_runs(indices: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(first, last) of each run of consecutive values in sorted, non-empty ``indices``."""
    breaks = np.flatnonzero(np.diff(indices) > 1)
    return (indices[np.concatenate([[0], breaks + 1])],
            indices[np.concatenate([breaks, [len(indices) - 1]])])



METRIC_UNITS = {
    "t_lock": "s", "engine_speed_min": "rad/s", "stall_margin": "rad/s",
    "slip_rate_at_lock": "rad/s^2", "lurch": "rad/s^2", "lurch_bound": "rad/s^2",
    "t_lock_bound": "s", "worst_lurch": "rad/s^2", "worst_lurch_time": "s",
    "dissipated_energy": "J", "peak_slip_power": "W", "peak_plate_temperature": "degC",
    "jerk_at_lock": "m/s^3", "peak_jerk": "m/s^3", "peak_jerk_time": "s",
    "accel_peak_to_peak": "m/s^2", "judder_frequency": "Hz", "judder_amplitude": "rad/s",
    "judder_acceleration": "m/s^2", "duration": "s",
}


def _text(key: str, value) -> str:
    if value is None:
        return "n/a"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        return f"{value:.4g} {METRIC_UNITS.get(key, '')}".rstrip()
    return str(value)


def _judder_note(values: dict) -> str:
    if values["judder_frequency"] is not None or values["judder_acceleration"] is None:
        return ""
    band = f"{JUDDER_BAND[0]:g}-{JUDDER_BAND[1]:g} Hz"
    if values["judder_acceleration"] < JUDDER_FLOOR:
        return f"(band's largest {values['judder_acceleration']:.2g} m/s^2 < floor " \
               f"{JUDDER_FLOOR} m/s^2)"
    return f"(no spectral peak inside {band}; the largest is on the band's edge)"


def format_metrics(metrics: LaunchMetrics, title: str = "") -> str:
    """A readable block of the figures, one per line with units and the verdicts."""
    values = metrics.as_dict()
    notes = {
        "stall_margin": "" if values["stall_margin"] >= 0 else "(below the no-kill bound)",
        "slip_rate_at_lock": "" if not values["slip_rate_source"] else
        f"(from {values['slip_rate_source']})" if values["slip_rate_at_lock"] is not None
        else f"({values['slip_rate_source']})",
        "no_lurch": "" if values["no_lurch"] is None else
        f"(rigid-driveline vehicle step "
        f"{PERCEPTION_ACCELERATION * values['lurch'] / values['lurch_bound']:.2g} m/s^2 "
        f"{'<=' if values['no_lurch'] else '>'} {PERCEPTION_ACCELERATION} m/s^2 perceptible)",
        "t_lock_bound": "" if values["t_lock_bound"] is None else
        "(locked within it)" if values["t_lock"] is not None
        and values["t_lock"] <= values["t_lock_bound"] else "(not locked within it)",
        "peak_jerk": f"(at {values['peak_jerk_time']:.3f} s)",
        "stick_events": "" if values["stick_events"] <= 1 else
        f"(stick-slip: {values['stick_events'] - values['locked']} broke free again)",
        "worst_lurch": "" if values["worst_lurch_time"] is None else
        f"(at {values['worst_lurch_time']:.3f} s)",
        "judder_frequency": _judder_note(values),
    }
    lines = [title] if title else []
    for key, value in values.items():
        if key in ("slip_rate_source", "peak_jerk_time", "worst_lurch_time"):
            continue  # shown beside the figure they qualify
        lines.append(f"  {key:<22} {_text(key, value)} {notes.get(key, '')}".rstrip())
    return "\n".join(lines)
