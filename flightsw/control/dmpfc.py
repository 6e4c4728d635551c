"""The DMPFC control law as a pure step (paper Eq. 16-25).

``dmpfc_step(design, state, reference_rad, pitch_rad) -> (state, output)``:
no clock, no I/O, no globals. The state is an immutable tuple, so a step can
be replayed exactly and compared bit for bit. Plain float arithmetic only:
the design is 2x2 and numpy would cost more per call than it saves.

One step at sample k:

* y_m(k) = C_m1 x_m1 + C_m2 x_m2            model output, both parts (Eq. 15, 17)
* y^_p(k) = y_p(k) - y_m(k-d) + y_m(k)       undelayed output estimate (Eq. 23)
* u(k) = K_d (w(k) - y^_p(k)) + K_xm1 x_m1   control law (Eq. 24)
* u_c(k) = clamp(u, -u_max, u_max)          constraint (Eq. 25)
* x_m1 <- A_m1 x_m1 + B_m1 u_c, x_m2 <- x_m2 + B_m2 u_c   internal model fed u_c

The model history holds y_m(k-d) ... y_m(k-1) (oldest first), d entries.
"""

from __future__ import annotations

from typing import NamedTuple

from flightsw.control.gains import DmpfcDesign


class DmpfcState(NamedTuple):
    """The DMPFC's internal model between two samples.

    Attributes
    ----------
    x_m1 : tuple of float
        State of the proportional part G_mp, in the design's basis.
    x_m2 : float
        State of the integrating part G_mi.
    y_m_history : tuple of float
        Model outputs y_m(k-d) .. y_m(k-1), oldest first (d entries), for Eq. 23.

    References
    ----------
    I. Škrjanc, A Decomposed-model Predictive Functional Control Approach to Air-vehicle
    Pitch-angle Control, 2006: Eq. 16, 23.
    """

    x_m1: tuple[float, ...]       # proportional-part model state
    x_m2: float                   # integrating-part model state
    y_m_history: tuple[float, ...]  # y_m(k-d) .. y_m(k-1)


class DmpfcOutput(NamedTuple):
    """One sample's results of :func:`dmpfc_step`.

    Attributes
    ----------
    command_rad : float
        u(k) of Eq. 24 before the constraint, rad.
    limited_command_rad : float
        u_c(k) of Eq. 25: what goes to the fins and into the model, rad.
    estimated_pitch_rad : float
        The undelayed output estimate y^_p(k) of Eq. 23, rad.
    model_pitch_rad : float
        The model output y_m(k), rad.

    References
    ----------
    I. Škrjanc, A Decomposed-model Predictive Functional Control Approach to Air-vehicle
    Pitch-angle Control, 2006: Eq. 23-25.
    """

    command_rad: float            # u(k) before the constraint
    limited_command_rad: float    # u_c(k), what goes to the fins and the model
    estimated_pitch_rad: float    # y^_p(k), Eq. 23
    model_pitch_rad: float        # y_m(k)


def dmpfc_initial_state(design: DmpfcDesign) -> DmpfcState:
    """The internal model at rest, for a bumpless start.

    Parameters
    ----------
    design : DmpfcDesign
        Gives the sizes: n states of x_m1 and d entries of history.

    Returns
    -------
    DmpfcState
        Zero states and zero output history.
    """
    return DmpfcState(tuple(0.0 for _ in design.b_m1), 0.0, (0.0,) * design.delay_samples)


def dmpfc_step(design: DmpfcDesign, state: DmpfcState, reference_rad: float,
               pitch_rad: float, limit_rad: float) -> tuple[DmpfcState, DmpfcOutput]:
    """One DMPFC sample: estimate, control law, constraint, model update (see the module docstring).

    Parameters
    ----------
    design : DmpfcDesign
        Gains and internal model (:func:`flightsw.control.design.design_dmpfc`).
    state : DmpfcState
        The model after the previous sample.
    reference_rad : float
        The pitch reference w(k), rad, held constant over the horizon.
    pitch_rad : float
        The measured, delayed output y_p(k): the integrated gyro Theta_s, rad.
    limit_rad : float
        u_max = -u_min of the constraint, rad (the fin limit).

    Returns
    -------
    state : DmpfcState
        The model fed u_c(k), for the next sample.
    output : DmpfcOutput
        u(k), u_c(k), y^_p(k) and y_m(k).

    References
    ----------
    I. Škrjanc, A Decomposed-model Predictive Functional Control Approach to Air-vehicle
    Pitch-angle Control, 2006: Eq. 23-25.
    """
    x1 = state.x_m1
    if len(x1) == 2:  # the pitch-axis case, unrolled: this is the 100 Hz hot path
        x1a, x1b = x1
        c = design.c_m1
        y_m = c[0] * x1a + c[1] * x1b + design.c_m2 * state.x_m2
        hist = state.y_m_history
        y_hat = pitch_rad - (hist[0] if hist else y_m) + y_m
        k = design.k_xm1
        u = design.k_d * (reference_rad - y_hat) + k[0] * x1a + k[1] * x1b
        u_c = limit_rad if u > limit_rad else (-limit_rad if u < -limit_rad else u)
        (a00, a01), (a10, a11) = design.a_m1
        b = design.b_m1
        new_x1: tuple[float, ...] = (a00 * x1a + a01 * x1b + b[0] * u_c, a10 * x1a + a11 * x1b + b[1] * u_c)
    else:
        c = design.c_m1
        y_m = sum(ci * xi for ci, xi in zip(c, x1)) + design.c_m2 * state.x_m2
        hist = state.y_m_history
        y_hat = pitch_rad - (hist[0] if hist else y_m) + y_m
        u = design.k_d * (reference_rad - y_hat) + sum(ki * xi for ki, xi in zip(design.k_xm1, x1))
        u_c = limit_rad if u > limit_rad else (-limit_rad if u < -limit_rad else u)
        new_x1 = tuple(sum(aij * xj for aij, xj in zip(row, x1)) + bi * u_c
                       for row, bi in zip(design.a_m1, design.b_m1))
    new_hist = hist[1:] + (y_m,) if hist else hist
    new_state = DmpfcState(new_x1, state.x_m2 + design.b_m2 * u_c, new_hist)
    return new_state, DmpfcOutput(u, u_c, y_hat, y_m)
