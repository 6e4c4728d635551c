"""The timing suite's criteria: figures of the software judged against the machine's floor.

Pure functions of measured figures (no processes, no clocks), so that they can
be tested on synthetic distributions. Each returns a `Criterion`. The floor is
what a bare loop on the same clock, CPU and SCHED_FIFO priority saw in the
same window (``flightsw.timing.sleep_floor``): whatever the host does to the
flight software it also does to the floor, so a criterion relative to it gives
the same verdict on a quiet machine and on a loaded one, and fails only on
what the software adds. The constants and their reasoning are in the README,
section "Timing qualification (`hil timing`)".
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

__all__ = [
    "Criterion", "PERIOD_P99_FLOOR_FACTOR", "PERIOD_P99_BUDGET_US", "EXEC_P99_BUDGET_US",
    "LATENCY_P99_BUDGET_US", "ROUND_TRIP_P99_BUDGET_US", "LOCKSTEP_RTF_MIN", "MIN_CYCLE_FRACTION",
    "percentiles_us", "judge_period_error", "judge_slips", "judge_exec_time", "judge_latency",
    "judge_round_trip", "judge_lockstep_rtf", "judge_cycles",
]

#: Period error p99 may be this many times the floor's p99 ...
PERIOD_P99_FLOOR_FACTOR = 2.0
#: ... plus this fixed budget, µs: the executive's own work per release (the
#: Python scheduler loop, the group dispatch), well under a tenth of T_s.
PERIOD_P99_BUDGET_US = 500.0
#: Control group execution time p99 budget, µs (the task takes ~50-300 µs here:
#: about 10 % of the 10 ms period), plus the floor's p99 for preemption.
EXEC_P99_BUDGET_US = 1000.0
#: Gyro frame received -> FIN_CMD sent, p99 budget, µs, plus the floor's p99
#: (the realtime scenario's own acceptance is 1 ms).
LATENCY_P99_BUDGET_US = 1000.0
#: The simulator's round trip (gyro frame sent -> FIN_CMD received, two bus
#: hops and both processes), p99 budget, µs, plus twice the floor's p99 (two
#: processes wake for it).
ROUND_TRIP_P99_BUDGET_US = 2000.0
#: Lockstep must run at least this much faster than real time (the design
#: studies fly hundreds of scenarios; ~13x on a quiet 2-core VM).
LOCKSTEP_RTF_MIN = 1.0
#: A measurement must have run at least this fraction of its release points.
MIN_CYCLE_FRACTION = 0.98


@dataclass(frozen=True)
class Criterion:
    """One verdict of the suite: a figure, its limit and whether it holds.

    Parameters
    ----------
    name : str
        Short id, e.g. ``period_error_p99``.
    phase : str
        ``quiet`` or ``stress``.
    passed : bool
    value : float
        The measured figure.
    limit : float
        Its limit, computed from the floor where the criterion is relative.
    unit : str
    rule : str
        The rule in words, with the constants.
    figures : dict
        Every figure the verdict used (the floor's included).
    """

    name: str
    phase: str
    passed: bool
    value: float
    limit: float
    unit: str
    rule: str
    figures: dict[str, Any] = field(default_factory=dict)

    def line(self) -> str:
        """One line for logs and the JUnit output.

        Returns
        -------
        str
            ``PASS period_error_p99 [quiet]: 123.4 us <= 600.0 us (rule)``.
        """
        verdict = "PASS" if self.passed else "FAIL"
        return (f"{verdict} {self.name} [{self.phase}]: {self.value:.6g} {self.unit} vs limit "
                f"{self.limit:.6g} {self.unit} ({self.rule})")

    def to_dict(self) -> dict[str, Any]:
        """JSON form.

        Returns
        -------
        dict
            The fields, as in the dataclass.
        """
        return {"name": self.name, "phase": self.phase, "passed": self.passed, "value": self.value,
                "limit": self.limit, "unit": self.unit, "rule": self.rule, "figures": self.figures}


def percentiles_us(values_ns) -> dict[str, float]:
    """Count, p50, p99, p99.9 and max of a sample in ns, as µs.

    Parameters
    ----------
    values_ns : array_like
        The sample, ns.

    Returns
    -------
    dict
        ``count`` and ``p50``, ``p99``, ``p999``, ``max`` in µs (0 for an empty sample).
    """
    import numpy as np

    v = np.asarray(values_ns, dtype=float)
    if v.size == 0:
        return {"count": 0, "p50": 0.0, "p99": 0.0, "p999": 0.0, "max": 0.0}
    p50, p99, p999 = np.percentile(v, [50, 99, 99.9]) / 1e3
    return {"count": int(v.size), "p50": float(p50), "p99": float(p99), "p999": float(p999),
            "max": float(v.max() / 1e3)}


def judge_period_error(phase: str, fsw_p99_us: float, floor_p99_us: float, *,
                       factor: float = PERIOD_P99_FLOOR_FACTOR,
                       budget_us: float = PERIOD_P99_BUDGET_US) -> Criterion:
    """Executive period error p99 <= factor x floor p99 + budget.

    Parameters
    ----------
    phase : str
    fsw_p99_us : float
        The flight software's control-group period error p99, µs.
    floor_p99_us : float
        The bare loop's p99 in the same window, µs.
    factor, budget_us : float
        The rule's constants.

    Returns
    -------
    Criterion
    """
    limit = factor * max(floor_p99_us, 0.0) + budget_us
    return Criterion("period_error_p99", phase, fsw_p99_us <= limit, fsw_p99_us, limit, "us",
                     f"p99 <= {factor:g} x floor p99 + {budget_us:g} us",
                     {"flightsw_p99_us": fsw_p99_us, "floor_p99_us": floor_p99_us})


def judge_slips(phase: str, fsw_slip_events: int, floor_stall_events: int) -> Criterion:
    """Slipped releases of the executive <= stalled releases of the floor in the same window.

    Counted as releases, not release points: one stall of the host that makes
    one loop skip a point and another only wake late is one event in each.

    Parameters
    ----------
    phase : str
    fsw_slip_events : int
        The executive's releases with points skipped before them or later than T_s/2.
    floor_stall_events : int
        The bare loop's releases with points skipped before them or later than T_s/4 (a
        stricter lateness, so a host stall that slips the software shows there first).

    Returns
    -------
    Criterion
    """
    return Criterion("cycle_slips", phase, fsw_slip_events <= floor_stall_events, float(fsw_slip_events),
                     float(floor_stall_events), "releases", "slipped releases <= stalled releases of the floor",
                     {"flightsw_slip_events": fsw_slip_events, "floor_stall_events": floor_stall_events})


def judge_exec_time(phase: str, exec_p99_us: float, floor_p99_us: float, *,
                    budget_us: float = EXEC_P99_BUDGET_US, name: str = "exec_time_p99") -> Criterion:
    """Execution time p99 <= budget + floor p99 (preemption the host imposes).

    Parameters
    ----------
    phase : str
    exec_p99_us : float
    floor_p99_us : float
    budget_us : float
    name : str
        ``exec_time_p99`` (the pitch loop, per cycle, per window) or
        ``group_exec_p99`` (the whole control group, the executive's figure).

    Returns
    -------
    Criterion
    """
    limit = budget_us + max(floor_p99_us, 0.0)
    return Criterion(name, phase, exec_p99_us <= limit, exec_p99_us, limit, "us",
                     f"p99 <= {budget_us:g} us + floor p99",
                     {"exec_p99_us": exec_p99_us, "floor_p99_us": floor_p99_us})


def judge_latency(phase: str, latency_p99_us: float, floor_p99_us: float, *,
                  budget_us: float = LATENCY_P99_BUDGET_US) -> Criterion:
    """Gyro frame -> FIN_CMD latency p99 <= budget + floor p99 (the wake-up the host gives).

    Parameters
    ----------
    phase : str
    latency_p99_us : float
    floor_p99_us : float
    budget_us : float

    Returns
    -------
    Criterion
    """
    limit = budget_us + max(floor_p99_us, 0.0)
    return Criterion("latency_p99", phase, latency_p99_us <= limit, latency_p99_us, limit, "us",
                     f"p99 <= {budget_us:g} us + floor p99",
                     {"latency_p99_us": latency_p99_us, "floor_p99_us": floor_p99_us})


def judge_round_trip(phase: str, round_trip_p99_us: float, floor_p99_us: float, *,
                     budget_us: float = ROUND_TRIP_P99_BUDGET_US) -> Criterion:
    """Simulator round trip p99 <= budget + 2 x floor p99 (two processes must wake).

    Parameters
    ----------
    phase : str
    round_trip_p99_us : float
    floor_p99_us : float
    budget_us : float

    Returns
    -------
    Criterion
    """
    limit = budget_us + 2.0 * max(floor_p99_us, 0.0)
    return Criterion("round_trip_p99", phase, round_trip_p99_us <= limit, round_trip_p99_us, limit, "us",
                     f"p99 <= {budget_us:g} us + 2 x floor p99",
                     {"round_trip_p99_us": round_trip_p99_us, "floor_p99_us": floor_p99_us})


def judge_lockstep_rtf(phase: str, rtf: float, *, minimum: float = LOCKSTEP_RTF_MIN) -> Criterion:
    """Lockstep real-time factor >= minimum.

    Parameters
    ----------
    phase : str
    rtf : float
        Simulated seconds per wall second of the simulator's loop.
    minimum : float

    Returns
    -------
    Criterion
    """
    return Criterion("lockstep_rtf", phase, rtf >= minimum, rtf, minimum, "x",
                     f"real-time factor >= {minimum:g}", {"real_time_factor": rtf})


def judge_cycles(name: str, phase: str, measured: int, expected: int, *,
                 fraction: float = MIN_CYCLE_FRACTION) -> Criterion:
    """A measurement ran (or counted as slipped) at least ``fraction`` of its release points.

    Parameters
    ----------
    name : str
        Which measurement, e.g. ``wall_cycles``.
    phase : str
    measured : int
        Cycles run plus cycles counted as slipped.
    expected : int
        Release points in the window (or gyro samples the simulator sent in it).
    fraction : float

    Returns
    -------
    Criterion
    """
    limit = float(int(fraction * expected))
    return Criterion(name, phase, measured >= limit, float(measured), limit, "cycles",
                     f">= {fraction:g} x {expected} expected", {"measured": measured, "expected": expected})
