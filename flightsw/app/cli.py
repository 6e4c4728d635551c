"""``flightsw``: the flight software's command line.

Subcommands: ``design`` (print the DMPFC design), ``run`` (fly: the 100 Hz
executive on the bus; see :mod:`flightsw.app.run`).
"""

from __future__ import annotations

import argparse
import json
import sys

from flightsw.base.errors import FlightSwError


def _cmd_design(args: argparse.Namespace) -> int:
    from flightsw.control.airframe import load_airframe
    from flightsw.control.design_report import design_report, format_design_report
    try:
        cfg = load_airframe(args.config)
        if args.tuning:
            cfg = cfg.with_tuning(args.tuning)
        rep = design_report(cfg)
    except FlightSwError as exc:
        print(f"flightsw design: {exc}", file=sys.stderr)
        return exc.exit_status
    print(json.dumps(rep, indent=2) if args.json else format_design_report(rep))
    return 0


def _cmd_run(args: argparse.Namespace) -> int:
    from flightsw.app.run import run_from_args
    return run_from_args(args)


def build_parser() -> argparse.ArgumentParser:
    """The ``flightsw`` argument parser with its ``design`` and ``run`` subcommands.

    Returns
    -------
    argparse.ArgumentParser
        Each subcommand's parser sets ``func``, the function that carries it out.
    """
    parser = argparse.ArgumentParser(
        prog="flightsw",
        description="Pitch-axis flight software: DMPFC (Skrjanc 2006) at 100 Hz over CAN and MAVLink.")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("design", help="print the DMPFC design (gains, basis, paper comparison)",
                       description="Design the DMPFC from the airframe config and print g0, K_d, "
                                   "K_xm1 and the paper's published values side by side.")
    p.add_argument("--config", metavar="F", help="airframe config (default: configs/airframe.toml)")
    p.add_argument("--tuning", metavar="NAME", help="a [dmpfc.tunings.NAME] table (default: the config's choice)")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    p.set_defaults(func=_cmd_design)

    from flightsw.app.run import add_run_arguments
    p = sub.add_parser("run", help="fly: run the 100 Hz pitch loop on the bus",
                       description="Run the flight software: the deterministic 100 Hz executive, "
                                   "gyro in and fin commands out over CAN (or MAVLink HIL in "
                                   "simulation), ground link over MAVLink.")
    add_run_arguments(p)
    p.set_defaults(func=_cmd_run)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run one ``flightsw`` command.

    Parameters
    ----------
    argv : list of str, optional
        The arguments after the program name; default ``sys.argv[1:]``.

    Returns
    -------
    int
        The exit status: 0 success, else by the class of the error that ended
        the command (:mod:`flightsw.base.errors`).
    """
    args = build_parser().parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
