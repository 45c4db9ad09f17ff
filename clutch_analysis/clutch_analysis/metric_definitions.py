"""What the launch metrics are, shared by the one-run and the batch function: the constants of
their definitions and the record of one engagement's figures (``LaunchMetrics``). The
definitions in words: ``clutch_analysis.metrics``; the computation:
``clutch_analysis.batch_metrics``."""

from __future__ import annotations

from dataclasses import dataclass, fields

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

    @property
    def locked_in_time(self) -> bool:
        """Locked within the gear's lock-up target (``t_lock_bound``)."""
        return (self.t_lock is not None and self.t_lock_bound is not None
                and self.t_lock <= self.t_lock_bound)

    def as_dict(self) -> dict:
        """{field: value}, in field order (every field a number, bool, str or None)."""
        return {name: getattr(self, name) for name in METRIC_FIELDS}


METRIC_FIELDS = tuple(f.name for f in fields(LaunchMetrics))
