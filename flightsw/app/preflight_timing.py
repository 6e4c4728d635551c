"""``flightsw preflight``'s ``timing.jitter``: the executive and the bare sleep loop, judged against the period.

The module docstring of `flightsw.app.preflight` says how it is measured and judged.
"""

from __future__ import annotations

import os
from typing import Any

from flightsw.app.preflight_result import FAIL, PASS, WARN, Check

__all__ = ["JITTER_WARN_FRACTION", "JITTER_FAIL_FRACTION", "judge_jitter", "check_jitter"]

#: The executive's p99 period error over the period above which timing WARNs / FAILs.
JITTER_WARN_FRACTION = 0.10
JITTER_FAIL_FRACTION = 0.50


def judge_jitter(executive: dict[str, float], bare: dict[str, float], period_s: float, policy: str) -> Check:
    """The ``timing.jitter`` verdict from the two loops' period errors.

    Parameters
    ----------
    executive, bare : dict
        ``p50``, ``p99``, ``max`` period error in µs, of the executive and of
        the bare sleep loop.
    period_s : float
        The period, s.
    policy : str
        The scheduling the loops ran with, for the detail.

    Returns
    -------
    Check
        WARN above `JITTER_WARN_FRACTION`, FAIL above `JITTER_FAIL_FRACTION` of
        the period for the executive's p99.
    """
    ratio = executive["p99"] / bare["p99"] if bare["p99"] > 0 else float("inf")
    detail = (f"period error executive p50/p99/max {executive['p50']:.0f}/{executive['p99']:.0f}/"
              f"{executive['max']:.0f} us, bare loop {bare['p50']:.0f}/{bare['p99']:.0f}/{bare['max']:.0f} us, "
              f"p99 ratio {ratio:.2f} ({policy})")
    period_us = period_s * 1e6
    fix = "rt.*, cpu.* and kernel.preempt_rt say what is missing; keep other load off the loop's CPU"
    if executive["p99"] > JITTER_FAIL_FRACTION * period_us:
        return Check("timing.jitter", FAIL, f"{detail}: p99 over {JITTER_FAIL_FRACTION:.0%} of the period", fix)
    if executive["p99"] > JITTER_WARN_FRACTION * period_us:
        return Check("timing.jitter", WARN, f"{detail}: p99 over {JITTER_WARN_FRACTION:.0%} of the period", fix)
    return Check("timing.jitter", PASS, detail)


def check_jitter(duration_s: float, period_s: float, spin_s: float, priority: int, cpus: list[int]) -> Check:
    """Measure the executive and the bare sleep loop, one after the other, in this thread.

    Parameters
    ----------
    duration_s : float
        Both together, s (half each).
    period_s : float
        The control period, s.
    spin_s : float
        ``[clock].spin_s``, for both loops.
    priority : int
        SCHED_FIFO priority (0: none), applied where permitted.
    cpus : list of int
        CPUs to pin to ([] = as is).

    Returns
    -------
    Check
        `judge_jitter`'s verdict. The thread's policy and affinity are put back.
    """
    from flightsw.timing import sleep_floor
    from flightsw.timing.clocks import WallClock
    from flightsw.timing.executive import Executive, RateGroup
    from flightsw.timing.realtime import apply_realtime

    saved_policy = os.sched_getscheduler(0)
    saved_param = os.sched_getparam(0)
    saved_cpus = os.sched_getaffinity(0)
    try:
        try:
            lines = apply_realtime(priority or None, list(cpus) or None, False)
        except ValueError as exc:  # a CPU this machine lacks (cpu.isolated says so too)
            return Check("timing.jitter", FAIL, f"[realtime] cannot be applied: {exc}",
                         "correct [realtime].cpu_affinity")
        policy = "; ".join(line for line in lines[:2])

        def trivial(info: Any) -> None:
            pass

        group = RateGroup("control", 1, [trivial])
        Executive(WallClock(period_s, spin_s), [group]).run(duration_s=duration_s / 2)
        summary = group.period_error.summary()
        bare = sleep_floor.measure(duration_s / 2, period_s, 0, spin_s)
    finally:
        try:
            os.sched_setscheduler(0, saved_policy, saved_param)
        except OSError:
            pass
        os.sched_setaffinity(0, saved_cpus)
    if not summary["count"] or not bare.cycles:
        return Check("timing.jitter", WARN, f"too short to measure ({duration_s:g} s)", "use a longer --jitter-s")
    return judge_jitter({k: summary[k] for k in ("p50", "p99", "max")},
                        {"p50": bare.p50_us, "p99": bare.p99_us, "max": bare.max_us}, period_s, policy)
