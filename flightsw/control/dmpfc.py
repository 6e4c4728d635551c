"""The DMPFC control law as a pure step (paper Eq. 16-25).

``dmpfc_step(design, state, reference_rad, pitch_rad, limit_rad) -> (state, output)``:
no clock, no I/O, no globals. The state is an immutable tuple, so a step can
be replayed exactly and compared bit for bit. Plain float arithmetic only:
the design is 2x2 and numpy would cost more per call than it saves.

The step is written once, as the source text :data:`_STEP_SOURCE`, whose sums
over the n states of x_m1 are unrolled for the design's n when it is compiled
(:func:`dmpfc_step_for`, once per n): a loop over the state would cost more
than the whole unrolled 2-state step, and two hand-written forms (one
unrolled, one general) drifted apart before. The same step runs on floats in
the flight process and, given ``clip=numpy.clip``, on arrays of cases in the
campaign's offline tier (this module imports no numpy).

One step at sample k:

* y_m(k) = C_m1 x_m1 + C_m2 x_m2            model output, both parts (Eq. 15, 17)
* y^_p(k) = y_p(k) - y_m(k-d) + y_m(k)       undelayed output estimate (Eq. 23)
* u(k) = K_d (w(k) - y^_p(k)) + K_xm1 x_m1   control law (Eq. 24)
* u_c(k) = clamp(u, -u_max, u_max)          constraint (Eq. 25)
* x_m1 <- A_m1 x_m1 + B_m1 u_c, x_m2 <- x_m2 + B_m2 u_c   internal model fed u_c

The model history holds y_m(k-d) ... y_m(k-1) (oldest first), d entries.
"""

from __future__ import annotations

import functools
import linecache
from collections.abc import Callable
from typing import Any, NamedTuple, Protocol

from flightsw.control.gains import DmpfcDesign

#: ``clip(u, lo, hi)``: the constraint for array operands (``numpy.clip``); the module imports no numpy.
Clip = Callable[[Any, float, float], Any]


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


class DmpfcStep(Protocol):
    """The signature of :data:`dmpfc_step` and of every step :func:`dmpfc_step_for` returns."""

    def __call__(self, design: DmpfcDesign, state: DmpfcState, reference_rad: Any, pitch_rad: Any,
                 limit_rad: float, clip: Clip | None = None) -> tuple[DmpfcState, DmpfcOutput]:
        """One DMPFC sample: estimate, control law, constraint, model update (see the module docstring).

        Parameters
        ----------
        design : DmpfcDesign
            Gains and internal model (:func:`flightsw.control.design.design_dmpfc`).
        state : DmpfcState
            The model after the previous sample.
        reference_rad : float or array
            The pitch reference w(k), rad, held constant over the horizon.
        pitch_rad : float or array
            The measured, delayed output y_p(k): the integrated gyro Theta_s, rad.
        limit_rad : float
            u_max = -u_min of the constraint, rad (the fin limit).
        clip : callable, optional
            ``clip(u, lo, hi)`` for array operands (``numpy.clip``); None, the
            default, clamps a float with two comparisons (the flight's path).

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
        ...


#: The one source of the step (Eq. 15-25) for an n-state G_mp; ``{...}`` are the unrolled sums over the
#: state. Sums run left to right from the first term (the order the bit-exact references were taken in).
_STEP_SOURCE = '''\
def dmpfc_step(design, state, reference_rad, pitch_rad, limit_rad, clip=None):
    x_m1 = state.x_m1
    if len(x_m1) != {n}:  # another design's order: its own step, from this same source
        return dmpfc_step_for(len(x_m1))(design, state, reference_rad, pitch_rad, limit_rad, clip)
    {x}, = x_m1
    c = design.c_m1
    y_m = {c_x} + design.c_m2 * state.x_m2                      # Eq. 15, 17
    hist = state.y_m_history
    y_hat = pitch_rad - (hist[0] if hist else y_m) + y_m        # Eq. 23
    k = design.k_xm1
    u = design.k_d * (reference_rad - y_hat) + {k_x}            # Eq. 24
    if clip is None:                                            # Eq. 25
        u_c = limit_rad if u > limit_rad else (-limit_rad if u < -limit_rad else u)
    else:
        u_c = clip(u, -limit_rad, limit_rad)
    {a}, = design.a_m1
    b = design.b_m1
    new_x1 = ({rows},)                                          # the model fed u_c
    new_hist = hist[1:] + (y_m,) if hist else hist
    return (DmpfcState(new_x1, state.x_m2 + design.b_m2 * u_c, new_hist),
            DmpfcOutput(u, u_c, y_hat, y_m))
'''


def step_source(n_states: int) -> str:
    """The Python source of the DMPFC step for an n-state proportional part, its sums unrolled.

    Parameters
    ----------
    n_states : int
        n, the number of states of x_m1 (2 on the pitch axis).

    Returns
    -------
    str
        A ``def dmpfc_step(design, state, reference_rad, pitch_rad, limit_rad, clip=None)``.
    """
    if n_states < 1:
        raise ValueError(f"the proportional part needs at least one state, got {n_states}")
    idx = range(n_states)
    return _STEP_SOURCE.format(
        n=n_states, x=", ".join(f"x_{j}" for j in idx),
        c_x=" + ".join(f"c[{j}] * x_{j}" for j in idx), k_x=" + ".join(f"k[{j}] * x_{j}" for j in idx),
        a=", ".join("(" + ", ".join(f"a_{i}_{j}" for j in idx) + ",)" for i in idx),
        rows=", ".join(" + ".join(f"a_{i}_{j} * x_{j}" for j in idx) + f" + b[{i}] * u_c" for i in idx))


@functools.cache  # one compiled step per model order
def dmpfc_step_for(n_states: int) -> DmpfcStep:
    """The DMPFC step for an n-state proportional part, compiled from :data:`_STEP_SOURCE`.

    Parameters
    ----------
    n_states : int
        n, the number of states of x_m1.

    Returns
    -------
    DmpfcStep
        The step; for 2 states it is :data:`dmpfc_step` itself.
    """
    source = step_source(n_states)
    filename = f"<flightsw.control.dmpfc step, {n_states} states>"
    linecache.cache[filename] = (len(source), None, source.splitlines(True), filename)  # for tracebacks
    namespace: dict[str, Any] = {"DmpfcState": DmpfcState, "DmpfcOutput": DmpfcOutput,
                                 "dmpfc_step_for": dmpfc_step_for}
    exec(compile(source, filename, "exec"), namespace)  # noqa: S102 - our own template, design time only
    step = namespace["dmpfc_step"]
    step.__doc__ = DmpfcStep.__call__.__doc__
    step.__module__ = __name__
    step.__qualname__ = "dmpfc_step" if n_states == 2 else f"dmpfc_step_for({n_states})"
    return step


#: One DMPFC sample (the signature and docstring of :class:`DmpfcStep`): the 2-state step of the pitch
#: axis, the 100 Hz hot path, which hands another order to its own step. Used with floats by the flight
#: process and with arrays (``clip=numpy.clip``) by the campaign's offline tier.
dmpfc_step: DmpfcStep = dmpfc_step_for(2)
