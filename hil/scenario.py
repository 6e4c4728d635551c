"""Scenario files (configs/scenarios/*.toml, schema "scenario/1"): what one SIL run flies and how it is judged.

A scenario names the time mode (lockstep or real time), the controller law,
the dispersion case, the reference schedule, sensor imperfections, faults,
config overrides for both sides and the acceptance criteria that decide the
exit status of ``hil run``. Every table is validated with
:func:`flightsw.base.schema.build_section`, so an unknown or out-of-range
key fails with a message naming the file and the key.

Layout (every key but ``schema`` and ``duration_s`` optional)::

    schema = "scenario/1"
    description = "..."
    duration_s = 20.0               # simulated flight time
    time_mode = "lockstep"          # or "realtime"
    dispersion_case = "nominal"     # sim.dispersion names: plus40, minus40, cla+40_cld-40, ...
    law = "dmpfc"                   # or "compensator"
    fcc_clock = "gyro"              # flightsw --clock; lockstep needs "gyro"
    flight_config = "../flight.toml"  # relative to the scenario file

    [reference]
    schedule = [[0.0, 0.0], [1.0, 0.02]]   # [time_s, pitch_rad] steps

    [sensor]                         # the simulated gyro (sim.gyro), never the FCC
    gyro_noise_std_rad_s = 0.0
    gyro_bias_rad_s = 0.0
    seed = 0                         # or seed_entropy = [2006, 3, 1000] (a campaign case's stream)

    [plant]                          # the simulator's plant only: the flight software keeps its
    lift_slope_fraction = 0.1 ...    # nominal design (a campaign case; see PlantSection)

    [faults]
    gyro_dropout_s = [[5.0, 5.5]]    # windows in which the gyro node sends nothing

    [faults.injector]                # a faulty third node on the bus (hil.inject)
    kind = "babble"                  # babble, masquerade, replay
    rate_hz = 5000.0 ...             # see InjectorSection

    [faults.gyro]                    # the gyro node's own frames go wrong (hil.sim.faults)
    bit_error_rate = 1e-3 ...        # see GyroFaultSection (also delay_periods, stuck, bias_step_rad_s)

    [faults.servo]                   # one fin servo stuck or slow (sim.actuator), see ServoFaultSection
    fin = 1 ...

    [faults.bus_off]                 # a device node neither sends nor receives, see BusOffSection
    node = "gyro" ...

    [faults.load]                    # stress-ng on the machine (hil.load)
    cpu_workers = 2 ...              # see hil.load.LoadSection

    [sim]                            # hil sim options (see hil.sim.cli)
    fin_cmd_timeout_s = 0.25 ...

    [acceptance]                     # see hil.acceptance.AcceptanceSection
    settling_time_s_max = 10.0 ...

    [flight_overrides]               # passed to flightsw run as --set TABLE.KEY=VALUE
    [airframe_overrides]             # merged into the airframe config of both processes
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from flightsw.base.schema import ConfigError, build_section, load_toml, spec
from flightsw.configs import SCENARIO_DIR as SHIPPED_SCENARIO_DIR
from hil.acceptance import AcceptanceSection
from hil.load import LoadSection

__all__ = ["Scenario", "SensorSection", "PlantSection", "InjectorSection", "GyroFaultSection",
           "ServoFaultSection",
           "BusOffSection", "SimSection", "load_scenario",
           "scenario_from_dict", "first_step", "flatten_overrides", "toml_value",
           "SCENARIO_DIR", "DEFAULT_SCHEDULE"]

SCENARIO_DIR = SHIPPED_SCENARIO_DIR
#: The offline study's step (hil study): 0.02 rad at 1 s.
DEFAULT_SCHEDULE = ((0.0, 0.0), (1.0, 0.02))

_TOP_KEYS = {"schema", "description", "duration_s", "time_mode", "dispersion_case", "law",
             "fcc_clock", "flight_config", "reference", "sensor", "faults", "sim", "acceptance",
             "flight_overrides", "airframe_overrides", "plant"}


@dataclass(frozen=True)
class SensorSection:
    """[sensor]: imperfections of the simulated gyro (the flight software is not told)."""

    gyro_noise_std_rad_s: float = spec(ge=0.0, lt=1.0, default=0.0,
                                       doc="white noise std per sample, rad/s")
    gyro_bias_rad_s: float = spec(gt=-1.0, lt=1.0, default=0.0, doc="constant bias, rad/s")
    seed: int = spec(ge=0, default=0, doc="numpy Generator seed of the noise")
    seed_entropy: list[int] = spec(ge=0, default=[],
                                   doc="numpy SeedSequence entropy of the noise instead of seed, e.g. a "
                                       "campaign case's stream [campaign seed, case id, 1000]")


@dataclass(frozen=True)
class PlantSection:
    """[plant]: the simulator's plant dispersed, as a campaign case draws it (hil.campaign.file.QUANTITIES).

    Only the simulator's airframe, servos and initial state change: the flight
    software keeps flying its design for the nominal airframe (the robustness
    question). Fractions scale the airframe config's nominal value by (1 + f).
    The plant's T_d is [sim].computational_delay_s and the gyro's noise and
    bias are [sensor]'s.
    """

    lift_slope_fraction: float = spec(gt=-1.0, lt=10.0, default=0.0, doc="C_L_alpha = nominal (1 + f)")
    control_lift_slope_fraction: float = spec(gt=-1.0, lt=10.0, default=0.0, doc="C_L_delta = nominal (1 + f)")
    moment_slope_fraction: float = spec(gt=-10.0, lt=10.0, default=0.0, doc="C_M_alpha = nominal (1 + f)")
    mass_fraction: float = spec(gt=-1.0, lt=10.0, default=0.0, doc="m = nominal (1 + f)")
    pitch_inertia_fraction: float = spec(gt=-1.0, lt=10.0, default=0.0, doc="I_y = nominal (1 + f)")
    airspeed_fraction: float = spec(gt=-1.0, lt=10.0, default=0.0,
                                    doc="v_x of the initial (trimmed) flight point = nominal (1 + f)")
    air_density_fraction: float = spec(gt=-1.0, lt=10.0, default=0.0, doc="rho = nominal (1 + f)")
    servo_bandwidth_fraction: float = spec(gt=-1.0, lt=10.0, default=0.0,
                                           doc="fin-servo natural frequency = nominal (1 + f)")
    servo_rate_limit_rad_s: float = spec(gt=0.0, default=math.inf,
                                         doc="every fin servo's slew limit from t = 0, rad/s (inf: none)")
    initial_pitch_rate_rad_s: float = spec(gt=-5.0, lt=5.0, default=0.0,
                                           doc="body pitch rate at t = 0, rad/s (trimmed at zero rate)")


@dataclass(frozen=True)
class InjectorSection:
    """[faults.injector]: a faulty node on the bus beside the gyro (``hil inject``, see hil.inject)."""

    kind: str = spec(choices=("babble", "masquerade", "counter_insert", "replay", "error_frames"),
                     doc="babble: random frames on 0x100; masquerade: CRC-correct frames with a wrong "
                         "rate and their own counter; counter_insert: CRC-correct frames that continue "
                         "the gyro's counter, rates in plausible steps; replay: each gyro frame again, delay_s later; "
                         "error_frames: the controller's error frames, controller_state at the start, "
                         "a restart at the end")
    rate_hz: float = spec(ge=0.0, le=100_000.0, default=200.0,
                          doc="frames per simulated second (babble, masquerade, counter_insert)")
    start_s: float = spec(ge=0.0, default=2.0, doc="simulated time the fault starts")
    duration_s: float = spec(gt=0.0, default=5.0, doc="how long it lasts, s")
    value_rad_s: float = spec(gt=-20.0, lt=20.0, default=0.5,
                              doc="masquerade: the rate its frames carry; counter_insert: how far its rates "
                                  "go from the gyro's")
    step_rad_s: float = spec(gt=0.0, le=1.0, default=0.01,
                             doc="counter_insert: the rate's change from one frame to the next, rad/s")
    delay_s: float = spec(ge=0.0, le=1.0, default=0.02, doc="replay: delay of each copy, s")
    seed: int = spec(ge=0, default=0, doc="seed of the random data and the masquerader's first counter")
    controller_state: str = spec(choices=("warning", "passive", "bus_off"), default="bus_off",
                                 doc="error_frames: the controller state reported (error-warning, "
                                     "error-passive, bus-off)")


@dataclass(frozen=True)
class GyroFaultSection:
    """[faults.gyro]: the simulated gyro node's frames go wrong on the bus (hil.sim.faults), in a window."""

    start_s: float = spec(ge=0.0, default=2.0, doc="simulated time the fault starts")
    duration_s: float = spec(gt=0.0, default=5.0, doc="how long it lasts, s")
    bit_error_rate: float = spec(ge=0.0, le=0.5, default=0.0,
                                 doc="each of the frame's 64 data bits flips with this probability")
    drop_probability: float = spec(ge=0.0, le=1.0, default=0.0, doc="each frame is lost with this probability")
    seed: int = spec(ge=0, default=0, doc="seed of the flips and drops")
    delay_periods: int = spec(ge=0, le=100, default=0,
                              doc="each frame goes out this many sample periods late (a delay line: the "
                                  "window's first periods are silent, its end releases the held frames at once)")
    stuck: bool = spec(default=False, doc="the frames keep the rate measured at start_s (counter and CRC right)")
    bias_step_rad_s: float = spec(gt=-20.0, lt=20.0, default=0.0, doc="added to the measured rate, rad/s")


@dataclass(frozen=True)
class ServoFaultSection:
    """[faults.servo]: one fin servo of the simulator (sim.actuator) stuck or slow, in a window."""

    fin: int = spec(ge=1, le=4, doc="the fin, 1..4 (numbering of sim.actuator)")
    kind: str = spec(choices=("stuck", "slow"),
                     doc="stuck: the fin stays where it was at start_s; slow: the servo's command "
                         "moves at most slew_rad_s")
    start_s: float = spec(ge=0.0, default=2.0, doc="simulated time the fault starts")
    duration_s: float = spec(gt=0.0, default=5.0, doc="how long it lasts, s")
    slew_rad_s: float = spec(gt=0.0, le=100.0, default=0.05, doc="slow: the servo's slew limit, rad/s")


@dataclass(frozen=True)
class BusOffSection:
    """[faults.bus_off]: a device node goes bus-off: it neither sends nor receives, in a window."""

    node: str = spec(choices=("gyro", "fin_servos"),
                     doc="gyro: no GYRO_PITCH_RATE, no NODE_STATUS; fin_servos: FIN_CMD ignored (the "
                         "fins hold their commands), no FIN_POS, no NODE_STATUS")
    start_s: float = spec(gt=0.0, default=2.0, doc="simulated time the node goes bus-off")
    duration_s: float = spec(gt=0.0, default=1.0, doc="how long it stays off, s")


@dataclass(frozen=True)
class SimSection:
    """[sim]: options of ``hil sim`` for this scenario."""

    #: Lockstep: how long to wait for the FIN_CMD answering a sample (ICD); a miss keeps the command.
    fin_cmd_timeout_s: float = spec(gt=0.0, le=10.0, default=0.25)
    #: Misses in a row after which 'flight software not answering' is reported.
    not_answering_after_misses: int = spec(ge=1, le=100000, default=5)
    #: How long to wait for the flight software to show up before simulated time starts.
    startup_timeout_s: float = spec(gt=0.0, le=600.0, default=60.0)
    #: Lockstep T_d applied by the plant's delay line; default the airframe's [timing].
    computational_delay_s: float | None = spec(ge=0.0, le=1.0, default=None)
    #: Lockstep: flightsw clock.watchdog_s, longer than any simulator hiccup (bit-identical runs).
    fcc_watchdog_s: float = spec(gt=0.0, le=60.0, default=0.5)
    #: Real time: SCHED_FIFO priority of the simulator process where permitted (0 = stay SCHED_OTHER).
    sched_fifo_priority: int = spec(ge=0, le=99, default=0)


@dataclass(frozen=True)
class Scenario:
    """A validated scenario; ``name`` is the file stem, ``source`` the path."""

    name: str
    source: str
    description: str
    duration_s: float
    time_mode: str
    dispersion_case: str
    law: str
    fcc_clock: str
    flight_config: str | None
    schedule: tuple[tuple[float, float], ...]
    sensor: SensorSection
    gyro_dropout_s: tuple[tuple[float, float], ...]
    injector: InjectorSection | None
    gyro_faults: GyroFaultSection | None
    sim: SimSection
    acceptance: AcceptanceSection
    flight_overrides: Mapping[str, Any]
    airframe_overrides: Mapping[str, Any]
    load: LoadSection | None = None
    servo_faults: ServoFaultSection | None = None
    bus_off: BusOffSection | None = None
    plant: PlantSection | None = None

    def fault_start_s(self) -> float | None:
        """When the scenario's fault starts, simulated s (None: no fault).

        Returns
        -------
        float or None
            The injector's, [faults.gyro]'s, [faults.servo]'s, [faults.bus_off]'s, [faults.load]'s
            or the first dropout's start, in that order.
        """
        for section in (self.injector, self.gyro_faults, self.servo_faults, self.bus_off, self.load):
            if section is not None:
                return section.start_s
        return self.gyro_dropout_s[0][0] if self.gyro_dropout_s else None

    def with_changes(self, **changes) -> Scenario:
        """A copy with fields replaced (``--duration`` and friends of ``hil run``), re-checked.

        Parameters
        ----------
        **changes
            Field names and their new values.

        Returns
        -------
        Scenario
            The copy.

        Raises
        ------
        ConfigError
            If the changed scenario is not consistent (e.g. a fault after its end).
        """
        new = dataclasses.replace(self, **changes)
        _check_consistency(new, new.source)
        return new

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form (for summary.json and the simulator's trace).

        Returns
        -------
        dict
            Every field, nested sections as tables, pairs as lists, other values as strings.
        """
        d = dataclasses.asdict(self)
        d["schedule"] = [list(p) for p in self.schedule]
        d["gyro_dropout_s"] = [list(w) for w in self.gyro_dropout_s]
        return json.loads(json.dumps(d, default=str))


@dataclass(frozen=True)
class _Top:
    duration_s: float = spec(gt=0.0, le=3600.0, doc="simulated flight time, s")
    description: str = spec(default="", doc="what the scenario flies, in a sentence for the reader")
    time_mode: str = spec(choices=("lockstep", "realtime"), default="lockstep",
                          doc="lockstep: simulated time is the only clock (bit-identical runs); realtime: the "
                              "simulator follows CLOCK_MONOTONIC")
    dispersion_case: str = spec(default="nominal", doc="the airframe's dispersion case: nominal, plusNN / minusNN "
                                                       "(C_L_alpha and C_L_delta both scaled by 1 +- NN %), "
                                                       "cla+NN_cld-MM (each its own)")
    law: str = spec(choices=("dmpfc", "compensator"), default="dmpfc", doc="control law flown: dmpfc or compensator")
    fcc_clock: str = spec(choices=("gyro", "wall"), default="gyro",
                          doc="the flight software's clock (flightsw run --clock); lockstep needs gyro")
    flight_config: str | None = spec(default=None, doc="the flight config, relative to the scenario file; default "
                                                       "the shipped one")


def _pairs(raw: Any, where: str, what: str) -> tuple[tuple[float, float], ...]:
    if not isinstance(raw, list):
        raise ConfigError(f"{where}: expected a list of {what} pairs, got {raw!r}")
    out = []
    for i, item in enumerate(raw):
        if (not isinstance(item, list) or len(item) != 2
                or not all(isinstance(v, (int, float)) and not isinstance(v, bool)
                           and math.isfinite(v) for v in item)):
            raise ConfigError(f"{where}[{i}]: expected [{what}] (two finite numbers), got {item!r}")
        out.append((float(item[0]), float(item[1])))
    return tuple(out)


def _schedule(raw: Any, where: str) -> tuple[tuple[float, float], ...]:
    pairs = _pairs(raw, where, "time_s, pitch_rad")
    if not pairs:
        raise ConfigError(f"{where}: needs at least one [time_s, pitch_rad] pair")
    for i, (t, p) in enumerate(pairs):
        if t < 0.0 or abs(p) > 0.5:
            raise ConfigError(f"{where}[{i}]: time must be >= 0 s and |pitch| <= 0.5 rad, got {[t, p]}")
        if i and t <= pairs[i - 1][0]:
            raise ConfigError(f"{where}[{i}]: times must increase, {t} after {pairs[i - 1][0]}")
    return pairs


def _dropouts(raw: Any, where: str, duration_s: float) -> tuple[tuple[float, float], ...]:
    windows = _pairs(raw, where, "start_s, end_s")
    for i, (a, b) in enumerate(windows):
        if not 0.0 <= a < b <= duration_s:
            raise ConfigError(f"{where}[{i}]: need 0 <= start_s < end_s <= duration_s ({duration_s}), got {[a, b]}")
        if i and a < windows[i - 1][1]:
            raise ConfigError(f"{where}[{i}]: windows must be in order and not overlap")
    return windows


def _check_consistency(sc: Scenario, source: str) -> None:
    from sim.dispersion import case_fractions

    try:
        case_fractions(sc.dispersion_case)
    except ValueError as exc:
        raise ConfigError(f"{source}: dispersion_case: {exc}") from None
    if sc.time_mode == "lockstep" and sc.fcc_clock != "gyro":
        raise ConfigError(f"{source}: fcc_clock: lockstep needs the gyro-triggered clock "
                          f"(the simulator owns time), got {sc.fcc_clock!r}")
    if sc.plant is not None and sc.dispersion_case != "nominal":
        raise ConfigError(f"{source}: [plant]: disperses the plant itself; leave dispersion_case nominal, "
                          f"got {sc.dispersion_case!r}")
    if sc.plant is not None and sc.servo_faults is not None and math.isfinite(sc.plant.servo_rate_limit_rad_s):
        raise ConfigError(f"{source}: [plant].servo_rate_limit_rad_s: cannot be combined with [faults.servo]")
    if sc.acceptance.must_be_stable and sc.acceptance.must_be_unstable:
        raise ConfigError(f"{source}: [acceptance]: must_be_stable and must_be_unstable exclude each other")
    for i, (a, b) in enumerate(sc.gyro_dropout_s):
        if sc.time_mode == "lockstep" and a == 0.0:
            raise ConfigError(f"{source}: [faults].gyro_dropout_s[{i}]: lockstep starts on the flight "
                              "software's answer to sample 0, so a dropout cannot start at 0 s")
        if b > sc.duration_s:
            raise ConfigError(f"{source}: [faults].gyro_dropout_s[{i}]: ends at {b} s, "
                              f"after duration_s {sc.duration_s}")
    if sc.bus_off is not None and sc.bus_off.node == "gyro" and sc.time_mode == "lockstep":
        raise ConfigError(f"{source}: [faults.bus_off]: a gyro gone bus-off in lockstep stops the flight "
                          "software's only clock (it would see a counter jump, nothing else); use real time")
    g = sc.gyro_faults
    if g is not None and g.delay_periods and sc.time_mode == "lockstep" and g.start_s <= 0.0:
        raise ConfigError(f"{source}: [faults.gyro].delay_periods: lockstep starts on the answer to sample 0, "
                          "so a delay cannot start at 0 s")


def _faults(faults: Any, source: str, duration_s: float) -> dict[str, Any]:
    """The [faults] tables validated, as `Scenario`'s fault fields (None where a table is absent)."""
    known = {"gyro_dropout_s", "injector", "gyro", "servo", "bus_off", "load"}
    if not isinstance(faults, Mapping) or set(faults) - known:
        raise ConfigError(f"{source}: [faults]: only gyro_dropout_s, [faults.injector], [faults.gyro], "
                          "[faults.servo], [faults.bus_off] and [faults.load] are known")
    sections = {"gyro": GyroFaultSection, "injector": InjectorSection, "servo": ServoFaultSection,
                "bus_off": BusOffSection, "load": LoadSection}
    built = {key: build_section(cls, faults[key], f"{source}: [faults.{key}]") if key in faults else None
             for key, cls in sections.items()}
    for key in ("injector", "load"):
        table = built[key]
        if table is not None and table.start_s >= duration_s:
            raise ConfigError(f"{source}: [faults.{key}].start_s: {table.start_s} s is not before "
                              f"duration_s {duration_s}")
    dropouts = _dropouts(faults.get("gyro_dropout_s", []), f"{source}: [faults].gyro_dropout_s", duration_s)
    return {"gyro_dropout_s": dropouts, "injector": built["injector"], "gyro_faults": built["gyro"],
            "servo_faults": built["servo"], "bus_off": built["bus_off"], "load": built["load"]}


def _overrides(raw: Mapping[str, Any], source: str) -> dict[str, dict[str, Any]]:
    """[flight_overrides] and [airframe_overrides], checked to be tables, each in its own place."""
    overrides = {}
    for table in ("flight_overrides", "airframe_overrides"):
        value = raw.get(table, {})
        if not isinstance(value, Mapping):
            raise ConfigError(f"{source}: [{table}]: expected a table, got {value!r}")
        overrides[table] = dict(value)
    if "airframe_overrides" in overrides["flight_overrides"]:
        raise ConfigError(f"{source}: [flight_overrides]: put airframe changes in [airframe_overrides]")
    return overrides


def scenario_from_dict(raw: Mapping[str, Any], source: str, name: str) -> Scenario:
    """Validate a parsed scenario document; errors name ``source`` and the key.

    Parameters
    ----------
    raw : Mapping
        The parsed TOML document (``schema = "scenario/1"``).
    source : str
        Where it came from (a path), for messages and to resolve a relative ``flight_config``.
    name : str
        The scenario's name (the file stem).

    Returns
    -------
    Scenario
        The validated scenario.

    Raises
    ------
    ConfigError
        On an unknown key, a value out of range, or an inconsistent combination.
    """
    if raw.get("schema") != "scenario/1":
        raise ConfigError(f"{source}: schema: expected \"scenario/1\", got {raw.get('schema')!r}")
    unknown = sorted(set(raw) - _TOP_KEYS)
    if unknown:
        raise ConfigError(f"{source}: unknown key(s) or table(s) {', '.join(unknown)} "
                          f"(known: {', '.join(sorted(_TOP_KEYS))})")
    top = build_section(_Top, {k: raw[k] for k in raw if k in {f.name for f in dataclasses.fields(_Top)}},
                        f"{source}: (top level)")
    reference = raw.get("reference", {})
    if not isinstance(reference, Mapping) or set(reference) - {"schedule"}:
        raise ConfigError(f"{source}: [reference]: only the key 'schedule' is known")
    schedule = (_schedule(reference["schedule"], f"{source}: [reference].schedule")
                if "schedule" in reference else DEFAULT_SCHEDULE)
    faults = _faults(raw.get("faults", {}), source, top.duration_s)
    overrides = _overrides(raw, source)
    flight_config = top.flight_config
    if flight_config is not None and not Path(flight_config).is_absolute():
        flight_config = str(Path(source).resolve().parent / flight_config)
    sc = Scenario(
        name=name, source=source, description=top.description, duration_s=top.duration_s,
        time_mode=top.time_mode, dispersion_case=top.dispersion_case, law=top.law,
        fcc_clock=top.fcc_clock, flight_config=flight_config, schedule=schedule,
        sensor=build_section(SensorSection, raw.get("sensor", {}), f"{source}: [sensor]"),
        sim=build_section(SimSection, raw.get("sim", {}), f"{source}: [sim]"),
        acceptance=build_section(AcceptanceSection, raw.get("acceptance", {}), f"{source}: [acceptance]"),
        **faults,
        plant=build_section(PlantSection, raw["plant"], f"{source}: [plant]") if "plant" in raw else None,
        **overrides)
    _check_consistency(sc, source)
    return sc


def resolve_scenario_path(name_or_path: str | Path) -> Path:
    """A path as given, or a name looked up in configs/scenarios/ ('nominal' -> nominal.toml, 'faults/x').

    Parameters
    ----------
    name_or_path : str or Path
        A scenario file, or a name relative to `SCENARIO_DIR` with or without ``.toml``.

    Returns
    -------
    Path
        The scenario file.

    Raises
    ------
    ConfigError
        If there is no such file; the message lists the shipped scenarios.
    """
    path = Path(name_or_path)
    if path.is_file():
        return path
    if not path.is_absolute():  # a name in configs/scenarios/, e.g. "nominal" or "faults/babble_5000"
        candidate = SCENARIO_DIR / (path if path.suffix == ".toml" else path.with_name(path.name + ".toml"))
        if candidate.is_file():
            return candidate
    known = ", ".join(sorted(str(p.relative_to(SCENARIO_DIR).with_suffix("")) for p in SCENARIO_DIR.rglob("*.toml")))
    raise ConfigError(f"{name_or_path}: no such scenario file (scenarios in {SCENARIO_DIR}: {known})")


def load_scenario(name_or_path: str | Path) -> Scenario:
    """Load and validate a scenario by path or by name in configs/scenarios/.

    Parameters
    ----------
    name_or_path : str or Path
        As for `resolve_scenario_path`.

    Returns
    -------
    Scenario
        The validated scenario, named by the file's stem.
    """
    path = resolve_scenario_path(name_or_path)
    return scenario_from_dict(load_toml(path), str(path), path.stem)


def first_step(schedule: tuple[tuple[float, float], ...]) -> tuple[float, float, float] | None:
    """The first change of the reference.

    Parameters
    ----------
    schedule : tuple of (float, float)
        The reference schedule, (time s, pitch rad) pairs in time order, from 0 rad.

    Returns
    -------
    tuple of (float, float, float) or None
        (t_step_s, initial_rad, size_rad), or None if the reference never changes.
    """
    previous = 0.0
    for t, p in schedule:
        if p != previous:
            return t, previous, p - previous
        previous = p
    return None


# -- overrides as flightsw --set arguments ---------------------------------------------------
def toml_value(value: Any) -> str:
    """A Python value as a TOML literal (what ``flightsw run --set`` parses).

    Parameters
    ----------
    value : Any
        A bool, int, float (nan and inf included), str, or a list, tuple or mapping of those.

    Returns
    -------
    str
        The TOML literal (inline arrays and tables for the containers).

    Raises
    ------
    ConfigError
        For a value of any other type.
    """
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        text = repr(value)
        return text if any(c in text for c in ".en") else text + ".0"
    if isinstance(value, str):
        return json.dumps(value)  # a TOML basic string for plain text
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    if isinstance(value, Mapping):
        return "{" + ", ".join(f"{k} = {toml_value(v)}" for k, v in value.items()) + "}"
    raise ConfigError(f"cannot express {value!r} ({type(value).__name__}) as a TOML value")


def flatten_overrides(table: Mapping[str, Any], prefix: str = "") -> list[str]:
    """``{"a": {"b": 1}}`` -> ``["a.b=1"]`` (tables become dotted keys, values TOML literals).

    Parameters
    ----------
    table : Mapping
        Nested override tables ([flight_overrides] or [airframe_overrides]).
    prefix : str, default ''
        Dotted key of the table itself, ending in ``.`` ('' at the top).

    Returns
    -------
    list of str
        ``KEY=VALUE`` arguments for ``--set``, in the table's order.
    """
    out = []
    for key, value in table.items():
        dotted = f"{prefix}{key}"
        if isinstance(value, Mapping):
            out.extend(flatten_overrides(value, dotted + "."))
        else:
            out.append(f"{dotted}={toml_value(value)}")
    return out
