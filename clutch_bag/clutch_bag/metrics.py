"""Launch-quality metrics of SPEC §4 from a run's traces (no ROS imports).

A *trace* is a mapping of signal name to a 1-D numpy array sampled at the plant's control
rate, with the names of ``interface.STATE_LABELS`` (``time``, ``engine_speed``, ...). The
offline simulator and the bag reader both produce it, so one function judges both.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass

import numpy as np

from clutch_msgs_config.vehicle import VehicleParams

LURCH_WINDOW = 0.02        # s of slip before lock-up fitted for the slip rate
JERK_FILTER = 0.02         # s, moving-average window on acceleration before differentiating
AFTER_LOCK_WINDOW = 1.0    # s after lock-up for the acceleration peak-to-peak
JUDDER_BAND = (5.0, 15.0)  # Hz
JUDDER_SKIP = 0.1          # s at the start of the slip phase left out of the spectrum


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
    slip_rate_at_lock: float | None  # rad/s^2, d(slip)/dt just before lock-up
    lurch: float | None              # rad/s^2, J_e |d slip/dt| / (J_e + J_1)
    dissipated_energy: float         # J, integral of T_cl * slip
    peak_slip_power: float           # W
    peak_jerk: float                 # m/s^3, vehicle, after a 20 ms moving average
    accel_peak_to_peak: float | None  # m/s^2 in the second after lock-up
    judder_frequency: float | None   # Hz, spectral peak of wheel speed in 5-15 Hz during slip
    judder_amplitude: float | None   # rad/s, its amplitude (or the band's largest, if no peak)

    def as_dict(self) -> dict:
        return asdict(self)


def lock_index(trace: Mapping[str, np.ndarray], stick_band: float = 0.1) -> int | None:
    """Index of the first sample from which the clutch stays stuck to the end."""
    if "clutch_stuck" in trace:
        stuck = np.asarray(trace["clutch_stuck"]) > 0.5
    else:
        stuck = np.abs(trace["engine_speed"] - trace["clutch_speed"]) < stick_band
    if len(stuck) == 0 or not stuck[-1]:
        return None
    slipping = np.flatnonzero(~stuck)
    return 0 if len(slipping) == 0 else int(slipping[-1] + 1)


def _moving_average(values: np.ndarray, width: int) -> np.ndarray:
    if width <= 1 or len(values) < width:
        return values
    kernel = np.ones(width) / width
    return np.convolve(values, kernel, mode="same")


def launch_metrics(trace: Mapping[str, np.ndarray], vehicle: VehicleParams | None = None,
                   *, engine_speed_min: float = 90.0) -> LaunchMetrics:
    """Judge one engagement. ``vehicle`` gives J_e, J_1 and r_w (defaults: SPEC §2)."""
    vehicle = vehicle or VehicleParams()
    time = np.asarray(trace["time"], dtype=float)
    if len(time) < 2:
        raise ValueError("a trace needs at least two samples")
    dt = float(np.median(np.diff(time)))
    engine = np.asarray(trace["engine_speed"], dtype=float)
    slip = engine - np.asarray(trace["clutch_speed"], dtype=float)
    wheel = np.asarray(trace["wheel_speed"], dtype=float)
    torque = np.asarray(trace["clutch_torque"], dtype=float)

    k_lock = lock_index(trace, vehicle.stick_band)
    t_lock = float(time[k_lock] - time[0]) if k_lock is not None else None
    engaging = slice(0, (k_lock + 1) if k_lock is not None else len(time))
    engine_min = float(np.min(engine[engaging]))
    stalled = bool(np.any(np.asarray(trace.get("engine_stalled", [0.0])) > 0.5))

    slip_rate = lurch = None
    if k_lock is not None and k_lock >= 3:
        n = max(3, int(round(LURCH_WINDOW / dt)))
        window = slice(max(0, k_lock - n), k_lock)
        if time[window].size >= 2:
            slip_rate = float(np.polyfit(time[window], slip[window], 1)[0])
            je, j1 = vehicle.engine_inertia, vehicle.reflected_inertia
            lurch = je * abs(slip_rate) / (je + j1)

    power = torque * slip
    energy = float(np.sum(0.5 * (power[1:] + power[:-1]) * np.diff(time)))
    accel = _moving_average(np.gradient(wheel, time) * vehicle.wheel_radius,
                            int(round(JERK_FILTER / dt)))
    jerk = _moving_average(np.gradient(accel, time), int(round(JERK_FILTER / dt)))
    edge = int(round(JERK_FILTER / dt))  # the filters' edges are not physics
    core = slice(edge, len(jerk) - edge) if len(jerk) > 2 * edge + 2 else slice(None)
    peak_jerk = float(np.max(np.abs(jerk[core]))) if len(jerk[core]) else 0.0

    p2p = None
    if k_lock is not None:
        after = (time >= time[k_lock]) & (time <= time[k_lock] + AFTER_LOCK_WINDOW)
        after &= np.arange(len(time)) < len(time) - edge
        if np.count_nonzero(after) > 2:
            p2p = float(np.ptp(accel[after]))

    freq = amp = None
    start = int(round(JUDDER_SKIP / dt))
    stop = k_lock if k_lock is not None else len(time)
    if stop - start >= int(round(0.3 / dt)):  # at least 0.3 s of slip: ~3 Hz resolution
        # spectrum of the wheel *acceleration*: differentiating weights the oscillation by
        # 2 pi f against the launch's slow trend, which a quadratic fit then removes
        t_seg = time[start:stop] - time[start]
        accel_seg = np.gradient(wheel[start:stop], t_seg)
        residual = accel_seg - np.polyval(np.polyfit(t_seg, accel_seg, 2), t_seg)
        window = np.hanning(len(residual))
        n_fft = max(8192, 1 << int(np.ceil(np.log2(len(residual)))))
        spectrum = np.abs(np.fft.rfft(residual * window, n_fft)) * 2.0 / np.sum(window)
        freqs = np.fft.rfftfreq(n_fft, dt)
        band = (freqs >= JUDDER_BAND[0]) & (freqs <= JUDDER_BAND[1])
        if np.any(band):
            i = int(np.argmax(np.where(band, spectrum, -1.0)))
            amp = float(spectrum[i] / (2.0 * np.pi * freqs[i]))  # back to wheel speed, rad/s
            # a maximum on the band's edge is leakage of the trend, not a judder mode: the
            # amplitude is then only an upper bound and no frequency is reported
            if 0 < i < len(spectrum) - 1 and spectrum[i - 1] < spectrum[i] > spectrum[i + 1]:
                freq = float(freqs[i])

    return LaunchMetrics(
        duration=float(time[-1] - time[0]), samples=len(time), t_lock=t_lock,
        locked=k_lock is not None, engine_speed_min=engine_min,
        stall_margin=engine_min - engine_speed_min, stalled=stalled,
        slip_rate_at_lock=slip_rate, lurch=lurch, dissipated_energy=energy,
        peak_slip_power=float(np.max(power)), peak_jerk=peak_jerk, accel_peak_to_peak=p2p,
        judder_frequency=freq, judder_amplitude=amp,
    )


METRIC_UNITS = {
    "t_lock": "s", "engine_speed_min": "rad/s", "stall_margin": "rad/s",
    "slip_rate_at_lock": "rad/s^2", "lurch": "rad/s^2", "dissipated_energy": "J",
    "peak_slip_power": "W", "peak_jerk": "m/s^3", "accel_peak_to_peak": "m/s^2",
    "judder_frequency": "Hz", "judder_amplitude": "rad/s", "duration": "s",
}


def format_metrics(metrics: LaunchMetrics, title: str = "") -> str:
    """A readable block of the figures, one per line with units."""
    lines = [title] if title else []
    for key, value in metrics.as_dict().items():
        unit = METRIC_UNITS.get(key, "")
        if value is None:
            text = "n/a"
        elif isinstance(value, bool):
            text = "yes" if value else "no"
        elif isinstance(value, float):
            text = f"{value:.4g} {unit}".rstrip()
        else:
            text = str(value)
        lines.append(f"  {key:<20} {text}")
    return "\n".join(lines)
