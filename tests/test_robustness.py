"""The Monte Carlo of the default controller (clutch_sim.robustness, ``clutch-robustness``;
docs/robustness.md): its published set and corners, its worst corners and a set of draws not
tuned on meet every target; the draws are reproducible and inside the box; the command writes
its table, CSV and figure; the design's small-gain view of the clutch-side observer."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from references import targets_met

from clutch_msgs_config.vehicle import VehicleParams
from clutch_sim import robustness

VEHICLE = VehicleParams()


# ------------------------------------------------------------------ the Monte-Carlo box
WORST = [robustness.Case(300 + k, te, tc, mu, 0.05, 0.5) for k, (te, tc, mu) in
         enumerate(itertools.product((-10.0, 10.0), (-10.0, 10.0), (-0.3, 0.3)))]


@pytest.mark.parametrize("case", WORST, ids=lambda c: (
    f"Te{c.engine_torque_error:+.0f}_Tc{c.clutch_torque_offset:+.0f}"
    f"_mu{c.friction_error:+.1f}"))
def test_worst_corners_lag_50ms_noise_05_lock_in_time_and_keep_the_engine_up(case):
    # every error at the box's edge together with the slowest actuators and the most noise
    [outcome] = robustness.run_cases([case], show_progress=False)
    assert targets_met(outcome.metrics, lurch=False), (case, outcome.metrics)


def test_worst_corners_lock_under_the_lurch_bound():
    # the largest lurch here is 2.45 of 2.87 rad/s^2 (the noise drawn moves it)
    outcomes = robustness.run_cases(WORST, show_progress=False)
    assert all(o.lurch_ok for o in outcomes), [o.metrics.lurch for o in outcomes]


def test_every_corner_of_the_box_locks_within_3s_and_keeps_the_engine_above_90():
    outcomes = robustness.run_cases(robustness.corner_cases(500), show_progress=False)
    failed = [(o.case, o.metrics) for o in outcomes if not targets_met(o.metrics, lurch=False)]
    assert not failed, failed


def test_the_published_monte_carlo_set_and_corners_meet_every_target():
    # docs/robustness.md's tables (seed 0, corners from 200): lock-up within 3 s, the engine
    # above 90 rad/s, no stall and the lurch under its bound in every one of the 232
    cases = robustness.draw_cases(200, seed=0) + robustness.corner_cases(200)
    outcomes = robustness.run_cases(cases, show_progress=False)
    failed = [(o.case, o.metrics.lurch) for o in outcomes if not targets_met(o.metrics)]
    assert not failed, failed


def test_a_monte_carlo_set_the_controller_was_not_tuned_on_meets_every_target():
    # the terminal phase was developed on seeds 0-5 and the corners; seeds 6-15 were only
    # run to check it (docs/robustness.md); these are 20 draws of seed 11
    outcomes = robustness.run_cases(robustness.draw_cases(20, seed=11), show_progress=False)
    assert all(targets_met(o.metrics) for o in outcomes), [o.metrics.lurch for o in outcomes]


def test_monte_carlo_cases_are_reproducible_and_independent_of_the_set_size():
    few, many = robustness.draw_cases(5, seed=3), robustness.draw_cases(50, seed=3)
    assert few == many[:5]
    assert robustness.draw_cases(5, seed=4) != few
    for case in many:
        for (name, lo, hi) in robustness.BOX:
            assert lo <= getattr(case, name) <= hi


def test_clutch_robustness_writes_its_table_csv_and_figure(tmp_path, capsys):
    out = tmp_path / "mc"
    assert robustness.main(["--runs", "3", "--out", str(out)]) == 0
    table = (out / "robustness.md").read_text()
    assert "| default | 3 |" in table and "| paper | 3 |" in table
    rows = (out / "robustness.csv").read_text().splitlines()
    assert len(rows) == 1 + 2 * 3
    assert (out / "robustness.png").stat().st_size > 20_000
    assert robustness.main(["--runs", "0"]) == 2
    assert robustness.main(["--controller", "nonsense"]) == 2
    assert "unknown controller" in capsys.readouterr().err


def test_the_momentum_speed_keeps_the_rigid_model_where_the_disc_speed_does_not():
    # small-gain view of the clutch-side observer (clutch-robustness --design): the disc
    # speed departs from 1/(J_1 s) by 100x at the first mode, the momentum speed by < 5 %
    omega = np.linspace(1.0, 100.0, 2000)
    mismatch = robustness.model_mismatch(VEHICLE, omega)
    assert mismatch["momentum"].max() < 0.05
    assert mismatch["disc"].max() > 50.0
    assert "|Q Delta| max 0.00052" in robustness.design_summary()
