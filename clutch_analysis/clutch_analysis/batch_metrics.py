"""Launch metrics of a whole batch of runs at once (the definitions: ``clutch_analysis.metrics``;
``launch_metrics`` of one trace is this module's ``batch_launch_metrics`` of a batch of one).

A batch is N runs sampled at the same instants: ``time`` (S,) and every other signal (N, S),
the signal names of ``metrics`` (a simulated batch of ``clutch_sim.closed_loop``, or one
trace as a batch of one). The per-sample arithmetic is numpy over the whole (N, S) block
(element-wise, so each run's numbers do not depend on the others in the batch); the
searches along a run (lock-up, every stick and its slip rate, the quantised-slip test, the
slip window of the judder spectrum, the extrema in windows around lock-up) are one compiled
pass per run (``scan_runs``), and so are the wheel balance (``wheel_balance``) and each run's
judder trend and window (``hann_detrended``); the judder spectra of the batch are one numpy
FFT call. Each run's figures are bit-identical to those of the same run judged alone, a
batch of one (tests/test_batch_metrics.py compares every field over a batch of varied runs).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from functools import lru_cache

import numpy as np
from numba import njit

from clutch_analysis.metric_definitions import (
    AFTER_LOCK_WINDOW,
    JUDDER_BAND,
    JUDDER_FLOOR,
    JUDDER_MIN_SLIP,
    JUDDER_SKIP,
    LOCK_JERK_WINDOW,
    PERCEPTION_ACCELERATION,
    QUANTISED_RATE_MARGIN,
    QUANTISED_STEP_MIN,
    QUANTISED_WINDOW,
    SLIP_RATE_FROM_PLANT,
    SLIP_RATE_FROM_SAMPLES,
    STILL,
    LaunchMetrics,
)
from clutch_msgs_config.numba_cache import stamp_module_kernels
from clutch_msgs_config.vehicle import (
    VehicleParams,
    lock_time_bound,
    road_load_terms,
    road_load_torque,
)

# where a slip rate came from (``scan_runs``' source codes)
RATE_NONE, RATE_PLANT, RATE_SAMPLES, RATE_UNRESOLVED = 0, 1, 2, 3
# columns of the per-run figures ``scan_runs`` fills
(K_LOCK, ONSETS, RATE, SOURCE, STEP, RESOLUTION, WORST, WORST_K, ENGINE_MIN, PLATE_MAX,
 JERK_LOCK, P2P, WINDOW_START, WINDOW_STOP) = range(14)
N_FIGURES = 14
LOCK_JERK_REACH = LOCK_JERK_WINDOW + 1e-9  # s, the window with its ends (round-off of time)
FFT_MIN = 8192  # points of the judder spectrum at least (zero-padded)


@njit(cache=True, nogil=True)
def slip_step(slip, first, stop):
    """The step (rad/s) of a quantised ``slip[first:stop]``: speeds that come through a bus
    (0.02 rad/s on the rig's DBC) make a slip whose sample-to-sample changes are whole
    numbers of one step, of at least two sizes (often none and one); 0 when the slip is not
    quantised (a simulation, smooth data, a straight line)."""
    count = 0
    moved = 0
    units_gcd = 0
    for i in range(first, stop - 1):
        change = abs(slip[i + 1] - slip[i])
        if not np.isfinite(change):
            continue
        count += 1
        if change > STILL:
            moved += 1
            a, b = np.int64(np.rint(change / STILL)), units_gcd
            while b != 0:  # Euclid: the gcd of every change in units of STILL
                a, b = b, a % b
            units_gcd = abs(a)
    if count < 10 or moved == 0:
        return 0.0
    step = float(units_gcd) * STILL
    if step < QUANTISED_STEP_MIN:
        return 0.0
    first_steps = np.nan
    for i in range(first, stop - 1):  # at least two sizes of whole steps (0 counts as one)
        change = abs(slip[i + 1] - slip[i])
        if not np.isfinite(change):
            continue
        steps = np.rint((change if change > STILL else 0.0) / step)
        if np.isnan(first_steps):
            first_steps = steps
        elif steps != first_steps:
            return step
    return 0.0


@njit(cache=True, nogil=True)
def slip_rate_at(k, stuck, slip, time, plant_rate, has_plant, out):
    """d(slip)/dt (rad/s^2) at the stick at sample ``k`` of one run into ``out`` (rate,
    source code, quantisation step, its one-sample resolution; ``metrics`` docstring): the
    plant's column when it has a finite value there, else the backward difference over the
    last sample interval whose both ends slip; the rate is NaN when there is none."""
    out[0], out[1], out[2], out[3] = np.nan, RATE_NONE, 0.0, 0.0
    if k < 1:
        return
    if has_plant and np.isfinite(plant_rate[k]):
        out[0], out[1] = plant_rate[k], RATE_PLANT
        return
    if k < 2 or stuck[k - 2]:
        return  # no whole slipping interval before the stick
    a, b = k - 2, k - 1
    rate = (slip[b] - slip[a]) / (time[b] - time[a])
    step = slip_step(slip, max(0, k - QUANTISED_WINDOW), k)
    resolution = step / (time[b] - time[a])
    if step > 0.0 and abs(rate) < QUANTISED_RATE_MARGIN * resolution:
        out[1], out[2], out[3] = RATE_UNRESOLVED, step, resolution
        return
    out[0], out[1] = rate, RATE_SAMPLES


@njit(cache=True, nogil=True)
def slip_window(stuck, stop, skip):
    """[start, stop) of the longest run of slipping samples before ``stop`` (lock-up), the
    first ``skip`` samples of the engagement left out: judder is an oscillation *during
    slip*; a stick-slip engagement's stuck intervals are not in its spectrum."""
    first = -1
    for i in range(stop):
        if not stuck[i]:
            first = i + skip
            break
    best_start, best_end, start = stop, stop - 1, -1
    found = False
    for i in range(max(first, 0), stop + 1):
        slipping = first >= 0 and i < stop and not stuck[i]
        if slipping and start < 0:
            start = i
        elif not slipping and start >= 0:
            if not found or (i - 1 - start) > (best_end - best_start):
                best_start, best_end, found = start, i - 1, True
            start = -1
    if not found:
        return stop, stop
    return best_start, best_end + 1


@njit(cache=True, nogil=True)
def nan_max(values, first, stop, skip_nan):
    """max of ``values[first:stop]``: NaN if one is NaN (np.max), or NaNs left out
    (np.nanmax, NaN when all are)."""
    best = np.nan
    for i in range(first, stop):
        v = values[i]
        if np.isnan(v):
            if not skip_nan:
                return np.nan
        elif np.isnan(best) or v > best:
            best = v
    return best


@njit(cache=True, nogil=True)
def scan_runs(stuck, slip, engine, time, plant_rate, has_plant, plate, has_plate, jerk, accel,
              je, j1, skip, figures):
    """The figures along each run r that are searches, not sample-wise arithmetic, into
    ``figures[r]`` (columns ``K_LOCK`` ...; -1 or NaN where the run has none). ``je``, ``j1``
    (N,) are J_e and J_1 (kg m^2): a stick at slip rate w has the lurch J_e |w| / (J_e + J_1)."""
    n, samples = stuck.shape
    rate = np.empty(4)
    for r in range(n):
        f, st = figures[r], stuck[r]
        f[:] = np.nan
        k_lock = -1
        if st[samples - 1]:
            k_lock = 0
            for i in range(samples - 1, -1, -1):
                if not st[i]:
                    k_lock = i + 1
                    break
        f[K_LOCK] = k_lock
        onsets, worst_k = 0, -1
        for k in range(1, samples):
            if st[k] and not st[k - 1]:
                onsets += 1
                slip_rate_at(k, st, slip[r], time, plant_rate[r], has_plant, rate)
                if rate[1] == RATE_PLANT or rate[1] == RATE_SAMPLES:
                    d = je[r] * abs(rate[0]) / (je[r] + j1[r])
                    if worst_k < 0 or d > f[WORST]:
                        f[WORST], worst_k = d, k
        f[ONSETS], f[WORST_K] = onsets, worst_k
        slip_rate_at(k_lock, st, slip[r], time, plant_rate[r], has_plant, rate)
        f[RATE], f[SOURCE], f[STEP], f[RESOLUTION] = rate[0], rate[1], rate[2], rate[3]
        stop = k_lock + 1 if k_lock >= 0 else samples
        lowest = engine[r, 0]
        for i in range(1, stop):  # np.min: NaN if one is NaN
            lowest = engine[r, i] if np.isnan(engine[r, i]) or engine[r, i] < lowest else lowest
        f[ENGINE_MIN] = lowest
        if has_plate:
            finite = False
            for i in range(samples):
                finite = finite or np.isfinite(plate[r, i])
            if finite:
                f[PLATE_MAX] = nan_max(plate[r], 0, samples, True)
        if k_lock >= 0:
            t_k, count = time[k_lock], 0
            lo, hi = np.inf, -np.inf
            jerk_lock, nan_jerk, nan_accel = -np.inf, False, False
            for i in range(samples):
                if abs(time[i] - t_k) <= LOCK_JERK_REACH:
                    nan_jerk = nan_jerk or np.isnan(jerk[r, i])
                    jerk_lock = max(jerk_lock, jerk[r, i])
                if time[i] >= t_k and time[i] <= t_k + AFTER_LOCK_WINDOW + 1e-9:
                    count += 1
                    nan_accel = nan_accel or np.isnan(accel[r, i])
                    lo, hi = min(lo, accel[r, i]), max(hi, accel[r, i])
            f[JERK_LOCK] = np.nan if nan_jerk else jerk_lock
            if count >= 2:
                f[P2P] = np.nan if nan_accel else hi - lo
        f[WINDOW_START], f[WINDOW_STOP] = slip_window(st, k_lock if k_lock >= 0 else samples,
                                                     skip)


_road_load = njit(_nrt=False, inline="always")(road_load_torque)


@njit(cache=True, nogil=True)
def wheel_balance(torque, wheel, rows, wheel_radius, weight, rolling, climbing, drag, inv_band,
                  inertia, out):
    """``out[r] = r_w (T_w - r_w F_road(omega_w)) / J_v`` (m/s^2) for each run ``r`` of
    ``rows``: the vehicle acceleration from the wheel balance, the plant's road load
    (``road_load_torque``) on every sample."""
    for r in rows:
        for k in range(wheel.shape[1]):
            road = _road_load(wheel[r, k], wheel_radius[r], weight[r], rolling[r],
                              climbing[r], drag[r], inv_band[r])
            out[r, k] = wheel_radius[r] * (torque[r, k] - road) / inertia[r]


@njit(cache=True, nogil=True)
def hann_detrended(time, values, start, stop):
    """``values[start:stop]`` less its least-squares quadratic in time, times a Hann window
    (``np.hanning``'s, to round-off), and the window's sum: the judder spectrum's input of
    one run. The fit is on the time scaled to [-1, 1] (normal equations of 1, u, u^2, well
    conditioned there); the window's cosine by rotation, one step per sample."""
    m = stop - start
    t_first = time[start]
    half = 0.5 * (time[stop - 1] - t_first)
    scale = half if half > 0.0 else 1.0
    s0 = s1 = s2 = s3 = s4 = r0 = r1 = r2 = 0.0
    for i in range(m):
        u = (time[start + i] - t_first - half) / scale
        y = values[start + i]
        u2 = u * u
        s0 += 1.0
        s1 += u
        s2 += u2
        s3 += u2 * u
        s4 += u2 * u2
        r0 += y
        r1 += y * u
        r2 += y * u2
    c0 = c1 = c2 = 0.0  # a quadratic through three points or fewer leaves no residual
    if m > 3:
        a = np.array([[s0, s1, s2], [s1, s2, s3], [s2, s3, s4]])
        r = np.array([r0, r1, r2])
        for col in range(3):  # Gaussian elimination; the matrix is symmetric positive definite
            for row in range(col + 1, 3):
                factor = a[row, col] / a[col, col]
                for k in range(col, 3):
                    a[row, k] -= factor * a[col, k]
                r[row] -= factor * r[col]
        c2 = r[2] / a[2, 2]
        c1 = (r[1] - a[1, 2] * c2) / a[1, 1]
        c0 = (r[0] - a[0, 1] * c1 - a[0, 2] * c2) / a[0, 0]
    out = np.empty(m)
    step = 2.0 * np.pi / (m - 1) if m > 1 else 0.0
    cos_step, sin_step = np.cos(step), np.sin(step)
    cos_i, sin_i = 1.0, 0.0  # cos and sin of step * i
    weight = 0.0
    for i in range(m):
        u = (time[start + i] - t_first - half) / scale
        window = 0.5 - 0.5 * cos_i if m > 1 else 1.0
        residual = values[start + i] - (c0 + (c1 + c2 * u) * u) if m > 3 else 0.0
        out[i] = residual * window
        weight += window
        cos_i, sin_i = cos_i * cos_step - sin_i * sin_step, sin_i * cos_step + cos_i * sin_step
    return out, weight


stamp_module_kernels(globals(), ("clutch_analysis.metric_definitions",))


@lru_cache(maxsize=16)
def _band(n_fft: int, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """The frequencies (Hz) of an ``n_fft``-point spectrum and its judder band mask."""
    freqs = np.fft.rfftfreq(n_fft, dt)
    return freqs, (freqs >= JUDDER_BAND[0]) & (freqs <= JUDDER_BAND[1])


def _judder(time: np.ndarray, wheel_accel: np.ndarray, windows: np.ndarray, dt: float,
            wheel_radius: np.ndarray) -> list[tuple[float | None, float | None, float | None]]:
    """The judder of every run ((frequency Hz or None, wheel-speed amplitude rad/s, vehicle
    acceleration m/s^2); ``metrics`` docstring): quadratic trend removed from the wheel
    acceleration of the slip window, Hann window, the band's largest peak; runs with the same
    spectrum length share one FFT call."""
    result: list[tuple[float | None, float | None, float | None]] = \
        [(None, None, None)] * len(windows)
    needed = int(round(JUDDER_MIN_SLIP / dt))
    groups: dict[int, list[tuple[int, np.ndarray, float]]] = {}
    for r, (start, stop) in enumerate(windows):
        if stop - start < needed:
            continue
        weighted, weight = hann_detrended(time, wheel_accel[r], int(start), int(stop))
        n_fft = max(FFT_MIN, 1 << int(np.ceil(np.log2(len(weighted)))))
        groups.setdefault(n_fft, []).append((r, weighted, weight))
    for n_fft, rows in groups.items():
        freqs, band = _band(n_fft, dt)
        if not np.any(band):
            continue
        inside = np.flatnonzero(band)
        lo, hi = max(int(inside[0]) - 1, 0), min(int(inside[-1]) + 2, len(freqs))
        block = np.zeros((len(rows), n_fft))
        for j, (_, weighted, _) in enumerate(rows):
            block[j, :len(weighted)] = weighted
        weights = np.array([w for _, _, w in rows])[:, None]
        spectrum = np.abs(np.fft.rfft(block, axis=1)[:, lo:hi]) * 2.0 / weights
        in_band = band[lo:hi]
        peaks = np.argmax(np.where(in_band, spectrum, -1.0), axis=1)
        for j, (r, _, _) in enumerate(rows):
            i, s = int(peaks[j]), spectrum[j]
            amplitude = float(s[i] / (2.0 * np.pi * freqs[lo + i]))
            acceleration = float(s[i] * wheel_radius[r])
            # a maximum on the band's edge is leakage of the trend, not a mode
            peak = (0 < i < len(s) - 1 and in_band[i - 1] and in_band[i + 1]
                    and s[i - 1] < s[i] > s[i + 1])
            frequency = float(freqs[lo + i]) if peak and acceleration >= JUDDER_FLOOR else None
            result[r] = (frequency, amplitude, acceleration)
    return result


def _rows(trace: Mapping[str, np.ndarray], name: str, n: int, samples: int) -> np.ndarray:
    return np.broadcast_to(np.asarray(trace[name], dtype=float), (n, samples))


def _vehicle_columns(vehicles: Sequence[VehicleParams]) -> dict[str, np.ndarray]:
    """Each vehicle's numbers the metrics use, as (N, 1) columns (the same scalar
    arithmetic as the ``VehicleParams`` properties)."""
    names = ("wheel_radius", "vehicle_inertia", "engine_inertia", "reflected_inertia",
             "ratio", "stick_band")
    columns = {name: np.array([getattr(v, name) for v in vehicles])[:, None] for name in names}
    terms = np.array([road_load_terms(v.mass, v.rolling_resistance, v.road_grade,
                                      v.rolling_speed_band, v.air_density, v.drag_area)
                      for v in vehicles], dtype=float)
    for j, name in enumerate(("weight", "rolling", "climbing", "drag", "inv_band")):
        columns[name] = terms[:, j:j + 1]
    return columns


def _acceleration(trace: Mapping[str, np.ndarray], wheel: np.ndarray, time: np.ndarray,
                  col: Mapping[str, np.ndarray]) -> np.ndarray:
    """Vehicle acceleration r_w d(omega_w)/dt of every run (m/s^2), (N, S): from the wheel
    balance with the trace's ``wheel_torque`` where a run's is finite, else the central
    differences of its wheel speed (``metrics`` docstring)."""
    n, samples = wheel.shape
    accel = np.empty((n, samples))
    good = np.zeros(n, dtype=bool)
    if "wheel_torque" in trace and np.shape(trace["wheel_torque"])[-1:] == (samples,):
        torque = _rows(trace, "wheel_torque", n, samples)
        good = np.all(np.isfinite(torque), axis=1)
        if np.any(good):
            wheel_balance(np.ascontiguousarray(torque), np.ascontiguousarray(wheel),
                          np.flatnonzero(good), *(col[name][:, 0] for name in (
                              "wheel_radius", "weight", "rolling", "climbing", "drag",
                              "inv_band", "vehicle_inertia")), accel)
    if not np.all(good):
        b = ~good
        accel[b] = col["wheel_radius"][b] * np.gradient(
            wheel[b], time, axis=1, edge_order=2 if samples >= 3 else 1)
    return accel


def batch_vehicle_acceleration(trace: Mapping[str, np.ndarray],
                               vehicles: Sequence[VehicleParams]) -> np.ndarray:
    """Vehicle acceleration (m/s^2) of every run of a batch, (N, S): ``trace["time"]`` (S,) s,
    ``wheel_speed`` (and ``wheel_torque`` when it has one) (N, S) or (S,)."""
    time = np.asarray(trace["time"], dtype=float)
    n = len(vehicles)
    return _acceleration(trace, _rows(trace, "wheel_speed", n, len(time)), time,
                         _vehicle_columns(vehicles))


def batch_launch_metrics(trace: Mapping[str, np.ndarray], vehicles: Sequence[VehicleParams],
                         engine_speed_min: Sequence[float] | np.ndarray, *,
                         time_origin: float | None = None) -> list[LaunchMetrics]:
    """``launch_metrics`` of every run of a batch: ``trace["time"]`` (S,) s, every other
    signal (N, S); ``vehicles`` and ``engine_speed_min`` (rad/s) one per run. Times count
    from ``time_origin`` (s; default the first sample)."""
    time = np.asarray(trace["time"], dtype=float)
    samples = len(time)
    if samples < 2:
        raise ValueError("a trace needs at least two samples")
    n = len(vehicles)
    t0 = float(time[0]) if time_origin is None else float(time_origin)
    dt = float(np.median(np.diff(time)))
    col = _vehicle_columns(vehicles)
    engine = _rows(trace, "engine_speed", n, samples)
    slip = engine - _rows(trace, "clutch_speed", n, samples)
    if "clutch_stuck" in trace:
        stuck = _rows(trace, "clutch_stuck", n, samples) > 0.5
    else:
        stuck = np.abs(slip) < col["stick_band"]
    has_plant = "slip_rate_at_lock" in trace
    plant_rate = _rows(trace, "slip_rate_at_lock", n, samples) if has_plant \
        else np.empty((n, 1))
    has_plate = "plate_temperature" in trace and np.size(trace["plate_temperature"]) > 0
    plate = _rows(trace, "plate_temperature", n, samples) if has_plate else np.empty((n, 1))
    stalled = np.any(_rows(trace, "engine_stalled", n, samples) > 0.5, axis=1) \
        if "engine_stalled" in trace else np.zeros(n, dtype=bool)
    power = _rows(trace, "clutch_torque", n, samples) * slip
    energy = np.sum(0.5 * (power[:, 1:] + power[:, :-1]) * np.diff(time), axis=1)
    peak_power = np.max(power, axis=1)
    accel = _acceleration(trace, _rows(trace, "wheel_speed", n, samples), time, col)
    jerk = np.abs(np.gradient(accel, time, axis=1, edge_order=2 if samples >= 3 else 1))
    k_peak = np.argmax(jerk, axis=1)
    figures = np.empty((n, N_FIGURES))
    scan_runs(np.ascontiguousarray(stuck), np.ascontiguousarray(slip),
              np.ascontiguousarray(engine), time, np.ascontiguousarray(plant_rate), has_plant,
              np.ascontiguousarray(plate), has_plate, jerk, accel,
              col["engine_inertia"][:, 0], col["reflected_inertia"][:, 0],
              int(round(JUDDER_SKIP / dt)), figures)
    windows = figures[:, [WINDOW_START, WINDOW_STOP]].astype(np.int64)
    judder = _judder(time, accel / col["wheel_radius"], windows, dt, col["wheel_radius"][:, 0])
    return [_assemble(r, figures[r], time, t0, vehicles[r], float(engine_speed_min[r]),
                      bool(stalled[r]), float(energy[r]), float(peak_power[r]),
                      float(jerk[r, k_peak[r]]), int(k_peak[r]), judder[r])
            for r in range(n)]


def _optional(value: float) -> float | None:
    return None if np.isnan(value) else float(value)


def _assemble(r: int, f: np.ndarray, time: np.ndarray, t0: float, vehicle: VehicleParams,
              speed_bound: float, stalled: bool, energy: float, peak_power: float,
              peak_jerk: float, k_peak: int, judder: tuple) -> LaunchMetrics:
    """One run's ``LaunchMetrics`` from its row of ``scan_runs`` figures."""
    k_lock = int(f[K_LOCK])
    locked = k_lock >= 0
    je, j1 = vehicle.engine_inertia, vehicle.reflected_inertia
    source_code = int(f[SOURCE])
    slip_rate = None if source_code in (RATE_NONE, RATE_UNRESOLVED) else float(f[RATE])
    source = {RATE_NONE: None, RATE_PLANT: SLIP_RATE_FROM_PLANT,
              RATE_SAMPLES: SLIP_RATE_FROM_SAMPLES}.get(source_code)
    if source_code == RATE_UNRESOLVED:
        source = (f"not resolved: the slip comes in steps of {f[STEP]:.3g} rad/s, "
                  f"{f[RESOLUTION]:.3g} rad/s^2 over one sample")
    worst_k = int(f[WORST_K])
    worst = float(f[WORST]) if worst_k >= 0 else None
    lurch = bound = no_lurch = None
    if slip_rate is not None:
        lurch = je * abs(slip_rate) / (je + j1)
        bound = PERCEPTION_ACCELERATION * vehicle.ratio / vehicle.wheel_radius
        no_lurch = max(lurch, worst if worst is not None else 0.0) <= bound
    engine_min = float(f[ENGINE_MIN])
    return LaunchMetrics(
        duration=float(time[-1] - time[0]), samples=len(time),
        t_lock=float(time[k_lock] - t0) if locked else None, locked=locked,
        engine_speed_min=engine_min, stall_margin=engine_min - speed_bound, stalled=stalled,
        slip_rate_at_lock=slip_rate, slip_rate_source=source, lurch=lurch, lurch_bound=bound,
        t_lock_bound=lock_time_bound(vehicle, speed_bound), no_lurch=no_lurch,
        stick_events=int(f[ONSETS]), worst_lurch=worst,
        worst_lurch_time=float(time[worst_k] - t0) if worst_k >= 0 else None,
        dissipated_energy=energy, peak_slip_power=peak_power,
        peak_plate_temperature=_optional(f[PLATE_MAX]),
        jerk_at_lock=_optional(f[JERK_LOCK]) if locked else None, peak_jerk=peak_jerk,
        peak_jerk_time=float(time[k_peak] - t0),
        accel_peak_to_peak=_optional(f[P2P]) if locked else None,
        judder_frequency=judder[0], judder_amplitude=judder[1], judder_acceleration=judder[2],
    )


def warm_up() -> None:
    """Load the compiled scan from numba's cache now (a process's first metrics otherwise
    pay it: about half a second), on a two-sample synthetic run."""
    time = np.array([0.0, 0.001])
    ones = np.ones((1, 2))
    trace = {"time": time, "engine_speed": 100.0 * ones, "clutch_speed": 90.0 * ones,
             "wheel_speed": ones, "clutch_torque": ones, "slip_rate_at_lock": 0.0 * ones,
             "plate_temperature": 20.0 * ones, "clutch_stuck": 0.0 * ones}
    batch_launch_metrics(trace, [VehicleParams()], [90.0])
