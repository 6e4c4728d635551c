"""``flightsw run``: start, fly, stop cleanly.

Start-up: load and validate the config (errors name the key and exit 2),
design the controller, open the bus, apply real-time settings where
permitted, build the topology; under systemd (``$NOTIFY_SOCKET``) READY=1.
Run: the executive until SIGINT/SIGTERM or ``--duration``; STOPPING=1 then
(flightsw.app.sd_notify). Shutdown: neutral fins, flight log flushed, the timing table
and the rejection counters printed.
"""

from __future__ import annotations

import argparse
import json
import logging
import signal
import sys
import tomllib
from typing import Any

from flightsw.base.errors import EXIT_CANNOT_START, ConfigError, FlightSwError
from flightsw.devices.transports import TRANSPORTS
from flightsw.timing.clocks import CLOCK_SOURCES

_log = logging.getLogger("flightsw")


def add_run_arguments(p: argparse.ArgumentParser) -> None:
    """Add ``flightsw run``'s options to a parser.

    Parameters
    ----------
    p : argparse.ArgumentParser
        The ``run`` subcommand's parser.
    """
    p.add_argument("--config", metavar="F", help="flight config (default: configs/flight.toml)")
    p.add_argument("--can-interface", metavar="NAME",
                   help="python-can interface: socketcan, udp_multicast, slcan, virtual, ...")
    p.add_argument("--can-channel", metavar="CH", help="bus channel: can0, vcan0, 239.74.163.2, ...")
    p.add_argument("--transport", choices=tuple(TRANSPORTS),
                   help="device link: the ICD's CAN frames, or MAVLink HIL_SENSOR/HIL_ACTUATOR_CONTROLS "
                        "(simulation only; endpoint [device_link].mavlink_url)")
    p.add_argument("--clock", choices=tuple(CLOCK_SOURCES),
                   help="wall: 100 Hz CLOCK_MONOTONIC deadlines; gyro: each gyro sample releases the cycle")
    p.add_argument("--duration", type=float, metavar="S",
                   help="stop cleanly after S seconds (default: until SIGINT/SIGTERM)")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--log", metavar="PATH", help="flight log path (overrides [log].path; '' = none)")
    where.add_argument("--log-dir", metavar="DIR",
                       help="write a new flight log in DIR, flight-<UTC time>-<pid>.log, never overwriting "
                            "one, old ones pruned by [log].keep_newest/max_total_mb (overrides [log].directory "
                            "and [log].path; '' = none)")
    p.add_argument("--mavlink", metavar="URL",
                   help="ground link: udpout:127.0.0.1:14550, /dev/ttyUSB0, ... ('' = none); it runs "
                        "in its own process unless --set mavlink.process=\"inline\"")
    p.add_argument("--set", action="append", default=[], metavar="TABLE.KEY=VALUE",
                   help="override one config value, TOML syntax (e.g. modes.auto_arm=false); repeatable")
    p.add_argument("--summary-json", metavar="PATH", help="write the end-of-run summary as JSON here")
    p.add_argument("-v", "--verbose", action="store_true", help="debug logging")


def parse_sets(items: list[str]) -> dict[str, Any]:
    """Turn ``--set`` items into nested override tables.

    ``["a.b=1", "c.d='x'"]`` -> ``{"a": {"b": 1}, "c": {"d": "x"}}``.

    Parameters
    ----------
    items : list of str
        ``TABLE.KEY=VALUE`` each, the value in TOML syntax (a bare word is a string).

    Returns
    -------
    dict
        Tables of overrides, for :func:`flightsw.app.config.load_flight`.

    Raises
    ------
    ConfigError
        An item without ``=`` or without a table.
    """
    out: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or "." not in key:
            raise ConfigError(f"--set {item!r}: expected TABLE.KEY=VALUE")
        try:
            parsed = tomllib.loads(f"v = {value}")["v"]
        except tomllib.TOMLDecodeError:
            parsed = value  # a bare word is a string
        node = out
        *tables, leaf = key.split(".")
        for t in tables:
            node = node.setdefault(t, {})
        node[leaf] = parsed
    return out


def _overrides(args: argparse.Namespace) -> tuple[dict[str, Any], dict[str, Any] | None]:
    ov = parse_sets(args.set)
    if args.can_interface:
        ov.setdefault("bus", {})["interface"] = args.can_interface
    if args.can_channel:
        ov.setdefault("bus", {})["channel"] = args.can_channel
    if args.clock:
        ov.setdefault("clock", {})["source"] = args.clock
    if args.transport:
        ov.setdefault("device_link", {})["transport"] = args.transport
    airframe = ov.pop("airframe_overrides", None)
    return ov, airframe


def _start_ground_process_early(cfg, url_option: str | None):
    """With a separate ground-link process: start it now, so that its interpreter and
    pymavlink load while this process builds the rest (boot then waits for it less)."""
    url = cfg.mavlink.ground_url if url_option is None else url_option
    if not url or cfg.mavlink.process != "separate":
        return None
    from flightsw.ground.process import EarlyGroundProcess
    return EarlyGroundProcess()


def run_from_args(args: argparse.Namespace) -> int:
    """``flightsw run``: start, fly until stopped, stop cleanly (see the module docstring).

    Parameters
    ----------
    args : argparse.Namespace
        The options of :func:`add_run_arguments`.

    Returns
    -------
    int
        0 after a clean stop; a start-up error's class gives its status
        (2 bad config, 3 cannot start), and its label and message go to stderr.
    """
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO,
                        format="%(asctime)s flightsw %(levelname)s %(message)s", stream=sys.stderr)
    from flightsw.app.config import load_flight
    from flightsw.app.sd_notify import Notifier

    early = None
    try:
        overrides, airframe_overrides = _overrides(args)
        cfg = load_flight(args.config, overrides, airframe_overrides)
        if args.duration is not None and not args.duration > 0:
            raise ConfigError(f"--duration must be > 0 s, got {args.duration}")
        early = _start_ground_process_early(cfg, args.mavlink)
        from flightsw.app.topology import build_flight_software  # the bus drivers: after that start
        notifier, watchdog_period_s = Notifier.from_env()  # under systemd (Type=notify)
        fs = build_flight_software(cfg, log_path=args.log, log_dir=args.log_dir, ground_url=args.mavlink,
                                   notifier=notifier, watchdog_period_s=watchdog_period_s, early_ground=early)
    except FlightSwError as exc:  # its class says which exit status (flightsw.base.errors)
        print(f"flightsw run: {exc.label}: {exc}", file=sys.stderr)
        return exc.exit_status
    except (ValueError, OSError) as exc:  # a driver refused its arguments; a device, a file, a permission
        print(f"flightsw run: cannot start: {exc}", file=sys.stderr)
        return EXIT_CANNOT_START
    finally:
        if early is not None:
            early.close()  # a no-op once the ground link took it over
    from flightsw.app.topology import describe
    from flightsw.timing.realtime import apply_realtime

    rt = cfg.realtime
    fs.realtime_report = apply_realtime(rt.sched_fifo_priority or None,
                                        list(rt.cpu_affinity) or None, rt.lock_memory)
    _log.info("started: %s", describe(fs))
    if fs.flight_log is not None:
        _log.info("flight log: %s", fs.flight_log.path)

    def on_signal(signum, frame):  # only sets a flag: safe in a handler
        fs.executive.request_stop()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    # Announce at once (the 1 Hz health group may be far away on a gyro clock
    # still waiting for its first sample): a lockstep simulator waits for this.
    from flightsw.devices.link import NodeState
    fs.link.send_fcc_status(0, int(NodeState.BOOT))
    if fs.notify is not None:
        fs.notify.ready()
    try:
        fs.executive.run(duration_s=args.duration)
    finally:
        if fs.notify is not None:
            fs.notify.stopping()
        fs.close()
    summary = fs.summary()
    print(fs.executive.format_table(), file=sys.stderr)
    print("device link rx/tx counters: " + json.dumps(summary["can"]), file=sys.stderr)
    print(f"cycles {summary['cycles']}, final mode {summary['mode']}, "
          f"log records {summary['log_records']}", file=sys.stderr)
    if summary["log"] is not None:
        stopped = summary["log"]["stopped"]
        print(f"flight log {summary['log']['path']}: "
              + (f"stopped early: {stopped}" if stopped else "complete"), file=sys.stderr)
    if args.summary_json:
        with open(args.summary_json, "w") as fh:
            json.dump(summary, fh, indent=1, default=str)
    return 0
