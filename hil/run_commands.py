"""The files and command lines of one ``hil run``: what each of its processes is started with.

:class:`RunPaths` names the files of a run in its output directory;
:func:`sim_command`, :func:`flightsw_command` and :func:`inject_command` give the
command lines of ``hil sim``, the unmodified flight software (``flightsw run``,
only config overrides: :func:`flight_sets`) and ``hil inject``.
:func:`validate_flight_config` loads the flight config with the run's
overrides, so that a bad one is told before anything starts.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from flightsw.base.schema import ConfigError
from hil.run_bus import BusChoice
from hil.scenario import Scenario, flatten_overrides

__all__ = ["SIL_FLIGHT_SETS", "RunPaths", "sim_command", "inject_command", "flight_sets", "flightsw_command",
           "validate_flight_config"]

#: flightsw overrides for any SIL run: no real-time privileges needed on a desktop or CI box.
SIL_FLIGHT_SETS = ("realtime.sched_fifo_priority=0", "realtime.lock_memory=false")


class RunPaths:
    """Files of one run in ``out_dir``.

    Parameters
    ----------
    out_dir : Path
        The run's output directory (made absolute: the children's working directory may differ).
    """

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
    """The ``hil sim`` command line for this scenario.

    Parameters
    ----------
    scenario : Scenario
        The scenario flown.
    bus : BusChoice
        The run's bus.
    paths : RunPaths
        Where the trace and the summary go.
    airframe_path : str
        The airframe config the flight config names (the simulator flies the same one).
    progress_fd : int, optional
        A pipe's write end for the progress lines.
    duration_s : float, optional
        Overrides the scenario's duration.

    Returns
    -------
    list of str
    """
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
    """The ``hil inject`` command line for the scenario's [faults.injector] (lockstep: simulated pacing).

    Parameters
    ----------
    scenario : Scenario
        Has an ``injector``.
    bus : BusChoice
        The run's bus (a CAN bus).
    paths : RunPaths
        Where the injection's record goes.

    Returns
    -------
    list of str

    Raises
    ------
    ConfigError
        The bus is the MAVLink transport's.
    """
    inj = scenario.injector
    assert inj is not None
    if bus.interface == "mavlink":
        raise ConfigError(f"{scenario.source}: [faults.injector] needs a CAN bus, not --transport mavlink")
    cmd = [sys.executable, "-m", "hil", "inject", "--kind", inj.kind, "--rate-hz", repr(inj.rate_hz),
           "--start-s", repr(inj.start_s), "--duration-s", repr(inj.duration_s),
           "--pacing", "samples" if scenario.time_mode == "lockstep" else "wall",
           "--value-rad-s", repr(inj.value_rad_s),
           "--step-rad-s", repr(inj.step_rad_s), "--delay-s", repr(inj.delay_s), "--seed", str(inj.seed),
           "--controller-state", inj.controller_state,
           "--timeout-s", repr(scenario.duration_s * 20 + 120), *_bus_args(bus, "bus"), "--json", str(paths.injection)]
    if bus.port:
        cmd += ["--bus-port", str(bus.port)]
    return cmd


def flight_sets(scenario: Scenario) -> list[str]:
    """The ``--set`` overrides flightsw gets for this scenario, in order (later ones win).

    Parameters
    ----------
    scenario : Scenario
        Its law, schedule, watchdog and overrides.

    Returns
    -------
    list of str
        ``TABLE.KEY=VALUE`` items.
    """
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

    Parameters
    ----------
    scenario : Scenario
        The scenario flown.
    bus : BusChoice
        The run's bus.
    paths : RunPaths
        Where the flight log and the summary go.
    fcc_clock : str, optional
        Overrides the scenario's fcc_clock.
    ground_url : str, optional
        The flight software's ground link (``--mavlink``).

    Returns
    -------
    list of str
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
    """Load the flight config with the run's overrides here, so errors show before anything starts.

    Parameters
    ----------
    scenario : Scenario
        The scenario flown.
    bus : BusChoice
        The run's bus.
    fcc_clock : str or None
        Overrides the scenario's fcc_clock.

    Returns
    -------
    FlightConfig
        The flight config as ``flightsw run`` will load it.

    Raises
    ------
    ConfigError
        The overrides make it invalid.
    """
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

