"""``flightsw preflight``: go/no-go checks of the target before a flight.

Each check is a function returning one `Check` (or a list of them): a name,
``PASS`` / ``WARN`` / ``FAIL``, what was found, and the fix in one line.
``flightsw preflight`` exits 0 only when nothing FAILs (a WARN is a go).
The checks read the machine through a *sys root* and a *proc root*
(``/sys`` and ``/proc`` on the target) so that the tests can hand them a
prepared tree; nothing here writes to either.

Checks
------
``config``
    `flightsw.app.config.load_flight` accepts the flight config (the
    ConfigError, which names the key, otherwise).
``design``
    The controller of ``[control].law`` can be designed: from the design cache
    ("cached"), else in a designer process (then stored in the cache); an
    infeasible design FAILs.
``can.interface``
    socketcan: ``<sys>/class/net/<channel>`` exists, is ARPHRD_CAN (type 280),
    is up, not bus-off (FAIL), not error-passive or error-warning (WARN), at
    the bit rate of ``[bus].bitrate`` (else the ICD's 1 Mbit/s; a different one
    FAILs). On the real ``/sys`` the controller state, error counters and bit
    rate come from ``ip -details -json link show <channel>``; a ``vcan``
    interface is "virtual CAN" with no bit rate. udp_multicast and virtual are
    a WARN "simulation bus"; other python-can interfaces are not inspected
    (WARN), the node check below still tells whether the bus works.
``can.heard.*``
    GYRO_PITCH_RATE (0x100), FIN_POS (0x102) and NODE_STATUS of the gyro
    (0x702) and the fin servos (0x703) received within ``--listen-s`` on the
    bus opened read-only (nothing is ever sent); each one not heard FAILs.
    Skipped (WARN) when ``can.interface`` FAILed.
``rt.sched_fifo``, ``rt.memlock``
    ``[realtime].sched_fifo_priority`` is permitted (CAP_SYS_NICE, bit 23 of
    CapEff in ``<proc>/self/status``, or the soft ``Max realtime priority`` of
    ``<proc>/self/limits`` at least the priority), ``lock_memory`` too
    (CAP_IPC_LOCK, bit 14, or ``Max locked memory`` unlimited or at least
    `MEMLOCK_NEEDED_BYTES`); WARN otherwise, with the systemd and limits.d fix.
``cpu.governor``
    Every ``<sys>/devices/system/cpu/cpu*/cpufreq/scaling_governor`` is
    ``performance``; WARN otherwise, WARN "no cpufreq (VM?)" when absent.
``kernel.preempt_rt``
    ``<sys>/kernel/realtime`` is 1 or ``<proc>/version`` says PREEMPT_RT; else WARN.
``cpu.isolated``
    ``<sys>/devices/system/cpu/isolated`` is not empty (else WARN: isolcpus=
    and nohz_full= on the kernel command line) and ``[realtime].cpu_affinity``
    lies within it (else WARN); a CPU in it that the machine lacks FAILs
    (``flightsw run`` would refuse it).
``log.space``
    The flight log's directory exists and a file can be created in it (else
    FAIL), with at least `FAIL_FREE_BYTES` (FAIL) and `WARN_FREE_BYTES` (WARN)
    free for an unprivileged writer.
``timing.jitter``
    The project's own `Executive` on the `WallClock` with one trivial task, and
    beside it the bare absolute-deadline sleep loop of
    `flightsw.timing.sleep_floor`, one after the other, each for half of
    ``--jitter-s``, at the config's SCHED_FIFO priority and CPUs where permitted
    (`flightsw.timing.realtime.apply_realtime`; the policy and affinity are put
    back afterwards). Reported: median, p99 and max period error of each and
    the executive's p99 over the bare loop's. WARN when the executive's p99
    exceeds `JITTER_WARN_FRACTION` (10 %) of the period, FAIL above
    `JITTER_FAIL_FRACTION` (50 %). The detail ends with the command of the full
    timing qualification on the target, ``hil timing --target --config F``
    (the same bare loop, `flightsw.timing.sleep_floor`, beside the flight
    software as configured, judged by the criteria CI uses).

Prepared trees
--------------
Besides the kernel's own files (``class/net/<ch>/type``, ``operstate``,
``flags``; ``kernel/realtime``; ``devices/system/cpu/...``; ``self/status``,
``self/limits``, ``version`` under the proc root), a sys root other than the
real ``/sys`` may hold these files of our own in ``class/net/<ch>/`` in place
of what ``ip -details`` reports on a real interface:

- ``can_state``: ``ERROR-ACTIVE``, ``ERROR-WARNING``, ``ERROR-PASSIVE``,
  ``BUS-OFF`` or ``STOPPED`` (as ``ip`` prints them);
- ``bitrate``: the bit rate in bit/s;
- ``berr_counter``: the transmit and receive error counters, ``"tx rx"``;
- ``kind``: ``can`` or ``vcan`` (default: ``vcan`` when the name starts so).

Modules
-------
This one has the command (options, the checks in order, the exit status) and
the config and design checks; `flightsw.app.preflight_result` the `Check` and
its table and JSON, `flightsw.app.preflight_can` the CAN checks,
`flightsw.app.preflight_host` the host's (real-time permissions, CPUs,
kernel, the log's disk) and `flightsw.app.preflight_timing` ``timing.jitter``.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any

from flightsw.app.preflight_can import check_can_interface, check_nodes_heard, ip_link_details
from flightsw.app.preflight_host import (
    check_governor,
    check_isolated_cpus,
    check_log_space,
    check_preempt_rt,
    check_realtime_permissions,
)
from flightsw.app.preflight_result import FAIL, PASS, WARN, Check, checks_exit_status, format_table, to_json
from flightsw.app.preflight_timing import check_jitter
from flightsw.base.errors import EXIT_BAD_INPUT

__all__ = ["check_config", "check_design", "add_preflight_arguments", "run_checks", "qualification_hint",
           "preflight_from_args"]


# -- config and design --------------------------------------------------------

def check_config(path: str | None, overrides: dict[str, Any] | None = None) -> tuple[Check, Any]:
    """Load and validate the flight config.

    Parameters
    ----------
    path : str or None
        The flight config; None: the shipped one.
    overrides : dict, optional
        ``--set`` tables (an ``airframe_overrides`` table goes to the airframe).

    Returns
    -------
    (Check, FlightConfig or None)
        The ``config`` check, and the config when it is valid.
    """
    from flightsw.app.config import load_flight
    from flightsw.base.errors import FlightSwError

    overrides = dict(overrides or {})
    airframe_overrides = overrides.pop("airframe_overrides", None)
    try:
        cfg = load_flight(path, overrides, airframe_overrides)
    except FlightSwError as exc:
        return Check("config", FAIL, str(exc), "correct the key named, see configs/flight.toml"), None
    return Check("config", PASS, f"{cfg.source}: valid (airframe {cfg.airframe.source})"), cfg


def check_design(cfg: Any, cache_dir: Path | None = None) -> Check:
    """Whether the controller ``cfg`` flies can be designed (from the cache or a designer process).

    Parameters
    ----------
    cfg : FlightConfig
        The validated flight config.
    cache_dir : Path, optional
        The design cache; default `flightsw.app.designer.default_cache_dir`.

    Returns
    -------
    Check
        ``design``: PASS "cached", PASS "designed now" (and stored), FAIL with the design error.
    """
    from flightsw.app.designer import DesignCache, Designer, default_cache_dir
    from flightsw.base.errors import FlightSwError

    law = cfg.control.law
    designer = Designer(DesignCache(cache_dir if cache_dir is not None else default_cache_dir()))
    try:
        designer.design(cfg.airframe, law, wait=True)
    except FlightSwError as exc:
        return Check("design", FAIL, f"{law}: {exc}",
                     "correct the airframe or the tuning ([dmpfc] of the airframe config); "
                     "`flightsw design` shows the design")
    finally:
        designer.close()
    if designer.sources["cache"]:
        return Check("design", PASS, f"{law}: cached")
    return Check("design", PASS, f"{law}: designed now in a designer process (stored in the cache)")


# -- the command ---------------------------------------------------------------

def add_preflight_arguments(p: Any) -> None:
    """Add ``flightsw preflight``'s options to a parser.

    Parameters
    ----------
    p : argparse.ArgumentParser
        The ``preflight`` subcommand's parser.
    """
    p.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    p.add_argument("--config", metavar="F", help="flight config (default: configs/flight.toml)")
    p.add_argument("--set", action="append", default=[], metavar="TABLE.KEY=VALUE",
                   help="the same overrides as flightsw run --set (repeatable)")
    p.add_argument("--can-interface", metavar="NAME", help="override [bus].interface")
    p.add_argument("--can-channel", metavar="CH", help="override [bus].channel")
    p.add_argument("--sys-root", metavar="DIR", default="/sys", help="where sysfs is (default /sys)")
    p.add_argument("--proc-root", metavar="DIR", default="/proc", help="where procfs is (default /proc)")
    p.add_argument("--log-dir", metavar="DIR",
                   help="the flight log's directory (default: that of [log].path, else the working directory)")
    p.add_argument("--cache", metavar="DIR",
                   help="the design cache (default $FLIGHTSW_DESIGN_CACHE, else ~/.cache/dmpfc-pitch/designs)")
    p.add_argument("--listen-s", type=float, default=2.0, metavar="S",
                   help="listen this long for the gyro's and servos' frames (default 2)")
    p.add_argument("--jitter-s", type=float, default=5.0, metavar="S",
                   help="timing measurement, executive and bare loop together (default 5)")
    p.add_argument("--skip-jitter", action="store_true", help="no timing measurement")


def run_checks(args: Any) -> list[Check]:
    """Every check, in order, for the options of `add_preflight_arguments`.

    Parameters
    ----------
    args : argparse.Namespace
        The parsed options.

    Returns
    -------
    list of Check
        The outcomes; checks that need the config are WARN "skipped" without one.

    Raises
    ------
    ConfigError
        A malformed ``--set``.
    """
    from flightsw.app.run import parse_sets

    sys_root, proc_root = Path(args.sys_root), Path(args.proc_root)
    overrides = parse_sets(args.set)
    if args.can_interface:
        overrides.setdefault("bus", {})["interface"] = args.can_interface
    if args.can_channel:
        overrides.setdefault("bus", {})["channel"] = args.can_channel
    config_check, cfg = check_config(args.config, overrides)
    checks = [config_check]
    if cfg is None:
        checks += [Check(n, WARN, "skipped: the config is invalid", "fix config first")
                   for n in ("can.interface", "can.heard", "rt.sched_fifo", "rt.memlock", "log.space", "design")]
    else:
        bus = cfg.bus
        details = None
        if bus.interface == "socketcan" and sys_root.resolve() == Path("/sys"):
            details = ip_link_details(bus.channel)
        can_check = check_can_interface(bus.interface, bus.channel, sys_root, bus.bitrate, details)
        checks.append(can_check)
        if cfg.device_link.transport == "can":
            checks += check_nodes_heard(bus.interface, bus.channel, args.listen_s, bus.bus_options(), can_check)
        else:
            checks.append(Check("can.heard", WARN, f"device link {cfg.device_link.transport}: not CAN, not checked",
                                "onboard: [device_link].transport = \"can\""))
        checks += check_realtime_permissions(proc_root, cfg.realtime.sched_fifo_priority, cfg.realtime.lock_memory)
    checks.append(check_governor(sys_root))
    checks.append(check_preempt_rt(sys_root, proc_root))
    checks.append(check_isolated_cpus(sys_root, list(cfg.realtime.cpu_affinity) if cfg is not None else []))
    if cfg is not None:
        log_dir = Path(args.log_dir) if args.log_dir else (Path(cfg.log.path).parent if cfg.log.path else Path("."))
        checks.append(check_log_space(log_dir.absolute()))
        checks.append(check_design(cfg, Path(args.cache) if args.cache else None))
    if args.skip_jitter:
        checks.append(Check("timing.jitter", WARN, "skipped (--skip-jitter)", "run without --skip-jitter"))
    elif cfg is None:
        checks.append(Check("timing.jitter", WARN, "skipped: the config is invalid", "fix config first"))
    else:
        c = check_jitter(args.jitter_s, cfg.airframe.timing.sample_time_s, cfg.clock.spin_s,
                         cfg.realtime.sched_fifo_priority, list(cfg.realtime.cpu_affinity))
        checks.append(replace(c, detail=f"{c.detail}; {qualification_hint(args.config)}"))
    return checks


def qualification_hint(config: str | None) -> str:
    """The pointer from ``timing.jitter`` to the full timing qualification on this target.

    Parameters
    ----------
    config : str, optional
        The ``--config`` given to preflight.

    Returns
    -------
    str
        ``timing qualification: run `hil timing --target [--config F]` ...``.
    """
    option = f" --config {config}" if config else ""
    return (f"timing qualification: run `hil timing --target{option}` (the executive and the bare loop "
            "for minutes, judged as in CI)")


def preflight_from_args(args: Any) -> int:
    """``flightsw preflight``: run the checks, print the table (or JSON).

    Parameters
    ----------
    args : argparse.Namespace
        The options of `add_preflight_arguments`.

    Returns
    -------
    int
        0 when nothing FAILed, 1 otherwise, 2 for a malformed option.
    """
    import sys

    from flightsw.base.errors import FlightSwError

    if args.listen_s <= 0 or (not args.skip_jitter and args.jitter_s <= 0):
        print("flightsw preflight: --listen-s and --jitter-s must be > 0", file=sys.stderr)
        return EXIT_BAD_INPUT
    try:
        checks = run_checks(args)
    except FlightSwError as exc:
        print(f"flightsw preflight: {exc.label}: {exc}", file=sys.stderr)
        return exc.exit_status
    print(to_json(checks) if args.json else format_table(checks))
    return checks_exit_status(checks)
