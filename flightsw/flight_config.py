"""The flight config (configs/flight.toml), validated, plus command-line overrides."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from flightsw.airframe_config import AirframeConfig, load_airframe
from flightsw.config_schema import ConfigError, build_section, load_toml, merged, spec

#: The control laws the flight software flies: the paper's DMPFC and its
#: reference compensator (Eq. 29-30). Their order is CTRL_LAW's numbering.
CONTROL_LAWS = ("dmpfc", "compensator")

DEFAULT_FLIGHT_PATH = Path(__file__).resolve().parent.parent / "configs" / "flight.toml"


@dataclass(frozen=True)
class BusSection:
    interface: str = spec()
    channel: str = spec()
    max_pitch_rate_rad_s: float = spec(gt=0.0, le=2147.0, default=20.0)
    udp_port: int = spec(ge=0, le=65535, default=0)   # udp_multicast only; 0 = python-can's 43113
    bitrate: int = spec(ge=0, le=8_000_000, default=0)  # slcan/pcan/...; 0 = interface default

    def bus_options(self) -> dict:
        opts = {}
        if self.interface == "udp_multicast" and self.udp_port:
            opts["port"] = self.udp_port
        if self.bitrate:
            opts["bitrate"] = self.bitrate
        return opts


@dataclass(frozen=True)
class DeviceLinkSection:
    # "can": the ICD's CAN frames on [bus]. "mavlink": PX4-style HIL_SENSOR in,
    # HIL_ACTUATOR_CONTROLS out (simulation only), on mavlink_url.
    transport: str = spec(choices=("can", "mavlink"), default="can")
    mavlink_url: str = spec(default="udpin:127.0.0.1:4560")


@dataclass(frozen=True)
class ClockSection:
    source: str = spec(choices=("wall", "gyro"))
    spin_s: float = spec(ge=0.0, lt=0.01, default=0.0002)
    watchdog_s: float = spec(gt=0.0, le=60.0, default=0.015)


@dataclass(frozen=True)
class RealtimeSection:
    sched_fifo_priority: int = spec(ge=0, le=99, default=0)
    cpu_affinity: list[int] = spec(default=[])
    lock_memory: bool = spec(default=False)


@dataclass(frozen=True)
class ControlSection:
    law: str = spec(choices=CONTROL_LAWS)
    fin_limit_rad: float = spec(gt=0.0, le=0.2047)  # 0.2047: FIN_CMD 12-bit range (ICD)


@dataclass(frozen=True)
class ModesSection:
    auto_arm: bool = spec(default=True)
    good_samples_to_activate: int = spec(ge=1, le=100000, default=10)
    missed_cycles_to_failsafe: int = spec(ge=1, le=100000, default=5)


@dataclass(frozen=True)
class ReferenceSection:
    schedule: list[list[float]] = spec(default=[[0.0, 0.0]])


@dataclass(frozen=True)
class LogSection:
    path: str = spec(default="")


@dataclass(frozen=True)
class MavlinkSection:
    ground_url: str = spec(default="")
    baud: int = spec(gt=0, default=57600)
    # Ground link (flightsw.ground_link): how often its task serves the port,
    # how often the fast telemetry streams go out, the signing key (see
    # flightsw.mavlink_signing; "" = no signing).
    link_rate_hz: int = spec(choices=(10, 20, 25, 50, 100), default=50)
    stream_rate_hz: int = spec(choices=(1, 2, 5, 10, 25, 50), default=10)
    signing_key_file: str = spec(default="")
    # "separate": the ground link runs in its own process, fed from shared
    # memory (flightsw.ground_process); "inline": in the telemetry group.
    process: str = spec(choices=("separate", "inline"), default="separate")
    # UDP receive buffer asked of the kernel (0: its default): what a burst,
    # or a flood while this process waits for a CPU, may queue before it is read.
    rx_buffer_bytes: int = spec(ge=0, le=64 * 1024 * 1024, default=1024 * 1024)
    # Bad datagrams (serial: reads of garbage without a frame) in one second
    # above which the port is flooded: said once, and while it lasts datagrams
    # from other addresses than the station's are dropped unread (unsigned
    # links with a known station).
    flood_bad_per_s: int = spec(ge=1, le=1_000_000, default=50)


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


def _schedule(raw: Any, where: str) -> tuple[tuple[float, float], ...]:
    if not isinstance(raw, list) or not raw:
        raise ConfigError(f"{where}: expected a non-empty list of [time_s, pitch_rad] pairs")
    out: list[tuple[float, float]] = []
    for i, item in enumerate(raw):
        if (not isinstance(item, list) or len(item) != 2
                or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in item)):
            raise ConfigError(f"{where}[{i}]: expected [time_s, pitch_rad], got {item!r}")
        t, p = float(item[0]), float(item[1])
        if not (t == t and p == p) or t < 0.0 or abs(p) > 1.5:
            raise ConfigError(f"{where}[{i}]: time must be >= 0 and |pitch| <= 1.5 rad, got {item!r}")
        if out and t <= out[-1][0]:
            raise ConfigError(f"{where}[{i}]: times must increase, {t} after {out[-1][0]}")
        out.append((t, p))
    return tuple(out)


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
            schedule = _schedule(table["schedule"], f"{source}: [reference].schedule")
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


def reference_at(schedule: Sequence[Sequence[float]], time_s: float) -> float:
    """The scheduled pitch reference at ``time_s`` (last step at or before it)."""
    value = 0.0
    for t, p in schedule:
        if t <= time_s:
            value = p
        else:
            break
    return value
