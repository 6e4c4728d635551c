"""The control laws as pure steps: DMPFC (Eq. 23-25) and the compensator (Eq. 29-30)."""

import control
import numpy as np
import pytest

from flightsw.control.airframe import load_airframe
from flightsw.control.compensator import rate_filter_tf
from flightsw.control.design import design_dmpfc
from flightsw.control.dmpfc import dmpfc_initial_state, dmpfc_step
from flightsw.control.law import build_controller
from flightsw.control.linear_model import design_model_polynomials
from hil.linear_analysis import dmpfc_as_lti

rng = np.random.default_rng(7)


@pytest.fixture(scope="module")
def cfg():
    return load_airframe()


def test_dmpfc_closed_loop_matches_python_control(cfg):
    design = design_dmpfc(cfg)
    ts, d = design.sample_time_s, design.delay_samples
    b, a = design_model_polynomials(cfg)
    plant = control.c2d(control.tf(b, np.polymul(a, [1.0, 0.0])), ts, "zoh") \
        * control.tf([1.0], [1.0] + [0.0] * d, ts)
    ctrl = dmpfc_as_lti(design)
    plant_ss = control.ss(plant)
    plant_ss = control.ss(plant_ss.A, plant_ss.B, plant_ss.C, plant_ss.D, ts,
                          inputs="u", outputs="y", name="P")
    ctrl = control.ss(ctrl.A, ctrl.B, ctrl.C, ctrl.D, ts, inputs=["w", "y"], outputs="u", name="K")
    loop = control.interconnect([plant_ss, ctrl], inputs="w", outputs="y")
    steps = 800
    t = np.arange(steps) * ts
    _, y_ref = control.forced_response(loop, T=t, U=np.full(steps, 0.01))
    # the pure step, on the same plant matrices iterated by hand
    pa, pb, pc = np.asarray(plant_ss.A), np.asarray(plant_ss.B), np.asarray(plant_ss.C)
    x = np.zeros((pa.shape[0], 1))
    state = dmpfc_initial_state(design)
    y_step = []
    for _ in range(steps):
        y = (pc @ x).item()
        state, out = dmpfc_step(design, state, 0.01, y, limit_rad=1e9)
        y_step.append(y)
        x = pa @ x + pb * out.limited_command_rad
    np.testing.assert_allclose(y_step, y_ref, rtol=1e-6, atol=1e-12)
    assert abs(y_step[-1] - 0.01) < 1e-3  # tracks: integrating process, no offset


def test_dmpfc_constraint_never_exceeded_and_fed_to_model(cfg):
    design = design_dmpfc(cfg)
    state = dmpfc_initial_state(design)
    limit = 0.05
    x_m2_expected = 0.0
    saturated = 0
    for _ in range(3000):
        w = rng.normal(scale=0.5)
        y = rng.normal(scale=0.5)
        state, out = dmpfc_step(design, state, w, y, limit)
        assert -limit <= out.limited_command_rad <= limit
        saturated += out.limited_command_rad != out.command_rad
        x_m2_expected += design.b_m2 * out.limited_command_rad
        assert state.x_m2 == pytest.approx(x_m2_expected, abs=1e-12)
    assert saturated > 100  # the test did exercise the constraint


def test_dmpfc_step_is_pure(cfg):
    design = design_dmpfc(cfg)
    s0 = dmpfc_initial_state(design)
    s1, o1 = dmpfc_step(design, s0, 0.1, 0.0, 0.05)
    s1b, o1b = dmpfc_step(design, s0, 0.1, 0.0, 0.05)
    assert s1 == s1b and o1 == o1b and s0 == dmpfc_initial_state(design)


def test_general_path_equals_unrolled_path(cfg):
    """The n-state code path (any design) and the 2-state fast path agree."""
    import dataclasses
    design = design_dmpfc(cfg)
    # same design embedded in 3 states with a decoupled, unobservable third state
    a3 = tuple(row + (0.0,) for row in design.a_m1) + ((0.0, 0.0, 0.5),)
    d3 = dataclasses.replace(design, a_m1=a3, b_m1=design.b_m1 + (1.0,), c_m1=design.c_m1 + (0.0,),
                             k_xm1=design.k_xm1 + (0.0,))
    s2, s3 = dmpfc_initial_state(design), dmpfc_initial_state(d3)
    for _ in range(200):
        w, y = rng.normal(scale=0.05, size=2)
        s2, o2 = dmpfc_step(design, s2, w, y, 0.05)
        s3, o3 = dmpfc_step(d3, s3, w, y, 0.05)
        assert o3.limited_command_rad == pytest.approx(o2.limited_command_rad, abs=1e-12)


def test_compensator_filter_is_tustin_of_eq30(cfg):
    ctrl = build_controller(cfg, "compensator")
    d = ctrl.compensator
    assert (sum(d.b) / (1 + sum(d.a))) == pytest.approx(1.0)  # unit DC gain
    # frequency response against the continuous filter, prewarping aside
    ts = d.sample_time_s
    for f_hz in (0.5, 2.0, 5.0):
        w = 2 * np.pi * f_hz
        z = np.exp(1j * w * ts)
        hd = (d.b[0] + d.b[1] / z + d.b[2] / z**2) / (1 + d.a[0] / z + d.a[1] / z**2)
        wc = 2 / ts * np.tan(w * ts / 2)  # the frequency Tustin maps w onto
        hc = complex(rate_filter_tf(cfg.compensator)(1j * wc))
        assert abs(hd - hc) < 1e-9


def test_compensator_law_eq29(cfg):
    ctrl = build_controller(cfg, "compensator")
    st = ctrl.initial_state()
    # zero rate: pure proportional pitch loop, limited
    st, out = ctrl.step(st, 0.01, 0.0, 0.05)
    assert out.command_rad == pytest.approx(cfg.compensator.pitch_gain * 0.01)
    st, out = ctrl.step(ctrl.initial_state(), 1.0, 0.0, 0.05)
    assert out.limited_command_rad == -0.05


def test_pitch_controller_integrates_gyro(cfg):
    ctrl = build_controller(cfg, "dmpfc")
    st = ctrl.initial_state()
    for _ in range(100):
        st, out = ctrl.step(st, 0.0, 0.1, 0.05)
    assert out.pitch_rad == pytest.approx(0.1 * 100 * cfg.timing.sample_time_s)
