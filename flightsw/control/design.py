"""DMPFC design procedure (paper Sec. 3 and Eq. 27-28) for any B(s)/(s A(s)).

Steps, each a function so it can be tested on its own:

1. :func:`decompose` - the Diophantine split B/(sA) = Q/A + K/s (Eq. 27-28).
2. :func:`discretise` - zero-order hold of both parts; the proportional part is
   discretised as a transfer function and realised in the controllable
   canonical form of that discrete transfer function, the basis in which the
   paper's K_xm1 is reproduced (paper-notes.md).
3. :func:`dmpfc_gains` - g0 (Eq. 22), K_d and K_xm1 (Eq. 24), with the
   realisability check H >= relative order.

The result, :class:`~flightsw.control.gains.DmpfcDesign`, holds plain Python floats and
tuples so the 100 Hz step (:mod:`flightsw.control.dmpfc`) never touches numpy, and the
flight process never imports this module (:mod:`flightsw.app.designer` runs it in a
process of its own).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import control
import numpy as np

from flightsw.base.errors import DesignError
from flightsw.control.airframe import AirframeConfig, DmpfcTuning
from flightsw.control.gains import DmpfcDesign
from flightsw.control.linear_model import design_model_polynomials

#: K_d the paper publishes for T_r = 7 s, H = 5, T_s = 0.01 s (Sec. 4).
PAPER_K_D = -0.9297
#: K_xm1 the paper publishes for the same tuning, in a basis it does not name (Sec. 4).
PAPER_K_XM1 = (-0.3959, 0.3967)


@dataclass(frozen=True)
class Decomposition:
    """The parallel decomposition B(s)/(s A(s)) = Q(s)/A(s) + K/s of the design model.

    Q/A is the proportional part G_mp, K/s the pure integrator G_mi.
    Polynomials are coefficient arrays, highest power first.

    Attributes
    ----------
    q_poly : numpy.ndarray
        Q(s).
    a_poly : numpy.ndarray
        A(s).
    integrator_gain : float
        K.

    References
    ----------
    I. Škrjanc, A Decomposed-model Predictive Functional Control Approach to Air-vehicle
    Pitch-angle Control, 2006: Eq. 15, 27.
    """

    q_poly: np.ndarray
    a_poly: np.ndarray
    integrator_gain: float  # K


def _trim(poly: np.ndarray) -> np.ndarray:
    poly = np.atleast_1d(np.asarray(poly, dtype=float))
    nz = np.flatnonzero(np.abs(poly) > 0.0)
    return poly[nz[0]:] if nz.size else np.zeros(1)


def decompose(b_poly, a_poly) -> Decomposition:
    """Split B(s)/(s A(s)) into Q(s)/A(s) + K/s by the Diophantine equation.

    K a_0 = b_0 and q_i + K a_(i+1) = b_(i+1): equivalently B - K A = s Q.

    Parameters
    ----------
    b_poly : array_like
        B(s), highest power first.
    a_poly : array_like
        A(s), highest power first; A(0) != 0.

    Returns
    -------
    Decomposition
        Q(s), A(s) (leading zeros trimmed) and K.

    Raises
    ------
    DesignError
        If A(0) = 0 (the process has more than one integrator) or B/(sA) is
        not proper.

    References
    ----------
    I. Škrjanc, A Decomposed-model Predictive Functional Control Approach to Air-vehicle
    Pitch-angle Control, 2006: Eq. 27-28.
    """
    b = _trim(b_poly)
    a = _trim(a_poly)
    if a.size < 2:
        raise DesignError("A(s) must have degree >= 1 for a decomposed model")
    if abs(a[-1]) <= 1e-12 * np.max(np.abs(a)):
        raise DesignError("A(0) = 0: the process has a second integrator; "
                          "Eq. 27 needs A(s) != 0 at s = 0")
    if b.size > a.size:
        raise DesignError(f"B(s)/(s A(s)) is improper: deg B = {b.size - 1} > deg A = {a.size - 1}")
    k = b[-1] / a[-1]
    b_full = np.concatenate([np.zeros(a.size - b.size), b])
    rest = b_full - k * a  # = s Q(s): constant term is zero by construction
    q = rest[:-1]
    return Decomposition(q_poly=_trim(q) if np.any(q) else np.zeros(1), a_poly=a,
                         integrator_gain=float(k))


@dataclass(frozen=True)
class DiscreteModel:
    """The two parallel discrete models of Eq. 16 (ZOH, sample time T_s).

    Proportional part: x1(k+1) = A1 x1 + B1 u, y1 = C1 x1 (controllable
    canonical form of the ZOH transfer function). Integrating part:
    x2(k+1) = x2 + B2 u, y2 = C2 x2 with B2 = T_s, C2 = K.

    Attributes
    ----------
    a1, b1, c1 : numpy.ndarray
        A_m1 (n x n), B_m1 (n x 1), C_m1 (1 x n) of the proportional part.
    a2, b2, c2 : float
        A_m2 = 1, B_m2 = T_s, C_m2 = K of the integrating part.
    sample_time_s : float
        T_s, s.
    basis : str
        The state basis of x_m1, in words (the design report prints it).

    References
    ----------
    I. Škrjanc, A Decomposed-model Predictive Functional Control Approach to Air-vehicle
    Pitch-angle Control, 2006: Eq. 13, 15-16.
    """

    a1: np.ndarray
    b1: np.ndarray
    c1: np.ndarray
    a2: float
    b2: float
    c2: float
    sample_time_s: float
    basis: str


def discretise(dec: Decomposition, sample_time_s: float) -> DiscreteModel:
    """ZOH-discretise both parts of a decomposition into the state-space models of the law.

    Parameters
    ----------
    dec : Decomposition
        Q/A and K/s (:func:`decompose`).
    sample_time_s : float
        T_s, s.

    Returns
    -------
    DiscreteModel
        G_mp as the controllable canonical form of its ZOH transfer function
        (the basis that reproduces the paper's K_xm1), G_mi as x2 += T_s u.

    Raises
    ------
    DesignError
        A sample time that is not > 0, or a ZOH of G_mp that is not strictly proper.

    References
    ----------
    I. Škrjanc, A Decomposed-model Predictive Functional Control Approach to Air-vehicle
    Pitch-angle Control, 2006: Eq. 16; Sec. 4 (both parts discretised).
    """
    if not sample_time_s > 0.0:
        raise DesignError(f"sample time must be > 0, got {sample_time_s}")
    gmp = control.tf(dec.q_poly, dec.a_poly)
    gmp_d = control.c2d(gmp, sample_time_s, method="zoh")
    num = np.asarray(gmp_d.num[0][0], dtype=float)
    den = np.asarray(gmp_d.den[0][0], dtype=float)
    num, den = num / den[0], den / den[0]
    n = den.size - 1
    num = np.concatenate([np.zeros(n + 1 - num.size), num])
    if abs(num[0]) > 1e-12:
        raise DesignError("ZOH of the proportional part is not strictly proper")
    # x(k+1) = [[-d1 ... -dn], [I 0]] x + e1 u,  y = [n1 ... nn] x
    a1 = np.zeros((n, n))
    a1[0, :] = -den[1:]
    a1[1:, :-1] = np.eye(n - 1)
    b1 = np.zeros((n, 1))
    b1[0, 0] = 1.0
    c1 = num[1:].reshape(1, n)
    return DiscreteModel(a1=a1, b1=b1, c1=c1, a2=1.0, b2=sample_time_s,
                         c2=dec.integrator_gain, sample_time_s=sample_time_s,
                         basis="controllable canonical form of the ZOH transfer function of G_mp")


def relative_order(model: DiscreteModel, max_order: int = 50) -> int:
    """The relative order rho of the discrete design model G_m(z) = G_mp(z) + G_mi(z).

    Parameters
    ----------
    model : DiscreteModel
        Both parts, stacked into one state-space model.
    max_order : int, optional
        Most Markov parameters looked at.

    Returns
    -------
    int
        The first i >= 1 whose Markov parameter C A^(i-1) B is non-zero
        (relative to the size of B and C).

    Raises
    ------
    DesignError
        If none of the first ``max_order`` is: the model has zero gain.

    References
    ----------
    I. Škrjanc, A Decomposed-model Predictive Functional Control Approach to Air-vehicle
    Pitch-angle Control, 2006: after Eq. 24 (the law needs H >= rho).
    """
    a = np.block([[model.a1, np.zeros((model.a1.shape[0], 1))],
                  [np.zeros((1, model.a1.shape[0])), np.array([[model.a2]])]])
    b = np.vstack([model.b1, [[model.b2]]])
    c = np.hstack([model.c1, [[model.c2]]])
    scale = np.max(np.abs(c)) * np.max(np.abs(b)) + 1e-300
    power = b
    for i in range(1, max_order + 1):
        if abs((c @ power).item()) > 1e-12 * scale:
            return i
        power = a @ power
    raise DesignError("the design model has no non-zero Markov parameter: zero gain")


def dmpfc_gains(model: DiscreteModel, tuning: DmpfcTuning, delay_samples: int) -> DmpfcDesign:
    """The DMPFC gains g0, K_d and K_xm1 of a discrete design model.

    g0 = C_m1 (A_m1^H - I)(A_m1 - I)^-1 B_m1 + H C_m2 B_m2,
    K_d = (1 - a_r^H) / g0, K_xm1 = C_m1 (I - A_m1^H) / g0.

    Parameters
    ----------
    model : DiscreteModel
        The two parallel models (:func:`discretise`).
    tuning : DmpfcTuning
        T_r (hence a_r) and the coincidence horizon H.
    delay_samples : int
        d, the delay the output estimate of Eq. 23 compensates, samples.

    Returns
    -------
    DmpfcDesign
        The gains with the model they belong to.

    Raises
    ------
    DesignError
        If H is below the relative order of the model (g0 would vanish,
        paper after Eq. 24), d is negative, A_m1 has an eigenvalue at 1, or
        g0 is numerically zero.

    References
    ----------
    I. Škrjanc, A Decomposed-model Predictive Functional Control Approach to Air-vehicle
    Pitch-angle Control, 2006: Eq. 22, 24.
    """
    h = tuning.coincidence_horizon
    rho = relative_order(model)
    if h < rho:
        raise DesignError(f"coincidence horizon H = {h} is below the relative order "
                          f"rho = {rho} of the design model; DMPFC needs H >= rho")
    if delay_samples < 0:
        raise DesignError(f"delay samples must be >= 0, got {delay_samples}")
    n = model.a1.shape[0]
    eye = np.eye(n)
    a_h = np.linalg.matrix_power(model.a1, h)
    try:
        k_m = (a_h - eye) @ np.linalg.solve(model.a1 - eye, model.b1)
    except np.linalg.LinAlgError:
        raise DesignError("A_m1 has an eigenvalue at 1: the proportional part "
                          "still integrates, so the decomposition failed") from None
    g0 = (model.c1 @ k_m).item() + h * model.c2 * model.b2
    if abs(g0) < 1e-12:
        raise DesignError(f"g0 = {g0:.3g} is zero: the control law of Eq. 24 is not realisable")
    a_r = tuning.reference_pole(model.sample_time_s)
    k_d = (1.0 - a_r ** h) / g0
    k_x = (model.c1 @ (eye - a_h)).ravel() / g0
    return DmpfcDesign(
        sample_time_s=model.sample_time_s, coincidence_horizon=h,
        reference_time_s=tuning.reference_time_s, reference_pole=a_r,
        reference_pole_convention=tuning.reference_pole_convention,
        delay_samples=delay_samples, g0=float(g0), k_d=float(k_d),
        k_xm1=tuple(float(v) for v in k_x),
        a_m1=tuple(tuple(float(v) for v in row) for row in model.a1),
        b_m1=tuple(float(v) for v in model.b1.ravel()),
        c_m1=tuple(float(v) for v in model.c1.ravel()),
        b_m2=float(model.b2), c_m2=float(model.c2), relative_order=rho, basis=model.basis)


def design_dmpfc(cfg: AirframeConfig, tuning: DmpfcTuning | None = None) -> DmpfcDesign:
    """Design the DMPFC for the airframe config: decompose, discretise, compute the gains.

    Parameters
    ----------
    cfg : AirframeConfig
        The airframe; its design model is (1/s) G_rb(s)
        (:func:`flightsw.control.linear_model.design_model_polynomials`).
    tuning : DmpfcTuning, optional
        Default: the config's own (``cfg.tuning``). Its model fractions f_a, f_d
        move the internal model's design point: the body with C_L_alpha and
        C_M_alpha scaled by (1 + f_a) (C_M_alpha follows C_L_alpha, Eq. 5, as in
        the campaign's dispersions) and C_L_delta by (1 + f_d).

    Returns
    -------
    DmpfcDesign
        The design at ``cfg.timing.sample_time_s`` with d from its delay.

    Raises
    ------
    DesignError
        If the design cannot be realised (see :func:`dmpfc_gains`).

    References
    ----------
    I. Škrjanc, A Decomposed-model Predictive Functional Control Approach to Air-vehicle
    Pitch-angle Control, 2006: Eq. 5 (C_M_alpha from C_L_alpha), Eq. 9-10 (the body model).
    """
    tuning = tuning or cfg.tuning
    f_a, f_d = tuning.model_lift_slope_fraction, tuning.model_control_lift_slope_fraction
    model_cfg = cfg
    if f_a != 0.0 or f_d != 0.0:  # at 0, 0 the config itself: the paper's design, to the bit
        af = cfg.airframe
        model_cfg = dataclasses.replace(cfg, airframe=dataclasses.replace(
            af, lift_slope_per_rad=af.lift_slope_per_rad * (1.0 + f_a),
            moment_slope_per_rad=af.moment_slope_per_rad * (1.0 + f_a),
            control_lift_slope_per_rad=af.control_lift_slope_per_rad * (1.0 + f_d)))
    b, a = design_model_polynomials(model_cfg)
    model = discretise(decompose(b, a), cfg.timing.sample_time_s)
    return dmpfc_gains(model, tuning, cfg.timing.delay_samples)


def gains_in_basis(design: DmpfcDesign, transform: np.ndarray) -> tuple[float, ...]:
    """K_xm1 in another state basis, x' = T x: K' = K T^-1 (the control law is unchanged).

    Parameters
    ----------
    design : DmpfcDesign
        K_xm1 in the flown basis.
    transform : numpy.ndarray
        T, n x n and invertible.

    Returns
    -------
    tuple of float
        K'.
    """
    return tuple(float(v) for v in np.asarray(design.k_xm1) @ np.linalg.inv(transform))


def ss_zoh_basis_transform(cfg: AirframeConfig) -> tuple[np.ndarray, str]:
    """T mapping the flown basis onto another common realisation of G_mp.

    The other realisation is python-control's state space of the continuous
    Q(s)/A(s) (controllable canonical in continuous time), ZOH-discretised as a
    state-space model.

    Parameters
    ----------
    cfg : AirframeConfig
        The airframe whose design model is realised.

    Returns
    -------
    transform : numpy.ndarray
        T with x_other = T x_flown.
    name : str
        The other realisation, in words, for the design report.
    """
    b, a = design_model_polynomials(cfg)
    dec = decompose(b, a)
    ts = cfg.timing.sample_time_s
    flown = discretise(dec, ts)
    other = control.c2d(control.tf2ss(control.tf(dec.q_poly, dec.a_poly)), ts, method="zoh")
    # Both realise the same minimal system, so T is the ratio of controllability
    # matrices: T = W_other W_flown^-1 with x_other = T x_flown.
    w_flown = control.ctrb(flown.a1, flown.b1)
    w_other = control.ctrb(other.A, other.B)
    return np.asarray(w_other @ np.linalg.inv(w_flown)), \
        "ZOH state-space discretisation of python-control's tf2ss(Q/A)"
