"""The flight software's own linear model (Eq. 9-10) against sim's nonlinear Eq. 1-8.

Two independent codes: flightsw.control.linear_model implements Eq. 10's closed-form
coefficients; sim.airframe integrates Eq. 1-8. They must agree where the paper
is right and disagree exactly where it is misprinted.
"""

import dataclasses

import pytest
from test_sim_models import _rate_transfer_function

from flightsw.control.airframe import load_airframe
from flightsw.control.linear_model import body_coefficients
from sim.airframe import AirframeParams


@pytest.fixture(scope="module")
def cfg():
    return load_airframe()


def _sim_params(cfg, **changes):
    return dataclasses.replace(AirframeParams.from_config(cfg.raw), **changes)


def test_flight_model_equals_numerical_linearisation(cfg):
    # Eq. 10 has no drag term: compare on the airframe with C_D = 0.
    b1, b0, a1, a0 = _rate_transfer_function(_sim_params(cfg, drag_coefficient=0.0))
    fm = body_coefficients(cfg.airframe, cfg.environment)
    assert fm.b1 == pytest.approx(b1, rel=1e-5)
    assert fm.b0 == pytest.approx(b0, rel=1e-5)
    assert fm.a0 == pytest.approx(a0, rel=1e-5)
    # a1 as printed has + before the moment term, the linearisation -: the
    # difference is exactly twice that term (1.7 % of a1 here).
    af = cfg.airframe
    qs = fm.dynamic_pressure_pa * af.reference_area_m2
    moment_term = qs * af.moment_slope_per_rad * af.reference_length_m * af.pressure_arm_m / (
        af.pitch_inertia_kg_m2 * af.airspeed_m_s)
    assert fm.a1 - a1 == pytest.approx(2 * moment_term, rel=1e-4)
    assert abs(fm.a1 - a1) / a1 < 0.02


def test_printed_b1_is_the_misprint(cfg):
    b1, *_ = _rate_transfer_function(_sim_params(cfg, drag_coefficient=0.0))
    printed = dataclasses.replace(cfg, airframe=dataclasses.replace(cfg.airframe, b1_coefficient="printed"))
    fm = body_coefficients(printed.airframe, printed.environment)
    ratio = cfg.airframe.lift_slope_per_rad / cfg.airframe.control_lift_slope_per_rad
    assert fm.b1 / b1 == pytest.approx(ratio, rel=1e-5)  # ~7.8x too large, paper-notes.md


def test_density_changes_both_alike(cfg):
    rho = 1.007  # ISA 2000 m
    env = dataclasses.replace(cfg.environment, air_density_kg_m3=rho)
    fm = body_coefficients(cfg.airframe, env)
    b1, b0, a1, a0 = _rate_transfer_function(_sim_params(cfg, drag_coefficient=0.0, air_density_kg_m3=rho))
    assert (fm.b1, fm.b0, fm.a0) == pytest.approx((b1, b0, a0), rel=1e-5)
