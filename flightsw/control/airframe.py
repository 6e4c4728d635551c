"""The airframe config (configs/airframe.toml): paper parameters, validated.

Field names carry units; bounds are physical sanity limits, wide enough for the
+-40 % dispersions of the paper's Section 4 but tight enough to catch a sign or
unit slip (a negative mass, a fin limit in degrees).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from flightsw.base.schema import ConfigError, build_section, load_toml, merged, spec

DEFAULT_AIRFRAME_PATH = Path(__file__).resolve().parents[2] / "configs" / "airframe.toml"


@dataclass(frozen=True)
class Environment:
    air_density_kg_m3: float = spec(gt=0.05, lt=2.0)
    gravity_m_s2: float = spec(ge=0.0, lt=20.0)


@dataclass(frozen=True)
class Airframe:
    airspeed_m_s: float = spec(gt=1.0, lt=1000.0)
    mass_kg: float = spec(gt=0.0)
    pitch_inertia_kg_m2: float = spec(gt=0.0)
    reference_area_m2: float = spec(gt=0.0)
    reference_length_m: float = spec(gt=0.0)
    lift_slope_per_rad: float = spec(gt=0.0, lt=200.0)
    moment_slope_per_rad: float = spec(gt=-100.0, lt=100.0)
    control_lift_slope_per_rad: float = spec(gt=0.0, lt=100.0)
    control_arm_m: float = spec(gt=-100.0, lt=100.0)
    pressure_arm_m: float = spec(gt=-100.0, lt=100.0)
    elevator_effectiveness: float = spec(gt=0.0, le=8.0)
    drag_coefficient: float = spec(ge=0.0, lt=5.0)
    b1_coefficient: str = spec(choices=("control", "printed"))


@dataclass(frozen=True)
class Actuator:
    natural_frequency_hz: float = spec(gt=0.0)
    damping_ratio: float = spec(gt=0.0, lt=10.0)
    lead_corner_hz: float = spec(gt=0.0)
    lag_corner_hz: float = spec(gt=0.0)
    fin_limit_rad: float = spec(gt=0.0, le=0.2047)  # 0.2047: FIN_CMD 12-bit range (ICD)


@dataclass(frozen=True)
class Gyro:
    natural_frequency_hz: float = spec(gt=0.0)
    damping_ratio: float = spec(gt=0.0, lt=10.0)
    allpass_time_constant_s: float = spec(ge=0.0, lt=1.0)


@dataclass(frozen=True)
class Timing:
    sample_time_s: float = spec(gt=0.0, le=1.0)
    computational_delay_s: float = spec(ge=0.0, le=1.0)

    @property
    def delay_samples(self) -> int:
        """d = round(T_d / T_s), paper after Eq. 23 (half-way rounds up)."""
        return int(math.floor(self.computational_delay_s / self.sample_time_s + 0.5))


@dataclass(frozen=True)
class DmpfcTuning:
    reference_time_s: float = spec(gt=0.0, lt=1000.0)
    coincidence_horizon: int = spec(ge=1, le=1000)
    reference_pole_convention: str = spec(choices=("time_constant", "response_time"))

    def reference_pole(self, sample_time_s: float) -> float:
        """a_r of Eq. 18 from T_r; the paper leaves the convention open."""
        factor = 1.0 if self.reference_pole_convention == "time_constant" else 3.0
        return math.exp(-factor * sample_time_s / self.reference_time_s)


@dataclass(frozen=True)
class Compensator:
    pitch_gain: float = spec()
    rate_gain: float = spec()
    filter_frequency_hz: float = spec(gt=0.0)
    filter_damping_ratio: float = spec(gt=0.0, lt=10.0)


@dataclass(frozen=True)
class Dispersion:
    lift_slope_fraction: float = spec(ge=0.0, lt=1.0)
    control_lift_slope_fraction: float = spec(ge=0.0, lt=1.0)


@dataclass(frozen=True)
class Simulation:
    """[simulation]: plant options for sim/ and hil/; validated here, unused in flight."""

    physics_step_s: float = spec(gt=0.0, le=0.01, default=0.001)
    gravity: bool = spec(default=True)
    trim_forces: bool = spec(default=True)
    airspeed_hold: bool = spec(default=True)

    def plant_options(self) -> dict:
        return {"physics_step_s": self.physics_step_s, "gravity": self.gravity,
                "trim_forces": self.trim_forces, "airspeed_hold": self.airspeed_hold}


@dataclass(frozen=True)
class AirframeConfig:
    """The whole airframe config; ``source`` is the file it came from."""

    environment: Environment
    airframe: Airframe
    actuator: Actuator
    gyro: Gyro
    timing: Timing
    tuning_name: str
    tunings: Mapping[str, DmpfcTuning]
    compensator: Compensator
    dispersion: Dispersion
    simulation: Simulation
    raw: Mapping[str, Any] = field(repr=False)
    source: str = "<memory>"

    @property
    def tuning(self) -> DmpfcTuning:
        return self.tunings[self.tuning_name]

    def with_tuning(self, name: str) -> AirframeConfig:
        if name not in self.tunings:
            raise ConfigError(f"{self.source}: [dmpfc.tuning] has no tuning {name!r} "
                              f"(known: {', '.join(self.tunings)})")
        return _replace(self, tuning_name=name)


def _replace(cfg: AirframeConfig, **changes) -> AirframeConfig:
    return dataclasses.replace(cfg, **changes)


_SECTIONS = {"environment": Environment, "airframe": Airframe, "actuator": Actuator,
             "gyro": Gyro, "timing": Timing, "compensator": Compensator,
             "dispersion": Dispersion, "simulation": Simulation}


def airframe_from_dict(raw: Mapping[str, Any], source: str = "<memory>") -> AirframeConfig:
    """Validate a parsed airframe TOML document; errors name the file and key."""
    if raw.get("schema") != "airframe/1":
        raise ConfigError(f"{source}: schema: expected \"airframe/1\", got {raw.get('schema')!r}")
    unknown = sorted(set(raw) - set(_SECTIONS) - {"schema", "dmpfc"})
    if unknown:
        raise ConfigError(f"{source}: unknown table(s) {', '.join(unknown)}")
    sections = {}
    for name, cls in _SECTIONS.items():
        if name not in raw and name != "simulation":
            raise ConfigError(f"{source}: [{name}] missing")
        sections[name] = build_section(cls, raw.get(name, {}), f"{source}: [{name}]")
    dmpfc = raw.get("dmpfc")
    if not isinstance(dmpfc, Mapping):
        raise ConfigError(f"{source}: [dmpfc] missing")
    extra = sorted(set(dmpfc) - {"tuning", "tunings"})
    if extra:
        raise ConfigError(f"{source}: [dmpfc]: unknown key(s) {', '.join(extra)}")
    tables = dmpfc.get("tunings")
    if not isinstance(tables, Mapping) or not tables:
        raise ConfigError(f"{source}: [dmpfc.tunings.NAME]: at least one tuning table needed")
    tunings: dict[str, DmpfcTuning] = {name: build_section(DmpfcTuning, table, f"{source}: [dmpfc.tunings.{name}]")
               for name, table in tables.items()}
    choice = dmpfc.get("tuning")
    if choice not in tunings:
        raise ConfigError(f"{source}: [dmpfc].tuning: {choice!r} is not one of {sorted(tunings)}")
    return AirframeConfig(tuning_name=choice, tunings=tunings, raw=raw, source=source, **sections)


def load_airframe(path: str | Path | None = None,
                  overrides: Mapping[str, Any] | None = None) -> AirframeConfig:
    """Load and validate an airframe config, optionally deep-merged with overrides.

    ``overrides`` (a scenario's ``[airframe_overrides]``, say) take the same
    tables and keys as the file, so they are validated the same way.
    """
    path = Path(path) if path is not None else DEFAULT_AIRFRAME_PATH
    raw = load_toml(path)
    if overrides:
        raw = merged(raw, overrides)
    return airframe_from_dict(raw, source=str(path))
