"""The control layer's config sections: [control], [modes], [reference].

Each key is declared once, here, with its bounds and its meaning (``doc``); the
MAVLink parameters that override them (:mod:`flightsw.ground.params`) take
their bounds from these specs.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from flightsw.base.icd import FIN_CMD_LIMIT_RAD
from flightsw.base.schema import ConfigError, spec

#: The control laws the flight software flies: the paper's DMPFC and its
#: reference compensator (Eq. 29-30). Their order is CTRL_LAW's numbering.
CONTROL_LAWS = ("dmpfc", "compensator")
#: Largest |pitch reference| a schedule or the ground may ask for.
PITCH_REFERENCE_LIMIT_RAD = 1.5


@dataclass(frozen=True)
class ControlSection:
    """[control]: which law flies and how far a fin may deflect.

    References
    ----------
    I. Škrjanc, A Decomposed-model Predictive Functional Control Approach to Air-vehicle
    Pitch-angle Control, 2006: Eq. 24-25 (DMPFC and its constraint), Eq. 29-30 (compensator).
    """

    law: str = spec(choices=CONTROL_LAWS,
                    doc="control law flown: dmpfc (the paper's DMPFC, Eq. 24-25) or compensator "
                        "(its reference compensator, Eq. 29-30)")
    fin_limit_rad: float = spec(gt=0.0, le=FIN_CMD_LIMIT_RAD,
                                doc="per-fin deflection limit, rad, and the law's constraint u_max (Eq. 25): "
                                    "the paper flies 0.05 rad; no more than FIN_CMD can carry")


@dataclass(frozen=True)
class ModesSection:
    """[modes]: when the mode machine (:mod:`flightsw.control.modes`) closes and opens the loop."""

    auto_arm: bool = spec(default=True,
                          doc="true: arm at start, so control closes once the gyro stream is good; "
                              "false: wait for an arm command from the ground station")
    good_samples_to_activate: int = spec(ge=1, le=100000, default=10,
                                         doc="good gyro samples in a row before control closes "
                                             "(standby or failsafe -> active)")
    missed_cycles_to_failsafe: int = spec(ge=1, le=100000, default=5,
                                          doc="control cycles in a row without a good gyro sample "
                                              "before failsafe (fins neutral)")


@dataclass(frozen=True)
class ActuatorMonitorSection:
    """[actuator_monitor]: FIN_POS against the servo model (:mod:`flightsw.control.actuator_monitor`)."""

    enabled: bool = spec(default=True, doc="watch the fins where the transport reports their positions (FIN_POS)")
    tolerance_rad: float = spec(gt=0.0, le=0.5, default=0.003,
                                doc="largest residual of a following fin against the servo model, rad "
                                    "(the nominal lockstep run's is 1e-19)")
    persistence_cycles: int = spec(ge=1, le=10000, default=5,
                                   doc="FIN_POS in a row outside (inside) the tolerance before a fin is "
                                       "reported not following (following again)")
    max_delay_periods: int = spec(ge=0, le=20, default=3,
                                  doc="command delays the residual allows, 0 .. this many sample periods "
                                      "(T_d, bus latency, a FIN_POS seen one cycle late)")
    fin_pos_timeout_cycles: int = spec(ge=1, le=100000, default=10,
                                       doc="control cycles without a new FIN_POS (100 Hz) before it is "
                                           "reported lost")
    recover_motion_rad: float = spec(ge=0.0, le=0.5, default=0.0002,
                                     doc="how far a reported fin must have moved before it can be cleared, rad "
                                         "(two FIN_POS quanta)")


@dataclass(frozen=True)
class ReferenceSection:
    """[reference]: the pitch reference w(k) the flight follows unless the ground sets one.

    The schedule is checked by :func:`parse_schedule` (the flight config does
    so before the section is built).
    """

    schedule: list[list[float]] = spec(default=[[0.0, 0.0]],
                                       doc="pitch reference steps [time_s, pitch_rad]: times from 0 s "
                                           "increasing, flight time counted from the first gyro sample, "
                                           f"|pitch| <= {PITCH_REFERENCE_LIMIT_RAD} rad")


def parse_schedule(raw: Any, where: str) -> tuple[tuple[float, float], ...]:
    """Check a ``[reference].schedule`` value and return it as ``(time_s, pitch_rad)`` pairs.

    Parameters
    ----------
    raw : object
        The TOML value: a non-empty list of ``[time_s, pitch_rad]`` pairs.
    where : str
        Prefix of error messages (file and key).

    Returns
    -------
    tuple of (float, float)
        The steps, times in s (>= 0, strictly increasing), pitch in rad
        (``|pitch| <= PITCH_REFERENCE_LIMIT_RAD``).

    Raises
    ------
    ConfigError
        On anything else; the message names the offending entry.
    """
    if not isinstance(raw, list) or not raw:
        raise ConfigError(f"{where}: expected a non-empty list of [time_s, pitch_rad] pairs")
    out: list[tuple[float, float]] = []
    for i, item in enumerate(raw):
        if (not isinstance(item, list) or len(item) != 2
                or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in item)):
            raise ConfigError(f"{where}[{i}]: expected [time_s, pitch_rad], got {item!r}")
        t, p = float(item[0]), float(item[1])
        if not (t == t and p == p) or t < 0.0 or abs(p) > PITCH_REFERENCE_LIMIT_RAD:
            raise ConfigError(f"{where}[{i}]: time must be >= 0 and |pitch| <= {PITCH_REFERENCE_LIMIT_RAD} rad, "
                              f"got {item!r}")
        if out and t <= out[-1][0]:
            raise ConfigError(f"{where}[{i}]: times must increase, {t} after {out[-1][0]}")
        out.append((t, p))
    return tuple(out)


def reference_at(schedule: Sequence[Sequence[float]], time_s: float) -> float:
    """The scheduled pitch reference w at ``time_s``: the last step at or before it.

    Parameters
    ----------
    schedule : sequence of (time_s, pitch_rad)
        Steps in increasing time.
    time_s : float
        Flight time, s.

    Returns
    -------
    float
        The reference, rad; 0 before the first step.
    """
    value = 0.0
    for t, p in schedule:
        if t <= time_s:
            value = p
        else:
            break
    return value
