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
from typing import NamedTuple

from flightsw.base.errors import ConfigError
from flightsw.control.airframe import AirframeConfig, DmpfcTuning
from flightsw.control.compensator import (
    CompensatorDesign,
    CompensatorOutput,
    CompensatorState,
    compensator_initial_state,
    compensator_step,
    design_compensator,
)
from flightsw.control.design import DmpfcDesign, design_dmpfc
from flightsw.control.dmpfc import DmpfcOutput, DmpfcState, dmpfc_initial_state, dmpfc_step
from flightsw.control.settings import CONTROL_LAWS  # the names [control].law allows


class ControllerState(NamedTuple):
    pitch_rad: float      # Theta_s, the integrated gyro
    law_state: DmpfcState | CompensatorState


class ControllerOutput(NamedTuple):
    command_rad: float          # before the constraint
    limited_command_rad: float  # after it: what the fins get
    pitch_rad: float            # Theta_s(k)
    estimated_pitch_rad: float  # y^_p (DMPFC, Eq. 23) or Theta_s (compensator)


@dataclass(frozen=True)
class PitchController:
    law: str
    sample_time_s: float
    dmpfc: DmpfcDesign | None
    compensator: CompensatorDesign | None

    def initial_state(self, pitch_rad: float = 0.0) -> ControllerState:
        if self.law == "dmpfc":
            assert self.dmpfc is not None
            return ControllerState(pitch_rad, dmpfc_initial_state(self.dmpfc))
        return ControllerState(pitch_rad, compensator_initial_state())

    def step(self, state: ControllerState, reference_rad: float, rate_rad_s: float,
             limit_rad: float, sample_periods: int = 1) -> tuple[ControllerState, ControllerOutput]:
        """One control cycle. ``sample_periods``: how many gyro sample periods this
        sample stands for (more than 1 when samples were lost or superseded)."""
        pitch = state.pitch_rad + self.sample_time_s * sample_periods * rate_rad_s
        law_state: DmpfcState | CompensatorState  # which one: self.law
        out: DmpfcOutput | CompensatorOutput
        if self.law == "dmpfc":
            assert self.dmpfc is not None
            # self.law says which state it is (per cycle: a comment, not a cast() call).
            law_state, out = dmpfc_step(self.dmpfc, state.law_state,  # type: ignore[arg-type]
                                        reference_rad, pitch, limit_rad)
            return (ControllerState(pitch, law_state),
                    ControllerOutput(out.command_rad, out.limited_command_rad, pitch,
                                     out.estimated_pitch_rad))
        assert self.compensator is not None
        law_state, out = compensator_step(self.compensator, state.law_state,  # type: ignore[arg-type]
                                          reference_rad, pitch, rate_rad_s, limit_rad)
        return (ControllerState(pitch, law_state),
                ControllerOutput(out.command_rad, out.limited_command_rad, pitch, pitch))

    def hold(self, state: ControllerState, rate_rad_s: float | None,
             applied_rad: float, sample_periods: int = 1) -> ControllerState:
        """Advance without closing the loop (standby/failsafe).

        The internal model is fed what the fins really got (Eq. 25's rule), and
        the pitch integrator keeps integrating valid gyro samples; with no
        sample (``rate_rad_s is None``) the pitch estimate is held.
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
    """Design the chosen law for the airframe config (design time, not per cycle)."""
    if law not in CONTROL_LAWS:
        raise ConfigError(f"control law {law!r} is not one of {CONTROL_LAWS}")
    ts = cfg.timing.sample_time_s
    return PitchController(law=law, sample_time_s=ts,
                           dmpfc=design_dmpfc(cfg, tuning) if law == "dmpfc" else None,
                           compensator=design_compensator(cfg.compensator, ts)
                           if law == "compensator" else None)
