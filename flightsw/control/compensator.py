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
from typing import TYPE_CHECKING, Any, NamedTuple

from flightsw.control.airframe import Compensator
from flightsw.control.gains import CompensatorDesign

if TYPE_CHECKING:  # the design tools: design time only, never in the flight process
    import control

    from flightsw.control.dmpfc import Clip

class CompensatorState(NamedTuple):
    """The compensator's only state: the rate filter's two delays (transposed direct form II)."""

    filter_state: tuple[float, float]  # transposed direct form II delays


class CompensatorOutput(NamedTuple):
    """One sample's results of :func:`compensator_step`.

    Attributes
    ----------
    command_rad : float
        delta of Eq. 29 before the fin limit, rad.
    limited_command_rad : float
        delta limited to +-limit, rad: what the fins get.
    filtered_rate_rad_s : float
        G_f applied to the measured pitch rate Omega_s, rad/s.

    References
    ----------
    I. Škrjanc, A Decomposed-model Predictive Functional Control Approach to Air-vehicle
    Pitch-angle Control, 2006: Eq. 29.
    """

    command_rad: float
    limited_command_rad: float
    filtered_rate_rad_s: float


def rate_filter_tf(comp: Compensator) -> control.TransferFunction:
    """The continuous rate filter G_f(s) = omega_f^2 / (s^2 + 2 zeta_f omega_f s + omega_f^2).

    Parameters
    ----------
    comp : Compensator
        The [compensator] section (omega_f in Hz, zeta_f).

    Returns
    -------
    control.TransferFunction
        G_f with unit DC gain (omega_f^2 as the last denominator term, where
        the paper prints omega_s^2).

    References
    ----------
    I. Škrjanc, A Decomposed-model Predictive Functional Control Approach to Air-vehicle
    Pitch-angle Control, 2006: Eq. 30.
    """
    import control

    w = 2.0 * math.pi * comp.filter_frequency_hz
    return control.tf([w * w], [1.0, 2.0 * comp.filter_damping_ratio * w, w * w])


def design_compensator(comp: Compensator, sample_time_s: float) -> CompensatorDesign:
    """Discretise the compensator for the 100 Hz step (design time, not per cycle).

    Parameters
    ----------
    comp : Compensator
        The [compensator] section: K_p, K_r and G_f's omega_f and zeta_f.
    sample_time_s : float
        The control sample time T_s, s.

    Returns
    -------
    CompensatorDesign
        The gains as given and G_f by the bilinear (Tustin) transform at T_s,
        normalised to a0 = 1 (see the module docstring for why Tustin).

    References
    ----------
    I. Škrjanc, A Decomposed-model Predictive Functional Control Approach to Air-vehicle
    Pitch-angle Control, 2006: Eq. 29-30.
    """
    import control
    import numpy as np

    gf_d = control.c2d(rate_filter_tf(comp), sample_time_s, method="tustin")
    num = np.asarray(gf_d.num[0][0], dtype=float)
    den = np.asarray(gf_d.den[0][0], dtype=float)
    num = np.concatenate([np.zeros(3 - num.size), num]) / den[0]
    den = den / den[0]
    return CompensatorDesign(comp.pitch_gain, comp.rate_gain,
                             (float(num[0]), float(num[1]), float(num[2])),
                             (float(den[1]), float(den[2])), sample_time_s)


def compensator_initial_state() -> CompensatorState:
    """The rate filter at rest.

    Returns
    -------
    CompensatorState
        Both filter delays zero.
    """
    return CompensatorState((0.0, 0.0))


def compensator_step(design: CompensatorDesign, state: CompensatorState, reference_rad: Any,
                     pitch_rad: Any, rate_rad_s: Any, limit_rad: float,
                     clip: Clip | None = None) -> tuple[CompensatorState, CompensatorOutput]:
    """One sample of the compensator: delta = K_p (Theta_r - Theta_s) - K_r G_f Omega_s, limited.

    Written once for both tiers: on floats in the flight process and, with
    ``clip=numpy.clip``, on arrays of cases in the campaign's offline tier.

    Parameters
    ----------
    design : CompensatorDesign
        Gains and discrete rate filter (:func:`design_compensator`).
    state : CompensatorState
        The rate filter's delays after the previous sample.
    reference_rad : float or array
        The pitch reference Theta_r, rad.
    pitch_rad : float or array
        The measured pitch Theta_s (the integrated gyro), rad.
    rate_rad_s : float or array
        The measured pitch rate Omega_s, rad/s.
    limit_rad : float
        The fin limit, rad; the command is clamped to +-limit like the DMPFC's (Eq. 25).
    clip : callable, optional
        ``clip(u, lo, hi)`` for array operands (``numpy.clip``); None, the
        default, clamps a float with two comparisons (the flight's path).

    Returns
    -------
    state : CompensatorState
        The filter's delays for the next sample.
    output : CompensatorOutput
        The command before and after the limit, and the filtered rate.

    References
    ----------
    I. Škrjanc, A Decomposed-model Predictive Functional Control Approach to Air-vehicle
    Pitch-angle Control, 2006: Eq. 29-30 (the law and its filter), Eq. 25 (the limit).
    """
    s1, s2 = state.filter_state
    b0, b1, b2 = design.b
    a1, a2 = design.a
    filtered = b0 * rate_rad_s + s1
    new = (b1 * rate_rad_s - a1 * filtered + s2, b2 * rate_rad_s - a2 * filtered)
    u = design.pitch_gain * (reference_rad - pitch_rad) - design.rate_gain * filtered
    if clip is None:
        u_c = limit_rad if u > limit_rad else (-limit_rad if u < -limit_rad else u)
    else:
        u_c = clip(u, -limit_rad, limit_rad)
    return CompensatorState(new), CompensatorOutput(u, u_c, filtered)
