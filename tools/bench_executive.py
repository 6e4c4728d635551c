"""Benchmark the executive's wall-clock release jitter against cyclictest.

Runs the flight software's `Executive` on a `WallClock` at 10 ms with a
trivial control group for ``--duration`` seconds and prints period-error
percentiles (p50, p99, p99.9, max). If ``cyclictest`` (Debian package
rt-tests: ``apt-get install rt-tests``) is on PATH, it is run in the same
invocation at the same period and priority, and its wake-up latency is shown
in the same table with the ratio executive / cyclictest.

Both measure the same quantity: actual release minus scheduled release on an
absolute CLOCK_MONOTONIC grid (cyclictest sleeps with clock_nanosleep
TIMER_ABSTIME; rt-tests before 2.0 needed -n for that, added when required).
cyclictest is C with no spin, so it shows what the kernel and machine allow;
the executive adds Python's overhead and removes most wake-up latency by
busy-spinning the last ``--spin-us``.

By default the two run one after the other (cyclictest first), not at the
same time: at the same SCHED_FIFO priority on a 2-core machine each would
delay the other's wake-ups (the executive's spin holds a CPU that cyclictest
may want), so a concurrent run measures their interference. ``--concurrent``
runs them together anyway, to see both under identical background load.

Example::

    python tools/bench_executive.py --duration 60 --priority 80 --cpu 1
"""

from __future__ import annotations

import argparse
import logging
import os
import re
import shutil
import subprocess
import sys

from flightsw.timing.clocks import WallClock
from flightsw.timing.executive import Executive, RateGroup
from flightsw.timing.realtime import apply_realtime
from flightsw.timing.stats import TimingStats

PERIOD_S = 0.01  # the paper's sampling time T_s = 10 ms
HISTOGRAM_US = 2000


def parse_cyclictest_histogram(text: str) -> dict:
    """Latency summary (µs) from ``cyclictest -q -h N`` output of one thread.

    Percentiles are nearest-rank on the 1 µs histogram buckets; a percentile
    that falls in the overflow (>= N µs) is returned as ``inf``.

    Returns
    -------
    dict
        count, p50, p99, p999, max, min (µs).
    """
    buckets = []
    for line in text.splitlines():
        match = re.match(r"^(\d+)\s+(\d+)", line)
        if match:
            buckets.append((int(match.group(1)), int(match.group(2))))
    overflows = _hash_field(text, "Histogram Overflows") or 0
    total = sum(n for _, n in buckets) + overflows
    if total == 0:
        raise ValueError("no histogram samples in cyclictest output")

    def nearest_rank(percent: float) -> float:
        rank = max(1, -(-total * percent // 100))  # ceil
        seen = 0
        for latency_us, n in buckets:
            seen += n
            if seen >= rank:
                return float(latency_us)
        return float("inf")

    return dict(
        count=total,
        p50=nearest_rank(50),
        p99=nearest_rank(99),
        p999=nearest_rank(99.9),
        max=float(_hash_field(text, "Max Latencies") or 0),
        min=float(_hash_field(text, "Min Latencies") or 0),
    )


def _hash_field(text: str, name: str):
    match = re.search(rf"^# {name}:\s*(\d+)", text, re.MULTILINE)
    return int(match.group(1)) if match else None


def _cyclictest_needs_nanosleep_flag() -> bool:
    # rt-tests < 2.0 used POSIX timers unless given -n; 2.x always uses
    # clock_nanosleep and rejects -n.
    result = subprocess.run(["cyclictest", "--help"], capture_output=True, text=True)
    return "--nanosleep" in result.stdout + result.stderr


def cyclictest_command(cycles: int, priority: int | None, cpu: int | None) -> list[str]:
    """cyclictest command line for `cycles` loops at the bench period."""
    command = ["cyclictest", "-q", "-m"]
    if _cyclictest_needs_nanosleep_flag():
        command.append("-n")
    command += [
        "-p", str(priority or 0),
        "-i", str(round(PERIOD_S * 1e6)),
        "-l", str(cycles),
        "-h", str(HISTOGRAM_US),
    ]
    if cpu is not None:
        command += ["-a", str(cpu)]
    return command


def run_executive(duration_s: float, spin_us: float) -> tuple[Executive, TimingStats]:
    """Run the bench executive; return it and the clock-level release lateness."""
    release_late = TimingStats()
    accumulator = [0.0]

    def control_step(info):
        # Stand-in for read gyro -> control step -> mix: a few multiply-adds.
        accumulator[0] = 0.99 * accumulator[0] + 0.01 * info.index
        release_late.add(info.late_ns)

    executive = Executive(WallClock(PERIOD_S, spin_s=spin_us * 1e-6), [RateGroup("control", 1, [control_step])])
    executive.run(duration_s=duration_s)
    return executive, release_late


def _row(label: str, summary: dict | None) -> str:
    if summary is None:
        return f"{label:<34} {'-':>8}"
    cells = " ".join(_cell(summary[key]) for key in ("p50", "p99", "p999", "max"))
    return f"{label:<34} {summary['count']:>8} {cells}"


def _cell(value) -> str:
    if value is None:
        return f"{'-':>9}"
    if value == float("inf"):
        return f"{'>' + str(HISTOGRAM_US):>9}"
    return f"{value:>9.1f}"


def _ratio_row(ours: dict, theirs: dict) -> str:
    cells = []
    for key in ("p50", "p99", "p999", "max"):
        a, b = ours[key], theirs[key]
        cells.append(f"{a / b:>9.2f}" if b not in (0, float("inf")) else f"{'-':>9}")
    return f"{'ratio executive / cyclictest':<34} {'':>8} " + " ".join(cells)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--duration", type=float, default=60.0, help="seconds per measurement (default 60)")
    parser.add_argument("--priority", type=int, default=80,
                        help="SCHED_FIFO priority 1..99 for both (default 80); 0 = SCHED_OTHER")
    parser.add_argument("--spin-us", type=float, default=200.0, help="WallClock busy-spin before deadline (µs)")
    parser.add_argument("--cpu", type=int, default=None, help="pin both to this CPU")
    parser.add_argument("--concurrent", action="store_true",
                        help="run cyclictest at the same time instead of before (they interfere)")
    args = parser.parse_args(argv)
    if args.duration <= 0:
        parser.error("--duration must be > 0")
    if not 0 <= args.priority <= 99:
        parser.error("--priority must be in 0..99")
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")

    cycles = max(1, round(args.duration / PERIOD_S))
    cyclictest = shutil.which("cyclictest")
    cyclic_summary = None
    cyclic_note = "cyclictest not installed (install: apt-get install rt-tests); executive only"
    process = None
    if cyclictest:
        command = cyclictest_command(cycles, args.priority, args.cpu)
        cyclic_note = " ".join(command) + (" (concurrent)" if args.concurrent else " (before the executive)")
        print(f"running {cyclic_note} ...", flush=True)
        process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        if not args.concurrent:
            cyclic_summary = _collect(process)
            process = None

    priority = args.priority or None
    for line in apply_realtime(priority, None if args.cpu is None else [args.cpu], lock_memory=True):
        print(f"realtime: {line}")
    print(f"running executive for {args.duration:g} s at {PERIOD_S * 1e3:g} ms, spin {args.spin_us:g} µs ...",
          flush=True)
    executive, release_late = run_executive(args.duration, args.spin_us)
    if process is not None:
        cyclic_summary = _collect(process)

    print()
    print(executive.format_table())
    print()
    print(f"period error, µs (actual - scheduled release), pid {os.getpid()}")
    print(f"{'source':<34} {'count':>8} {'p50':>9} {'p99':>9} {'p99.9':>9} {'max':>9}")
    control = executive.groups[0].period_error.summary()
    print(_row("executive control group start", control))
    print(_row("executive release (clock late_ns)", release_late.summary()))
    print(_row("cyclictest", cyclic_summary))
    if cyclic_summary is not None:
        print(_ratio_row(control, cyclic_summary))
    print(f"cyclictest: {cyclic_note}")
    print("executive percentiles interpolate ns samples; cyclictest's are nearest-rank on 1 µs buckets")
    return 0


def _collect(process: subprocess.Popen) -> dict | None:
    stdout, stderr = process.communicate()
    if process.returncode != 0:
        print(f"cyclictest failed (exit {process.returncode}): {stderr.strip()}", file=sys.stderr)
        return None
    try:
        return parse_cyclictest_histogram(stdout)
    except ValueError as exc:
        print(f"cyclictest output not understood: {exc}", file=sys.stderr)
        return None


if __name__ == "__main__":
    sys.exit(main())
