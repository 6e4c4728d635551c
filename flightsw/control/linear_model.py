"""The flight software's own linear design model of the pitch axis (paper Eq. 9-12, 26).

This is independent of the nonlinear physics in ``sim``: it implements the
paper's linearised coefficients (Eq. 10) directly, and a test checks it
against a numerical linearisation of ``sim``'s Eq. 1-8 model.

Polynomials are numpy coefficient arrays, highest power first.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import control
import numpy as np

from flightsw.control.airframe import Actuator, Airframe, AirframeConfig, Environment, Gyro

#: Hz to rad/s.
TWO_PI = 2.0 * math.pi


@dataclass(frozen=True)
class BodyCoefficients:
    """The body's linearised coefficients at the linearisation point.

    Attributes
    ----------
    a1 : float
        a1 of Eq. 10, 1/s.
    a0 : float
        a0 of Eq. 10, 1/s^2.
    b1 : float
        b1 of Eq. 10 (with C_L_delta, or C_L_alpha as printed), 1/s^2.
    b0 : float
        b0 of Eq. 10, 1/s^3.
    elevator_effectiveness : float
        n_e of Eq. 9.
    dynamic_pressure_pa : float
        q = rho v^2 / 2 (Eq. 2), Pa.

    References
    ----------
    I. Škrjanc, A Decomposed-model Predictive Functional Control Approach to Air-vehicle
    Pitch-angle Control, 2006: Eq. 2, 9-10.
    """

    a1: float
    a0: float
    b1: float
    b0: float
    elevator_effectiveness: float
    dynamic_pressure_pa: float


def body_coefficients(airframe: Airframe, environment: Environment) -> BodyCoefficients:
    """The coefficients a1, a0, b1, b0 of Eq. 10 at v_x = ``airspeed_m_s``, q = rho v^2 / 2.

    ``b1_coefficient = "control"`` uses C_L_delta in b1 (the control-torque
    derivative, what linearising Eq. 1-8 gives); ``"printed"`` uses C_L_alpha
    as the paper prints it (see configs/airframe.toml).

    Parameters
    ----------
    airframe : Airframe
        The body's parameters.
    environment : Environment
        The air density.

    Returns
    -------
    BodyCoefficients
        a1, a0, b1, b0, n_e and q.

    References
    ----------
    I. Škrjanc, A Decomposed-model Predictive Functional Control Approach to Air-vehicle
    Pitch-angle Control, 2006: Eq. 2, 10.
    """
    af = airframe
    q = 0.5 * environment.air_density_kg_m3 * af.airspeed_m_s ** 2
    qs = q * af.reference_area_m2
    v, m, iy, l = af.airspeed_m_s, af.mass_kg, af.pitch_inertia_kg_m2, af.reference_length_m
    c_la, c_ma, c_ld = af.lift_slope_per_rad, af.moment_slope_per_rad, af.control_lift_slope_per_rad
    a1 = qs * c_la / (m * v) + qs * c_ma * l * af.pressure_arm_m / (iy * v)
    a0 = -qs * c_ma * l / iy
    b1_slope = c_ld if af.b1_coefficient == "control" else c_la
    b1 = qs * b1_slope * af.control_arm_m / iy
    b0 = qs * qs * c_ld / (m * v * iy) * (c_la * af.control_arm_m + c_ma * l)
    return BodyCoefficients(a1, a0, b1, b0, af.elevator_effectiveness, q)


def body_rate_tf(coeffs: BodyCoefficients) -> control.TransferFunction:
    """The body's rate transfer function G_rb(s) = Omega(s)/delta_a(s) = n_e (b1 s + b0)/(s^2 + a1 s + a0).

    Parameters
    ----------
    coeffs : BodyCoefficients
        a1, a0, b1, b0 and n_e (:func:`body_coefficients`).

    Returns
    -------
    control.TransferFunction
        G_rb, fin deflection (rad) to pitch rate (rad/s).

    References
    ----------
    I. Škrjanc, A Decomposed-model Predictive Functional Control Approach to Air-vehicle
    Pitch-angle Control, 2006: Eq. 9.
    """
    ne = coeffs.elevator_effectiveness
    return control.tf([ne * coeffs.b1, ne * coeffs.b0], [1.0, coeffs.a1, coeffs.a0])


def actuator_tf(actuator: Actuator) -> control.TransferFunction:
    """The fin actuator G_a(s) = omega_1^2/(s^2 + 2 zeta_1 omega_1 s + omega_1^2) (tau_a1 s + 1)/(tau_a2 s + 1).

    Parameters
    ----------
    actuator : Actuator
        omega_1, zeta_1 and the lead and lag corners (1/tau_a1, 1/tau_a2), in Hz.

    Returns
    -------
    control.TransferFunction
        G_a, commanded to actual fin deflection, unit DC gain.

    References
    ----------
    I. Škrjanc, A Decomposed-model Predictive Functional Control Approach to Air-vehicle
    Pitch-angle Control, 2006: Eq. 11.
    """
    w = TWO_PI * actuator.natural_frequency_hz
    z = actuator.damping_ratio
    tau_a1 = 1.0 / (TWO_PI * actuator.lead_corner_hz)
    tau_a2 = 1.0 / (TWO_PI * actuator.lag_corner_hz)
    return control.tf([w * w], [1.0, 2.0 * z * w, w * w]) * control.tf([tau_a1, 1.0], [tau_a2, 1.0])


def gyro_tf(gyro: Gyro) -> control.TransferFunction:
    """The rate gyro G_s(s) = omega_2^2/(s^2 + 2 zeta_2 omega_2 s + omega_2^2) (-tau s + 1)/(tau s + 1).

    Parameters
    ----------
    gyro : Gyro
        omega_2 (in Hz), zeta_2 and the all-pass time constant tau.

    Returns
    -------
    control.TransferFunction
        G_s, true to measured pitch rate, unit DC gain.

    References
    ----------
    I. Škrjanc, A Decomposed-model Predictive Functional Control Approach to Air-vehicle
    Pitch-angle Control, 2006: Eq. 11.
    """
    w = TWO_PI * gyro.natural_frequency_hz
    z = gyro.damping_ratio
    tau = gyro.allpass_time_constant_s
    return control.tf([w * w], [1.0, 2.0 * z * w, w * w]) * control.tf([-tau, 1.0], [tau, 1.0])


def delay_tf(delay_s: float, pade_order: int = 6) -> control.TransferFunction:
    """The computational delay e^(-s T_d) as a Pade approximant (for analysis, not simulation).

    Parameters
    ----------
    delay_s : float
        T_d, s; 0 gives 1.
    pade_order : int, optional
        Order of the approximant.

    Returns
    -------
    control.TransferFunction
        The approximant, unit gain at all frequencies.

    References
    ----------
    I. Škrjanc, A Decomposed-model Predictive Functional Control Approach to Air-vehicle
    Pitch-angle Control, 2006: Eq. 12.
    """
    if delay_s == 0.0:
        return control.tf([1.0], [1.0])
    num, den = control.pade(delay_s, pade_order)
    return control.tf(num, den)


def process_rate_tf(cfg: AirframeConfig, pade_order: int = 6) -> control.TransferFunction:
    """The whole process G_r(s) = G_a G_rb G_s e^(-s T_d): fin command to measured pitch rate.

    Parameters
    ----------
    cfg : AirframeConfig
        Body, actuator, gyro and T_d.
    pade_order : int, optional
        Order of the delay's Pade approximant.

    Returns
    -------
    control.TransferFunction
        G_r, rad of fin command to rad/s of measured rate.

    References
    ----------
    I. Škrjanc, A Decomposed-model Predictive Functional Control Approach to Air-vehicle
    Pitch-angle Control, 2006: Eq. 12.
    """
    coeffs = body_coefficients(cfg.airframe, cfg.environment)
    return (actuator_tf(cfg.actuator) * body_rate_tf(coeffs) * gyro_tf(cfg.gyro)
            * delay_tf(cfg.timing.computational_delay_s, pade_order))


def design_model_polynomials(cfg: AirframeConfig) -> tuple[np.ndarray, np.ndarray]:
    """B(s), A(s) of the DMPFC design model B(s)/(s A(s)) = (1/s) G_rb(s).

    The design model is the body only: actuator, sensor and delay are left out
    of the model (the delay is handled by Eq. 23). The two-entry K_xm1 the paper
    publishes says the same (paper-notes.md).

    Parameters
    ----------
    cfg : AirframeConfig
        The airframe.

    Returns
    -------
    b_poly : numpy.ndarray
        B(s) = n_e (b1 s + b0), highest power first.
    a_poly : numpy.ndarray
        A(s) = s^2 + a1 s + a0.

    References
    ----------
    I. Škrjanc, A Decomposed-model Predictive Functional Control Approach to Air-vehicle
    Pitch-angle Control, 2006: Eq. 9, 23, 26-27.
    """
    coeffs = body_coefficients(cfg.airframe, cfg.environment)
    ne = coeffs.elevator_effectiveness
    return np.array([ne * coeffs.b1, ne * coeffs.b0]), np.array([1.0, coeffs.a1, coeffs.a0])
