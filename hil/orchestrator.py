"""``hil run SCENARIO``: fly a scenario end to end over a real bus and judge it.

Starts ``hil sim`` (the gyro and fin-servo nodes, :mod:`hil.sim`) and the
unmodified flight software (``flightsw run``, only config overrides) as two OS
processes on one python-can bus, optionally records the bus with python-can's
logger (``--record-bus run.asc`` or ``.blf``), shows progress, stops both
cleanly, scores the run and prints a verdict table. The exit status is 0 when
every acceptance criterion of the scenario holds, 1 when one fails, 2 on a
config error, 3 when the run itself failed (a process died, no bus).

The bus: SocketCAN ``vcan0`` where it exists (tools/vcan-up.sh); otherwise
python-can's ``udp_multicast`` inside a private network namespace, into which
``hil run`` re-executes itself when it is not in one already (icd.md, network
rule: multicast never leaves the machine). ``--bus-interface``/``--bus-channel``
override the choice; ``--netns fresh`` always makes a new namespace.

``--mavlink [URL]`` gives the flight software a ground link (default
``udpout:127.0.0.1:14550``). Where ``hil run`` re-executes into a private
namespace, a relay carries it out to the host (:mod:`hil.ground_relay`); on
vcan0 or ``--transport mavlink`` the URL goes to the flight software as it is.
In lockstep the link runs inline, in the telemetry rate group, so its
streams keep simulated time.

Scoring (summary.json in the output directory):

- step response: :func:`hil.metrics.step_metrics` (as ``hil study``) on the
  simulator's truth at the physics step, for the first step of the reference;
  when the flight log's reference differs from the schedule (set from the
  ground), for the last step it shows, from then on (``results.reference``);
- cycles, cycle slips, watchdog releases: the flight software's --summary-json
  (plus the simulator's own late gyro deadlines in real time);
- missed cycles: samples the simulator sent that got no FIN_CMD (in time);
- gyro -> fin latency: the flight log's latency_ns (gyro frame received ->
  FIN_CMD sent, inside the flight software; with ``--clock wall`` this is the
  age of the sample used); the simulator's round trip (gyro sent -> FIN_CMD
  received) beside it;
- real-time factor: simulated time / wall time of the simulator's loop;
- flight-log digest: :func:`flightsw.app.flight_log.deterministic_digest`, equal
  for two lockstep runs of one scenario.

This module runs a scenario and is ``hil run``'s command line; the bus choice
is :mod:`hil.run_bus`, the children's command lines :mod:`hil.run_commands`,
starting and stopping them :mod:`hil.run_processes`, the figures and the
verdict table :mod:`hil.scoring`.

Examples::

    hil run nominal                        # configs/scenarios/nominal.toml, results in out/nominal/
    hil run configs/scenarios/plus40.toml --plots out/plus40 --record-bus out/plus40/bus.asc
    hil run realtime_nominal --json
    hil run nominal --mavlink              # QGroundControl / MAVProxy on the host, udp 14550
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, NamedTuple

from flightsw.base.errors import (
    EXIT_BAD_INPUT,
    EXIT_CANNOT_START,
    EXIT_CHECK_FAILED,
    EXIT_OK,
    BusUnavailableError,
)
from flightsw.base.schema import ConfigError
from hil.load import LoadGenerator
from hil.run_bus import DEFAULT_GROUND_URL, BusChoice, choose_bus, ensure_network_rule
from hil.run_commands import RunPaths, flightsw_command, inject_command, sim_command, validate_flight_config
from hil.run_processes import (
    BusRecorder,
    SimProgress,
    host_relay_waiting,
    last_line,
    start_netns_relay,
    stop_netns_relay,
    stop_process,
    wait_process,
    wait_ready,
)
from hil.scenario import Scenario, load_scenario
from hil.scoring import format_verdict, judge, score_run

__all__ = ["run_scenario", "add_arguments", "main", "INJECTOR_START_TIMEOUT_S"]

#: How long ``hil inject`` may take to listen on the bus before the run is given up.
INJECTOR_START_TIMEOUT_S = 60.0


# ---------------------------------------------------------------------------------- running
class _Flown(NamedTuple):
    """What `_fly` leaves: the children's exit statuses, when the flight ended, the load generator."""

    sim_status: int | None
    fcc_status: int | None
    t_flight_end: float
    load: LoadGenerator | None


def run_scenario(scenario: Scenario, bus: BusChoice, out_dir: Path, *, airframe_path: str,
                 record_bus: str | None = None, fcc_clock: str | None = None,
                 show_progress: bool = True, ground_url: str | None = None) -> dict[str, Any]:
    """Start both processes, wait for the simulated flight, stop both; returns run facts.

    Everything started here (the ground-link relay, the bus recorder, the
    progress pipe, the children, the load) is released on every way out,
    a failure to start any of them included.

    Parameters
    ----------
    scenario : Scenario
        The scenario flown.
    bus : BusChoice
        The run's bus.
    out_dir : Path
        Gets the flight log, the simulator's trace, both summaries and stderr logs.
    airframe_path : str
        The airframe config the flight config names (the simulator flies the same one).
    record_bus : str, optional
        Bus log path for python-can's logger (.asc, .blf, ...).
    fcc_clock : str, optional
        Overrides the scenario's fcc_clock.
    show_progress : bool
        Show a progress line on stderr.
    ground_url : str, optional
        The flight software's ground link (``--mavlink``). Behind the host-side
        relay of a re-executed run (`hil.ground_relay.RELAY_DIR_ENV`), the
        namespace's side of the relay is started and the flight software talks
        to it; otherwise the URL goes to the flight software as it is.

    Returns
    -------
    dict
        ``errors`` (list of str), exit statuses, wall times, paths, ``ground_link``.

    Raises
    ------
    BusUnavailableError
        The recorder's bus connection could not be opened.
    ConfigError
        python-can cannot write ``record_bus``'s format; [faults.load] without its tool.
    OSError
        A child, the relay or the bus log could not start.
    """
    paths = _fresh_run_dir(out_dir)
    errors: list[str] = []
    relay_counts: dict[str, Any] = {}
    with contextlib.ExitStack() as started:  # released in the reverse order of their start
        relay = start_netns_relay(ground_url, paths) if ground_url else None
        if relay is not None:
            started.callback(lambda: relay_counts.update(netns_side=stop_netns_relay(relay, paths, errors)))
        flight_url = relay[2] if relay else ground_url
        if record_bus:
            started.callback(BusRecorder(bus, record_bus).stop)
        t_start = time.monotonic()
        flown = _fly(scenario, bus, paths, started, errors, airframe_path=airframe_path, fcc_clock=fcc_clock,
                     flight_url=flight_url, show_progress=show_progress)
    load = flown.load
    if load is not None and load.started_at_sim_s is None:
        errors.append(f"[faults.load]: the flight ended before the load's start ({scenario.load.start_s} s)")
    if flown.sim_status not in (0, None):
        errors.append(f"hil sim exited with status {flown.sim_status} (see {paths.sim_stderr}): "
                      + last_line(paths.sim_stderr))
    if flown.fcc_status not in (0, None) and not any("flightsw exited" in e for e in errors):
        errors.append(f"flightsw exited with status {flown.fcc_status} (see {paths.fcc_stderr}): "
                      + last_line(paths.fcc_stderr))
    return {"errors": errors, "sim_status": flown.sim_status, "flightsw_status": flown.fcc_status,
            "wall_s": time.monotonic() - t_start, "flight_wall_s": flown.t_flight_end - t_start,
            "paths": {k: str(v) for k, v in vars(paths).items()}, "record_bus": record_bus,
            "load": load.facts() if load is not None else None,
            "ground_link": ({"url": ground_url, "flight_url": flight_url,
                             "relay": {"netns_side": relay_counts.get("netns_side")} if relay else None}
                            if ground_url else None)}


def _fresh_run_dir(out_dir: Path) -> RunPaths:
    """The run's files in ``out_dir`` (made), with those a run writes removed from an earlier one."""
    paths = RunPaths(out_dir)
    paths.out_dir.mkdir(parents=True, exist_ok=True)
    for stale in (paths.flight_log, paths.fcc_summary, paths.sim_trace, paths.sim_summary, paths.injection,
                  paths.ground_relay):
        stale.unlink(missing_ok=True)
    return paths


def _fly(scenario: Scenario, bus: BusChoice, paths: RunPaths, started: contextlib.ExitStack,
         errors: list[str], *, airframe_path: str, fcc_clock: str | None, flight_url: str | None,
         show_progress: bool) -> _Flown:
    """Start the injector (if any), the simulator and the flight software, fly, and stop them.

    What is started is registered on ``started``, which kills what is still
    running, closes the pipe and the logs, and stops the load.
    """
    sim_err = started.enter_context(open(paths.sim_stderr, "w"))
    fcc_err = started.enter_context(open(paths.fcc_stderr, "w"))
    inj_err = started.enter_context(open(paths.inject_stderr, "w")) if scenario.injector is not None else None
    read_fd, write_fd = os.pipe()
    progress = SimProgress(read_fd, scenario.name, show_progress)  # owns read_fd from here
    write_end = [write_fd]  # the simulator's end, closed here once it has it
    started.callback(lambda: [os.close(fd) for fd in write_end])
    children: dict[str, subprocess.Popen] = {}
    started.callback(_kill_running, children)
    load = LoadGenerator(scenario.load) if scenario.load is not None else None
    if load is not None:
        started.callback(load.stop)
    if scenario.injector is not None:  # first: it keeps simulated time by the gyro's frames
        children["inject"] = subprocess.Popen(inject_command(scenario, bus, paths), stdin=subprocess.DEVNULL,
                                              stdout=subprocess.PIPE, stderr=inj_err)
        # Its start-up (imports, the DBC) may take longer than a whole lockstep flight:
        # the simulator starts once it listens, or the fault would be flown without it.
        wait_ready(children["inject"], INJECTOR_START_TIMEOUT_S, "hil inject", paths.inject_stderr)
    # The simulator first: in lockstep it repeats sample 0 until the flight software is up.
    sim = children["sim"] = subprocess.Popen(
        sim_command(scenario, bus, paths, airframe_path, progress_fd=write_fd),
        stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=sim_err, pass_fds=(write_fd,))
    os.close(write_end.pop())
    fcc = children["fcc"] = subprocess.Popen(
        flightsw_command(scenario, bus, paths, fcc_clock=fcc_clock, ground_url=flight_url),
        stdin=subprocess.DEVNULL, stdout=fcc_err, stderr=fcc_err)
    interrupted = _watch(progress, load, sim, fcc, paths, errors)
    t_flight_end = time.monotonic()
    # Stop the flight software at once: every watchdog release after the last sample
    # would add a record to the flight log.
    fcc_status = stop_process(fcc, 10.0 + scenario.sim.fcc_watchdog_s, "flightsw", errors)
    if "inject" in children:
        stop_process(children["inject"], 10.0, "hil inject", errors)
    if errors or interrupted:
        sim_status = stop_process(sim, 30.0, "hil sim", errors)
    else:  # it ends by itself and writes its trace
        sim_status = wait_process(sim, 60.0, "hil sim", errors)
    progress.show(final=True)
    return _Flown(sim_status, fcc_status, t_flight_end, load)


def _watch(progress: SimProgress, load: LoadGenerator | None, sim: subprocess.Popen, fcc: subprocess.Popen,
           paths: RunPaths, errors: list[str]) -> bool:
    """Show progress and drive the load until the simulator's flight ends or a process does.

    Returns whether the run was interrupted (SIGINT).
    """
    try:
        while not progress.ended.wait(0.05):
            progress.show()
            if load is not None:
                load.poll(progress.sim_time_s)
            if sim.poll() is not None:
                break
            if fcc.poll() is not None:
                errors.append(f"flightsw exited early with status {fcc.returncode} "
                              f"(see {paths.fcc_stderr})")
                break
    except KeyboardInterrupt:
        errors.append("interrupted (SIGINT): both processes stopped, partial results")
        return True
    return False


def _kill_running(children: dict[str, subprocess.Popen]) -> None:
    """Kill the children still running (a run that failed or was interrupted), flight software first."""
    for name in ("fcc", "sim", "inject"):
        proc = children.get(name)
        if proc is not None and proc.poll() is None:
            proc.kill()
            proc.wait()


# ---------------------------------------------------------------------------------- command line
def add_arguments(p: argparse.ArgumentParser) -> None:
    """Add ``hil run``'s arguments.

    Parameters
    ----------
    p : argparse.ArgumentParser
        The ``run`` subcommand's parser.
    """
    p.add_argument("scenario", metavar="SCENARIO",
                   help="scenario file, or a name in configs/scenarios/ (nominal, plus40, realtime_nominal, ...)")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object instead of the table")
    p.add_argument("--plots", metavar="DIR", nargs="?", const="",
                   help="write PNG plots (reference, pitch, pitch rate, fins, latency) into DIR "
                        "(default: the output directory)")
    p.add_argument("--out", metavar="DIR", help="output directory (default: out/<scenario name>/)")
    p.add_argument("--record-bus", metavar="FILE",
                   help="record every frame with python-can's logger; the suffix picks the format (.asc, .blf, ...)")
    p.add_argument("--duration", type=float, metavar="S", help="override the scenario's duration_s")
    p.add_argument("--injector-rate", type=float, metavar="HZ",
                   help="override [faults.injector].rate_hz (a fault-intensity sweep; see hil faults)")
    p.add_argument("--gyro-ber", type=float, metavar="P",
                   help="override [faults.gyro].bit_error_rate (a bit-error-rate sweep; see hil faults)")
    p.add_argument("--fcc-clock", choices=("gyro", "wall"),
                   help="override the scenario's fcc_clock (real time only; wall reports the sample age)")
    p.add_argument("--transport", choices=("can", "mavlink"), default="can",
                   help="can: the ICD's CAN frames (default); mavlink: PX4-style HIL_SENSOR / "
                        "HIL_ACTUATOR_CONTROLS over UDP on loopback, same flight software")
    p.add_argument("--bus-interface", metavar="NAME",
                   help="python-can interface instead of the automatic choice (socketcan on vcan0, "
                        "else udp_multicast in a private network namespace)")
    p.add_argument("--bus-channel", metavar="CH", help="bus channel (vcan0, a multicast group, ...)")
    p.add_argument("--bus-port", type=int, metavar="N",
                   help="udp_multicast port (default 43113); with --transport mavlink the UDP port (default 4560)")
    p.add_argument("--netns", choices=("auto", "fresh"), default="auto",
                   help="udp_multicast: auto = re-execute into a private network namespace only when not "
                        "in one; fresh = always a new one (isolates concurrent runs)")
    p.add_argument("--mavlink", metavar="URL", nargs="?", const=DEFAULT_GROUND_URL,
                   help="give the flight software a ground link a ground station on the host reaches "
                        f"(default URL {DEFAULT_GROUND_URL}, where QGroundControl listens); relayed out of "
                        "the private network namespace of a udp_multicast bus; in lockstep its telemetry "
                        "keeps simulated time")
    p.add_argument("--no-progress", action="store_true", help="no progress line on stderr")




def _scenario_from_args(args: argparse.Namespace) -> Scenario:
    """The scenario named, with ``--duration``, ``--fcc-clock``, ``--injector-rate`` and ``--gyro-ber`` applied."""
    scenario = load_scenario(args.scenario)
    changes: dict[str, Any] = {}
    if args.duration is not None:
        if not args.duration > 0:
            raise ConfigError(f"--duration must be > 0 s, got {args.duration}")
        changes["duration_s"] = args.duration
    if args.fcc_clock:
        changes["fcc_clock"] = args.fcc_clock
    if args.injector_rate is not None:
        if scenario.injector is None:
            raise ConfigError(f"--injector-rate: {scenario.source} has no [faults.injector]")
        if not 0 < args.injector_rate <= 100_000:
            raise ConfigError(f"--injector-rate must be in (0, 100000] Hz, got {args.injector_rate}")
        changes["injector"] = dataclasses.replace(scenario.injector, rate_hz=args.injector_rate)
    if args.gyro_ber is not None:
        if scenario.gyro_faults is None:
            raise ConfigError(f"--gyro-ber: {scenario.source} has no [faults.gyro]")
        if not 0.0 <= args.gyro_ber <= 0.5:
            raise ConfigError(f"--gyro-ber must be in [0, 0.5], got {args.gyro_ber}")
        changes["gyro_faults"] = dataclasses.replace(scenario.gyro_faults, bit_error_rate=args.gyro_ber)
    return scenario.with_changes(**changes) if changes else scenario


#: The suffixes of python-can's bus log writers (``--record-bus``).
_RECORD_SUFFIXES = (".asc", ".blf", ".log", ".csv", ".trc", ".mf4", ".db")


def _bus_from_args(args: argparse.Namespace) -> BusChoice:
    """The run's bus, with the bus and ground-link options checked."""
    bus = choose_bus(args.bus_interface, args.bus_channel, args.bus_port, args.transport)
    if args.transport == "mavlink" and (args.record_bus or args.bus_interface):
        raise ConfigError("--record-bus and --bus-interface are CAN options; --transport mavlink has no bus")
    if args.bus_port is not None and not 0 < args.bus_port < 65536:
        raise ConfigError(f"--bus-port must be 1..65535, got {args.bus_port}")
    if args.mavlink:
        from flightsw.ground.transport import parse_ground_url
        parse_ground_url(args.mavlink, 57600)  # a malformed URL is a config error here, not in flightsw
    if args.record_bus and Path(args.record_bus).suffix.lower() not in _RECORD_SUFFIXES:
        raise ConfigError(f"--record-bus {args.record_bus}: use a python-can logger suffix (.asc, .blf, ...)")
    return bus


def main(args: argparse.Namespace) -> int:
    """``hil run``: check, fly, score, judge and report one scenario.

    Parameters
    ----------
    args : argparse.Namespace
        ``hil run``'s parsed arguments (`add_arguments`).

    Returns
    -------
    int
        0 every criterion holds; 1 one fails; 2 a config error; 3 the run itself
        failed (a process died, no bus, a resource that would not start).
    """
    try:
        scenario = _scenario_from_args(args)
        bus = _bus_from_args(args)
    except ConfigError as exc:
        print(f"hil run: config error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    try:
        flight_cfg = validate_flight_config(scenario, bus, args.fcc_clock)
    except ConfigError as exc:
        print(f"hil run: config error: {scenario.source} applied to the flight config: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    try:
        ensure_network_rule(bus, args.netns, args.mavlink)
    except (RuntimeError, OSError) as exc:
        print(f"hil run: cannot use {bus.describe()}: {exc}", file=sys.stderr)
        return EXIT_CANNOT_START
    out_dir = Path(args.out) if args.out else Path("out") / scenario.name
    print(f"hil run {scenario.name}: bus {bus.describe()}; output in {out_dir}", file=sys.stderr)
    if args.mavlink and bus.interface == "udp_multicast" and not host_relay_waiting():
        print(f"hil run: ground link {args.mavlink} inside this network namespace (not re-executed: no relay "
              "to the host; run hil run outside a namespace, or with --netns fresh, to reach one)",
              file=sys.stderr)
    try:
        facts = run_scenario(scenario, bus, out_dir, record_bus=args.record_bus, fcc_clock=args.fcc_clock,
                             show_progress=not args.no_progress, airframe_path=flight_cfg.airframe.source,
                             ground_url=args.mavlink)
    except ConfigError as exc:  # e.g. [faults.load] without stress-ng
        print(f"hil run: config error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except (BusUnavailableError, OSError) as exc:
        print(f"hil run: cannot run: {exc}", file=sys.stderr)
        return EXIT_CANNOT_START
    finally:
        from hil.ground_relay import stop_host_side
        host_counts = stop_host_side()  # None unless this run was re-executed behind one
    if facts.get("ground_link") and facts["ground_link"]["relay"] is not None:
        facts["ground_link"]["relay"]["host_side"] = host_counts
    summary = _judged(scenario, bus, out_dir, flight_cfg.control.fin_limit_rad, facts)
    _report(args, scenario, summary, out_dir)
    if facts["errors"] and not summary["results"]:
        return EXIT_CANNOT_START
    return EXIT_OK if summary["passed"] else (EXIT_CANNOT_START if facts["errors"] else EXIT_CHECK_FAILED)


def _judged(scenario: Scenario, bus: BusChoice, out_dir: Path, fin_limit_rad: float,
            facts: dict[str, Any]) -> dict[str, Any]:
    """The run's summary: its figures scored from what it left, judged against the scenario's criteria."""
    paths = RunPaths(out_dir)
    results: dict[str, Any] = {}
    if paths.sim_trace.is_file():
        try:
            results = score_run(scenario, paths, fin_limit_rad)
        except (OSError, ValueError, KeyError) as exc:
            facts["errors"].append(f"could not score the run: {exc}")
    else:
        facts["errors"].append("no simulator trace: nothing to score")
    acceptance, passed = judge(scenario, results, facts["errors"])
    return {"scenario": scenario.to_dict(), "bus": bus.describe(), "out_dir": str(out_dir),
            "results": results, "acceptance": acceptance, "passed": passed, **facts}


def _report(args: argparse.Namespace, scenario: Scenario, summary: dict[str, Any], out_dir: Path) -> None:
    """Plots (``--plots``), summary.json, and the verdict table or the JSON on stdout."""
    paths = RunPaths(out_dir)
    if args.plots is not None and summary["results"]:
        from hil.run_plots import write_run_plots
        plot_dir = Path(args.plots) if args.plots else out_dir
        try:
            summary["plots"] = write_run_plots(scenario, paths, plot_dir)
        except (OSError, ValueError) as exc:
            summary["errors"].append(f"plots failed: {exc}")
    from hil.metrics import json_safe
    paths.summary.write_text(json.dumps(json_safe(summary), indent=1, default=str))
    if args.json:
        print(json.dumps(json_safe(summary), indent=1, default=str))
    else:
        print(format_verdict(summary))
        if summary.get("plots"):
            print("plots: " + ", ".join(summary["plots"]))
