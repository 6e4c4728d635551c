"""Linear closed-loop analysis of the sampled pitch loop, for any dispersion case.

The plant is Eq. 12 with the case's C_L_alpha, C_L_delta (C_M_alpha follows
C_L_alpha, Eq. 5), the delay as a Pade approximant, ZOH-discretised at T_s; the
flight software's gyro integrator Theta_s(k) = Theta_s(k-1) + T_s Omega_s(k)
closes it. The controllers are the flight software's own discrete laws written
as LTI systems. Asymptotic stability is then a spectral radius below 1, which a
finite simulation cannot show for a lightly damped loop.

The DMPFC's internal model contains an integrator (x_m2) that no feedback
reaches: it stays a closed-loop pole at exactly z = 1 and is left out of the
spectral radius (it is a model state, not a vehicle motion).
"""

from __future__ import annotations

import dataclasses
import math

import control
import numpy as np

from flightsw.control.airframe import AirframeConfig
from flightsw.control.design import DmpfcDesign
from flightsw.control.law import build_controller
from flightsw.control.linear_model import actuator_tf, body_coefficients, body_rate_tf, delay_tf, gyro_tf


def dmpfc_as_lti(design: DmpfcDesign) -> control.StateSpace:
    """The unconstrained DMPFC (Eq. 23-24) as a discrete state space, inputs (w, y_p), output u.

    State: x_m1 (n), x_m2, then the model-output history y_m(k-d) .. y_m(k-1).

    Parameters
    ----------
    design : DmpfcDesign
        The flight software's DMPFC design (model matrices, gain K_d, delay in samples).

    Returns
    -------
    control.StateSpace
        Discrete at the design's T_s; inputs the reference w and the measured pitch y_p,
        output the fin pitch command u (no fin limit).

    References
    ----------
    I. Škrjanc, A Decomposed-model Predictive Functional Control Approach to Air-vehicle
    Pitch-angle Control, 2006: Eq. 23-24 (the control law).
    """
    n, d = len(design.b_m1), design.delay_samples
    nz = n + 1 + d
    cm = np.zeros(nz)
    cm[:n] = design.c_m1
    cm[n] = design.c_m2
    ku = np.zeros(nz)  # u = K_d w - K_d y_p + ku . z
    ku[:n] += design.k_xm1
    ku -= design.k_d * cm
    if d:
        ku[n + 1] += design.k_d
    else:
        ku += design.k_d * cm  # d = 0: y^_p = y_p
    a = np.zeros((nz, nz))
    a[:n, :n] = design.a_m1
    a[n, n] = 1.0
    for i in range(d - 1):
        a[n + 1 + i, n + 2 + i] = 1.0
    if d:
        a[n + d, :] = cm
    bm = np.zeros(nz)
    bm[:n] = design.b_m1
    bm[n] = design.b_m2
    a += np.outer(bm, ku)
    b = np.column_stack([bm * design.k_d, -bm * design.k_d])
    return control.ss(a, b, ku.reshape(1, -1), [[design.k_d, -design.k_d]], design.sample_time_s)


def dispersed(cfg: AirframeConfig, lift_fraction: float, control_fraction: float) -> AirframeConfig:
    """The config with the lift slopes of one dispersion case (the moment slope follows C_L_alpha).

    Parameters
    ----------
    cfg : AirframeConfig
        The nominal config.
    lift_fraction : float
        Relative change of the lift slope C_L_alpha (and of C_M_alpha with it); 0.4 is +40 %.
    control_fraction : float
        Relative change of the control lift slope C_L_delta.

    Returns
    -------
    AirframeConfig
        A copy with the airframe's slopes scaled.
    """
    af = cfg.airframe
    af2 = dataclasses.replace(
        af, lift_slope_per_rad=af.lift_slope_per_rad * (1 + lift_fraction),
        moment_slope_per_rad=af.moment_slope_per_rad * (1 + lift_fraction),
        control_lift_slope_per_rad=af.control_lift_slope_per_rad * (1 + control_fraction))
    return dataclasses.replace(cfg, airframe=af2)


def sampled_plant(cfg: AirframeConfig) -> control.StateSpace:
    """Fin command -> measured pitch rate, ZOH at T_s, delay as 4th-order Pade.

    Parameters
    ----------
    cfg : AirframeConfig
        The plant's airframe, actuator, gyro and timing.

    Returns
    -------
    control.StateSpace
        The sampled plant, discrete at T_s.
    """
    g = (actuator_tf(cfg.actuator) * body_rate_tf(body_coefficients(cfg.airframe, cfg.environment))
         * gyro_tf(cfg.gyro) * delay_tf(cfg.timing.computational_delay_s, 4))
    return control.c2d(control.ss(g), cfg.timing.sample_time_s, "zoh")


def closed_loop(design_cfg: AirframeConfig, plant_cfg: AirframeConfig, law: str):
    """Reference w -> pitch Theta_s, controller designed on ``design_cfg``, plant ``plant_cfg``.

    Parameters
    ----------
    design_cfg : AirframeConfig
        The config the controller is designed on (nominal).
    plant_cfg : AirframeConfig
        The config the plant is built from (a dispersion case).
    law : str
        ``"dmpfc"`` or ``"compensator"``.

    Returns
    -------
    control.LinearICSystem
        The closed loop, input ``w``, output ``theta``, discrete at T_s.
    """
    ts = design_cfg.timing.sample_time_s
    p = sampled_plant(plant_cfg)
    plant = control.ss(p.A, p.B, p.C, p.D, ts, inputs="u", outputs="rate", name="plant")
    integ = control.ss([[1.0]], [[ts]], [[1.0]], [[ts]], ts, inputs="rate", outputs="theta", name="integ")
    ctrl = build_controller(design_cfg, law)
    if law == "dmpfc":
        k = dmpfc_as_lti(ctrl.dmpfc)
        k = control.ss(k.A, k.B, k.C, k.D, ts, inputs=["w", "theta"], outputs="u", name="ctrl")
        return control.interconnect([plant, integ, k], inputs="w", outputs="theta")
    c = ctrl.compensator
    gf = control.ss(control.tf([c.b[0], c.b[1], c.b[2]], [1.0, c.a[0], c.a[1]], ts))
    gf = control.ss(gf.A, gf.B, gf.C, gf.D, ts, inputs="rate", outputs="frate", name="filter")
    law_ss = control.ss(np.zeros((0, 0)), np.zeros((0, 3)), np.zeros((1, 0)),
                        [[c.pitch_gain, -c.pitch_gain, -c.rate_gain]], ts,
                        inputs=["w", "theta", "frate"], outputs="u", name="ctrl")
    return control.interconnect([plant, integ, gf, law_ss], inputs="w", outputs="theta")


def spectral_radius(loop) -> float:
    """The largest pole magnitude of a discrete loop, the DMPFC's model integrator at z = 1 left out.

    Parameters
    ----------
    loop : control.LTI
        A discrete closed loop (`closed_loop`).

    Returns
    -------
    float
        max |z| over its other poles; below 1: asymptotically stable. 0 without poles.
    """
    poles = np.asarray(control.poles(loop))
    poles = poles[np.abs(poles - 1.0) > 1e-7]  # the unreachable model integrator, see module doc
    return float(np.max(np.abs(poles))) if poles.size else 0.0


def case_stability(cfg: AirframeConfig, law: str, lift_fraction: float,
                   control_fraction: float) -> dict:
    """Spectral radius and the slowest decay time constant of one case.

    Parameters
    ----------
    cfg : AirframeConfig
        The nominal config: the controller's design, and the plant before dispersion.
    law : str
        ``"dmpfc"`` or ``"compensator"``.
    lift_fraction : float
        Relative change of C_L_alpha (and C_M_alpha) of the case.
    control_fraction : float
        Relative change of C_L_delta of the case.

    Returns
    -------
    dict
        ``linear_spectral_radius``, ``linear_stable`` (radius below 1) and
        ``slowest_decay_s`` (-T_s / ln radius; ``inf`` when not below 1).
    """
    rho = spectral_radius(closed_loop(cfg, dispersed(cfg, lift_fraction, control_fraction), law))
    tau = -cfg.timing.sample_time_s / math.log(rho) if 0.0 < rho < 1.0 else math.inf
    return {"linear_spectral_radius": rho, "linear_stable": rho < 1.0, "slowest_decay_s": tau}
