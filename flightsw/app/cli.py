"""``flightsw``: the flight software's command line.

Subcommands: ``design`` (print the DMPFC design), ``run`` (fly: the 100 Hz
executive on the bus; see :mod:`flightsw.app.run`), ``config init`` (the
shipped configs written out for editing), ``preflight`` (go/no-go checks of
the target; see :mod:`flightsw.app.preflight`), ``log`` (list, summarise,
export flight logs; see :mod:`flightsw.app.log_cli`), ``service`` (its systemd
unit; :mod:`flightsw.app.service`).
"""

from __future__ import annotations

import argparse
import json
import sys

from flightsw.base.errors import FlightSwError


def _write_designs(args: argparse.Namespace) -> int:
    """``flightsw design --write``: the flight config's designs into the design cache."""
    from pathlib import Path

    from flightsw.app.config import load_flight
    from flightsw.app.designer import DesignCache, compute_record, default_cache_dir, inputs_for
    from flightsw.app.run import parse_sets
    from flightsw.control.settings import CONTROL_LAWS

    try:
        overrides = parse_sets(args.set)
        airframe_overrides = overrides.pop("airframe_overrides", None)
        cfg = load_flight(args.flight_config, overrides, airframe_overrides)
        cache = DesignCache(Path(args.cache) if args.cache else default_cache_dir())
        # Every law, so that a CTRL_LAW change in flight is served from the cache too.
        for law in (cfg.control.law, *(x for x in CONTROL_LAWS if x != cfg.control.law)):
            record = compute_record(inputs_for(cfg.airframe, law))
            path = cache.store(record)
            if path is None:
                print(f"flightsw design: cannot write to {cache.directory}", file=sys.stderr)
                return 3
            print(f"{law} (tuning {cfg.airframe.tuning_name}, {cfg.airframe.source}): {path}")
    except FlightSwError as exc:
        print(f"flightsw design: {exc.label}: {exc}", file=sys.stderr)
        return exc.exit_status
    return 0


def _cmd_design(args: argparse.Namespace) -> int:
    if args.write:
        return _write_designs(args)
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


#: What ``flightsw config init`` writes: the configs a flight computer flies with.
_INIT_FILES = ("flight.toml", "airframe.toml", "pitch_axis.dbc")


def _cmd_config_init(args: argparse.Namespace) -> int:
    """``flightsw config init DIR``: the shipped configs written out for editing."""
    from pathlib import Path

    from flightsw.configs import CONFIG_DIR
    target = Path(args.directory)
    existing = [n for n in _INIT_FILES if (target / n).exists()]
    if existing and not args.force:
        print(f"flightsw config init: {target}: {', '.join(existing)} exist(s); not overwritten "
              "(--force to replace)", file=sys.stderr)
        return 1
    try:
        target.mkdir(parents=True, exist_ok=True)
        for name in _INIT_FILES:
            (target / name).write_bytes((CONFIG_DIR / name).read_bytes())
    except OSError as exc:
        print(f"flightsw config init: cannot write {target}: {exc.strerror or exc}", file=sys.stderr)
        return 3
    flight = (target / "flight.toml").absolute()
    print(f"wrote {', '.join(_INIT_FILES)} to {target.absolute()}")
    print(f"next: edit [bus] in {flight} (interface, channel), then: flightsw preflight --config {flight}")
    return 0


def _cmd_run(args: argparse.Namespace) -> int:
    from flightsw.app.run import run_from_args
    return run_from_args(args)


def _cmd_preflight(args: argparse.Namespace) -> int:
    from flightsw.app.preflight import preflight_from_args
    return preflight_from_args(args)


def _cmd_log(args: argparse.Namespace) -> int:
    from flightsw.app.log_cli import log_from_args
    return log_from_args(args)


#: The subcommands, in the order ``--help`` lists them.
COMMANDS = ("design", "config", "run", "preflight", "log", "service")


def _add_design_parser(sub) -> None:
    """``flightsw design``: print the design, or (``--write``) store what boot needs in the cache."""
    p = sub.add_parser("design", help="print the DMPFC design (gains, basis, paper comparison)",
                       description="Design the DMPFC from the airframe config and print g0, K_d, "
                                   "K_xm1 and the paper's published values side by side.")
    p.add_argument("--config", metavar="F", help="airframe config (default: configs/airframe.toml)")
    p.add_argument("--tuning", metavar="NAME", help="a [dmpfc.tunings.NAME] table (default: the config's choice)")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    p.add_argument("--write", action="store_true",
                   help="instead: design what `flightsw run` with --flight-config and --set would fly "
                        "(each law) and store it in the design cache, so that boot needs no design tools")
    p.add_argument("--flight-config", metavar="F",
                   help="with --write: the flight config (default: configs/flight.toml)")
    p.add_argument("--set", action="append", default=[], metavar="TABLE.KEY=VALUE",
                   help="with --write: the same overrides as flightsw run --set (repeatable)")
    p.add_argument("--cache", metavar="DIR",
                   help="with --write: the design cache (default $FLIGHTSW_DESIGN_CACHE, else "
                        "~/.cache/dmpfc-pitch/designs)")
    p.set_defaults(func=_cmd_design)


def _add_config_parser(sub) -> None:
    """``flightsw config init DIR``: write the shipped configs out for editing."""
    p = sub.add_parser("config", help="the shipped configs: write them out for editing",
                       description="The configs flightsw and hil fly by default ship inside the package. "
                                   "`config init DIR` writes flight.toml, airframe.toml and the DBC to DIR; "
                                   "fly them with `flightsw run --config DIR/flight.toml`.")
    config_sub = p.add_subparsers(dest="config_command", required=True, metavar="ACTION")
    q = config_sub.add_parser("init", help="write the shipped flight and airframe configs and the DBC to DIR",
                              description="Write the shipped flight.toml, airframe.toml and pitch_axis.dbc to "
                                          "DIR (created), for editing: onboard, /etc/dmpfc-pitch.")
    q.add_argument("directory", metavar="DIR", help="where to write them (relative to the working directory)")
    q.add_argument("--force", action="store_true", help="replace files that exist")
    q.set_defaults(func=_cmd_config_init)


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The ``flightsw`` argument parser with its subcommands (design, run, config, preflight, log, service).

    Parameters
    ----------
    only : str, optional
        Build only this subcommand's parser (one of `COMMANDS`): ``flightsw run``
        then loads no other command's module (a restart flies sooner).

    Returns
    -------
    argparse.ArgumentParser
        Each subcommand's parser sets ``func``, the function that carries it out.
    """
    parser = argparse.ArgumentParser(
        prog="flightsw",
        description="Pitch-axis flight software: DMPFC (Skrjanc 2006) at 100 Hz over CAN and MAVLink.")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    if only in (None, "design"):
        _add_design_parser(sub)
    if only in (None, "config"):
        _add_config_parser(sub)

    if only in (None, "run"):
        from flightsw.app.run import add_run_arguments
        p = sub.add_parser("run", help="fly: run the 100 Hz pitch loop on the bus",
                           description="Run the flight software: the deterministic 100 Hz executive, "
                                       "gyro in and fin commands out over CAN (or MAVLink HIL in "
                                       "simulation), ground link over MAVLink.")
        add_run_arguments(p)
        p.set_defaults(func=_cmd_run)

    if only in (None, "preflight"):
        from flightsw.app.preflight import add_preflight_arguments
        p = sub.add_parser("preflight", help="go/no-go checks of the target before a flight",
                           description="Check the target before a flight: the CAN interface and the nodes "
                                       "on it, real-time permissions, CPU governor and isolation, "
                                       "PREEMPT_RT, log space, the config and its design, timing jitter. "
                                       "Each check is PASS, WARN or FAIL with its fix; the exit status is 0 "
                                       "only when nothing FAILs.")
        add_preflight_arguments(p)
        p.set_defaults(func=_cmd_preflight)

    if only in (None, "log"):
        from flightsw.app.log_cli import add_log_arguments
        p = sub.add_parser("log", help="list, summarise and export flight logs",
                           description="The flight logs of a log directory (flightsw run --log-dir, "
                                       "[log].directory): list them, summarise one, export one as CSV/JSON.")
        add_log_arguments(p)
        p.set_defaults(func=_cmd_log)

    if only in (None, "service"):
        from flightsw.app.service import add_service_arguments, service_from_args
        p = sub.add_parser("service", help="print or install the systemd unit that supervises `flightsw run`",
                           description="The systemd unit (Type=notify, watchdog, real-time limits, "
                                       "hardening) for this install: print it, or install it.")
        add_service_arguments(p)
        p.set_defaults(func=service_from_args)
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
    argv = sys.argv[1:] if argv is None else argv
    first = argv[0] if argv else None
    args = build_parser(first if first in COMMANDS else None).parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
