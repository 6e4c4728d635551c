#!/usr/bin/env python3
"""Benchmark: what the fault-injection knob ([debug].stall_control_after_s) costs when off.

Builds the flight software three times on a virtual bus, no log, and times
its control group the way the executive does (every task of the group, one
cycle, ``time.monotonic_ns`` around it):

* ``absent``: the shipped flight config, no [debug] override;
* ``off``: ``[debug].stall_control_after_s = 0`` set explicitly (``hil timing``
  without ``--inject-regression``);
* ``wired, idle``: the knob set but far in the future (1e6 s), so the
  `flightsw.app.debug_stall.ControlStall` task is in the group and returns at
  once: what the knob would cost if it were wired when off.

The variants run in the same process, interleaved in blocks (a rotating
order), so host noise falls on all of them alike. Prints a table of median
and p99 per cycle, µs, and the number of tasks in each control group.

    python tools/bench_stall_knob.py [--cycles N] [--blocks B]
"""

from __future__ import annotations

import argparse
import platform
import statistics
import time

VARIANTS = (
    ("absent", {}),
    ("off (stall_control_after_s = 0)", {"debug": {"stall_control_after_s": 0.0}}),
    ("wired, idle (after_s = 1e6)", {"debug": {"stall_control_after_s": 1e6, "stall_cycle_s": 0.004}}),
)


def build(name: str, overrides: dict):
    """The flight software of one variant, on its own virtual bus channel, with no flight log.

    Parameters
    ----------
    name : str
        Variant name (its bus channel is derived from it).
    overrides : dict
        Config overrides on top of the shipped flight.toml.

    Returns
    -------
    FlightSoftware
    """
    from flightsw.app.config import load_flight
    from flightsw.app.topology import build_flight_software

    channel = "bench-stall-" + "".join(c for c in name if c.isalnum())
    cfg = load_flight(overrides={"bus": {"interface": "virtual", "channel": channel}, "log": {"path": ""},
                                 **overrides})
    return build_flight_software(cfg)


def time_block(tasks, info, cycles: int, out: list[int]) -> None:
    """Run the control group's tasks ``cycles`` times, appending each cycle's time (ns) to ``out``.

    Parameters
    ----------
    tasks : list of callable
        The control group's tasks.
    info : CycleInfo
        Reused release info, advanced each cycle as a clock would.
    cycles : int
    out : list of int
    """
    mono = time.monotonic_ns
    for _ in range(cycles):
        info.index += 1
        info.release_ns = info.scheduled_ns = mono()
        start = mono()
        for task in tasks:
            task(info)
        out.append(mono() - start)


def percentile(sorted_values: list[int], q: float) -> float:
    """Nearest-rank percentile of a sorted list.

    Parameters
    ----------
    sorted_values : list of int
    q : float
        In [0, 100].

    Returns
    -------
    float
    """
    k = min(len(sorted_values) - 1, max(0, round(q / 100 * (len(sorted_values) - 1))))
    return float(sorted_values[k])


def main() -> int:
    """Run the benchmark and print the table.

    Returns
    -------
    int
        0.
    """
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--cycles", type=int, default=2000, help="cycles per block (default 2000)")
    p.add_argument("--blocks", type=int, default=15, help="blocks per variant, interleaved (default 15)")
    args = p.parse_args()
    from flightsw.app.debug_stall import ControlStall
    from flightsw.timing.clocks import CycleInfo

    systems = [(label, build(label, ov)) for label, ov in VARIANTS]
    try:
        groups = [(label, next(g for g in fs.executive.groups if g.name == "control").tasks) for label, fs in systems]
        samples: dict[str, list[int]] = {label: [] for label, _ in groups}
        info = CycleInfo()
        for _, tasks in groups:  # warm-up: first calls, caches
            time_block(tasks, info, 200, [])
        for b in range(args.blocks):
            order = groups[b % len(groups):] + groups[:b % len(groups)]
            for label, tasks in order:
                time_block(tasks, info, args.cycles, samples[label])
    finally:
        for _, fs in systems:
            fs.close()
    print(f"control group per cycle, {args.blocks} x {args.cycles} cycles per variant, interleaved "
          f"({platform.python_implementation()} {platform.python_version()}, {platform.machine()})")
    print(f"{'variant':34s} {'tasks':>5s} {'ControlStall':>12s} {'median us':>10s} {'p99 us':>8s} {'mean us':>8s}")
    base = None
    for label, tasks in groups:
        v = sorted(samples[label])
        med, p99 = percentile(v, 50) / 1e3, percentile(v, 99) / 1e3
        base = base if base is not None else (med, p99)
        stall = sum(isinstance(t, ControlStall) for t in tasks)
        print(f"{label:34s} {len(tasks):5d} {stall:12d} {med:10.2f} {p99:8.2f} {statistics.fmean(v) / 1e3:8.2f}"
              f"   (median {med - base[0]:+.2f}, p99 {p99 - base[1]:+.2f} vs absent)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
