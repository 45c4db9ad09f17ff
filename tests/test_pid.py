"""PID rules: one behaviour per test (control_toolbox style)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from clutch_controller.pid import Gains, Pid


def test_validate_names_the_problem():
    assert "gain p" in Gains(p=-1.0).validate()
    assert "u_clamp_min" in Gains(u_clamp_min=1.0, u_clamp_max=1.0).validate()
    assert "antiwindup_strategy" in Gains(antiwindup_strategy="magic").validate()
    assert Gains(p=1.0).validate() is None
    with pytest.raises(ValueError, match="gain i"):
        Pid(Gains(i=math.nan))


def test_proportional_only():
    assert float(Pid(Gains(p=2.0)).step(3.0, 0.001)) == pytest.approx(6.0)


def test_zero_dt_holds_output_and_state():
    pid = Pid(Gains(p=1.0, i=10.0))
    first = float(pid.step(1.0, 0.01))
    i_term = float(pid.i_term)
    assert float(pid.step(5.0, 0.0)) == first
    assert float(pid.step(5.0, -0.01)) == first
    assert float(pid.i_term) == i_term


def test_nan_error_is_rejected_and_counted():
    pid = Pid(Gains(p=1.0, i=1.0))
    out = float(pid.step(2.0, 0.01))
    assert float(pid.step(math.nan, 0.01)) == out
    assert float(pid.step(1.0, 0.01, feedforward=math.inf)) == out
    assert pid.rejected == 2
    assert np.isfinite(pid.i_term)


def test_output_is_clamped():
    pid = Pid(Gains(p=100.0, u_clamp_min=-5.0, u_clamp_max=5.0))
    assert float(pid.step(1.0, 0.01)) == 5.0
    assert float(pid.step(-1.0, 0.01)) == -5.0


def test_no_antiwindup_integrates_through_saturation():
    pid = Pid(Gains(p=0.0, i=10.0, u_clamp_max=1.0, antiwindup_strategy="none"))
    for _ in range(100):
        pid.step(1.0, 0.01)
    assert float(pid.i_term) == pytest.approx(10.0)


def test_conditional_integration_stops_in_saturation():
    pid = Pid(Gains(p=0.0, i=10.0, u_clamp_max=1.0,
                    antiwindup_strategy="conditional_integration"))
    for _ in range(100):
        pid.step(1.0, 0.01)
    assert float(pid.i_term) <= 1.0 + 1e-9


def test_back_calculation_bounds_the_integral():
    pid = Pid(Gains(p=0.0, i=10.0, u_clamp_max=1.0, antiwindup_strategy="back_calculation",
                    tracking_time_constant=0.01))
    for _ in range(1000):
        pid.step(1.0, 0.01)
    assert float(pid.i_term) < 2.0


def test_track_undoes_integration_into_an_external_limit():
    pid = Pid(Gains(p=0.0, i=10.0))
    pid.step(1.0, 0.01)
    before = float(pid.i_term)
    pid.step(1.0, 0.01)
    pid.track(0.0)  # the actuator could not follow: this step's integration is taken back
    assert float(pid.i_term) == pytest.approx(before)


def test_changing_i_gain_is_bumpless():
    pid = Pid(Gains(p=0.0, i=1.0))
    for _ in range(10):
        out = float(pid.step(1.0, 0.1))
    pid.set_gains(Gains(p=0.0, i=100.0))
    # the stored term is kept; only new error is weighted by the new gain
    assert float(pid.step(0.0, 0.1)) == pytest.approx(out)


def test_derivative_has_no_kick_on_first_step():
    pid = Pid(Gains(d=1.0))
    assert float(pid.step(100.0, 0.001)) == 0.0
    assert float(pid.step(101.0, 0.001)) == pytest.approx(1000.0)


def test_batch_of_loops_is_independent():
    pid = Pid(Gains(p=np.array([1.0, 2.0])), shape=(2,))
    np.testing.assert_allclose(pid.step(np.array([1.0, 1.0]), 0.01), [1.0, 2.0])
