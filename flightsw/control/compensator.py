"""The paper's classical compensator (Eq. 29-30) as a pure, discretised step.

delta = K_p (Theta_r - Theta_s) - K_r G_f(s) Omega_s,
G_f(s) = omega_f^2 / (s^2 + 2 zeta_f omega_f s + omega_f^2).
Eq. 30 prints omega_s^2 as the last denominator term; unit DC gain of the
rate filter needs omega_f^2, which is what is implemented.

Discretisation: G_f by the bilinear (Tustin) transform at T_s, realised as a
biquad in transposed direct form II. Tustin keeps the filter's direct
feed-through, so the current gyro sample acts in the same cycle; the
zero-order-hold equivalent has none and adds a full sample (10 ms) of lag in
the rate loop, which on this airframe raised the nominal overshoot from 10 %
to 18 % and the 2 % settling time from 8 s to 25 s (measured when this was
chosen: 1 kHz simulation of the linear plant with actuator, sensor and T_d,
0.02 rad step). The output is limited to the
fin limit like the DMPFC's (Eq. 25).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import control
import numpy as np

from flightsw.control.airframe import Compensator


@dataclass(frozen=True)
class CompensatorDesign:
    pitch_gain: float          # K_p
    rate_gain: float           # K_r
    b: tuple[float, float, float]  # Tustin G_f numerator, z^0 z^-1 z^-2
    a: tuple[float, float]         # Tustin G_f denominator a1, a2 (a0 = 1)
    sample_time_s: float


class CompensatorState(NamedTuple):
    filter_state: tuple[float, float]  # transposed direct form II delays


class CompensatorOutput(NamedTuple):
    command_rad: float
    limited_command_rad: float
    filtered_rate_rad_s: float


def rate_filter_tf(comp: Compensator) -> control.TransferFunction:
    """Continuous G_f(s) of Eq. 30."""
    w = 2.0 * math.pi * comp.filter_frequency_hz
    return control.tf([w * w], [1.0, 2.0 * comp.filter_damping_ratio * w, w * w])


def design_compensator(comp: Compensator, sample_time_s: float) -> CompensatorDesign:
    gf_d = control.c2d(rate_filter_tf(comp), sample_time_s, method="tustin")
    num = np.asarray(gf_d.num[0][0], dtype=float)
    den = np.asarray(gf_d.den[0][0], dtype=float)
    num = np.concatenate([np.zeros(3 - num.size), num]) / den[0]
    den = den / den[0]
    return CompensatorDesign(comp.pitch_gain, comp.rate_gain,
                             (float(num[0]), float(num[1]), float(num[2])),
                             (float(den[1]), float(den[2])), sample_time_s)


def compensator_initial_state() -> CompensatorState:
    return CompensatorState((0.0, 0.0))


def compensator_step(design: CompensatorDesign, state: CompensatorState, reference_rad: float,
                     pitch_rad: float, rate_rad_s: float,
                     limit_rad: float) -> tuple[CompensatorState, CompensatorOutput]:
    """One sample of Eq. 29 with the Tustin-discretised filter of Eq. 30."""
    s1, s2 = state.filter_state
    b0, b1, b2 = design.b
    a1, a2 = design.a
    filtered = b0 * rate_rad_s + s1
    new = (b1 * rate_rad_s - a1 * filtered + s2, b2 * rate_rad_s - a2 * filtered)
    u = design.pitch_gain * (reference_rad - pitch_rad) - design.rate_gain * filtered
    u_c = limit_rad if u > limit_rad else (-limit_rad if u < -limit_rad else u)
    return CompensatorState(new), CompensatorOutput(u, u_c, filtered)
