"""The flight software's ground-tunable parameters (MAVLink parameter protocol).

A fixed, ordered table: the index of a parameter is its position here, so
PARAM_VALUE's index and count are stable for a given build. Each entry takes
its bounds from the spec of the config key it overrides (``dataclasses``
field metadata), so a ground station can set nothing the config file could
not; ``(`` and ``)`` mark a bound that is itself refused. Each has a MAVLink
type (INT32 values travel in the float field byte-wise by default, the
int32's four bytes, `param_to_wire`, as AUTOPILOT_VERSION declares with
MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE, or C-cast with
``[mavlink].param_encoding = "c_cast"``, `int_encoder`; a set is read
byte-wise or C-cast whatever the choice, `param_from_wire`) and a rule for when a
change takes effect ("now", or at the next safe point: outside active control):

=============  ======  ======================  =======  ===============  =====================================
id             type    range                   unit     effect           overrides
=============  ======  ======================  =======  ===============  =====================================
PITCH_REF_RAD  REAL32  [-1.5, 1.5]             rad      now              [reference].schedule
REF_SOURCE     INT32   0 schedule, 1 ground             now
FIN_LIMIT_RAD  REAL32  [0.0001, 0.2047]        rad      now              [control].fin_limit_rad
CTRL_LAW       INT32   0 dmpfc, 1 compensator           next safe point  [control].law
DMPFC_TR_S     REAL32  (0, 1000)               s        next safe point  [dmpfc.tunings.*].reference_time_s
DMPFC_H        INT32   [1, 1000]               samples  next safe point  [dmpfc.tunings.*].coincidence_horizon
FS_MISSED_CYC  INT32   [1, 100000]             cycles   now              [modes].missed_cycles_to_failsafe
ACT_GOOD_SMP   INT32   [1, 100000]             samples  now              [modes].good_samples_to_activate
=============  ======  ======================  =======  ===============  =====================================

Setting PITCH_REF_RAD also sets REF_SOURCE = 1. FIN_LIMIT_RAD is the per-fin
limit and the law's constraint; its lower bound is one FIN_CMD step (ICD),
tighter than the config's ``> 0``. A change of CTRL_LAW or the DMPFC tuning
recomputes the gains when the set arrives (about 0.5 ms, off the control
group), so an impossible design (``DesignError``) is refused right away with
the unchanged value; the new controller waits in ``PitchLoop.pending_controller``
until the loop is outside closed loop. This module knows nothing of MAVLink
framing; :mod:`flightsw.ground.link` carries it. (tests/test_ground_params.py
checks this table against `SPECS`.)
"""

from __future__ import annotations

import dataclasses
import math
import struct
from collections.abc import Callable, Mapping, Sequence
from typing import Any, NamedTuple

from flightsw.base.events import Occurrence
from flightsw.base.icd import FIN_CMD_QUANTUM_RAD
from flightsw.control.airframe import DmpfcTuning
from flightsw.control.modes import Mode
from flightsw.control.settings import PITCH_REFERENCE_LIMIT_RAD, ControlSection, ModesSection
from flightsw.ground import events

# MAV_PARAM_TYPE values (MAVLink common.xml).
MAV_PARAM_TYPE_INT32 = 6
MAV_PARAM_TYPE_REAL32 = 9
PARAM_ID_MAX_CHARS = 16        # PARAM_VALUE.param_id


class ParamSpec(NamedTuple):
    """One ground-tunable parameter: its id, MAVLink type, bounds and config key.

    Attributes
    ----------
    name : str
        The MAVLink param_id (at most ``PARAM_ID_MAX_CHARS``).
    param_type : int
        ``MAV_PARAM_TYPE_INT32`` or ``MAV_PARAM_TYPE_REAL32``.
    min_value, max_value : float
        The bounds, those of `config_key`'s spec.
    unit : str
        The unit of the value ("" for a count or an enumeration).
    deferred : bool
        True: a change takes effect at the next safe point; False: now.
    description : str
        What it sets, for the operator.
    config_key : str
        The config key it overrides, as "[table].key" ("" for none).
    min_exclusive, max_exclusive : bool
        The bound itself is refused (the spec's ``gt``, ``lt``).
    choices : tuple of str
        For an enumeration: the name of each value from 0 (the config key's choices).
    """

    name: str
    param_type: int
    min_value: float
    max_value: float
    unit: str
    deferred: bool
    description: str
    config_key: str = ""
    min_exclusive: bool = False
    max_exclusive: bool = False
    choices: tuple[str, ...] = ()

    def admits(self, value: float) -> bool:
        """Whether ``value`` is within the bounds.

        Parameters
        ----------
        value : float
            The value asked for.

        Returns
        -------
        bool
            True when the config key could hold it too.
        """
        above = value > self.min_value if self.min_exclusive else value >= self.min_value
        below = value < self.max_value if self.max_exclusive else value <= self.max_value
        return above and below

    @property
    def interval(self) -> str:
        """The bounds as an interval, ``[a, b]`` closed, ``(a, b)`` open."""
        return (f"{'(' if self.min_exclusive else '['}{self.min_value:g}, "
                f"{self.max_value:g}{')' if self.max_exclusive else ']'}")


class ParamSetResult(NamedTuple):
    """What a parameter set did, for PARAM_VALUE and a STATUSTEXT.

    Attributes
    ----------
    accepted : bool
        False when refused; nothing changed then.
    value : float
        The value now set (the unchanged one if refused).
    told : Occurrence or None
        The operator's event (`flightsw.ground.events`), None when there is nothing to say.
    """

    accepted: bool
    value: float
    told: Occurrence | None

    @property
    def message(self) -> str:
        """The operator's text ("" when there is nothing to say)."""
        return self.told.text if self.told is not None else ""


def _spec_of(section: type, key: str) -> Mapping[str, Any]:
    """The `flightsw.base.schema.spec` metadata of config key ``key`` of ``section``."""
    return next(f.metadata for f in dataclasses.fields(section) if f.name == key)


def _overriding(name: str, param_type: int, section: type, key: str, config_key: str, unit: str,
                deferred: bool, description: str, floor: float | None = None) -> ParamSpec:
    """A parameter with the bounds of config key ``key`` of ``section``; ``floor``, a
    lower bound of its own, counts where it is the tighter."""
    spec = _spec_of(section, key)
    low, low_open = (spec["ge"], False) if spec["ge"] is not None else (spec["gt"], True)
    high, high_open = (spec["le"], False) if spec["le"] is not None else (spec["lt"], True)
    if low is None or high is None:
        raise TypeError(f"{section.__name__}.{key}: a parameter needs both bounds in the spec")
    if floor is not None and (floor > low or (floor == low and low_open)):
        low, low_open = floor, False
    return ParamSpec(name, param_type, low, high, unit, deferred, description, config_key,
                     low_open, high_open)


def _enumeration(name: str, choices: Sequence[str], config_key: str, deferred: bool,
                 description: str) -> ParamSpec:
    """An INT32 parameter numbering ``choices`` from 0."""
    return ParamSpec(name, MAV_PARAM_TYPE_INT32, 0, len(choices) - 1, "", deferred, description,
                     config_key, choices=tuple(choices))


#: The control laws in CTRL_LAW's numbering: [control].law's choices.
_LAWS: tuple[str, ...] = tuple(_spec_of(ControlSection, "law")["choices"])

SPECS: tuple[ParamSpec, ...] = (
    # [reference].schedule is a list of steps; its pitch bound is checked by parse_schedule.
    ParamSpec("PITCH_REF_RAD", MAV_PARAM_TYPE_REAL32, -PITCH_REFERENCE_LIMIT_RAD,
              PITCH_REFERENCE_LIMIT_RAD, "rad", False,
              "pitch reference from the ground; setting it selects REF_SOURCE=1",
              "[reference].schedule"),
    _enumeration("REF_SOURCE", ("schedule", "ground"), "", False,
                 "0: the config's [reference].schedule, 1: PITCH_REF_RAD"),
    # Below one FIN_CMD step a limit cannot be commanded (ICD): tighter than the config's > 0.
    _overriding("FIN_LIMIT_RAD", MAV_PARAM_TYPE_REAL32, ControlSection, "fin_limit_rad",
                "[control].fin_limit_rad", "rad", False, "per-fin deflection limit",
                floor=FIN_CMD_QUANTUM_RAD),
    _enumeration("CTRL_LAW", _LAWS, "[control].law", True,
                 "control law: " + ", ".join(f"{i} {law}" for i, law in enumerate(_LAWS))),
    _overriding("DMPFC_TR_S", MAV_PARAM_TYPE_REAL32, DmpfcTuning, "reference_time_s",
                "[dmpfc.tunings.*].reference_time_s", "s", True,
                "DMPFC reference trajectory time T_r (Eq. 18)"),
    _overriding("DMPFC_H", MAV_PARAM_TYPE_INT32, DmpfcTuning, "coincidence_horizon",
                "[dmpfc.tunings.*].coincidence_horizon", "samples", True,
                "DMPFC coincidence horizon H"),
    _overriding("FS_MISSED_CYC", MAV_PARAM_TYPE_INT32, ModesSection, "missed_cycles_to_failsafe",
                "[modes].missed_cycles_to_failsafe", "cycles", False,
                "cycles without a good gyro sample before failsafe"),
    _overriding("ACT_GOOD_SMP", MAV_PARAM_TYPE_INT32, ModesSection, "good_samples_to_activate",
                "[modes].good_samples_to_activate", "samples", False,
                "good gyro samples in a row before control closes"),
)
assert all(len(s.name) <= PARAM_ID_MAX_CHARS for s in SPECS)


class FlightParameters:
    """The parameter table bound to one running `PitchLoop`.

    Parameters
    ----------
    cfg : FlightConfig
        Initial values (control law, DMPFC tuning) and the airframe for redesigns.
    loop : PitchLoop
        Where values are read from and written to.
    build : callable, optional
        ``build(airframe_cfg, law, tuning) -> PitchController``; default
        `flightsw.control.law.build_controller`.
    """

    specs = SPECS

    def __init__(self, cfg, loop, build: Callable | None = None) -> None:
        # The design stack (scipy, python-control) only where a redesign runs: the
        # ground-link process reads this table without it, and the flight process
        # passes a `build` that asks its designer process (flightsw.app.designer).
        from flightsw.base.errors import DesignError, DesignPending
        from flightsw.control.law import build_controller
        self._design_error = DesignError
        self._design_pending = DesignPending
        # A redesign the designer process could not take yet (still starting):
        # (law, tuning, law before, tuning before), retried by `poll`.
        self._deferred: tuple | None = None
        self.loop = loop
        self._airframe = cfg.airframe
        self._build = build_controller if build is None else build
        self._law = cfg.control.law
        self._tuning = cfg.airframe.tuning
        self._ground_reference_rad = 0.0
        self._index = {s.name: i for i, s in enumerate(SPECS)}
        self._getters = (self._get_pitch_ref, self._get_ref_source, self._get_fin_limit,
                         self._get_law, self._get_tr, self._get_h, self._get_missed,
                         self._get_good)
        self._setters = (self._set_pitch_ref, self._set_ref_source, self._set_fin_limit,
                         self._set_law, self._set_tr, self._set_h, self._set_missed,
                         self._set_good)

    def __len__(self) -> int:
        return len(SPECS)

    def index_of(self, name: str) -> int:
        """Where parameter ``name`` is in the table.

        Parameters
        ----------
        name : str
            The param_id.

        Returns
        -------
        int
            Its index, or -1 if there is none.
        """
        return self._index.get(name, -1)

    def value(self, index: int) -> float:
        """The value of parameter ``index`` now.

        Parameters
        ----------
        index : int
            Its index in `SPECS`.

        Returns
        -------
        float
            The value (for a deferred one, the value waiting for its safe point).
        """
        return float(self._getters[index]())

    def set(self, index: int, value: float) -> ParamSetResult:
        """Check and apply a new value; a refused set leaves everything unchanged.

        Parameters
        ----------
        index : int
            The parameter's index in `SPECS`.
        value : float
            The value asked for (an INT32 one must be a whole number).

        Returns
        -------
        ParamSetResult
            Whether it was accepted, the value now set, and the operator's text.
        """
        spec = SPECS[index]
        old = self.value(index)
        if not math.isfinite(value):
            return self._refuse(spec, old, f"{value} is not a number")
        if spec.param_type == MAV_PARAM_TYPE_INT32:
            if value != round(value):
                return self._refuse(spec, old, f"{value:g} is not an integer")
            value = int(round(value))
        if not spec.admits(value):
            return self._refuse(spec, old, f"{value:g} out of range {spec.interval}{_unit(spec)}")
        if value == old:
            return ParamSetResult(True, old, None)
        try:
            note = self._setters[index](value)
        except self._design_error as exc:
            return self._refuse(spec, old, f"no controller for {value:g}: {exc}")
        new = self.value(index)
        if note:
            told = Occurrence(events.PARAM_APPLIED_NOTED, {"name": spec.name, "value": new, "unit": _unit(spec),
                                                          "note": note})
        else:
            told = Occurrence(events.PARAM_APPLIED, {"name": spec.name, "value": new, "unit": _unit(spec)})
        return ParamSetResult(True, new, told)

    @staticmethod
    def _refuse(spec: ParamSpec, old: float, why: str) -> ParamSetResult:
        return ParamSetResult(False, old, Occurrence(events.PARAM_REFUSED, {"name": spec.name, "why": why,
                                                                            "old": old, "unit": _unit(spec)}))

    # ---------------------------------------------------------------- values
    def _get_pitch_ref(self):
        return self._ground_reference_rad

    def _get_ref_source(self):
        return 0 if self.loop.reference_override is None else 1

    def _get_fin_limit(self):
        return self.loop.fin_limit_rad

    def _get_law(self):
        return _LAWS.index(self._law)

    def _get_tr(self):
        return self._tuning.reference_time_s

    def _get_h(self):
        return self._tuning.coincidence_horizon

    def _get_missed(self):
        return self.loop.rules.missed_cycles_to_failsafe

    def _get_good(self):
        return self.loop.rules.good_samples_to_activate

    # --------------------------------------------------------------- setters
    # Each returns a note for the operator ("" = none) or raises DesignError.
    def _set_pitch_ref(self, value):
        self._ground_reference_rad = value
        self.loop.reference_override = value
        return ""

    def _set_ref_source(self, value):
        self.loop.reference_override = self._ground_reference_rad if value else None
        return ""

    def _set_fin_limit(self, value):
        # The law takes the limit per step and feeds its model the limited
        # command (Eq. 25), so a new limit is safe in closed loop.
        self.loop.fin_limit_rad = value
        return ""

    def _set_law(self, value):
        return self._redesign(_LAWS[value], self._tuning)

    def _set_tr(self, value):
        # replace, not a positional rebuild: the tuning's other fields (its model point) stay as flown
        return self._redesign(self._law, dataclasses.replace(self._tuning, reference_time_s=value))

    def _set_h(self, value):
        return self._redesign(self._law, dataclasses.replace(self._tuning, coincidence_horizon=value))

    def _set_missed(self, value):
        self.loop.rules = self.loop.rules._replace(missed_cycles_to_failsafe=value)
        return ""

    def _set_good(self, value):
        self.loop.rules = self.loop.rules._replace(good_samples_to_activate=value)
        return ""

    def _design(self, law: str, tuning):
        # The DMPFC tuning is checked even while the compensator flies, so a
        # later switch to DMPFC cannot fail.
        controller = self._build(self._airframe, law, tuning)
        if law != "dmpfc":
            self._build(self._airframe, "dmpfc", tuning)
        return controller

    def _when(self) -> str:
        if self.loop.mode_state.mode == Mode.ACTIVE:
            return "pending: applied at the next safe point, when not in active control"
        return "applied at the next cycle (not in active control)"

    def _redesign(self, law: str, tuning) -> str:
        try:
            controller = self._design(law, tuning)
        except self._design_pending:
            # The designer process is still starting: the value is taken and its design
            # follows (`poll`); should the design then fail, the value goes back.
            before = self._deferred[2:] if self._deferred is not None else (self._law, self._tuning)
            self._deferred = (law, tuning, *before)
            self._law, self._tuning = law, tuning
            return "pending: designed once the designer process is up, then applied at the next safe point"
        self._deferred = None
        self._law, self._tuning = law, tuning
        self.loop.pending_controller = controller
        return self._when()

    @property
    def redesign_waiting(self) -> bool:
        """True while a controller change waits for the designer process (arming waits too)."""
        return self._deferred is not None

    def poll(self) -> bool:
        """Retry a redesign deferred while the designer process was starting (once per telemetry tick).

        Returns
        -------
        bool
            True when a value changed back (its design failed; the operator is told).
        """
        deferred = self._deferred
        if deferred is None:
            return False
        law, tuning, law_before, tuning_before = deferred
        try:
            controller = self._design(law, tuning)
        except self._design_pending:
            return False
        except self._design_error as exc:
            self._deferred = None
            self._law, self._tuning = law_before, tuning_before
            self.loop.reporter.emit(events.CONTROLLER_REFUSED, error=exc)
            return True
        self._deferred = None
        self.loop.pending_controller = controller
        self.loop.reporter.emit(events.CONTROLLER_DESIGNED, when=self._when())
        return False


def param_to_wire(value: float) -> float:
    """An INT32 parameter's value in PARAM_VALUE's float field, byte-wise (its int32 bytes).

    Parameters
    ----------
    value : float
        The whole-number value.

    Returns
    -------
    float
        The float whose 4 bytes are the little-endian int32 (a denormal for 1 ... 8388607).
    """
    return _F32.unpack(_I32.pack(int(value)))[0]


def _c_cast(value: float) -> float:
    return float(int(value))


def int_encoder(encoding: str) -> Callable[[float], float]:
    """How an INT32 parameter's value goes into PARAM_VALUE's float field.

    Parameters
    ----------
    encoding : str
        ``[mavlink].param_encoding``: "bytewise" (the int32's bytes, `param_to_wire`;
        QGroundControl and MAVSDK) or "c_cast" (the value as a float; MAVProxy).

    Returns
    -------
    callable
        ``encode(value) -> float``.

    Raises
    ------
    ValueError
        An unknown encoding.
    """
    if encoding == "bytewise":
        return param_to_wire
    if encoding == "c_cast":
        return _c_cast
    raise ValueError(f"unknown parameter encoding {encoding!r}")


def param_of_value_field(field: float) -> int:
    """An INT32 parameter from PARAM_VALUE's float field, byte-wise (what a client does).

    Parameters
    ----------
    field : float
        PARAM_VALUE.param_value of an INT32 parameter.

    Returns
    -------
    int
        The int32 its 4 bytes are.
    """
    return _I32.unpack(_F32.pack(field))[0]


def param_from_wire(field: float) -> float:
    """An INT32 parameter's value from PARAM_SET's float field, byte-wise or C-cast.

    A C-cast whole number (MAVProxy with a non-PX4 autopilot, pymavlink's
    ``param_set_send(..., 6.0)``) is itself: its bytes as an int32 are 1.0e9 or
    more, beyond every INT32 parameter's bound, so the two readings never
    collide. Anything else is read byte-wise (MAVSDK, QGroundControl).

    Parameters
    ----------
    field : float
        PARAM_SET.param_value.

    Returns
    -------
    float
        The value meant (a non-integer is left as is, to be refused).
    """
    if math.isfinite(field) and field == int(field):
        return field
    bits = _I32.unpack(_F32.pack(field))[0]
    if -(1 << 23) < bits < (1 << 23) or not math.isfinite(field):  # a denormal, or an int32 < 0
        return float(bits)
    return field


_F32 = struct.Struct("<f")
_I32 = struct.Struct("<i")


def _unit(spec: ParamSpec) -> str:
    return f" {spec.unit}" if spec.unit else ""
