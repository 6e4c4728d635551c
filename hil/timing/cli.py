"""Timing qualification of the flight software on this machine, judged against its own floor.

Each phase (``quiet``, then ``stress`` under stress-ng or the suite's own CPU
and memory hogs) runs side by side, in one window:

* ``flightsw run --clock wall`` (SCHED_FIFO where permitted, pinned to the
  last CPU): the executive's period error and the control group's execution
  time, per cycle from its flight log;
* ``hil run realtime_nominal`` (the gyro-triggered clock, simulator over the
  real bus): gyro frame -> FIN_CMD latency per cycle and the simulator's
  round trip per sample;
* the floor: ``python -m flightsw.timing.sleep_floor`` (a bare loop on the
  same clock, CPU and priority) always, and ``cyclictest`` at the same period
  and priority where installed;

and ``hil run nominal`` in lockstep for its real-time factor, inside the
stress window (SCHED_OTHER, off the executive's CPU: more load), and in the
full suite once more after the windows, without load. Criteria
(hil.timing.criteria) are ratios or budgets against the floor of the same
window. Reports in the output directory: junit.xml, timing.json, summary.md
and PNG plots. ``--target`` leaves out the simulator and the namespace: the
executive and the floor only, as on the flight computer, at the flight
config's own SCHED_FIFO priority and CPU (``--config FILE``, default the
shipped one) on a virtual bus (``--config-bus``: the config's own). The suite's
own form runs the executive at `PRIORITY` (89), above the flight software of
other jobs on a shared CI machine. ``timing.json`` records where the wall time
went (``steps_s``, ``breakdown_s``).

Exit status: 0 every criterion passed, 1 one failed, 2 a config error (``--config``),
3 the suite could not run.
"""

from __future__ import annotations

import argparse
import signal
import sys
from pathlib import Path

from flightsw.base.errors import EXIT_BAD_INPUT, EXIT_CANNOT_START, ConfigError
from hil.timing.commands import REGRESSIONS, target_cpu_priority
from hil.timing.suite import run_suite

__all__ = ["QUICK_WINDOW_S", "FULL_WINDOW_S", "add_arguments", "main"]

#: Seconds of each measurement window: --quick gives >= 5000 cycles at 100 Hz per criterion.
QUICK_WINDOW_S = 50.5
FULL_WINDOW_S = 300.0


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The ``hil timing`` options.

    Parameters
    ----------
    p : argparse.ArgumentParser
    """
    p.add_argument("--quick", action="store_true",
                   help=f"CI form: {QUICK_WINDOW_S:g} s windows (>= 5000 cycles per criterion), about 2 min "
                        f"(default: {FULL_WINDOW_S:g} s windows)")
    p.add_argument("--out", metavar="DIR", default="out/timing",
                   help="output directory (default out/timing, relative to the working directory)")
    p.add_argument("--load", choices=("none", "stress", "both"), default="both",
                   help="none: the quiet phase only; stress: under load only; both (default): one then the other")
    p.add_argument("--inject-regression", choices=sorted(REGRESSIONS), metavar="KIND",
                   help="fault injection to check that the suite fails: slow-control = every control cycle "
                        "runs 4 ms longer ([debug].stall_control_after_s / stall_cycle_s)")
    p.add_argument("--target", action="store_true",
                   help="on the flight computer: no simulator, no network namespace; the executive (at its "
                        "config's SCHED_FIFO priority and CPU), the bare loop and cyclictest, same verdicts")
    p.add_argument("--config", metavar="FILE",
                   help="--target: the flight config you fly (default: the shipped flight.toml); its "
                        "[realtime] priority and CPU are used, its [bus] only with --config-bus")
    p.add_argument("--config-bus", action="store_true",
                   help="--target: fly the executive on the config's [bus] (the real CAN interface: its "
                        "FIN_CMDs of neutral fins go out at 100 Hz, the servos hold neutral); default a "
                        "python-can virtual bus, nothing on the real bus")
    p.add_argument("--duration", type=float, metavar="S",
                   help="seconds of each measurement window (overrides --quick; short ones are for tests)")


def main(args: argparse.Namespace) -> int:
    """``hil timing``.

    Parameters
    ----------
    args : argparse.Namespace

    Returns
    -------
    int
        0 pass, 1 a criterion failed, 2 a config error, 3 the suite could not run.
    """
    window_s = args.duration if args.duration is not None else (QUICK_WINDOW_S if args.quick else FULL_WINDOW_S)
    if not 0 < window_s <= 3600:
        print(f"hil timing: --duration must be in (0, 3600] s, got {window_s}", file=sys.stderr)
        return EXIT_CANNOT_START
    if (args.config or args.config_bus) and not args.target:
        print("hil timing: --config and --config-bus are --target options (the suite's own form flies the "
              "shipped config on a virtual bus)", file=sys.stderr)
        return EXIT_CANNOT_START
    config = str(Path(args.config).resolve()) if args.config else None
    if args.target:
        try:
            target_cpu_priority(config)
        except (ConfigError, ValueError) as exc:
            print(f"hil timing: config error: {exc}", file=sys.stderr)
            return EXIT_BAD_INPUT
    # The caller's cwd, before a re-execution (which keeps it anyway): absolute from here on.
    out_dir = Path(args.out).resolve()
    if not args.target:
        from hil.netns import reexec_in_private_netns

        try:
            reexec_in_private_netns()  # the realtime and lockstep flights' udp_multicast bus
        except RuntimeError as exc:
            print(f"hil timing: cannot run: {exc}", file=sys.stderr)
            return EXIT_CANNOT_START
    loads = {"none": ["quiet"], "stress": ["stress"], "both": ["quiet", "stress"]}[args.load]
    # SIGTERM (a CI timeout) unwinds like Ctrl-C: the children, each in its own process group, are killed.
    signal.signal(signal.SIGTERM, lambda signum, frame: sys.exit(EXIT_CANNOT_START))
    status, report = run_suite(out_dir, window_s=window_s, loads=loads, target=args.target,
                               regression=args.inject_regression, lockstep_quiet=not args.quick,
                               config=config, config_bus=args.config_bus)
    if not report["sched_fifo_granted"]:
        print("hil timing: SCHED_FIFO was not granted here: figures are of SCHED_OTHER (reported, not failed)",
              file=sys.stderr)
    for e in report["errors"]:
        print(f"hil timing: error: {e}", file=sys.stderr)
    n_pass = sum(c["passed"] for c in report["criteria"])
    print(f"hil timing: {report['verdict']} ({n_pass}/{len(report['criteria'])} criteria) in "
          f"{report['wall_s']:.0f} s; reports in {out_dir}")
    return status
