"""The pitch controller the flight software flies: gyro integration + a control law.

``PitchController`` bundles the design-time choice (DMPFC or compensator) with
the one step the executive calls every cycle. The step stays pure: it takes
the state tuple and returns the next one, so the executive owns the only
mutable copy and a replay of the same inputs gives the same outputs.

The gyro measures the pitch rate Omega_s; the controlled output of Eq. 26 is
the pitch angle Theta_s = (1/s) Omega_s. The flight software realises that
integrator by the rectangle rule on the gyro samples,
Theta_s(k) = Theta_s(k-1) + T_s Omega_s(k), which is the ZOH view the DMPFC
design model takes of the same integrator.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, NamedTuple

from flightsw.base.errors import ConfigError
from flightsw.control.airframe import AirframeConfig, DmpfcTuning
from flightsw.control.compensator import (
    CompensatorOutput,
    CompensatorState,
    compensator_initial_state,
    compensator_step,
)
from flightsw.control.dmpfc import Clip, DmpfcOutput, DmpfcState, dmpfc_initial_state, dmpfc_step
from flightsw.control.gains import CompensatorDesign, DmpfcDesign
from flightsw.control.settings import CONTROL_LAWS  # the names [control].law allows


class ControllerState(NamedTuple):
    """The pitch controller's state: the pitch integrator and the chosen law's own state.

    Attributes
    ----------
    pitch_rad : float
        Theta_s, the gyro's pitch rate integrated by the rectangle rule, rad.
    law_state : DmpfcState or CompensatorState
        The law's state; which one, the controller's ``law`` says.
    """

    pitch_rad: float      # Theta_s, the integrated gyro
    law_state: DmpfcState | CompensatorState


class ControllerOutput(NamedTuple):
    """One control cycle's results of :meth:`PitchController.step`.

    Attributes
    ----------
    command_rad : float
        The pitch fin command before the constraint, rad.
    limited_command_rad : float
        After it, rad: what the mixer gets.
    pitch_rad : float
        Theta_s(k), the integrated gyro, rad.
    estimated_pitch_rad : float
        The DMPFC's undelayed estimate y^_p(k) (Eq. 23), or Theta_s(k) for the compensator, rad.

    References
    ----------
    I. Škrjanc, A Decomposed-model Predictive Functional Control Approach to Air-vehicle
    Pitch-angle Control, 2006: Eq. 23.
    """

    command_rad: float          # before the constraint
    limited_command_rad: float  # after it: what the fins get
    pitch_rad: float            # Theta_s(k)
    estimated_pitch_rad: float  # y^_p (DMPFC, Eq. 23) or Theta_s (compensator)


@dataclass(frozen=True)
class PitchController:
    """A designed pitch controller: the law flown, its design, and the pitch integrator's T_s.

    Built by :func:`build_controller`. Immutable: the state is passed in and
    returned, so the caller owns the only mutable copy.

    Attributes
    ----------
    law : str
        ``"dmpfc"`` or ``"compensator"``.
    sample_time_s : float
        T_s, s: the gyro sample period the integrator steps by.
    dmpfc : DmpfcDesign or None
        The DMPFC design when ``law == "dmpfc"``.
    compensator : CompensatorDesign or None
        The compensator design when ``law == "compensator"``.
    """

    law: str
    sample_time_s: float
    dmpfc: DmpfcDesign | None
    compensator: CompensatorDesign | None

    def initial_state(self, pitch_rad: float = 0.0) -> ControllerState:
        """The state to start (or restart) the loop from: the law at rest, the pitch kept.

        Parameters
        ----------
        pitch_rad : float, optional
            Theta_s to start from, rad (a restart keeps the integrated pitch).

        Returns
        -------
        ControllerState
            The law's model or filter at rest.
        """
        if self.law == "dmpfc":
            assert self.dmpfc is not None
            return ControllerState(pitch_rad, dmpfc_initial_state(self.dmpfc))
        return ControllerState(pitch_rad, compensator_initial_state())

    def step(self, state: ControllerState, reference_rad: Any, rate_rad_s: Any,
             limit_rad: float, sample_periods: int = 1,
             clip: Clip | None = None) -> tuple[ControllerState, ControllerOutput]:
        """One closed-loop cycle: integrate the gyro sample, then one step of the law.

        The flight process calls it with floats; the campaign's offline tier
        with arrays of cases and ``clip=numpy.clip`` (the same code).

        Parameters
        ----------
        state : ControllerState
            After the previous cycle.
        reference_rad : float
            The pitch reference, rad.
        rate_rad_s : float
            The gyro's pitch rate Omega_s, rad/s.
        limit_rad : float
            The constraint on the command (the fin limit), rad.
        sample_periods : int, optional
            How many gyro sample periods this sample stands for (more than 1
            when samples were lost or superseded); the rate is integrated over them.
        clip : callable, optional
            ``clip(u, lo, hi)`` for array operands; None (the flight's path)
            clamps a float (see :data:`flightsw.control.dmpfc.dmpfc_step`).

        Returns
        -------
        state : ControllerState
            For the next cycle.
        output : ControllerOutput
            The command before and after the constraint, and the pitch.
        """
        pitch = state.pitch_rad + self.sample_time_s * sample_periods * rate_rad_s
        law_state: DmpfcState | CompensatorState  # which one: self.law
        out: DmpfcOutput | CompensatorOutput
        if self.law == "dmpfc":
            assert self.dmpfc is not None
            # self.law says which state it is (per cycle: a comment, not a cast() call).
            law_state, out = dmpfc_step(self.dmpfc, state.law_state,  # type: ignore[arg-type]
                                        reference_rad, pitch, limit_rad, clip)
            return (ControllerState(pitch, law_state),
                    ControllerOutput(out.command_rad, out.limited_command_rad, pitch,
                                     out.estimated_pitch_rad))
        assert self.compensator is not None
        law_state, out = compensator_step(self.compensator, state.law_state,  # type: ignore[arg-type]
                                          reference_rad, pitch, rate_rad_s, limit_rad, clip)
        return (ControllerState(pitch, law_state),
                ControllerOutput(out.command_rad, out.limited_command_rad, pitch, pitch))

    def hold(self, state: ControllerState, rate_rad_s: float | None,
             applied_rad: float, sample_periods: int = 1) -> ControllerState:
        """Advance one cycle without closing the loop (standby, failsafe, a missing sample).

        The internal model is fed what the fins really got (Eq. 25's rule), and
        the pitch integrator keeps integrating valid gyro samples; with no
        sample (``rate_rad_s is None``) the pitch estimate is held.

        Parameters
        ----------
        state : ControllerState
            After the previous cycle.
        rate_rad_s : float or None
            The gyro's pitch rate, rad/s, or None when there is no good sample.
        applied_rad : float
            The pitch fin deflection really applied, rad (0 with neutral fins).
        sample_periods : int, optional
            Gyro sample periods the rate is integrated over.

        Returns
        -------
        ControllerState
            For the next cycle; the compensator's filter state is kept as is.

        References
        ----------
        I. Škrjanc, A Decomposed-model Predictive Functional Control Approach to Air-vehicle
        Pitch-angle Control, 2006: Eq. 25 and the text after it.
        """
        pitch = (state.pitch_rad if rate_rad_s is None
                 else state.pitch_rad + self.sample_time_s * sample_periods * rate_rad_s)
        if self.law == "dmpfc":
            d = self.dmpfc
            assert d is not None
            s: DmpfcState = state.law_state  # type: ignore[assignment]
            x1 = s.x_m1
            y_m = sum(c * x for c, x in zip(d.c_m1, x1)) + d.c_m2 * s.x_m2
            new_x1 = tuple(sum(a * x for a, x in zip(row, x1)) + b * applied_rad
                           for row, b in zip(d.a_m1, d.b_m1))
            hist = s.y_m_history[1:] + (y_m,) if s.y_m_history else s.y_m_history
            return ControllerState(pitch, type(s)(new_x1, s.x_m2 + d.b_m2 * applied_rad, hist))
        return ControllerState(pitch, state.law_state)


def build_controller(cfg: AirframeConfig, law: str = "dmpfc",
                     tuning: DmpfcTuning | None = None) -> PitchController:
    """Design the chosen law for the airframe config (design time, not per cycle).

    Parameters
    ----------
    cfg : AirframeConfig
        The airframe: its design model, T_s and delay, the compensator gains.
    law : str, optional
        One of ``CONTROL_LAWS``: ``"dmpfc"`` or ``"compensator"``.
    tuning : DmpfcTuning, optional
        The DMPFC tuning; default the config's own.

    Returns
    -------
    PitchController
        Holding the chosen law's design only.

    Raises
    ------
    ConfigError
        If ``law`` is not one of ``CONTROL_LAWS``.
    DesignError
        If the DMPFC cannot be designed for this airframe and tuning.
    """
    if law not in CONTROL_LAWS:
        raise ConfigError(f"control law {law!r} is not one of {CONTROL_LAWS}")
    # The design tools (python-control, scipy): here only, never at import. The flight
    # process gets its designs as records from flightsw.app.designer instead.
    from flightsw.control.compensator import design_compensator
    from flightsw.control.design import design_dmpfc

    ts = cfg.timing.sample_time_s
    return PitchController(law=law, sample_time_s=ts,
                           dmpfc=design_dmpfc(cfg, tuning) if law == "dmpfc" else None,
                           compensator=design_compensator(cfg.compensator, ts)
                           if law == "compensator" else None)
