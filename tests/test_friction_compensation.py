"""The observer law's friction compensation (``friction_belief.*``, clutch_controller.observers;
docs/controllers.md, "Friction compensation"): the believed Stribeck curve and the command
under it, nothing changed without a believed curve, and the Stribeck scenarios (which tell the
controller the lining's curve) locking with one stick (docs/robustness.md, "At the edges")."""

from __future__ import annotations

import math

import numpy as np
import pytest

from clutch_controller.decoupling import DecouplingController, Settings
from clutch_controller.layout import C, X
from clutch_controller.observers import (
    believed_friction,
    believed_friction_fall,
    believed_transmitted,
    friction_command,
    terminal_closing_limit,
)
from clutch_controller.pid import Gains
from clutch_msgs_config.config import node_params
from clutch_msgs_config.vehicle import VehicleParams
from clutch_sim.closed_loop import simulate

TOLD_LAGS = {"observer.engine_lag": 0.05, "observer.clutch_lag": 0.02}  # realistic's own


def rows(overrides: dict) -> tuple[np.ndarray, np.ndarray]:
    """A controller's parameter row and a fresh state row (one rig)."""
    values = node_params("clutch_controller", None, overrides)
    ctl = DecouplingController(VehicleParams.from_values(values), Settings.from_values(values),
                               Gains.from_values(values, "engine_pid"),
                               Gains.from_values(values, "slip_pid"))
    return ctl.params[0].copy(), ctl.state[0].copy()


def test_without_a_believed_curve_the_command_is_the_torque():
    c, x = rows({})
    x[X.lock_slip] = 3.0
    for slip in (0.0, 2.0, 7.0):
        assert believed_friction(c, slip) == 1.0 and believed_friction_fall(c, slip) == 0.0
        assert friction_command(c, x, 41.3, slip, False, 1e-3) == 41.3
        assert believed_transmitted(c, x, 41.3) == 41.3
    assert x[X.friction_released] == 0.0


def test_the_believed_curve_and_the_command_that_transmits_the_torque():
    c, x = rows({"friction_belief.stribeck_speed": 10.0})
    assert c[C.friction_ratio] == 1.2
    assert believed_friction(c, 0.0) == pytest.approx(1.2)
    assert believed_friction(c, 10.0) == pytest.approx(1.0 + 0.2 / math.e)
    # its fall is the derivative of the curve
    h = 1e-5
    assert believed_friction_fall(c, 5.0) == pytest.approx(
        (believed_friction(c, 5.0 - h) - believed_friction(c, 5.0 + h)) / (2 * h), rel=1e-6)
    # at a steady slip the command is the torque over the believed mu/mu_k ...
    x[X.lock_slip] = 8.0
    command = friction_command(c, x, 30.0, 8.0, False, 1e-3)
    assert command * believed_friction(c, 8.0) == pytest.approx(30.0)
    # ... at most mu_s/mu_k over (1 + static_margin) near zero slip, and the engine is told
    # the torque that transmits then
    x[X.lock_slip] = 0.5
    margin = c[C.friction_belief_static_margin]
    assert friction_command(c, x, 30.0, 0.5, False, 1e-3) == pytest.approx(30.0 * 1.03 / 1.2)
    assert believed_transmitted(c, x, 30.0) == pytest.approx(
        30.0 * believed_friction(c, 0.5) * (1 + margin) / 1.2)
    # a disc slipping more than its low-pass gets more torque (it is slowed: damping)
    x[X.lock_slip] = 8.0
    assert friction_command(c, x, 30.0, 8.5, False, 1e-3) > command
    # stuck, the compensation is let go: the command goes back to the torque
    for _ in range(int(20 * c[C.friction_belief_stick_release] / 1e-3)):
        released = friction_command(c, x, 30.0, 0.0, True, 1e-3)
    assert released == pytest.approx(30.0, rel=1e-6)


@pytest.mark.parametrize(("scenario", "told", "t_lock", "worst"), [
    ("realistic", {}, 1.966, 1.287),
    ("hill_start", {}, 1.964, 0.761),
])
def test_the_stribeck_scenarios_lock_with_one_stick(scenario, told, t_lock, worst):
    # without the compensation: 6 sticks each, worst lurch 158.5 and 292.3 rad/s^2; with it
    # and the terminal phase closing towards 0.5 rad/s of undershoot (slip_reference's) one
    # stick each at 2.73 and 3.34 rad/s^2 (docs/robustness.md, "At the edges"); told the
    # scenario's lags too (TOLD_LAGS) realistic sticks twice (2.08 rad/s^2)
    m = simulate(scenario, controller_overrides=told).metrics
    assert m.locked and not m.stalled and m.stick_events == 1 and m.worst_lurch == m.lurch
    assert m.worst_lurch < m.lurch_bound
    assert (m.t_lock, m.worst_lurch) == pytest.approx((t_lock, worst), rel=2e-3)


def test_a_slow_final_approach_keeps_the_hill_start_under_the_bound():
    # the plant's stick band merges the disc into the engine at 0.1 rad/s of slip: the first
    # contact breaks free and the disc sticks again, at the faster rate the faster it closed
    # (docs/controllers.md, "Friction compensation"); closing towards slip_reference's 0.5
    # rad/s of undershoot the hill start's stick is over the bound
    fast = simulate("hill_start", controller_overrides={
        "friction_belief.terminal_undershoot": 0.5}).metrics
    slow = simulate("hill_start").metrics
    assert fast.stick_events == slow.stick_events == 1
    assert fast.worst_lurch > fast.lurch_bound > slow.worst_lurch


def test_the_terminal_closing_limit_scales_with_the_believed_curve():
    # no limit without a believed curve or with friction_belief.terminal_rate 0
    assert terminal_closing_limit(rows({})[0]) == math.inf
    c, _ = rows({"friction_belief.stribeck_speed": 5.0, "friction_belief.terminal_rate": 0.0})
    assert terminal_closing_limit(c) == math.inf
    # rate times speed: the curve's steepest torque rise per second, 0.86 (mu_s/mu_k - 1)
    # T rate / omega_s, is the same on the steep curve as on the flat one
    limits = {}
    for speed in (5.0, 20.0):
        c, _ = rows({"friction_belief.stribeck_speed": speed})
        limits[speed] = terminal_closing_limit(c)
        rise = limits[speed] * believed_friction_fall(c, speed / math.sqrt(2.0))
        steepest_fall = 0.2 * math.sqrt(2.0 / math.e) / speed
        assert rise == pytest.approx(limits[speed] * steepest_fall)
        assert rise == pytest.approx(c[C.friction_belief_terminal_rate] * 0.2 * 0.8578, rel=1e-4)
    assert limits[20.0] == pytest.approx(4.0 * limits[5.0])


@pytest.mark.parametrize(("plant", "told"), [
    ({"clutch.stribeck_speed": 5.0}, {"friction_belief.stribeck_speed": 5.0}),
    ({"vehicle.friction_ratio": 1.35}, {}),
])
def test_a_steep_curve_locks_under_the_bound_with_the_closing_limit(plant, told):
    # a steeper curve (omega_s 5 rad/s) or a larger ratio (1.35): the terminal phase closing
    # as fast as its rate says the engine falls behind the rising torque and the slip closes
    # at 14-23 rad/s^2 (worst lurch 5.62 and 3.34 rad/s^2); the limit keeps it under the bound
    unlimited = simulate("realistic", plant_overrides=plant, controller_overrides={
        **told, "friction_belief.terminal_rate": 0.0}).metrics
    limited = simulate("realistic", plant_overrides=plant, controller_overrides=told).metrics
    assert unlimited.worst_lurch > unlimited.lurch_bound
    assert limited.locked and not limited.stalled and limited.stick_events == 1
    assert limited.worst_lurch < limited.lurch_bound and limited.t_lock < limited.t_lock_bound
    assert limited.engine_speed_min >= 96.0
