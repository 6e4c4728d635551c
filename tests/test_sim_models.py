"""Behaviour of the sim package: airframe, servos, gyro, delay, dispersions, plant.

References are independent of the code under test where it matters: python-
control transfer functions built from Eq. 11 for the devices, a literal
transcription of Eq. 1-8 for the airframe equations, and scipy's solve_ivp at
rtol 1e-10 for the fixed-step integration.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from pathlib import Path

import control
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from sim.actuator import (
    ActuatorParams,
    FinActuators,
    FinServo,
    pitch_deflection_rad,
    pure_pitch_fins_rad,
)
from sim.airframe import Airframe, AirframeParams, make_derivatives, trim_loads
from sim.delay import TransportDelay, delay_steps
from sim.dispersion import (
    airframe_for_case,
    case_fractions,
    dispersed_airframe,
    standard_case_names,
)
from sim.gyro import Gyro, GyroParams
from sim.plant import Plant

CONFIG_PATH = Path(__file__).resolve().parents[1] / "configs" / "airframe.toml"
STEP_S = 0.001


@pytest.fixture(scope="module")
def cfg() -> dict:
    with CONFIG_PATH.open("rb") as f:
        return tomllib.load(f)


@pytest.fixture(scope="module")
def airframe_params(cfg) -> AirframeParams:
    return AirframeParams.from_config(cfg)


def actuator_tf(p: ActuatorParams) -> control.TransferFunction:
    w, z = p.natural_frequency_rad_s, p.damping_ratio
    return control.tf([w * w], [1.0, 2 * z * w, w * w]) * control.tf(
        [p.lead_time_constant_s, 1.0], [p.lag_time_constant_s, 1.0]
    )


def gyro_tf(p: GyroParams) -> control.TransferFunction:
    w, z, tau = p.natural_frequency_rad_s, p.damping_ratio, p.allpass_time_constant_s
    return control.tf([w * w], [1.0, 2 * z * w, w * w]) * control.tf([-tau, 1.0], [tau, 1.0])


def eq1_to_8_reference(p: AirframeParams, state, delta, trim=(0.0, 0.0, 0.0), gravity=True):
    """Eq. 1-8 transcribed literally (F_YB of Eq. 8 read as F_ZB)."""
    vx, vz, theta, omega = state
    v = math.sqrt(vx * vx + vz * vz)
    q = p.air_density_kg_m3 * v * v / 2
    alpha = math.atan2(vz + omega * p.pressure_arm_m, vx)
    S = p.reference_area_m2
    f_l = q * S * p.lift_slope_per_rad * alpha
    f_d = q * S * p.drag_coefficient
    f_xb = -f_d * math.cos(alpha) + f_l * math.sin(alpha)
    f_zb = -f_l * math.cos(alpha) - f_d * math.sin(alpha)
    m_b = q * S * p.reference_length_m * p.moment_slope_per_rad * alpha
    f_c = q * S * p.control_lift_slope_per_rad * delta
    n_e = p.elevator_effectiveness
    f_xc = n_e * f_c * math.sin(alpha)
    f_zc = n_e * f_c * math.cos(alpha)
    m_c = f_zc * p.control_arm_m
    f_x = f_xb + f_xc + trim[0]
    f_z = f_zb + f_zc + trim[1]
    moment = m_b + m_c + trim[2]
    m, g = p.mass_kg, (p.gravity_m_s2 if gravity else 0.0)
    return (
        (f_x - m * g * math.sin(theta)) / m - omega * vz,
        (f_z + m * g * math.cos(theta)) / m + omega * vx,
        omega,
        moment / p.pitch_inertia_kg_m2,
    )


# --- configuration -------------------------------------------------------------


def test_from_config_converts_hz_to_paper_values(cfg):
    act = ActuatorParams.from_config(cfg)
    gyro = GyroParams.from_config(cfg)
    # Eq. 11: omega_1 = 28 pi, 1/tau_a1 = 40 pi, 1/tau_a2 = 5 pi, omega_2 = 54 pi.
    assert act.natural_frequency_rad_s == pytest.approx(28 * math.pi, rel=1e-12)
    assert 1 / act.lead_time_constant_s == pytest.approx(40 * math.pi, rel=1e-12)
    assert 1 / act.lag_time_constant_s == pytest.approx(5 * math.pi, rel=1e-12)
    assert gyro.natural_frequency_rad_s == pytest.approx(54 * math.pi, rel=1e-12)
    assert gyro.allpass_time_constant_s == 0.0085
    assert gyro.noise_std_rad_s == 0.0 and math.isinf(gyro.range_rad_s)


# --- airframe ------------------------------------------------------------------


def test_derivatives_match_literal_eq1_to_8(airframe_params):
    rng = np.random.default_rng(7)
    trim = trim_loads(airframe_params, (70.0, 3.0, 0.2, 0.1))
    fast = make_derivatives(airframe_params, trim=trim)
    for _ in range(200):
        state = (rng.uniform(40, 110), rng.uniform(-20, 20), rng.uniform(-1.5, 1.5), rng.uniform(-3, 3))
        delta = rng.uniform(-0.05, 0.05)
        dvx, dvz, domega = fast(*state, delta)
        ref = eq1_to_8_reference(
            airframe_params, state, delta, (trim.force_x_n, trim.force_z_n, trim.moment_n_m)
        )
        np.testing.assert_allclose([dvx, dvz, domega], [ref[0], ref[1], ref[3]], rtol=1e-12, atol=1e-12)


def _rate_transfer_function(params: AirframeParams):
    """Omega/delta_a from a central-difference Jacobian of the (v_z, omega) equations."""
    airframe = Airframe(params, trim_forces=True, gravity=True)
    x0 = params.linearisation_state()

    def rates(vz, omega, delta):
        d = airframe.derivatives((x0[0], vz, x0[2], omega), delta)
        return np.array([d[1], d[3]])

    h_vz, h_w, h_d = 1e-3, 1e-5, 1e-6
    col_vz = (rates(h_vz, 0.0, 0.0) - rates(-h_vz, 0.0, 0.0)) / (2 * h_vz)
    col_w = (rates(0.0, h_w, 0.0) - rates(0.0, -h_w, 0.0)) / (2 * h_w)
    col_d = (rates(0.0, 0.0, h_d) - rates(0.0, 0.0, -h_d)) / (2 * h_d)
    a = np.column_stack([col_vz, col_w])
    tf = control.ss2tf(a, col_d.reshape(2, 1), [[0.0, 1.0]], [[0.0]])
    num = np.atleast_1d(np.squeeze(tf.num[0][0]))
    den = np.atleast_1d(np.squeeze(tf.den[0][0]))
    num, den = num / den[0], den / den[0]
    n_e = params.elevator_effectiveness
    return num[-2] / n_e, num[-1] / n_e, den[1], den[2]


def test_jacobian_matches_eq10_and_a1_sign(airframe_params):
    # Eq. 10 omits drag, so compare on the airframe with C_D = 0.
    p = dataclasses.replace(airframe_params, drag_coefficient=0.0)
    b1, b0, a1, a0 = _rate_transfer_function(p)
    q, S, m, iy, v = p.dynamic_pressure_pa(), p.reference_area_m2, p.mass_kg, p.pitch_inertia_kg_m2, p.airspeed_m_s
    cla, cma, cld = p.lift_slope_per_rad, p.moment_slope_per_rad, p.control_lift_slope_per_rad
    l, lc, lcp = p.reference_length_m, p.control_arm_m, p.pressure_arm_m
    # b1 with C_L_delta (paper-notes.md: the printed C_L_alpha is a misprint).
    assert b1 == pytest.approx(q * S * cld * lc / iy, rel=1e-5)
    assert b0 == pytest.approx(q * q * S * S * cld / (m * v * iy) * (cla * lc + cma * l), rel=1e-5)
    assert a0 == pytest.approx(-q * S * cma * l / iy, rel=1e-5)
    # a1: linearising Eq. 1-8 as printed gives a minus before the moment term;
    # Eq. 10 prints a plus.
    a1_derived = q * S * cla / (m * v) - q * S * cma * l * lcp / (iy * v)
    a1_printed = q * S * cla / (m * v) + q * S * cma * l * lcp / (iy * v)
    assert a1 == pytest.approx(a1_derived, rel=1e-5)
    assert abs(a1 - a1_printed) > 1e-3 * abs(a1)


def test_jacobian_with_drag_adds_cd_to_lift_slope(airframe_params):
    p = airframe_params
    b1, b0, a1, _a0 = _rate_transfer_function(p)
    q, S, m, iy, v = p.dynamic_pressure_pa(), p.reference_area_m2, p.mass_kg, p.pitch_inertia_kg_m2, p.airspeed_m_s
    # -F_D sin(alpha) in F_ZB makes the normal-force slope C_La + C_D.
    cn = p.lift_slope_per_rad + p.drag_coefficient
    cma, cld, l = p.moment_slope_per_rad, p.control_lift_slope_per_rad, p.reference_length_m
    assert a1 == pytest.approx(q * S * cn / (m * v) - q * S * cma * l * p.pressure_arm_m / (iy * v), rel=1e-5)
    assert b0 == pytest.approx(q * q * S * S * cld / (m * v * iy) * (cn * p.control_arm_m + cma * l), rel=1e-5)
    assert b1 == pytest.approx(q * S * cld * p.control_arm_m / iy, rel=1e-5)


def test_trim_makes_paper_point_an_equilibrium(airframe_params):
    p = airframe_params
    x0 = p.linearisation_state()
    trimmed = Airframe(p)
    assert max(abs(v) for v in trimmed.derivatives(x0, 0.0)) < 1e-12
    untrimmed = Airframe(p, trim_forces=False)
    d = untrimmed.derivatives(x0, 0.0)
    q_s = p.dynamic_pressure_pa() * p.reference_area_m2
    assert d[0] == pytest.approx(-q_s * p.drag_coefficient / p.mass_kg, rel=1e-12)
    assert d[1] == pytest.approx(p.gravity_m_s2, rel=1e-12)
    no_gravity = Airframe(p, trim_forces=False, gravity=False)
    assert no_gravity.derivatives(x0, 0.0)[1] == 0.0
    # Trim also holds at an off-design state with incidence and rate.
    other = (60.0, 2.0, 0.1, 0.05)
    trimmed.reset(other)
    d = trimmed.derivatives(other, 0.0)
    assert max(abs(d[0]), abs(d[1]), abs(d[3])) < 1e-9


def _piecewise_ivp(rhs, y0, boundaries, inputs, sample_times):
    """solve_ivp over segments [boundaries[i], boundaries[i+1]] with input inputs[i] held.

    Returns the solution at sample_times (each inside some segment)."""
    y = np.asarray(y0, dtype=float)
    samples = {}
    for t0, t1, u in zip(boundaries[:-1], boundaries[1:], inputs):
        if t1 <= t0:
            continue
        inside = [t for t in sample_times if t0 < t <= t1]
        t_eval = sorted(set(inside) | {t1})
        sol = solve_ivp(lambda t, x, u=u: rhs(x, u), (t0, t1), y, method="DOP853",
                        rtol=1e-10, atol=1e-12, t_eval=t_eval)
        assert sol.success, sol.message
        for t, col in zip(sol.t, sol.y.T):
            samples[t] = col
        y = sol.y[:, -1]
    return np.array([samples[t] for t in sample_times])


def test_airframe_rk4_matches_solve_ivp(airframe_params):
    airframe = Airframe(airframe_params)
    x0 = airframe_params.linearisation_state()
    rng = np.random.default_rng(3)
    segment_s, n_segments = 0.01, 150
    deltas = rng.uniform(-0.05, 0.05, n_segments)
    state, fixed = x0, []
    for delta in deltas:
        for _ in range(10):
            state = airframe.step_rk4(state, delta, delta, STEP_S)
        fixed.append(state)
    boundaries = [i * segment_s for i in range(n_segments + 1)]
    ref = _piecewise_ivp(
        lambda x, u: np.array(airframe.derivatives(tuple(x), u)), x0, boundaries, deltas, boundaries[1:]
    )
    fixed = np.array(fixed)
    assert np.max(np.abs(fixed[:, 2] - ref[:, 2])) < 1e-9  # theta, rad
    assert np.max(np.abs(fixed[:, 3] - ref[:, 3])) < 1e-8  # omega, rad/s
    assert np.max(np.abs(fixed[:, :2] - ref[:, :2])) < 1e-7  # velocities, m/s
    assert np.max(np.abs(ref[:, 3])) > 0.02  # the input really moved the body


# --- servo and gyro ------------------------------------------------------------


def test_servo_step_matches_continuous_g_a(cfg):
    p = ActuatorParams.from_config(cfg)
    t = np.arange(0, 601) * STEP_S
    _, ref = control.step_response(actuator_tf(p), T=t)
    for command, amplitude in ((0.03, 0.03), (-0.2, -p.fin_limit_rad)):  # second is limited
        servo = FinServo(p, STEP_S)
        out = [servo.position_rad] + [servo.step(command) for _ in t[1:]]
        np.testing.assert_allclose(out, amplitude * ref, rtol=0, atol=1e-12)
    for _ in range(2000):  # settle: the lag pole 5 pi 1/s decays slowest
        servo.step(-0.2)
    assert abs(servo.position_rad + p.fin_limit_rad) < 1e-12  # unit DC gain, at the limit


def test_four_servos_are_independent_and_unmixed(cfg):
    p = ActuatorParams.from_config(cfg)
    fins = FinActuators(p, STEP_S)
    single = FinServo(p, STEP_S)
    for _ in range(200):
        delta_a = fins.step(0.02, 0.0, 0.0, 0.0)
        single.step(0.02)
    assert fins.positions_rad[0] == single.position_rad
    assert fins.positions_rad[1:] == (0.0, 0.0, 0.0)
    assert delta_a == pytest.approx(single.position_rad / 4, rel=1e-15)


def test_gyro_step_matches_continuous_g_s(cfg):
    p = GyroParams.from_config(cfg)
    t = np.arange(0, 301) * STEP_S
    _, ref = control.step_response(gyro_tf(p), T=t)
    gyro = Gyro(p, STEP_S, 0.01)
    out = [gyro.filtered_rate_rad_s] + [gyro.step(0.5) for _ in t[1:]]
    np.testing.assert_allclose(out, 0.5 * ref, rtol=0, atol=1e-12)
    assert min(out) < -1e-3  # the all-pass makes it start the wrong way


def test_gyro_noise_bias_range_fault(cfg):
    base = GyroParams.from_config(cfg)
    density, sample_s = 0.002, 0.01
    noisy = dataclasses.replace(base, noise_density_rad_s_sqrt_hz=density, bias_rad_s=0.003)

    def samples(seed, n):
        g = Gyro(noisy, STEP_S, sample_s, np.random.default_rng(seed))
        g.reset(0.1)
        return np.array([g.sample().rate_rad_s for _ in range(n)])

    a, b, c = samples(11, 20000), samples(11, 20000), samples(12, 20000)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    expected_std = density / math.sqrt(sample_s)
    assert np.std(a) == pytest.approx(expected_std, rel=0.03)
    assert np.mean(a) == pytest.approx(0.103, abs=5 * expected_std / math.sqrt(a.size))

    with pytest.raises(ValueError, match="Generator"):
        Gyro(noisy, STEP_S, sample_s)
    with pytest.raises(ValueError, match="not both"):
        Gyro(dataclasses.replace(noisy, noise_std_rad_s=0.01), STEP_S, sample_s, np.random.default_rng(0))

    ranged = Gyro(dataclasses.replace(base, range_rad_s=1.0), STEP_S, sample_s)
    ranged.reset(-1.5)
    s = ranged.sample()
    assert s.rate_rad_s == -1.0 and s.over_range and not s.fault
    ranged.reset(0.5)
    assert not ranged.sample().over_range
    ranged.set_fault(True)
    assert ranged.sample().fault


# --- delay, unmix, dispersions -------------------------------------------------


def test_transport_delay():
    assert delay_steps(0.015, STEP_S) == 15
    line = TransportDelay(0.015, STEP_S, initial=-1.0)
    out = [line.push(float(k)) for k in range(40)]
    assert out[:15] == [-1.0] * 15
    assert out[15:] == [float(k) for k in range(25)]
    assert TransportDelay(0.0, STEP_S).push(3.5) == 3.5
    for bad in (0.0155, -0.001):
        with pytest.raises(ValueError):
            TransportDelay(bad, STEP_S)


def test_pitch_unmix_inverts_pitch_mix_and_rejects_roll_yaw():
    for d in (0.03, -0.01):
        assert pitch_deflection_rad(*pure_pitch_fins_rad(d)) == pytest.approx(d, rel=1e-15)
        assert pitch_deflection_rad(d, d, d, d) == 0.0  # roll pattern
        # With the outward-hinge right-hand convention fin i pushes along
        # e_i x x_body: (+,-,-,+) is yaw (net side force); (+,-,+,-) gives no
        # net force or moment at all. Neither may leak into pitch.
        assert pitch_deflection_rad(d, -d, -d, d) == 0.0
        assert pitch_deflection_rad(d, -d, d, -d) == 0.0


def test_dispersion_cases(cfg, airframe_params):
    names = standard_case_names(cfg)
    assert len(names) == len(set(names)) == 12
    assert {"nominal", "plus40", "minus40", "cla+40_cld-40", "cla-40_cld+0"} <= set(names)
    assert case_fractions("cla+40_cld-40") == (0.4, -0.4)
    p = airframe_params
    for name, (fa, fd) in (("plus40", (0.4, 0.4)), ("minus40", (-0.4, -0.4)), ("cla-40_cld+40", (-0.4, 0.4))):
        d = airframe_for_case(p, name)
        assert d.lift_slope_per_rad == pytest.approx(p.lift_slope_per_rad * (1 + fa), rel=1e-15)
        assert d.moment_slope_per_rad == pytest.approx(p.moment_slope_per_rad * (1 + fa), rel=1e-15)
        assert d.control_lift_slope_per_rad == pytest.approx(p.control_lift_slope_per_rad * (1 + fd), rel=1e-15)
        assert dataclasses.replace(
            d, lift_slope_per_rad=p.lift_slope_per_rad, moment_slope_per_rad=p.moment_slope_per_rad,
            control_lift_slope_per_rad=p.control_lift_slope_per_rad,
        ) == p
    assert airframe_for_case(p, "nominal") == p
    for bad in ("plus", "cla+40", "huge", "cla+40_cld-40x"):
        with pytest.raises(ValueError):
            case_fractions(bad)
    with pytest.raises(ValueError):
        dispersed_airframe(p, -1.0, 0.0)


# --- plant ---------------------------------------------------------------------


def _plant_reference(cfg, airframe_params, delay_s, commands, period_s, duration_s):
    """Whole chain as one ODE: 4 servos (python-control realisation of G_a),
    Eq. 1-8 with the same trim, gyro (G_s); commands limited, delayed, held."""
    act = ActuatorParams.from_config(cfg)
    ss_a = control.tf2ss(actuator_tf(act))
    ss_g = control.tf2ss(gyro_tf(GyroParams.from_config(cfg)))
    aa, ba, ca = (np.asarray(m, dtype=float) for m in (ss_a.A, ss_a.B, ss_a.C))
    ag, bg, cg = (np.asarray(m, dtype=float) for m in (ss_g.A, ss_g.B, ss_g.C))
    na, ng = aa.shape[0], ag.shape[0]
    x0 = airframe_params.linearisation_state()
    t = trim_loads(airframe_params, x0)
    trim = (t.force_x_n, t.force_z_n, t.moment_n_m)

    def rhs(y, u):
        servo = y[: 4 * na].reshape(4, na)
        body = y[4 * na : 4 * na + 4]
        gyro = y[4 * na + 4 :]
        fins = [float(ca[0] @ servo[i]) for i in range(4)]
        delta = (fins[0] + fins[1] - fins[2] - fins[3]) / 4
        d_body = eq1_to_8_reference(airframe_params, body, delta, trim)
        d_servo = [aa @ servo[i] + ba[:, 0] * u[i] for i in range(4)]
        d_gyro = ag @ gyro + bg[:, 0] * body[3]
        return np.concatenate([*d_servo, d_body, d_gyro])

    lim = act.fin_limit_rad
    limited = [tuple(min(max(c, -lim), lim) for c in cmd) for cmd in commands]
    boundaries = [0.0] + [k * period_s + delay_s for k in range(len(commands))] + [duration_s]
    inputs = [(0.0, 0.0, 0.0, 0.0)] + limited
    y0 = np.zeros(4 * na + 4 + ng)
    y0[4 * na : 4 * na + 4] = x0
    samples = [k * period_s for k in range(1, round(duration_s / period_s) + 1)]
    ref = _piecewise_ivp(rhs, y0, boundaries, inputs, samples)
    fins = np.stack([ref[:, i * na : (i + 1) * na] @ ca[0] for i in range(4)], axis=1)
    body = ref[:, 4 * na : 4 * na + 4]
    gyro_out = ref[:, 4 * na + 4 :] @ cg[0]
    return body, fins, gyro_out


def _run_chain_plant(cfg, physics_step_s, commands, n_samples, period_s):
    plant = Plant.from_config(cfg, with_delay=True, physics_step_s=physics_step_s)
    body, fins, gyro_out = [], [], []
    for k in range(n_samples):
        if k < len(commands):
            plant.set_fin_commands(*commands[k])
        plant.advance(period_s)
        body.append(plant.state)
        fins.append(plant.fin_positions_rad)
        gyro_out.append(plant.sensor_rate_rad_s)
    return np.array(body), np.array(fins), np.array(gyro_out)


def test_plant_matches_continuous_chain(cfg, airframe_params):
    period_s, duration_s, delay_s = 0.01, 1.2, 0.015
    n_samples = round(duration_s / period_s)
    rng = np.random.default_rng(5)
    n_cmd = n_samples - 2  # the last commands are still inside the delay
    pitch = np.where(np.arange(n_cmd) < 40, 0.02, -0.01)
    commands = [
        (d + e[0], d + e[1], -d + e[2], -d + e[3])
        for d, e in zip(pitch, rng.uniform(-0.01, 0.01, (n_cmd, 4)))
    ]
    commands[5] = (0.2, 0.0, 0.0, 0.0)  # beyond the fin limit
    ref_body, ref_fins, ref_gyro = _plant_reference(cfg, airframe_params, delay_s, commands, period_s, duration_s)
    body, fins, gyro_out = _run_chain_plant(cfg, STEP_S, commands, n_samples, period_s)
    assert np.max(np.abs(ref_body[:, 3])) > 0.05  # the commands really moved the body
    # Servos are exact (commands change on step boundaries); 1e-8 is the
    # reference's own accuracy at rtol 1e-10 (1e-13 at rtol 1e-13).
    assert np.max(np.abs(fins - ref_fins)) < 1e-8
    # The coupling approximations (delta_a linear across a step, mean rate into
    # the gyro) are O(h^2): about 2e-8 rad, 5e-7 rad/s, 1.5e-6 m/s at 1 kHz.
    theta_err = np.max(np.abs(body[:, 2] - ref_body[:, 2]))
    omega_err = np.max(np.abs(body[:, 3] - ref_body[:, 3]))
    gyro_err = np.max(np.abs(gyro_out - ref_gyro))
    assert theta_err < 1e-7
    assert omega_err < 2e-6
    assert np.max(np.abs(body[:, :2] - ref_body[:, :2])) < 6e-6
    assert gyro_err < 6e-6
    # Halving the step cuts the error about fourfold (second order).
    body2, _fins2, gyro2 = _run_chain_plant(cfg, STEP_S / 2, commands, n_samples, period_s)
    assert np.max(np.abs(body2[:, 3] - ref_body[:, 3])) < omega_err / 3
    assert np.max(np.abs(gyro2 - ref_gyro)) < gyro_err / 3


def test_plant_rests_at_trim_and_pitches_nose_down_for_positive_delta(cfg):
    plant = Plant.from_config(cfg, track_position=True)
    plant.advance(1.0)
    v_x, v_z, theta, omega = plant.state
    assert abs(v_x - 75.0) < 1e-9 and abs(v_z) < 1e-9 and abs(theta) < 1e-12 and abs(omega) < 1e-12
    assert plant.position_m == pytest.approx((75.0, 0.0), abs=1e-9)
    plant.set_fin_commands(*pure_pitch_fins_rad(0.01))
    plant.advance(0.5)
    # b1 < 0 (l_c < 0): a positive pitch deflection gives a nose-down rate.
    assert plant.omega_rad_s < 0 and plant.theta_rad < 0 and plant.sample_gyro().rate_rad_s < 0
    assert plant.time_s == pytest.approx(1.5, abs=1e-12)


def test_plant_delay_holds_command_for_t_d(cfg):
    plant = Plant.from_config(cfg, with_delay=True)
    plant.set_fin_commands(0.01, 0.01, -0.01, -0.01)
    plant.step(15)
    assert plant.fin_positions_rad == (0.0, 0.0, 0.0, 0.0)
    plant.step(1)
    assert plant.applied_fin_commands_rad == (0.01, 0.01, -0.01, -0.01)
    assert plant.fin_positions_rad[0] > 0


def test_plant_rejects_bad_input_and_is_reproducible(cfg):
    plant = Plant.from_config(cfg)
    with pytest.raises(ValueError):
        plant.advance(0.0105)
    with pytest.raises(ValueError):
        plant.set_fin_commands(0.0, float("nan"), 0.0, 0.0)
    with pytest.raises(ValueError):
        Plant.from_config(cfg, command_delay_s=0.0155)
    noisy = dict(cfg, gyro=dict(cfg["gyro"], noise_std_rad_s=0.01))

    def run(seed):
        p = Plant.from_config(noisy, rng=np.random.default_rng(seed), dispersion_case="plus40")
        p.set_fin_commands(0.01, 0.01, -0.01, -0.01)
        out = []
        for _ in range(20):
            p.advance(0.01)
            out.append((p.sample_gyro().rate_rad_s, p.theta_rad))
        return out

    assert run(1) == run(1)
    assert run(1) != run(2)
