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

Examples::

    hil run nominal                        # configs/scenarios/nominal.toml, results in out/nominal/
    hil run configs/scenarios/plus40.toml --plots out/plus40 --record-bus out/plus40/bus.asc
    hil run realtime_nominal --json
    hil run nominal --mavlink              # QGroundControl / MAVProxy on the host, udp 14550
"""

from __future__ import annotations

import argparse
import json
import math
import os
import select
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

from flightsw.base.errors import BusUnavailableError
from flightsw.base.schema import ConfigError
from flightsw.devices.can_bus import (
    DEFAULT_UDP_MULTICAST_GROUP,
    choose_default_bus,
    private_network_namespace,
)
from hil.load import LoadGenerator
from hil.scenario import Scenario, flatten_overrides, load_scenario
from hil.scoring import format_verdict, judge, score_run

__all__ = ["BusChoice", "choose_bus", "sim_command", "flightsw_command", "RunPaths", "run_scenario",
           "add_arguments", "main"]

#: flightsw overrides for any SIL run: no real-time privileges needed on a desktop or CI box.
SIL_FLIGHT_SETS = ("realtime.sched_fifo_priority=0", "realtime.lock_memory=false")
#: Environment marker of a process re-executed by ``--netns fresh`` (loop guard).
FRESH_NETNS_ENV = "HIL_RUN_FRESH_NETNS"
EXIT_PASS, EXIT_FAIL, EXIT_CONFIG, EXIT_RUN = 0, 1, 2, 3
#: How long ``hil inject`` may take to listen on the bus before the run is given up.
INJECTOR_START_TIMEOUT_S = 60.0


# ---------------------------------------------------------------------------------- the bus
class BusChoice:
    """Interface, channel, optional udp port, and why."""

    def __init__(self, interface: str, channel: str, port: int | None, reason: str) -> None:
        self.interface, self.channel, self.port, self.reason = interface, channel, port, reason

    def describe(self) -> str:
        port = f" port {self.port}" if self.port else ""
        return f"{self.interface} {self.channel}{port} ({self.reason})"


#: The MAVLink HIL transport's endpoint when ``--transport mavlink`` (PX4's port).
MAVLINK_HIL_HOST, MAVLINK_HIL_PORT = "127.0.0.1", 4560


def choose_bus(interface: str | None, channel: str | None, port: int | None,
               transport: str = "can") -> BusChoice:
    """The bus for this run: the override, else vcan0, else udp_multicast (see module docstring).

    With ``transport = "mavlink"`` there is no CAN bus: the devices talk PX4's
    HIL MAVLink over UDP on loopback (``port`` picks the UDP port).
    """
    if transport == "mavlink":
        return BusChoice("mavlink", MAVLINK_HIL_HOST, port or MAVLINK_HIL_PORT,
                         "--transport mavlink: HIL_SENSOR / HIL_ACTUATOR_CONTROLS over UDP on loopback")
    if interface:
        if not channel:
            channel = DEFAULT_UDP_MULTICAST_GROUP if interface == "udp_multicast" else None
        if not channel:
            raise ConfigError(f"--bus-channel is needed with --bus-interface {interface}")
        return BusChoice(interface, channel, port, "chosen with --bus-interface")
    iface, default_channel, reason = choose_default_bus()
    return BusChoice(iface, channel or default_channel, port, reason)


def _reexec_fresh_netns() -> None:
    """Re-execute this program in a new private network namespace (once)."""
    from hil.netns import NETNS_ENV_VAR, _probe_unshare, isolated_command

    _probe_unshare()
    os.environ[FRESH_NETNS_ENV] = "1"
    os.environ[NETNS_ENV_VAR] = "1"
    command = isolated_command([sys.executable, *sys.orig_argv[1:]])
    sys.stdout.flush()
    sys.stderr.flush()
    os.execvp(command[0], command)


def ensure_network_rule(bus: BusChoice, netns: str, ground_url: str | None = None) -> None:
    """udp_multicast only in a private network namespace: re-execute into one when needed.

    Returns in the namespace the run may use; may replace the process (exec).
    With a UDP ``ground_url`` (``--mavlink``), the ground link's host-side relay
    is started first (:mod:`hil.ground_relay`), so that a ground station on
    the host reaches the flight software in the namespace.
    """
    if bus.interface != "udp_multicast":
        return  # SocketCAN, or MAVLink on 127.0.0.1: nothing can leave the machine
    fresh = netns == "fresh" and not os.environ.get(FRESH_NETNS_ENV)
    if fresh or not private_network_namespace():
        why = ("--netns fresh" if fresh else
               "this namespace has other interfaces than lo, and multicast must not leave the machine")
        print(f"hil run: udp_multicast needs a private network namespace ({why}); re-executing in a new one",
              file=sys.stderr)
        if ground_url and _is_udp(ground_url):
            from hil.ground_relay import start_host_side
            start_host_side(ground_url)
            print(f"hil run: ground link {ground_url} relayed out of the namespace (hil/ground_relay.py)",
                  file=sys.stderr)
        if fresh:
            _reexec_fresh_netns()
        from hil.netns import reexec_in_private_netns
        reexec_in_private_netns()


#: ``--mavlink`` without a value: where QGroundControl and MAVProxy listen by default.
DEFAULT_GROUND_URL = "udpout:127.0.0.1:14550"


def _is_udp(url: str) -> bool:
    return url.split(":", 1)[0] in ("udpout", "udpin", "udp")


# ---------------------------------------------------------------------------------- commands
class RunPaths:
    """Files of one run in ``out_dir``."""

    def __init__(self, out_dir: Path) -> None:
        # Absolute: relative to the caller's working directory, whatever the children's.
        self.out_dir = Path(out_dir).absolute()
        self.flight_log = self.out_dir / "flight.log"
        self.fcc_summary = self.out_dir / "flightsw_summary.json"
        self.fcc_stderr = self.out_dir / "flightsw.stderr.log"
        self.sim_trace = self.out_dir / "sim_trace.npz"
        self.sim_summary = self.out_dir / "sim_summary.json"
        self.sim_stderr = self.out_dir / "sim.stderr.log"
        self.summary = self.out_dir / "summary.json"
        self.injection = self.out_dir / "injection.json"
        self.inject_stderr = self.out_dir / "inject.stderr.log"
        self.ground_relay = self.out_dir / "ground_relay.json"


def _bus_args(bus: BusChoice, flag_prefix: str) -> list[str]:
    if bus.interface == "mavlink":
        if flag_prefix == "bus":  # the simulator sends to where the flight software listens
            return ["--transport", "mavlink", "--mavlink-url", f"udpout:{bus.channel}:{bus.port}"]
        return ["--transport", "mavlink"]
    return [f"--{flag_prefix}-interface", bus.interface, f"--{flag_prefix}-channel", bus.channel]


def sim_command(scenario: Scenario, bus: BusChoice, paths: RunPaths, airframe_path: str, *,
                progress_fd: int | None = None, duration_s: float | None = None) -> list[str]:
    """The ``hil sim`` command line for this scenario."""
    cmd = [sys.executable, "-m", "hil", "sim", "--scenario", scenario.source, "--config", airframe_path,
           *_bus_args(bus, "bus"), "--trace", str(paths.sim_trace), "--summary-json", str(paths.sim_summary),
           "--time-mode", scenario.time_mode, "--duration", repr(duration_s or scenario.duration_s)]
    if bus.port and bus.interface != "mavlink":
        cmd += ["--bus-port", str(bus.port)]
    if progress_fd is not None:
        cmd += ["--progress-fd", str(progress_fd)]
    if scenario.gyro_faults is not None:  # the file's, or --gyro-ber's
        cmd += ["--gyro-ber", repr(scenario.gyro_faults.bit_error_rate)]
    return cmd


def inject_command(scenario: Scenario, bus: BusChoice, paths: RunPaths) -> list[str]:
    """The ``hil inject`` command line for the scenario's [faults.injector] (lockstep: simulated pacing)."""
    inj = scenario.injector
    assert inj is not None
    if bus.interface == "mavlink":
        raise ConfigError(f"{scenario.source}: [faults.injector] needs a CAN bus, not --transport mavlink")
    cmd = [sys.executable, "-m", "hil", "inject", "--kind", inj.kind, "--rate-hz", repr(inj.rate_hz),
           "--start-s", repr(inj.start_s), "--duration-s", repr(inj.duration_s),
           "--pacing", "samples" if scenario.time_mode == "lockstep" else "wall",
           "--value-rad-s", repr(inj.value_rad_s), "--delay-s", repr(inj.delay_s), "--seed", str(inj.seed),
           "--controller-state", inj.controller_state,
           "--timeout-s", repr(scenario.duration_s * 20 + 120), *_bus_args(bus, "bus"), "--json", str(paths.injection)]
    if bus.port:
        cmd += ["--bus-port", str(bus.port)]
    return cmd


def flight_sets(scenario: Scenario) -> list[str]:
    """The ``--set`` overrides flightsw gets for this scenario, in order (later ones win)."""
    sets = list(SIL_FLIGHT_SETS)
    sets.append(f"control.law={json.dumps(scenario.law)}")
    sets.append("reference.schedule=[" + ", ".join(f"[{t!r}, {p!r}]" for t, p in scenario.schedule) + "]")
    if scenario.time_mode == "lockstep":
        sets.append(f"clock.watchdog_s={scenario.sim.fcc_watchdog_s!r}")
    sets += flatten_overrides(scenario.flight_overrides)
    sets += flatten_overrides(scenario.airframe_overrides, "airframe_overrides.")
    return sets


def flightsw_command(scenario: Scenario, bus: BusChoice, paths: RunPaths, *,
                     fcc_clock: str | None = None, ground_url: str | None = None) -> list[str]:
    """The ``flightsw run`` command line: the flight software as onboard, plus config overrides.

    With ``ground_url``, the flight software's ground link (``--mavlink``); in
    lockstep it runs inline in the telemetry rate group, so that its streams
    keep simulated time (rates per simulated second).
    """
    cmd = [sys.executable, "-m", "flightsw", "run", *_bus_args(bus, "can"),
           "--clock", fcc_clock or scenario.fcc_clock, "--log", str(paths.flight_log),
           "--summary-json", str(paths.fcc_summary)]
    if scenario.flight_config:
        cmd += ["--config", scenario.flight_config]
    sets = flight_sets(scenario) + _link_sets(bus)
    if ground_url:
        cmd += ["--mavlink", ground_url]
        if scenario.time_mode == "lockstep":
            sets.append('mavlink.process="inline"')
    for s in sets:
        cmd += ["--set", s]
    return cmd


def _link_sets(bus: BusChoice) -> list[str]:
    if bus.interface == "mavlink":
        return [f'device_link.mavlink_url="udpin:{bus.channel}:{bus.port}"']
    return [f"bus.udp_port={bus.port}"] if bus.port else []


def validate_flight_config(scenario: Scenario, bus: BusChoice, fcc_clock: str | None):
    """Load the flight config with the run's overrides here, so errors show before anything starts."""
    from flightsw.app.config import load_flight
    from flightsw.app.run import parse_sets

    overrides = parse_sets(flight_sets(scenario) + _link_sets(bus))
    airframe = overrides.pop("airframe_overrides", None)
    if bus.interface == "mavlink":
        overrides.setdefault("device_link", {})["transport"] = "mavlink"
    else:
        overrides.setdefault("bus", {}).update(interface=bus.interface, channel=bus.channel)
    overrides.setdefault("clock", {})["source"] = fcc_clock or scenario.fcc_clock
    return load_flight(scenario.flight_config, overrides, airframe)


# ---------------------------------------------------------------------------------- running
class _Progress:
    """Reads the simulator's progress lines; prints one progress line on stderr."""

    def __init__(self, read_fd: int, label: str, show: bool) -> None:
        self.sim_time_s = 0.0
        self.duration_s = math.nan
        self.ended = threading.Event()
        self._label = label
        self._show = show
        self._tty = sys.stderr.isatty()
        self._started = time.monotonic()
        self._last_print = 0.0
        self._last_quarter = -1
        self._thread = threading.Thread(target=self._read, args=(read_fd,), daemon=True)
        self._thread.start()

    def _read(self, fd: int) -> None:
        with os.fdopen(fd, "r") as stream:
            for line in stream:
                parts = line.split()
                if parts and parts[0] == "end":
                    self.ended.set()
                    continue
                try:
                    self.sim_time_s = float(parts[0])
                    self.duration_s = float(parts[1])
                except (IndexError, ValueError):
                    continue
        self.ended.set()

    def show(self, final: bool = False) -> None:
        if not self._show or self.duration_s != self.duration_s:  # nothing heard yet
            return
        wall = time.monotonic() - self._started
        d = self.duration_s
        text = (f"hil run {self._label}: t = {self.sim_time_s:6.1f}/{d:.1f} s simulated, "
                f"{wall:5.1f} s wall")
        if self._tty:
            if final or wall - self._last_print >= 0.2:
                self._last_print = wall
                print("\r" + text, end="\n" if final else "", file=sys.stderr, flush=True)
            return
        quarter = int(4 * self.sim_time_s / d) if d == d and d > 0 else 0
        if quarter > self._last_quarter or final:
            self._last_quarter = quarter
            print(text, file=sys.stderr, flush=True)


def _stop(proc: subprocess.Popen | None, timeout_s: float, name: str, errors: list[str]) -> int | None:
    """SIGTERM, wait, SIGKILL if needed; returns the exit status."""
    if proc is None:
        return None
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            errors.append(f"{name} did not stop within {timeout_s:g} s of SIGTERM; killed")
            proc.kill()
            proc.wait()
    return proc.returncode


def _start_recorder(bus: BusChoice, path: str):
    import can

    from flightsw.devices.can_bus import open_bus

    kwargs = {"port": bus.port} if bus.port and bus.interface == "udp_multicast" else {}
    rec_bus = open_bus(bus.interface, bus.channel, **kwargs)
    logger = can.Logger(path)
    notifier = can.Notifier(rec_bus, [logger], timeout=0.1)
    return rec_bus, logger, notifier


def run_scenario(scenario: Scenario, bus: BusChoice, out_dir: Path, *, airframe_path: str,
                 record_bus: str | None = None, fcc_clock: str | None = None,
                 show_progress: bool = True, ground_url: str | None = None) -> dict[str, Any]:
    """Start both processes, wait for the simulated flight, stop both; returns run facts.

    Parameters
    ----------
    scenario : Scenario
    bus : BusChoice
    out_dir : Path
        Gets the flight log, the simulator's trace, both summaries and stderr logs.
    airframe_path : str
        The airframe config the flight config names (the simulator flies the same one).
    record_bus : str, optional
        Bus log path for python-can's logger (.asc, .blf, ...).
    fcc_clock : str, optional
        Overrides the scenario's fcc_clock.
    show_progress : bool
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
    """
    paths = RunPaths(out_dir)
    paths.out_dir.mkdir(parents=True, exist_ok=True)
    for stale in (paths.flight_log, paths.fcc_summary, paths.sim_trace, paths.sim_summary, paths.injection,
                  paths.ground_relay):
        stale.unlink(missing_ok=True)
    errors: list[str] = []
    relay = _start_netns_relay(ground_url, paths) if ground_url else None
    flight_url = relay[2] if relay else ground_url
    recorder = _start_recorder(bus, record_bus) if record_bus else None
    read_fd, write_fd = os.pipe()
    progress = _Progress(read_fd, scenario.name, show_progress)
    sim = fcc = injector = None
    load = LoadGenerator(scenario.load) if scenario.load is not None else None
    sim_status = fcc_status = None
    t_start = t_flight_end = time.monotonic()
    interrupted = False
    sim_err = open(paths.sim_stderr, "w")
    fcc_err = open(paths.fcc_stderr, "w")
    inj_err = open(paths.inject_stderr, "w") if scenario.injector is not None else None
    try:
        if scenario.injector is not None:  # first: it keeps simulated time by the gyro's frames
            injector = subprocess.Popen(inject_command(scenario, bus, paths), stdin=subprocess.DEVNULL,
                                        stdout=subprocess.PIPE, stderr=inj_err)
            # Its start-up (imports, the DBC) may take longer than a whole lockstep flight:
            # the simulator starts once it listens, or the fault would be flown without it.
            _wait_ready(injector, INJECTOR_START_TIMEOUT_S, "hil inject", paths.inject_stderr)
        # The simulator first: in lockstep it repeats sample 0 until the flight software is up.
        sim = subprocess.Popen(sim_command(scenario, bus, paths, airframe_path, progress_fd=write_fd),
                               stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=sim_err,
                               pass_fds=(write_fd,))
        os.close(write_fd)
        write_fd = -1
        fcc = subprocess.Popen(flightsw_command(scenario, bus, paths, fcc_clock=fcc_clock, ground_url=flight_url),
                               stdin=subprocess.DEVNULL, stdout=fcc_err, stderr=fcc_err)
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
            interrupted = True
            errors.append("interrupted (SIGINT): both processes stopped, partial results")
        t_flight_end = time.monotonic()
        # Stop the flight software at once: every watchdog release after the last sample
        # would add a record to the flight log.
        fcc_status = _stop(fcc, 10.0 + scenario.sim.fcc_watchdog_s, "flightsw", errors)
        if injector is not None:
            _stop(injector, 10.0, "hil inject", errors)
        if errors or interrupted:
            sim_status = _stop(sim, 30.0, "hil sim", errors)
        else:  # it ends by itself and writes its trace
            sim_status = _wait(sim, 60.0, "hil sim", errors)
        progress.show(final=True)
    finally:
        if load is not None:
            load.stop()
        for proc in (fcc, sim, injector):
            if proc is not None and proc.poll() is None:
                proc.kill()
                proc.wait()
        if write_fd >= 0:
            os.close(write_fd)
        sim_err.close()
        fcc_err.close()
        if inj_err is not None:
            inj_err.close()
        if recorder is not None:
            rec_bus, _, notifier = recorder
            try:
                notifier.stop()  # stops the logger too (python-can stops every listener)
            finally:
                rec_bus.shutdown()
        ground = _stop_netns_relay(relay, paths, errors) if relay else None
    if load is not None and load.started_at_sim_s is None:
        errors.append(f"[faults.load]: the flight ended before the load's start ({scenario.load.start_s} s)")
    if sim_status not in (0, None):
        errors.append(f"hil sim exited with status {sim_status} (see {paths.sim_stderr}): "
                      + _last_line(paths.sim_stderr))
    if fcc_status not in (0, None) and not any("flightsw exited" in e for e in errors):
        errors.append(f"flightsw exited with status {fcc_status} (see {paths.fcc_stderr}): "
                      + _last_line(paths.fcc_stderr))
    return {"errors": errors, "sim_status": sim_status, "flightsw_status": fcc_status,
            "wall_s": time.monotonic() - t_start, "flight_wall_s": t_flight_end - t_start,
            "paths": {k: str(v) for k, v in vars(paths).items()}, "record_bus": record_bus,
            "load": load.facts() if load is not None else None,
            "ground_link": ({"url": ground_url, "flight_url": flight_url,
                             "relay": {"netns_side": ground} if relay else None} if ground_url else None)}


def _host_relay_waiting() -> bool:
    from hil.ground_relay import RELAY_DIR_ENV
    directory = os.environ.get(RELAY_DIR_ENV)
    return bool(directory) and Path(directory).is_dir()


def _start_netns_relay(ground_url: str, paths: RunPaths):
    """The namespace's side of the ground-link relay, when the host side is waiting for it."""
    from hil.ground_relay import RELAY_DIR_ENV, start_netns_side
    if not _is_udp(ground_url) or not _host_relay_waiting():
        return None
    return start_netns_side(os.environ[RELAY_DIR_ENV], paths.ground_relay)


def _stop_netns_relay(relay, paths: RunPaths, errors: list[str]) -> dict | None:
    """Close its stop pipe, wait for it, and read its counts."""
    proc, stop_write, _ = relay
    os.close(stop_write)
    try:
        proc.wait(10.0)
    except subprocess.TimeoutExpired:
        errors.append("the ground-link relay did not stop within 10 s; killed")
        proc.kill()
        proc.wait()
    try:
        return json.loads(paths.ground_relay.read_text())
    except (OSError, ValueError):
        return None


def _wait_ready(proc: subprocess.Popen, timeout_s: float, name: str, stderr_path: Path) -> None:
    """Wait for a child's "ready" line on its stdout; OSError (a run that cannot start) if none comes."""
    assert proc.stdout is not None
    ready, _, _ = select.select([proc.stdout], [], [], timeout_s)
    line = proc.stdout.readline() if ready else b""
    if line.strip() != b"ready":
        proc.kill()
        proc.wait()
        raise OSError(f"{name} did not start within {timeout_s:g} s (see {stderr_path}): "
                      + _last_line(stderr_path))


def _wait(proc: subprocess.Popen, timeout_s: float, name: str, errors: list[str]) -> int | None:
    try:
        return proc.wait(timeout_s)
    except subprocess.TimeoutExpired:
        return _stop(proc, 10.0, name, errors)


def _last_line(path: Path) -> str:
    try:
        lines = [ln for ln in Path(path).read_text(errors="replace").splitlines() if ln.strip()]
    except OSError:
        return ""
    return lines[-1] if lines else ""


# ---------------------------------------------------------------------------------- command line
def add_arguments(p: argparse.ArgumentParser) -> None:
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


def main(args: argparse.Namespace) -> int:
    try:
        scenario = load_scenario(args.scenario)
        changes = {}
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
            import dataclasses
            changes["injector"] = dataclasses.replace(scenario.injector, rate_hz=args.injector_rate)
        if args.gyro_ber is not None:
            if scenario.gyro_faults is None:
                raise ConfigError(f"--gyro-ber: {scenario.source} has no [faults.gyro]")
            if not 0.0 <= args.gyro_ber <= 0.5:
                raise ConfigError(f"--gyro-ber must be in [0, 0.5], got {args.gyro_ber}")
            import dataclasses
            changes["gyro_faults"] = dataclasses.replace(scenario.gyro_faults, bit_error_rate=args.gyro_ber)
        if changes:
            scenario = scenario.with_changes(**changes)
        bus = choose_bus(args.bus_interface, args.bus_channel, args.bus_port, args.transport)
        if args.transport == "mavlink" and (args.record_bus or args.bus_interface):
            raise ConfigError("--record-bus and --bus-interface are CAN options; --transport mavlink has no bus")
        if args.bus_port is not None and not 0 < args.bus_port < 65536:
            raise ConfigError(f"--bus-port must be 1..65535, got {args.bus_port}")
        if args.mavlink:
            from flightsw.ground.transport import parse_ground_url
            parse_ground_url(args.mavlink, 57600)  # a malformed URL is a config error here, not in flightsw
        if args.record_bus and Path(args.record_bus).suffix.lower() not in (".asc", ".blf", ".log", ".csv",
                                                                            ".trc", ".mf4", ".db"):
            raise ConfigError(f"--record-bus {args.record_bus}: use a python-can logger suffix (.asc, .blf, ...)")
    except ConfigError as exc:
        print(f"hil run: config error: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    try:
        flight_cfg = validate_flight_config(scenario, bus, args.fcc_clock)
    except ConfigError as exc:
        print(f"hil run: config error: {scenario.source} applied to the flight config: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    try:
        ensure_network_rule(bus, args.netns, args.mavlink)
    except (RuntimeError, OSError) as exc:
        print(f"hil run: cannot use {bus.describe()}: {exc}", file=sys.stderr)
        return EXIT_RUN
    out_dir = Path(args.out) if args.out else Path("out") / scenario.name
    print(f"hil run {scenario.name}: bus {bus.describe()}; output in {out_dir}", file=sys.stderr)
    if args.mavlink and bus.interface == "udp_multicast" and not _host_relay_waiting():
        print(f"hil run: ground link {args.mavlink} inside this network namespace (not re-executed: no relay "
              "to the host; run hil run outside a namespace, or with --netns fresh, to reach one)",
              file=sys.stderr)
    try:
        facts = run_scenario(scenario, bus, out_dir, record_bus=args.record_bus, fcc_clock=args.fcc_clock,
                             show_progress=not args.no_progress, airframe_path=flight_cfg.airframe.source,
                             ground_url=args.mavlink)
    except ConfigError as exc:  # e.g. [faults.load] without stress-ng
        print(f"hil run: config error: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    except (BusUnavailableError, OSError) as exc:
        print(f"hil run: cannot run: {exc}", file=sys.stderr)
        return EXIT_RUN
    finally:
        from hil.ground_relay import stop_host_side
        host_counts = stop_host_side()  # None unless this run was re-executed behind one
    if facts.get("ground_link") and facts["ground_link"]["relay"] is not None:
        facts["ground_link"]["relay"]["host_side"] = host_counts
    paths = RunPaths(out_dir)
    results: dict[str, Any] = {}
    if paths.sim_trace.is_file():
        try:
            results = score_run(scenario, paths, flight_cfg.control.fin_limit_rad)
        except (OSError, ValueError, KeyError) as exc:
            facts["errors"].append(f"could not score the run: {exc}")
    else:
        facts["errors"].append("no simulator trace: nothing to score")
    acceptance, passed = judge(scenario, results, facts["errors"])
    summary = {"scenario": scenario.to_dict(), "bus": bus.describe(), "out_dir": str(out_dir),
               "results": results, "acceptance": acceptance, "passed": passed, **facts}
    if args.plots is not None and results:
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
    if facts["errors"] and not results:
        return EXIT_RUN
    return EXIT_PASS if passed else (EXIT_RUN if facts["errors"] else EXIT_FAIL)
