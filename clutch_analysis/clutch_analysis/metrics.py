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
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, fields

import numpy as np

from clutch_msgs_config.vehicle import VehicleParams, lock_time_bound

PERCEPTION_ACCELERATION = 0.063  # m/s^2, fore-aft whole-body threshold (Benson et al. 1986)
LOCK_JERK_WINDOW = 0.05    # s either side of lock-up for the jerk at lock-up
AFTER_LOCK_WINDOW = 1.0    # s after lock-up for the acceleration peak-to-peak
JUDDER_BAND = (5.0, 15.0)  # Hz
JUDDER_SKIP = 0.1          # s at the start of the slip phase left out of the spectrum
JUDDER_MIN_SLIP = 0.3      # s of slip (after the skip) needed for a spectrum: ~3 Hz resolution
JUDDER_FLOOR = PERCEPTION_ACCELERATION  # m/s^2 vehicle-acceleration amplitude
SLIP_RATE_FROM_PLANT = "plant"
SLIP_RATE_FROM_SAMPLES = "sample interval"
QUANTISED_RATE_MARGIN = 10.0  # a quantised one-sample rate counts above this many steps
STILL = 1e-9  # rad/s: a slip change this small is none (the round-off of decoded speeds)
QUANTISED_STEP_MIN = 1e-6  # rad/s: the finest speed step taken for a bus's quantisation
QUANTISED_WINDOW = 50  # samples before lock-up in which the slip is judged quantised or not


@dataclass(frozen=True)
class LaunchMetrics:
    """Figures of one engagement (SI units; None where the run does not define them)."""

    duration: float                  # s of trace
    samples: int
    t_lock: float | None             # s, first time stuck that stays stuck to the end
    locked: bool
    engine_speed_min: float          # rad/s, up to lock-up (whole run if never locked)
    stall_margin: float              # rad/s above the controller's lower limit
    stalled: bool
    slip_rate_at_lock: float | None  # rad/s^2, d(slip)/dt at lock-up (see slip_rate_source)
    slip_rate_source: str | None     # "plant" or "sample interval"
    lurch: float | None              # rad/s^2, J_e |d slip/dt| / (J_e + J_1)
    lurch_bound: float | None        # rad/s^2, C = 0.063 m/s^2 * i / r_w
    t_lock_bound: float | None       # s, the gear's lock-up target max(3 s, 2 t_min)
    no_lurch: bool | None            # every stick's Δ <= lurch_bound (lock-up's included)
    stick_events: int                # times the clutch stuck (the last is lock-up when locked)
    worst_lurch: float | None        # rad/s^2, the largest Δ over every stick, with its time:
    worst_lurch_time: float | None   # s (a stick-slip engagement sticks and breaks free again)
    dissipated_energy: float | None  # J, integral of T_cl * slip (None: start not known)
    peak_slip_power: float           # W
    peak_plate_temperature: float | None  # degC, when the trace has plate_temperature
    jerk_at_lock: float | None       # m/s^3, largest |vehicle jerk| within ±50 ms of t_lock
    peak_jerk: float                 # m/s^3, largest |vehicle jerk| over the run
    peak_jerk_time: float            # s, when it happens
    accel_peak_to_peak: float | None  # m/s^2, vehicle, in the second after lock-up
    judder_frequency: float | None   # Hz, wheel-speed peak in 5-15 Hz during slip, >= floor
    judder_amplitude: float | None   # rad/s, the band's largest wheel-speed amplitude
    judder_acceleration: float | None  # m/s^2, the same as vehicle acceleration

    def as_dict(self) -> dict:
        """{field: value}, in field order (every field a number, bool, str or None)."""
        return {name: getattr(self, name) for name in METRIC_FIELDS}


METRIC_FIELDS = tuple(f.name for f in fields(LaunchMetrics))


def _stuck(trace: Mapping[str, np.ndarray], stick_band: float) -> np.ndarray:
    if "clutch_stuck" in trace:
        return np.asarray(trace["clutch_stuck"]) > 0.5
    return np.abs(np.asarray(trace["engine_speed"]) - np.asarray(trace["clutch_speed"])) \
        < stick_band


def lock_index(trace: Mapping[str, np.ndarray], stick_band: float = 0.1) -> int | None:
    """Index of the first sample from which the clutch stays stuck to the end."""
    stuck = _stuck(trace, stick_band)
    if len(stuck) == 0 or not stuck[-1]:
        return None
    slipping = np.flatnonzero(~stuck)
    return 0 if len(slipping) == 0 else int(slipping[-1] + 1)


def slip_rate_at_lock(trace: Mapping[str, np.ndarray], k_lock: int | None,
                      stick_band: float = 0.1) -> tuple[float | None, str | None]:
    """d(slip)/dt at lock-up in rad/s^2 and where it came from (module docstring)."""
    if k_lock is None or k_lock < 1:
        return None, None
    if "slip_rate_at_lock" in trace:
        value = float(np.asarray(trace["slip_rate_at_lock"])[k_lock])
        if np.isfinite(value):
            return value, SLIP_RATE_FROM_PLANT
    if k_lock < 2 or _stuck(trace, stick_band)[k_lock - 2]:
        return None, None  # no whole slipping interval before lock-up
    time = np.asarray(trace["time"], dtype=float)
    slip = np.asarray(trace["engine_speed"], dtype=float) \
        - np.asarray(trace["clutch_speed"], dtype=float)
    a, b = k_lock - 2, k_lock - 1
    rate = float((slip[b] - slip[a]) / (time[b] - time[a]))
    step = slip_step(slip[max(0, k_lock - QUANTISED_WINDOW):k_lock])
    resolution = step / (time[b] - time[a])
    if step > 0.0 and abs(rate) < QUANTISED_RATE_MARGIN * resolution:
        return None, (f"not resolved: the slip comes in steps of {step:.3g} rad/s, "
                      f"{resolution:.3g} rad/s^2 over one sample")
    return rate, SLIP_RATE_FROM_SAMPLES


def slip_step(slip: np.ndarray) -> float:
    """The step (rad/s) of a quantised slip: speeds that come through a bus (0.02 rad/s on
    the rig's DBC) make a slip whose sample-to-sample changes are whole numbers of one step,
    of at least two sizes (often none and one); 0 when the slip is not quantised (a
    simulation, smooth data, a straight line)."""
    change = np.abs(np.diff(np.asarray(slip, dtype=float)))
    change = change[np.isfinite(change)]
    moved = change[change > STILL]
    if change.size < 10 or moved.size == 0:
        return 0.0
    # the largest step every change is a whole number of, on a grid of STILL
    units = np.round(moved / STILL).astype(np.int64)
    step = float(np.gcd.reduce(units)) * STILL
    if step < QUANTISED_STEP_MIN:
        return 0.0  # changes of no common step: not quantised
    steps = np.round(np.where(change > STILL, change, 0.0) / step)
    # a slip closing in whole steps of one size (0 and 1, 1 and 2, ...), not one straight line
    return step if len(np.unique(steps)) >= 2 else 0.0


def _derivative(values: np.ndarray, time: np.ndarray) -> np.ndarray:
    """Central differences, second-order one-sided at the ends (exact for a parabola)."""
    return np.gradient(values, time, edge_order=2 if len(time) >= 3 else 1)


def vehicle_acceleration(trace: Mapping[str, np.ndarray], vehicle: VehicleParams) -> np.ndarray:
    """Vehicle acceleration r_w * d(omega_w)/dt in m/s^2 at every sample (module docstring)."""
    time = np.asarray(trace["time"], dtype=float)
    wheel = np.asarray(trace["wheel_speed"], dtype=float)
    torque = np.asarray(trace.get("wheel_torque", ()), dtype=float)
    if torque.shape == wheel.shape and np.all(np.isfinite(torque)):
        return vehicle.wheel_radius * (torque - vehicle.road_load_torque(wheel)) \
            / vehicle.vehicle_inertia
    return vehicle.wheel_radius * _derivative(wheel, time)


def index_runs(indices: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(first, last) of each run of consecutive values in sorted, non-empty ``indices``."""
    breaks = np.flatnonzero(np.diff(indices) > 1)
    return (indices[np.concatenate([[0], breaks + 1])],
            indices[np.concatenate([breaks, [len(indices) - 1]])])


def _slip_window(stuck: np.ndarray, stop: int, skip: int) -> tuple[int, int]:
    """[start, stop) of the longest run of slipping samples before ``stop`` (lock-up), the
    first ``skip`` samples of the engagement left out: judder is an oscillation *during
    slip*; a stick-slip engagement's stuck intervals are not in its spectrum."""
    slipping = np.flatnonzero(~stuck[:stop])
    if not len(slipping):
        return stop, stop
    first = int(slipping[0]) + skip
    slipping = slipping[slipping >= first]
    if not len(slipping):
        return stop, stop
    starts, ends = index_runs(slipping)
    longest = int(np.argmax(ends - starts))
    return int(starts[longest]), int(ends[longest]) + 1


def _judder(time: np.ndarray, wheel_accel: np.ndarray, start: int, stop: int, dt: float,
            wheel_radius: float) -> tuple[float | None, float | None, float | None]:
    """(frequency Hz or None, wheel-speed amplitude rad/s, vehicle acceleration m/s^2)."""
    if stop - start < int(round(JUDDER_MIN_SLIP / dt)):
        return None, None, None
    t_seg = time[start:stop] - time[start]
    seg = wheel_accel[start:stop]
    residual = seg - np.polyval(np.polyfit(t_seg, seg, 2), t_seg)
    window = np.hanning(len(residual))
    n_fft = max(8192, 1 << int(np.ceil(np.log2(len(residual)))))
    spectrum = np.abs(np.fft.rfft(residual * window, n_fft)) * 2.0 / np.sum(window)
    freqs = np.fft.rfftfreq(n_fft, dt)
    band = (freqs >= JUDDER_BAND[0]) & (freqs <= JUDDER_BAND[1])
    if not np.any(band):
        return None, None, None
    i = int(np.argmax(np.where(band, spectrum, -1.0)))
    amplitude = float(spectrum[i] / (2.0 * np.pi * freqs[i]))  # rad/s of wheel speed
    acceleration = float(spectrum[i] * wheel_radius)            # m/s^2 of the vehicle
    # a maximum on the band's edge is leakage of the trend, not a mode of the driveline
    peak = band[i - 1] and band[i + 1] and spectrum[i - 1] < spectrum[i] > spectrum[i + 1]
    frequency = float(freqs[i]) if peak and acceleration >= JUDDER_FLOOR else None
    return frequency, amplitude, acceleration


def launch_metrics(trace: Mapping[str, np.ndarray], vehicle: VehicleParams | None = None,
                   *, engine_speed_min: float = 90.0,
                   time_origin: float | None = None) -> LaunchMetrics:
    """Judge one engagement. ``vehicle`` gives J_e, J_1, i, r_w, J_w and the road load
    (defaults: the shipped vehicle); ``engine_speed_min`` (rad/s) is the no-kill bound.
    Times (t_lock, ...) count from ``time_origin`` (s of the trace's ``time``: the run's
    start; default its first sample, which a recording that missed the start lacks).
    A batch of runs (a sweep, the Monte Carlo) is judged by ``batch_metrics.batch_launch_metrics``
    in one call, bit for bit these figures (tests/test_batch_metrics.py)."""
    vehicle = vehicle or VehicleParams()
    time = np.asarray(trace["time"], dtype=float)
    if len(time) < 2:
        raise ValueError("a trace needs at least two samples")
    t0 = float(time[0]) if time_origin is None else float(time_origin)
    dt = float(np.median(np.diff(time)))
    engine = np.asarray(trace["engine_speed"], dtype=float)
    slip = engine - np.asarray(trace["clutch_speed"], dtype=float)
    torque = np.asarray(trace["clutch_torque"], dtype=float)

    k_lock = lock_index(trace, vehicle.stick_band)
    t_lock = float(time[k_lock] - t0) if k_lock is not None else None
    engaging = slice(0, (k_lock + 1) if k_lock is not None else len(time))
    engine_min = float(np.min(engine[engaging]))
    stalled = bool(np.any(np.asarray(trace.get("engine_stalled", [0.0])) > 0.5))

    je, j1 = vehicle.engine_inertia, vehicle.reflected_inertia

    def delta(rate: float) -> float:  # the lurch of a slip closing at ``rate``
        return je * abs(rate) / (je + j1)

    slip_rate, source = slip_rate_at_lock(trace, k_lock, vehicle.stick_band)
    lurch = bound = no_lurch = None
    # every stick is a lock-up the driver feels, also one that breaks free again (the
    # stick-slip of a friction coefficient falling with slip): each one's Δ, the worst
    stuck = _stuck(trace, vehicle.stick_band)
    onsets = np.flatnonzero(stuck[1:] & ~stuck[:-1]) + 1
    worst = worst_time = None
    for k in onsets:
        rate, _ = slip_rate_at_lock(trace, int(k), vehicle.stick_band)
        if rate is not None and (worst is None or delta(rate) > worst):
            worst, worst_time = delta(rate), float(time[k] - t0)
    if slip_rate is not None:
        lurch = delta(slip_rate)
        bound = PERCEPTION_ACCELERATION * vehicle.ratio / vehicle.wheel_radius
        no_lurch = max(lurch, worst if worst is not None else 0.0) <= bound

    power = torque * slip
    energy = float(np.sum(0.5 * (power[1:] + power[:-1]) * np.diff(time)))
    plate = np.asarray(trace.get("plate_temperature", ()), dtype=float)
    plate_max = float(np.nanmax(plate)) if plate.size and np.any(np.isfinite(plate)) else None

    accel = vehicle_acceleration(trace, vehicle)
    jerk = np.abs(_derivative(accel, time))
    k_peak = int(np.argmax(jerk))
    jerk_lock = p2p = None
    if k_lock is not None:
        near = np.abs(time - time[k_lock]) <= LOCK_JERK_WINDOW + 1e-9
        jerk_lock = float(np.max(jerk[near]))
        after = (time >= time[k_lock]) & (time <= time[k_lock] + AFTER_LOCK_WINDOW + 1e-9)
        if np.count_nonzero(after) >= 2:
            p2p = float(np.ptp(accel[after]))

    start, stop = _slip_window(_stuck(trace, vehicle.stick_band),
                               k_lock if k_lock is not None else len(time),
                               int(round(JUDDER_SKIP / dt)))
    freq, amp, amp_accel = _judder(time, accel / vehicle.wheel_radius, start, stop, dt,
                                   vehicle.wheel_radius)

    return LaunchMetrics(
        duration=float(time[-1] - time[0]), samples=len(time), t_lock=t_lock,
        locked=k_lock is not None, engine_speed_min=engine_min,
        stall_margin=engine_min - engine_speed_min, stalled=stalled,
        slip_rate_at_lock=slip_rate, slip_rate_source=source, lurch=lurch,
        lurch_bound=bound, t_lock_bound=lock_time_bound(vehicle, engine_speed_min),
        no_lurch=no_lurch, stick_events=len(onsets), worst_lurch=worst,
        worst_lurch_time=worst_time, dissipated_energy=energy,
        peak_slip_power=float(np.max(power)), peak_plate_temperature=plate_max,
        jerk_at_lock=jerk_lock, peak_jerk=float(jerk[k_peak]),
        peak_jerk_time=float(time[k_peak] - t0), accel_peak_to_peak=p2p,
        judder_frequency=freq, judder_amplitude=amp, judder_acceleration=amp_accel,
    )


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
