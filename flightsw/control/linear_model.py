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

TWO_PI = 2.0 * math.pi


@dataclass(frozen=True)
class BodyCoefficients:
    """a1, a0, b1, b0 of Eq. 10 and n_e of Eq. 9, at the linearisation point."""

    a1: float
    a0: float
    b1: float
    b0: float
    elevator_effectiveness: float
    dynamic_pressure_pa: float


def body_coefficients(airframe: Airframe, environment: Environment) -> BodyCoefficients:
    """Eq. 10 at v_x = airspeed_m_s (q = rho v^2 / 2, Eq. 2).

    ``b1_coefficient = "control"`` uses C_L_delta in b1 (the control-torque
    derivative, what linearising Eq. 1-8 gives); ``"printed"`` uses C_L_alpha
    as the paper prints it (see configs/airframe.toml).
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
    """G_rb(s) = Omega(s)/delta_a(s) = n_e (b1 s + b0)/(s^2 + a1 s + a0), Eq. 9."""
    ne = coeffs.elevator_effectiveness
    return control.tf([ne * coeffs.b1, ne * coeffs.b0], [1.0, coeffs.a1, coeffs.a0])


def actuator_tf(actuator: Actuator) -> control.TransferFunction:
    """G_a(s) of Eq. 11: second-order servo times lead-lag, unit DC gain."""
    w = TWO_PI * actuator.natural_frequency_hz
    z = actuator.damping_ratio
    tau_a1 = 1.0 / (TWO_PI * actuator.lead_corner_hz)
    tau_a2 = 1.0 / (TWO_PI * actuator.lag_corner_hz)
    return control.tf([w * w], [1.0, 2.0 * z * w, w * w]) * control.tf([tau_a1, 1.0], [tau_a2, 1.0])


def gyro_tf(gyro: Gyro) -> control.TransferFunction:
    """G_s(s) of Eq. 11: second-order sensor times first-order all-pass."""
    w = TWO_PI * gyro.natural_frequency_hz
    z = gyro.damping_ratio
    tau = gyro.allpass_time_constant_s
    return control.tf([w * w], [1.0, 2.0 * z * w, w * w]) * control.tf([-tau, 1.0], [tau, 1.0])


def delay_tf(delay_s: float, pade_order: int = 6) -> control.TransferFunction:
    """e^(-s T_d) of Eq. 12 as a Pade approximant (for analysis, not simulation)."""
    if delay_s == 0.0:
        return control.tf([1.0], [1.0])
    num, den = control.pade(delay_s, pade_order)
    return control.tf(num, den)


def process_rate_tf(cfg: AirframeConfig, pade_order: int = 6) -> control.TransferFunction:
    """G_r(s) = G_a G_rb G_s e^(-s T_d), Eq. 12: fin command to measured pitch rate."""
    coeffs = body_coefficients(cfg.airframe, cfg.environment)
    return (actuator_tf(cfg.actuator) * body_rate_tf(coeffs) * gyro_tf(cfg.gyro)
            * delay_tf(cfg.timing.computational_delay_s, pade_order))


def design_model_polynomials(cfg: AirframeConfig) -> tuple[np.ndarray, np.ndarray]:
    """B(s), A(s) of the DMPFC design model B(s)/(s A(s)) = (1/s) G_rb(s).

    The design model is the body only: actuator, sensor and delay are left out
    of the model (the delay is handled by Eq. 23). The two-entry K_xm1 the paper
    publishes says the same (paper-notes.md).
    """
    coeffs = body_coefficients(cfg.airframe, cfg.environment)
    ne = coeffs.elevator_effectiveness
    return np.array([ne * coeffs.b1, ne * coeffs.b0]), np.array([1.0, coeffs.a1, coeffs.a0])
