"""The machine's own floor: the executive's wall clock with no work to do.

A timing figure of the flight software means something only next to what
the machine itself gives, measured in the same window: `measure` runs the
same `flightsw.timing.clocks.WallClock` the executive runs (absolute deadlines on
CLOCK_MONOTONIC, the same spin, no catch-up), at the same period and
SCHED_FIFO priority, and counts its slips the way the executive does
(release points skipped, plus releases later than half a period). What the
flight software shows beyond that is its own.

Run beside a flight-software process (tests, benchmarks, the timing suite)::

    python -m flightsw.timing.sleep_floor --duration 30 --priority 80 --json
"""

from __future__ import annotations

import argparse
import array
import json
import os
import sys
import time
from typing import NamedTuple

from flightsw.timing.clocks import CycleInfo, WallClock
from flightsw.timing.stats import percentile_sorted


class FloorResult(NamedTuple):
    """What a bare loop saw: its period error (µs) and slips."""

    cycles: int
    slips: int
    stalls: int   # release points skipped plus releases later than a quarter period
    long_stalls: int  # releases later than five periods (what a gyro watchdog would notice)
    p50_us: float
    p99_us: float
    p999_us: float
    max_us: float
    policy: str  # "SCHED_FIFO 80" or why not


def measure(duration_s: float, period_s: float = 0.01, priority: int = 0,
            spin_s: float = 0.0, samples: list[tuple[int, int, int]] | None = None,
            align_ns: int | None = None) -> FloorResult:
    """Run the bare wall-clock loop for ``duration_s`` in this thread.

    Parameters
    ----------
    duration_s : float
        How long to measure.
    period_s : float, default 0.01
        The executive's period (the paper's T_s).
    priority : int, default 0
        SCHED_FIFO priority to take for the measurement (0: stay as is);
        refused (no permission) is reported in ``policy``, not raised.
    spin_s : float, default 0
        The clock's busy-spin before each deadline. No spin by default: a
        floor on the flight software's CPU must not hold it while the flight
        software's own deadline is due.
    samples : list, optional
        Gets ``(release_ns, period_error_ns, slips_before)`` of every release,
        in order (CLOCK_MONOTONIC; for distributions over a chosen window and
        plots: the timing suite, ``hil timing``).
    align_ns : int, optional
        Put the loop's release grid on ``align_ns + k * period`` (CLOCK_MONOTONIC):
        just after the flight software's own releases, so that a stall of the
        host that makes the software late is sure to make the floor late too.

    Returns
    -------
    FloorResult
        Cycles, slips, stalls, period-error percentiles (µs) and the policy got.
    """
    policy = "SCHED_OTHER"
    if priority:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
            policy = f"SCHED_FIFO {priority}"
        except OSError as exc:
            policy = f"SCHED_OTHER (SCHED_FIFO {priority} refused: {exc.strerror})"
    clock = WallClock(period_s, spin_s)
    info = CycleInfo()
    half_ns, quarter_ns, five_ns = clock.period_ns // 2, clock.period_ns // 4, clock.period_ns * 5
    errors = []
    slips = stalls = long_stalls = 0
    previous_long = False
    clock.start()
    if align_ns is not None:  # the first release (the origin) on the next point of that grid
        now_ns = time.monotonic_ns()
        first_ns = align_ns + -(-(now_ns - align_ns) // clock.period_ns) * clock.period_ns
        time.sleep(max(0, first_ns - now_ns - 2_000_000) / 1e9)
        while time.monotonic_ns() < first_ns:  # the clock's t0 is the first wait's "now": spin onto it
            pass
    clock.wait(info)  # release 0: the origin
    last = round(duration_s / period_s)
    while info.index < last:
        clock.wait(info)
        errors.append(info.period_error_ns)
        if samples is not None:
            samples.append((info.release_ns, info.period_error_ns, info.slips_before))
        slips += info.slips_before + (info.period_error_ns > half_ns)
        stalls += info.slips_before + (info.period_error_ns > quarter_ns)
        # A stall shows as lateness on waking, then (no catch-up) as points skipped:
        # one stall, counted once.
        long = info.period_error_ns > five_ns or info.slips_before >= 5
        long_stalls += long and not previous_long
        previous_long = info.period_error_ns > five_ns
    errors.sort()
    if not errors:
        return FloorResult(0, slips, stalls, long_stalls, 0.0, 0.0, 0.0, 0.0, policy)
    return FloorResult(len(errors), slips, stalls, long_stalls, percentile_sorted(errors, 50) / 1e3,
                       percentile_sorted(errors, 99) / 1e3, percentile_sorted(errors, 99.9) / 1e3,
                       errors[-1] / 1e3, policy)


def main(argv: list[str] | None = None) -> int:
    """``python -m flightsw.timing.sleep_floor``: measure and print one line (or JSON).

    Parameters
    ----------
    argv : list of str, optional
        The arguments; default ``sys.argv[1:]``.

    Returns
    -------
    int
        The exit status, 0.
    """
    p = argparse.ArgumentParser(description="A bare wall-clock loop at the executive's period "
                                            "and priority: the machine's own timing floor.")
    p.add_argument("--duration", type=float, required=True, help="seconds to measure")
    p.add_argument("--period", type=float, default=0.01, help="seconds (default 0.01)")
    p.add_argument("--priority", type=int, default=0, help="SCHED_FIFO priority (0: none)")
    p.add_argument("--cpu", type=int, action="append", help="pin to this CPU (repeatable)")
    p.add_argument("--spin", type=float, default=0.0, help="busy-spin before each deadline, s")
    p.add_argument("--json", action="store_true", help="one JSON object instead of a line")
    p.add_argument("--align-ns", type=int, metavar="NS",
                   help="release grid on NS + k x period (CLOCK_MONOTONIC ns), e.g. just after another loop's")
    p.add_argument("--samples", metavar="FILE",
                   help="also write every release to FILE: little-endian int64 triples "
                        "(release ns CLOCK_MONOTONIC, period error ns, release points skipped before it)")
    args = p.parse_args(argv)
    if args.duration <= 0 or args.period <= 0 or not 0 <= args.priority <= 99 \
            or not 0 <= args.spin < args.period:
        p.error("--duration and --period must be > 0, --priority in 0..99, --spin in [0, period)")
    if args.cpu:
        os.sched_setaffinity(0, args.cpu)
    samples: list[tuple[int, int, int]] | None = [] if args.samples else None
    result = measure(args.duration, args.period, args.priority, args.spin, samples, args.align_ns)
    if samples is not None:
        values = array.array("q", [v for row in samples for v in row])
        if sys.byteorder != "little":
            values.byteswap()
        with open(args.samples, "wb") as f:
            values.tofile(f)
    if args.json:
        print(json.dumps(result._asdict()))
    else:
        print(f"{result.cycles} cycles, {result.slips} slips, {result.stalls} stalls, "
              f"period error p50 {result.p50_us:.1f} "
              f"p99 {result.p99_us:.1f} p99.9 {result.p999_us:.1f} max {result.max_us:.1f} us "
              f"({result.policy})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
