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


# ------------------------------------------------------------------ analytic cases
def test_constant_error_integrates_linearly():
    pid = Pid(Gains(p=0.5, i=4.0))
    for _ in range(250):
        out = float(pid.step(2.0, 0.002))
    # i_term = i * e * t after t = 0.5 s; output = p e + i_term
    assert float(pid.i_term) == pytest.approx(4.0 * 2.0 * 0.5, rel=1e-12)
    assert out == pytest.approx(0.5 * 2.0 + 4.0, rel=1e-12)


def test_derivative_filter_follows_its_first_order_lag():
    tau, dt, slope = 0.01, 0.001, 3.0
    pid = Pid(Gains(d=1.0, d_filter_time_constant=tau))
    outs = [float(pid.step(slope * k * dt, dt)) for k in range(60)]
    # a ramp has derivative `slope`; the filtered derivative after the first step (no kick)
    # is slope * (1 - (1 - alpha)^(k)) with alpha = dt / (tau + dt)
    alpha = dt / (tau + dt)
    for k in range(1, 60):
        assert outs[k] == pytest.approx(slope * (1.0 - (1.0 - alpha) ** k), rel=1e-9)


def test_back_calculation_settles_at_its_fixed_point():
    i, e, dt, tau, u_max = 10.0, 1.0, 0.001, 0.02, 1.0
    pid = Pid(Gains(p=0.0, i=i, u_clamp_max=u_max, antiwindup_strategy="back_calculation",
                    tracking_time_constant=tau))
    for _ in range(5000):
        pid.step(e, dt)
    # fixed point of I' = I + i e dt - (I + i e dt - u_max) dt / tau
    assert float(pid.i_term) == pytest.approx(u_max + i * e * (tau - dt), rel=1e-9)


def test_new_clamps_clip_the_stored_integral():
    pid = Pid(Gains(p=0.0, i=10.0))
    for _ in range(100):
        pid.step(1.0, 0.01)
    pid.set_gains(Gains(p=0.0, i=10.0, i_clamp_min=-2.0, i_clamp_max=2.0))
    assert float(pid.i_term) == 2.0


def test_batch_may_vary_every_gain_and_the_strategy():
    gains = [Gains(p=1.0, i=10.0, u_clamp_max=1.0, antiwindup_strategy="none"),
             Gains(p=0.5, i=20.0, d=0.1, u_clamp_max=2.0, antiwindup_strategy="back_calculation",
                   tracking_time_constant=0.02),
             Gains(p=2.0, i=5.0, u_clamp_max=0.5, d_filter_time_constant=0.01,
                   antiwindup_strategy="conditional_integration")]
    batch = Pid(Gains(**{name: [getattr(g, name) for g in gains]
                         for name in Gains.__dataclass_fields__}), shape=(3,))
    singles = [Pid(g) for g in gains]
    rng = np.random.default_rng(3)
    for _ in range(300):
        error = rng.normal(0.5, 1.0, 3)
        out = batch.step(error, 0.001)
        batch.track(out - 0.1)
        for r, pid in enumerate(singles):
            assert out[r] == float(pid.step(error[r], 0.001))
            pid.track(float(pid.output) - 0.1)
    np.testing.assert_array_equal(batch.i_term, [float(p.i_term) for p in singles])


def test_a_rejected_loop_does_not_disturb_the_others():
    batch = Pid(Gains(p=1.0, i=1.0, u_clamp_max=0.5,
                      antiwindup_strategy="back_calculation"), shape=(2,))
    single = Pid(Gains(p=1.0, i=1.0, u_clamp_max=0.5, antiwindup_strategy="back_calculation"))
    for k in range(50):
        error = np.array([math.nan if k == 20 else 1.0, 1.0])
        out = batch.step(error, 0.01)
        batch.track(out - 0.2)
        assert out[1] == float(single.step(1.0, 0.01))
        single.track(float(single.output) - 0.2)
    assert batch.rejected == 1
    np.testing.assert_array_equal(batch.i_term[1], single.i_term)


def test_gains_pack_into_their_columns():
    from clutch_controller.pid import GAINS as G

    row = Gains(p=1.0, i=2.0, d=3.0, i_clamp_min=-4.0, i_clamp_max=5.0, u_clamp_min=-6.0,
                u_clamp_max=7.0, antiwindup_strategy="back_calculation",
                tracking_time_constant=0.8, d_filter_time_constant=0.9).as_array(2)[1]
    assert (row[G.p], row[G.i], row[G.d], row[G.i_clamp_min], row[G.i_clamp_max],
            row[G.u_clamp_min], row[G.u_clamp_max], row[G.antiwindup_strategy],
            row[G.tracking_time_constant], row[G.d_filter_time_constant]) == (
        1.0, 2.0, 3.0, -4.0, 5.0, -6.0, 7.0, 1.0, 0.8, 0.9)
