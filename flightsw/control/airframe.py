"""The airframe config (configs/airframe.toml): the paper's parameters, validated.

One frozen section per table: the air ([environment]), the body at the
linearisation point ([airframe]), the fin actuator and the rate gyro
([actuator], [gyro]), the sample time and delay ([timing]), the DMPFC tunings
([dmpfc.tunings.NAME]), the compensator ([compensator]), the +-40 % dispersion
of the paper's Section 4 ([dispersion]) and the simulator's options
([simulation]). Field names carry units and each key's ``doc`` names its paper
symbol; bounds are physical sanity limits, wide enough for the dispersions but
tight enough to catch a sign or unit slip (a negative mass, a fin limit in
degrees).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from flightsw.base.icd import FIN_CMD_LIMIT_RAD
from flightsw.base.schema import ConfigError, build_section, load_toml, merged, spec
from flightsw.configs import AIRFRAME_TOML

#: The airframe config flown unless another is named (the flight config names one).
DEFAULT_AIRFRAME_PATH = AIRFRAME_TOML


@dataclass(frozen=True)
class Environment:
    """[environment]: the air the vehicle flies in, which the paper does not state.

    References
    ----------
    I. Škrjanc, A Decomposed-model Predictive Functional Control Approach to Air-vehicle
    Pitch-angle Control, 2006: Eq. 1 (gravity), Eq. 2 (dynamic pressure).
    """

    air_density_kg_m3: float = spec(gt=0.05, lt=2.0, doc="air density rho in q = rho v^2 / 2 (Eq. 2), kg/m^3")
    gravity_m_s2: float = spec(ge=0.0, lt=20.0, doc="gravitational acceleration g (Eq. 1), m/s^2; the "
                                                    "nonlinear plant's, the linear model has none")


@dataclass(frozen=True)
class Airframe:
    """[airframe]: the rigid winged body at the paper's linearisation point.

    The coefficients a1, a0, b1, b0 of the body's transfer function follow
    from these (:func:`flightsw.control.linear_model.body_coefficients`).

    References
    ----------
    I. Škrjanc, A Decomposed-model Predictive Functional Control Approach to Air-vehicle
    Pitch-angle Control, 2006: Eq. 1-8 (the nonlinear body), Eq. 9-10 (its linearisation
    and the parameter values after Eq. 10).
    """

    airspeed_m_s: float = spec(gt=1.0, lt=1000.0, doc="airspeed v_x at the linearisation point (Eq. 9), m/s")
    mass_kg: float = spec(gt=0.0, doc="vehicle mass m (Eq. 1, 10), kg")
    pitch_inertia_kg_m2: float = spec(gt=0.0, doc="pitch moment of inertia I_y (Eq. 1, 10), kg m^2")
    reference_area_m2: float = spec(gt=0.0, doc="reference area S (Eq. 2), m^2")
    reference_length_m: float = spec(gt=0.0, doc="reference length l of the body torque (Eq. 4), m")
    lift_slope_per_rad: float = spec(gt=0.0, lt=200.0, doc="lift coefficient slope C_L_alpha (Eq. 2), 1/rad")
    moment_slope_per_rad: float = spec(gt=-100.0, lt=100.0, doc="moment coefficient slope C_M_alpha (Eq. 4-5), "
                                                                "1/rad")
    control_lift_slope_per_rad: float = spec(gt=0.0, lt=100.0, doc="control force coefficient C_L_delta (Eq. 6), "
                                                                   "1/rad")
    control_arm_m: float = spec(gt=-100.0, lt=100.0, doc="arm l_c of the control force about the centre of "
                                                         "gravity (Eq. 7), m")
    pressure_arm_m: float = spec(gt=-100.0, lt=100.0, doc="arm l_cp of the centre of pressure (Eq. 2, 5), m")
    elevator_effectiveness: float = spec(gt=0.0, le=8.0, doc="n_e of Eq. 7 and 9: the four X fins acting as "
                                                             "an elevator, 2 sqrt(2)")
    drag_coefficient: float = spec(ge=0.0, lt=5.0, doc="drag coefficient C_D (Eq. 2), not in the paper; "
                                                       "only the nonlinear plant uses it")
    b1_coefficient: str = spec(choices=("control", "printed"),
                               doc="the coefficient in b1 of Eq. 10: control = C_L_delta (the control "
                                   "torque's), printed = C_L_alpha as the paper prints it")


@dataclass(frozen=True)
class Actuator:
    """[actuator]: the fin servo G_a(s), a second-order lag times a lead-lag, and the fin limit.

    References
    ----------
    I. Škrjanc, A Decomposed-model Predictive Functional Control Approach to Air-vehicle
    Pitch-angle Control, 2006: Eq. 11, and the fin constraint stated before it.
    """

    natural_frequency_hz: float = spec(gt=0.0, doc="omega_1 / (2 pi) of G_a (Eq. 11), Hz")
    damping_ratio: float = spec(gt=0.0, lt=10.0, doc="damping ratio zeta_1 of G_a (Eq. 11)")
    lead_corner_hz: float = spec(gt=0.0, doc="1 / (2 pi tau_a1), the lead corner of G_a (Eq. 11), Hz")
    lag_corner_hz: float = spec(gt=0.0, doc="1 / (2 pi tau_a2), the lag corner of G_a (Eq. 11), Hz")
    fin_limit_rad: float = spec(gt=0.0, le=FIN_CMD_LIMIT_RAD,
                                doc="fin deflection limit |delta| <= limit of the airframe, rad; no more "
                                    "than FIN_CMD can carry")


@dataclass(frozen=True)
class Gyro:
    """[gyro]: the rate sensor G_s(s), a second-order lag times a first-order all-pass.

    References
    ----------
    I. Škrjanc, A Decomposed-model Predictive Functional Control Approach to Air-vehicle
    Pitch-angle Control, 2006: Eq. 11.
    """

    natural_frequency_hz: float = spec(gt=0.0, doc="omega_2 / (2 pi) of G_s (Eq. 11), Hz")
    damping_ratio: float = spec(gt=0.0, lt=10.0, doc="damping ratio zeta_2 of G_s (Eq. 11)")
    allpass_time_constant_s: float = spec(ge=0.0, lt=1.0, doc="time constant tau of G_s's all-pass (Eq. 11), s")


@dataclass(frozen=True)
class Timing:
    """[timing]: the control sample time and the computational delay of the loop.

    References
    ----------
    I. Škrjanc, A Decomposed-model Predictive Functional Control Approach to Air-vehicle
    Pitch-angle Control, 2006: Eq. 12 (T_d), Eq. 23 (d), Sec. 4 (T_s).
    """

    sample_time_s: float = spec(gt=0.0, le=1.0, doc="sample time T_s of the control law (Sec. 4), s")
    computational_delay_s: float = spec(ge=0.0, le=1.0, doc="computational time delay T_d (Eq. 12), s")

    @property
    def delay_samples(self) -> int:
        """The delay in samples, d = round(T_d / T_s) (half-way rounds up).

        References
        ----------
        I. Škrjanc, A Decomposed-model Predictive Functional Control Approach to Air-vehicle
        Pitch-angle Control, 2006: after Eq. 23.
        """
        return int(math.floor(self.computational_delay_s / self.sample_time_s + 0.5))


@dataclass(frozen=True)
class DmpfcTuning:
    """[dmpfc.tunings.NAME]: one DMPFC tuning, the reference trajectory's T_r, the horizon H, the model's point.

    The internal model (Eq. 15-16) is the linearised body at the nominal
    airframe unless ``model_lift_slope_fraction`` / ``model_control_lift_slope_fraction``
    move its design point within the dispersed envelope (``hil tune`` searches
    them): still one decomposed model, one reference trajectory, one coincidence
    horizon, only designed for another C_L_alpha, C_M_alpha and C_L_delta.

    References
    ----------
    I. Škrjanc, A Decomposed-model Predictive Functional Control Approach to Air-vehicle
    Pitch-angle Control, 2006: Eq. 15-16 (the model), Eq. 18-19 (a_r, H), Sec. 4 (T_r = 7 s, H = 5).
    """

    reference_time_s: float = spec(gt=0.0, lt=1000.0, doc="reference trajectory time T_r, s: the reference "
                                                          "model's time constant or its response time")
    coincidence_horizon: int = spec(ge=1, le=1000, doc="coincidence horizon H (Eq. 14, 18), samples; at least "
                                                       "the design model's relative order")
    reference_pole_convention: str = spec(choices=("time_constant", "response_time"),
                                          doc="how a_r follows from T_r: time_constant a_r = exp(-T_s/T_r), "
                                              "response_time a_r = exp(-3 T_s/T_r)")
    # The internal model's design point (issue 25): 0, 0 is the paper's model at the nominal airframe.
    model_lift_slope_fraction: float = spec(ge=-0.5, le=0.5, default=0.0,
                                            doc="the internal model is designed for C_L_alpha (1 + f_a), and "
                                                "C_M_alpha (1 + f_a) with it (Eq. 5); 0: the nominal airframe")
    model_control_lift_slope_fraction: float = spec(ge=-0.5, le=0.5, default=0.0,
                                                    doc="the internal model is designed for C_L_delta (1 + f_d); "
                                                        "0: the nominal airframe")

    def reference_pole(self, sample_time_s: float) -> float:
        """The reference model's pole a_r from T_r, by this tuning's convention.

        The paper leaves the convention open: ``time_constant`` reads T_r as
        the time constant, a_r = exp(-T_s/T_r); ``response_time`` as
        Richalet's response time, a_r = exp(-3 T_s/T_r).

        Parameters
        ----------
        sample_time_s : float
            The control sample time T_s, s.

        Returns
        -------
        float
            a_r, in (0, 1).

        References
        ----------
        I. Škrjanc, A Decomposed-model Predictive Functional Control Approach to Air-vehicle
        Pitch-angle Control, 2006: Eq. 18.
        """
        factor = 1.0 if self.reference_pole_convention == "time_constant" else 3.0
        return math.exp(-factor * sample_time_s / self.reference_time_s)


@dataclass(frozen=True)
class Compensator:
    """[compensator]: the paper's classical compensator, the DMPFC's point of comparison.

    References
    ----------
    I. Škrjanc, A Decomposed-model Predictive Functional Control Approach to Air-vehicle
    Pitch-angle Control, 2006: Eq. 29-30.
    """

    pitch_gain: float = spec(doc="pitch error gain K_p (Eq. 29), rad of fin per rad")
    rate_gain: float = spec(doc="pitch rate gain K_r (Eq. 29), rad of fin per rad/s")
    filter_frequency_hz: float = spec(gt=0.0, doc="omega_f / (2 pi) of the rate filter G_f (Eq. 30), Hz")
    filter_damping_ratio: float = spec(gt=0.0, lt=10.0, doc="damping ratio zeta_f of G_f (Eq. 30)")


@dataclass(frozen=True)
class Dispersion:
    """[dispersion]: how far the aerodynamic coefficients vary about nominal in the study.

    References
    ----------
    I. Škrjanc, A Decomposed-model Predictive Functional Control Approach to Air-vehicle
    Pitch-angle Control, 2006: Sec. 4 (C_L_alpha and C_L_delta at nominal (1 +- 0.4)).
    """

    lift_slope_fraction: float = spec(ge=0.0, lt=1.0, doc="relative dispersion of C_L_alpha (0.4: +-40 %)")
    control_lift_slope_fraction: float = spec(ge=0.0, lt=1.0, doc="relative dispersion of C_L_delta "
                                                                  "(0.4: +-40 %)")


@dataclass(frozen=True)
class Simulation:
    """[simulation]: plant options for sim/ and hil/; validated here, unused in flight."""

    physics_step_s: float = spec(gt=0.0, le=0.01, default=0.001,
                                 doc="fixed integration step of the nonlinear plant, s")
    gravity: bool = spec(default=True, doc="the m g terms of Eq. 1 act")
    trim_forces: bool = spec(default=True, doc="constant body loads cancel the initial state's total load, "
                                               "so the vehicle starts trimmed")
    airspeed_hold: bool = spec(default=True, doc="the airspeed is held constant, as the paper's Sec. 4 assumes")

    def plant_options(self) -> dict:
        """The options as keyword arguments of the simulator's plant (``sim.plant.Plant.from_config``).

        Returns
        -------
        dict
            ``physics_step_s``, ``gravity``, ``trim_forces``, ``airspeed_hold``.
        """
        return {"physics_step_s": self.physics_step_s, "gravity": self.gravity,
                "trim_forces": self.trim_forces, "airspeed_hold": self.airspeed_hold}


@dataclass(frozen=True)
class AirframeConfig:
    """The whole airframe config, one section per table.

    Attributes
    ----------
    tuning_name : str
        The [dmpfc.tunings] entry flown (``[dmpfc].tuning``, or :meth:`with_tuning`).
    tunings : mapping of str to DmpfcTuning
        Every tuning the file declares.
    raw : mapping
        The parsed TOML document, for the simulator's plant.
    source : str
        The file it came from (``"<memory>"`` when built from a dict).
    """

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
        """The DMPFC tuning flown: ``tunings[tuning_name]``."""
        return self.tunings[self.tuning_name]

    def with_tuning(self, name: str) -> AirframeConfig:
        """The same config flying another of its tunings.

        Parameters
        ----------
        name : str
            A ``[dmpfc.tunings.NAME]`` table of this config.

        Returns
        -------
        AirframeConfig
            A copy with ``tuning_name = name``.

        Raises
        ------
        ConfigError
            If the config has no such tuning.
        """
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
    """Validate a parsed airframe TOML document (``schema = "airframe/1"``).

    Parameters
    ----------
    raw : mapping
        The parsed document.
    source : str, optional
        Its file, for error messages and :attr:`AirframeConfig.source`.

    Returns
    -------
    AirframeConfig
        Every table built and checked; [simulation] may be absent (defaults).

    Raises
    ------
    ConfigError
        On a wrong schema, an unknown or missing table or key, a wrong type,
        a value out of bounds or an unknown tuning; the message names the
        file and key.
    """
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

    Parameters
    ----------
    path : str or Path, optional
        The TOML file; default :data:`DEFAULT_AIRFRAME_PATH`.
    overrides : mapping, optional
        The same tables and keys as the file (a scenario's
        ``[airframe_overrides]``, say), merged in before validation, so they
        are checked the same way.

    Returns
    -------
    AirframeConfig
        The validated config.

    Raises
    ------
    ConfigError
        A missing file, invalid TOML or any error of :func:`airframe_from_dict`.
    """
    path = Path(path) if path is not None else DEFAULT_AIRFRAME_PATH
    raw = load_toml(path)
    if overrides:
        raw = merged(raw, overrides)
    return airframe_from_dict(raw, source=str(path))
