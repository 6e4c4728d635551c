"""The gyro plausibility bound (flightsw.control.plausibility) and the configured bound it justifies."""

import dataclasses

import numpy as np
import pytest

from flightsw.control.airframe import load_airframe
from flightsw.control.plausibility import gyro_rate_step_bound
from sim.dispersion import dispersed_airframe

CASES = [(fa, fd) for fa in (-0.4, 0.0, 0.4) for fd in (-0.4, 0.0, 0.4)]


def test_the_bound_is_the_models_and_scales_with_the_fin_limit():
    cfg = load_airframe()
    b = gyro_rate_step_bound(cfg, steps=60_000)
    assert b.max_rate_step_rad_s == pytest.approx(b.sample_time_s * b.fin_limit_rad * b.rate_derivative_gain_per_s)
    assert 0.03 < b.max_rate_step_rad_s < 0.04  # 0.0336 rad/s per 10 ms for the nominal airframe
    half = dataclasses.replace(cfg, actuator=dataclasses.replace(cfg.actuator, fin_limit_rad=0.025))
    assert gyro_rate_step_bound(half, steps=60_000).max_rate_step_rad_s == pytest.approx(b.max_rate_step_rad_s / 2)


def test_no_admissible_fin_sequence_moves_the_gyro_faster_than_the_bound():
    """Bang-bang fins at the limit, the worst kind of input, on the model the bound comes from."""
    import control

    from flightsw.control.linear_model import actuator_tf, body_coefficients, body_rate_tf, gyro_tf

    cfg = load_airframe()
    bound = gyro_rate_step_bound(cfg, steps=60_000)
    chain = actuator_tf(cfg.actuator) * body_rate_tf(body_coefficients(cfg.airframe, cfg.environment)) \
        * gyro_tf(cfg.gyro)
    t = np.arange(0.0, 10.0, 1e-4)
    rng = np.random.default_rng(1)
    for period_s in (0.01, 0.05, 0.2, 0.8):  # switching fast, slow, and at random in between
        u = np.repeat(rng.choice([-1.0, 1.0], size=int(10.0 / period_s) + 1), int(round(period_s / 1e-4)))
        u = cfg.actuator.fin_limit_rad * u[: t.size]
        _, omega = control.forced_response(chain, t, u)
        step = np.abs(omega[100:] - omega[:-100]).max()  # over T_s = 100 grid points
        assert step <= bound.max_rate_step_rad_s * 1.001, period_s


def test_dispersed_airframes_stay_well_under_the_configured_bound():
    cfg = load_airframe()
    worst = max(gyro_rate_step_bound(dataclasses.replace(cfg, airframe=dispersed_airframe(cfg.airframe, fa, fd)),
                                     steps=60_000).max_rate_step_rad_s for fa, fd in CASES)
    assert 0.05 < worst < 0.065  # 0.058 rad/s at C_La -40 %, C_Ld +40 %
