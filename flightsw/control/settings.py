"""The control layer's config sections: [control], [modes], [reference].

Each key is declared once, here, with its bounds; the MAVLink parameters that
override them (:mod:`flightsw.ground.params`) take their bounds from these specs.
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
    law: str = spec(choices=CONTROL_LAWS)
    fin_limit_rad: float = spec(gt=0.0, le=FIN_CMD_LIMIT_RAD)  # what FIN_CMD can carry


@dataclass(frozen=True)
class ModesSection:
    auto_arm: bool = spec(default=True)
    good_samples_to_activate: int = spec(ge=1, le=100000, default=10)
    missed_cycles_to_failsafe: int = spec(ge=1, le=100000, default=5)


@dataclass(frozen=True)
class ReferenceSection:
    schedule: list[list[float]] = spec(default=[[0.0, 0.0]])


def parse_schedule(raw: Any, where: str) -> tuple[tuple[float, float], ...]:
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
    """The scheduled pitch reference at ``time_s`` (last step at or before it)."""
    value = 0.0
    for t, p in schedule:
        if t <= time_s:
            value = p
        else:
            break
    return value
