"""A scenario's acceptance: the [acceptance] table and the judging of a run's figures against it.

Each criterion of :class:`AcceptanceSection` names a figure of the run's
summary (``hil run``'s summary.json, :mod:`hil.scoring`) and how it is
compared; :func:`evaluate_acceptance` gives one verdict row per criterion set.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from flightsw.base.schema import spec

__all__ = ["AcceptanceSection", "evaluate_acceptance"]


@dataclass(frozen=True)
class AcceptanceSection:
    """[acceptance]: each criterion given is checked; a failing one makes ``hil run`` exit 1.

    Step-response figures are those of :func:`hil.metrics.step_metrics` on the
    simulator's truth (1 kHz body pitch and rate) for the first step of the
    reference schedule.
    """

    settling_time_s_max: float | None = spec(gt=0.0, default=None)
    overshoot_pct_max: float | None = spec(ge=0.0, default=None)
    vibration_index_max: float | None = spec(gt=0.0, default=None)
    #: A lower bound: the run must ring at least this much (a controller shown to fail).
    vibration_index_min: float | None = spec(ge=0.0, default=None)
    final_error_rad_max: float | None = spec(gt=0.0, default=None)
    must_be_stable: bool | None = spec(default=None)
    #: The run must NOT be stable (the paper's compensator at +40 %).
    must_be_unstable: bool | None = spec(default=None)
    missed_cycles_max: int | None = spec(ge=0, default=None, doc="missed cycles (samples not answered by a FIN_CMD "
                                                                 "in time), at most")
    cycle_slips_max: int | None = spec(ge=0, default=None, doc="cycle slips of the flight software's executive "
                                                               "(and, in real time, the simulator's), at most")
    latency_p99_ms_max: float | None = spec(gt=0.0, default=None, doc="gyro frame to FIN_CMD latency p99, ms, at most")
    fin_limit_hits_max: int | None = spec(ge=0, default=None, doc="control cycles whose command exceeded the fin "
                                                                  "limit, at most")
    #: The flight software must have entered failsafe at least this often (fault scenarios).
    failsafe_entries_min: int | None = spec(ge=0, default=None)
    failsafe_entries_max: int | None = spec(ge=0, default=None, doc="failsafe entries, at most")
    #: Gyro samples used that the simulated gyro never sent (garbage that reached the integrator).
    foreign_samples_used_max: int | None = spec(ge=0, default=None)
    #: Largest |theta - reference| of the truth from the fault's start on.
    pitch_error_rad_max: float | None = spec(gt=0.0, default=None)
    #: From the fault's start to its detection: the first failsafe cycle, or for a fin-servo fault
    #: the actuator monitor's first report.
    time_to_detect_s_max: float | None = spec(gt=0.0, default=None)
    #: The flight software's actuator monitor must have reported at least this many losses (a fin
    #: not following its commands, FIN_POS gone).
    actuator_reports_min: int | None = spec(ge=0, default=None)
    #: Samples the simulated gyro sent faulty (stuck, biased, delayed) that the flight software
    #: used after it detected the fault: a command computed from a frame it should have rejected.
    faulty_samples_used_after_detect_max: int | None = spec(ge=0, default=None)
    #: Mode of the flight software at the end of the run (BOOT, STANDBY, ACTIVE, FAILSAFE).
    final_mode: str | None = spec(choices=("BOOT", "STANDBY", "ACTIVE", "FAILSAFE", None), default=None)
    #: The worst CAN bus health the flight software judged during the run (OK, DEGRADED, FAULT).
    bus_worst_status: str | None = spec(choices=("OK", "DEGRADED", "FAULT", None), default=None)


#: criterion -> (measured key in the run summary, comparison, text)
_CRITERIA = {
    "settling_time_s_max": ("settling_time_s", "max"),
    "overshoot_pct_max": ("overshoot_pct", "max"),
    "vibration_index_max": ("vibration_index", "max"),
    "vibration_index_min": ("vibration_index", "min"),
    "final_error_rad_max": ("abs_final_error_rad", "max"),
    "must_be_stable": ("stable", "is_true"),
    "must_be_unstable": ("stable", "is_false"),
    "missed_cycles_max": ("missed_cycles", "max"),
    "cycle_slips_max": ("cycle_slips", "max"),
    "latency_p99_ms_max": ("latency_p99_ms", "max"),
    "fin_limit_hits_max": ("fin_limit_hits", "max"),
    "failsafe_entries_min": ("failsafe_entries", "min"),
    "failsafe_entries_max": ("failsafe_entries", "max"),
    "foreign_samples_used_max": ("foreign_samples_used", "max"),
    "pitch_error_rad_max": ("worst_pitch_error_rad", "max"),
    "time_to_detect_s_max": ("time_to_detect_s", "max"),
    "actuator_reports_min": ("actuator_reports", "min"),
    "faulty_samples_used_after_detect_max": ("faulty_samples_used_after_detect", "max"),
    "final_mode": ("final_mode", "equal"),
    "bus_worst_status": ("bus_worst_status", "equal"),
}


def evaluate_acceptance(acceptance: AcceptanceSection, measured: Mapping[str, Any]) -> list[dict[str, Any]]:
    """Check every criterion given against the run's figures.

    Parameters
    ----------
    acceptance : AcceptanceSection
        The scenario's [acceptance] criteria (None: not judged).
    measured : Mapping
        The run's figures, by the keys of the run summary.

    Returns
    -------
    list of dict
        ``{"criterion", "limit", "measured", "pass"}`` per criterion set; a
        figure the run could not produce (None, e.g. no step) fails.
    """
    results = []
    for name, (key, how) in _CRITERIA.items():
        limit = getattr(acceptance, name)
        if limit is None or (how in ("is_true", "is_false") and limit is False):
            continue
        value = measured.get(key)
        if value is None:
            ok = False
        elif how == "max":
            ok = value <= limit
        elif how == "min":
            ok = value >= limit
        elif how == "is_true":
            ok = bool(value)
        elif how == "is_false":
            ok = not value
        else:
            ok = value == limit
        results.append({"criterion": name, "limit": limit, "measured": value, "pass": bool(ok)})
    return results
