"""The flight config (configs/flight.toml), validated, plus command-line overrides.

Assembled from each layer's sections: [bus] and [device_link] (devices),
[clock] and [realtime] (timing), [control], [modes] and [reference] (control),
[mavlink] (ground), and [log] and [debug] here; ``airframe`` names the airframe config,
loaded with it.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from flightsw.base.schema import ConfigError, build_section, load_toml, merged, spec
from flightsw.configs import FLIGHT_TOML
from flightsw.control.airframe import AirframeConfig, load_airframe
from flightsw.control.settings import (
    ActuatorMonitorSection,
    ControlSection,
    ModesSection,
    ReferenceSection,
    parse_schedule,
)
from flightsw.devices.settings import BusHealthSection, BusSection, DeviceLinkSection, GyroStreamSection
from flightsw.ground.settings import MavlinkSection
from flightsw.timing.settings import ClockSection, RealtimeSection

#: The flight config ``flightsw run`` flies unless ``--config`` names another.
DEFAULT_FLIGHT_PATH = FLIGHT_TOML


@dataclass(frozen=True)
class LogSection:
    """[log]: where the flight log goes (:mod:`flightsw.app.flight_log`)."""

    path: str = spec(default="", doc='flight log file, relative to the working directory; "" = no log '
                                     '(or one new log per run in `directory`)')
    directory: str = spec(default="", doc='with path = "": a new log per run here, '
                                          'flight-YYYYMMDDTHHMMSSZ-PID.log, never overwriting one; '
                                          'relative to the working directory; "" = none')
    keep_newest: int = spec(default=50, ge=1, doc="directory mode: at start, the oldest logs are deleted so that "
                                                  "the directory holds at most this many with the new one")
    max_total_mb: float = spec(default=1024.0, ge=0.0, doc="directory mode: at start, the oldest logs are "
                                                           "deleted until the old ones total at most this, "
                                                           "MB (1e6 B); 0 = no limit")
    min_free_mb: float = spec(default=100.0, ge=0.0, doc="logging stops (the flight goes on) when the log's file "
                                                         "system has less free, MB, checked once a second; "
                                                         "0 = never")
    max_file_mb: float = spec(default=0.0, ge=0.0, doc="logging stops (the flight goes on) before this run's log "
                                                       "passes this size, MB; 0 = no cap")


@dataclass(frozen=True)
class DebugSection:
    """[debug]: fault injection for tests of the supervision (:mod:`flightsw.app.debug_stall`); never in flight."""

    stall_control_after_s: float = spec(ge=0.0, default=0.0,
                                        doc="test only: from this many seconds after the first control "
                                            "cycle, every control cycle overruns; 0 = off (nothing wired)")
    stall_cycle_s: float = spec(gt=0.0, le=60.0, default=0.03,
                                doc="test only: sleep per stalled control cycle, s (longer than the "
                                    "period: overruns; seconds: a hung loop)")


@dataclass(frozen=True)
class FlightConfig:
    """The whole flight config: one section per table and the airframe it names.

    Attributes
    ----------
    airframe : AirframeConfig
        The airframe config the file names (relative to the file), with any
        airframe overrides applied.
    source : str
        The file it came from.
    """

    bus: BusSection
    device_link: DeviceLinkSection
    gyro_stream: GyroStreamSection
    bus_health: BusHealthSection
    clock: ClockSection
    realtime: RealtimeSection
    control: ControlSection
    modes: ModesSection
    reference: ReferenceSection
    log: LogSection
    mavlink: MavlinkSection
    airframe: AirframeConfig
    source: str = "<memory>"
    actuator_monitor: ActuatorMonitorSection = ActuatorMonitorSection()
    debug: DebugSection = DebugSection()


_SECTIONS = {"bus": BusSection, "device_link": DeviceLinkSection, "gyro_stream": GyroStreamSection,
             "bus_health": BusHealthSection,
             "clock": ClockSection, "realtime": RealtimeSection, "control": ControlSection,
             "modes": ModesSection, "reference": ReferenceSection, "log": LogSection, "mavlink": MavlinkSection,
             "actuator_monitor": ActuatorMonitorSection, "debug": DebugSection}


def flight_from_dict(raw: Mapping[str, Any], source: str, base_dir: Path,
                     airframe_overrides: Mapping[str, Any] | None = None) -> FlightConfig:
    """Validate a parsed flight TOML document (``schema = "flight/1"``) and load its airframe.

    Parameters
    ----------
    raw : mapping
        The parsed document, overrides merged in.
    source : str
        Its file, for error messages.
    base_dir : Path
        The directory a relative ``airframe`` path is relative to.
    airframe_overrides : mapping, optional
        Tables and keys merged into the airframe config before it is validated.

    Returns
    -------
    FlightConfig
        Every section built and checked; absent tables take their defaults.

    Raises
    ------
    ConfigError
        On a wrong schema, an unknown table or key, a missing airframe, a
        value out of bounds, a bad schedule or CPU number; the message names
        the file and key.
    """
    if raw.get("schema") != "flight/1":
        raise ConfigError(f"{source}: schema: expected \"flight/1\", got {raw.get('schema')!r}")
    unknown = sorted(set(raw) - set(_SECTIONS) - {"schema", "airframe"})
    if unknown:
        raise ConfigError(f"{source}: unknown table(s) or key(s) {', '.join(unknown)}")
    if not isinstance(raw.get("airframe"), str):
        raise ConfigError(f"{source}: airframe: expected the path of an airframe config")
    sections = {}
    for name, cls in _SECTIONS.items():
        table = raw.get(name, {})
        if name == "reference" and isinstance(table, Mapping) and "schedule" in table:
            schedule = parse_schedule(table["schedule"], f"{source}: [reference].schedule")
            table = {k: v for k, v in table.items() if k != "schedule"}
            sections[name] = dataclasses.replace(build_section(cls, table, f"{source}: [{name}]"),
                                                 schedule=schedule)
            continue
        sections[name] = build_section(cls, table, f"{source}: [{name}]")
    cpus = sections["realtime"].cpu_affinity
    if any(c < 0 for c in cpus):
        raise ConfigError(f"{source}: [realtime].cpu_affinity: CPU numbers must be >= 0, got {list(cpus)}")
    airframe_path = Path(raw["airframe"])
    if not airframe_path.is_absolute():
        airframe_path = base_dir / airframe_path
    airframe = load_airframe(airframe_path, airframe_overrides)
    return FlightConfig(airframe=airframe, source=source, **sections)


def load_flight(path: str | Path | None = None, overrides: Mapping[str, Any] | None = None,
                airframe_overrides: Mapping[str, Any] | None = None) -> FlightConfig:
    """Load and validate the flight config and the airframe it names.

    Parameters
    ----------
    path : str or Path, optional
        The TOML file; default :data:`DEFAULT_FLIGHT_PATH`.
    overrides : mapping, optional
        The same tables and keys as the file (``--set``, a scenario),
        deep-merged in before validation.
    airframe_overrides : mapping, optional
        Likewise for the airframe config.

    Returns
    -------
    FlightConfig
        The validated config.

    Raises
    ------
    ConfigError
        A missing file, invalid TOML, or any error of :func:`flight_from_dict`.
    """
    path = Path(path) if path is not None else DEFAULT_FLIGHT_PATH
    raw = load_toml(path)
    if overrides:
        raw = merged(raw, overrides)
    return flight_from_dict(raw, str(path), path.resolve().parent, airframe_overrides)

