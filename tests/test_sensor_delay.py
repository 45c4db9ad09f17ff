"""The observer law told a speed-sensor delay (``observer.sensor_delay``): its observers run on
the late measurement with the commands of that long ago, and carry their estimates forward
with the commands sent since (offline, no ROS)."""

from __future__ import annotations

from clutch_sim.robustness import ENGINE_SPEED_BOUND, Case, draw_cases, run_cases

DELAY = 0.03  # s, the longest CAN transport delay the rig is specified for
CASES = draw_cases(16, seed=0)  # the published box's first launches


def _box(believed: float):
    """The first box launches with the speeds DELAY late, the controller told ``believed``."""
    return run_cases(CASES, show_progress=False, sets={
        "clutch_plant": {"faults.sensor_delay": DELAY},
        "clutch_controller": {"observer.sensor_delay": believed}})


def _meets_targets(outcome) -> bool:
    m = outcome.metrics
    return (outcome.locked_in_time and outcome.lurch_ok and not m.stalled
            and m.engine_speed_min >= ENGINE_SPEED_BOUND)


def test_told_the_delay_every_launch_of_a_small_box_30_ms_late_meets_every_target():
    told = _box(DELAY)
    assert all(_meets_targets(o) for o in told), [
        (o.case.index, o.metrics.t_lock, o.metrics.lurch) for o in told if not _meets_targets(o)]
    # not told, the same launches lurch (the case this setting exists for)
    assert sum(not _meets_targets(o) for o in _box(0.0)) >= 3



def _slow_actuators(late_lock: bool):
    """A launch whose actuators lag 50 ms (the model assumes 25 ms), speeds DELAY late and
    the controller told so; the lock-up judged with or without the late measured slip."""
    case = Case(0, 0.0, 0.0, 0.0, 0.05, 0.0)
    return run_cases([case], show_progress=False, sets={
        "clutch_plant": {"faults.sensor_delay": DELAY},
        "clutch_controller": {"observer.sensor_delay": DELAY,
                              "observer.late_lock": late_lock}})[0]


def test_lock_up_waits_for_the_late_measured_slip_when_the_prediction_misses_a_lag():
    # carried forward with the model's 25 ms lag the disc slip reads ~0.1 rad/s while the
    # disc still slips 0.3 rad/s: clamped on that, the disc grabs (lurch ~5.9 rad/s^2)
    judged_late = _slow_actuators(True)
    assert _meets_targets(judged_late), (judged_late.metrics.t_lock, judged_late.metrics.lurch)
    predicted_only = _slow_actuators(False)
    assert not predicted_only.lurch_ok, predicted_only.metrics.lurch
