"""The flight config (configs/flight.toml), validated, plus command-line overrides."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from flightsw.base.schema import ConfigError, build_section, load_toml, merged, spec
from flightsw.control.airframe import AirframeConfig, load_airframe
from flightsw.control.settings import ControlSection, ModesSection, ReferenceSection, parse_schedule
from flightsw.devices.settings import BusSection, DeviceLinkSection
from flightsw.ground.settings import MavlinkSection
from flightsw.timing.settings import ClockSection, RealtimeSection

DEFAULT_FLIGHT_PATH = Path(__file__).resolve().parents[2] / "configs" / "flight.toml"


@dataclass(frozen=True)
class LogSection:
    path: str = spec(default="")


@dataclass(frozen=True)
class FlightConfig:
    bus: BusSection
    device_link: DeviceLinkSection
    clock: ClockSection
    realtime: RealtimeSection
    control: ControlSection
    modes: ModesSection
    reference: ReferenceSection
    log: LogSection
    mavlink: MavlinkSection
    airframe: AirframeConfig
    source: str = "<memory>"


_SECTIONS = {"bus": BusSection, "device_link": DeviceLinkSection, "clock": ClockSection, "realtime": RealtimeSection,
             "control": ControlSection, "modes": ModesSection, "reference": ReferenceSection,
             "log": LogSection, "mavlink": MavlinkSection}


def flight_from_dict(raw: Mapping[str, Any], source: str, base_dir: Path,
                     airframe_overrides: Mapping[str, Any] | None = None) -> FlightConfig:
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
    """Load the flight config, deep-merging ``overrides`` (same tables) first."""
    path = Path(path) if path is not None else DEFAULT_FLIGHT_PATH
    raw = load_toml(path)
    if overrides:
        raw = merged(raw, overrides)
    return flight_from_dict(raw, str(path), path.resolve().parent, airframe_overrides)

