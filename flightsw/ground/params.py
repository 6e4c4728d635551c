"""The flight software's ground-tunable parameters (MAVLink parameter protocol).

A fixed, ordered table: the index of a parameter is its position here, so
PARAM_VALUE's index and count are stable for a given build. Each entry has
the same bounds as the flight-config key it overrides (a ground station can
set nothing the config file could not), a MAVLink type (INT32 values travel
C-cast in the float field) and a rule for when a change takes effect:

=============  =====  ====================  ========  ===========================================
id             type   range                 unit      effect
=============  =====  ====================  ========  ===========================================
PITCH_REF_RAD  REAL32 -1.5 .. 1.5           rad       now; also sets REF_SOURCE = 1
REF_SOURCE     INT32  0 schedule, 1 ground            now
FIN_LIMIT_RAD  REAL32 0.0001 .. 0.2047      rad       now (per-fin limit, also the law's constraint)
CTRL_LAW       INT32  0 dmpfc, 1 compensator          next safe point (not active)
DMPFC_TR_S     REAL32 0.01 .. 999           s         next safe point; gains recomputed
DMPFC_H        INT32  1 .. 1000             samples   next safe point; gains recomputed
FS_MISSED_CYC  INT32  1 .. 100000           cycles    now ([modes].missed_cycles_to_failsafe)
ACT_GOOD_SMP   INT32  1 .. 100000           samples   now ([modes].good_samples_to_activate)
=============  =====  ====================  ========  ===========================================

Gains are redesigned when a set arrives (about 0.5 ms, off the control
group), so an impossible design (``DesignError``) is refused right away with
the unchanged value; the new controller waits in ``PitchLoop.pending_controller``
until the loop is outside closed loop. This module knows nothing of MAVLink
framing; :mod:`flightsw.ground.link` carries it.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import NamedTuple

from flightsw.base.events import Severity
from flightsw.control.modes import Mode
from flightsw.control.settings import CONTROL_LAWS

# MAV_PARAM_TYPE values (MAVLink common.xml).
MAV_PARAM_TYPE_INT32 = 6
MAV_PARAM_TYPE_REAL32 = 9

PITCH_REF_LIMIT_RAD = 1.5      # same bound as [reference].schedule
FIN_LIMIT_MIN_RAD = 1e-4       # one FIN_CMD quantum (ICD)
FIN_LIMIT_MAX_RAD = 0.2047     # FIN_CMD 12-bit range (ICD), as [control].fin_limit_rad
PARAM_ID_MAX_CHARS = 16        # PARAM_VALUE.param_id


class ParamSpec(NamedTuple):
    name: str
    param_type: int            # MAV_PARAM_TYPE_INT32 or MAV_PARAM_TYPE_REAL32
    min_value: float
    max_value: float
    unit: str
    deferred: bool             # True: takes effect at the next safe point
    description: str


class ParamSetResult(NamedTuple):
    accepted: bool
    value: float               # the value now set (the unchanged one if refused)
    message: str               # for a STATUSTEXT; "" when there is nothing to say
    severity: Severity


SPECS: tuple[ParamSpec, ...] = (
    ParamSpec("PITCH_REF_RAD", MAV_PARAM_TYPE_REAL32, -PITCH_REF_LIMIT_RAD, PITCH_REF_LIMIT_RAD,
              "rad", False, "pitch reference from the ground; setting it selects REF_SOURCE=1"),
    ParamSpec("REF_SOURCE", MAV_PARAM_TYPE_INT32, 0, 1, "", False,
              "0: the config's [reference].schedule, 1: PITCH_REF_RAD"),
    ParamSpec("FIN_LIMIT_RAD", MAV_PARAM_TYPE_REAL32, FIN_LIMIT_MIN_RAD, FIN_LIMIT_MAX_RAD,
              "rad", False, "per-fin deflection limit"),
    ParamSpec("CTRL_LAW", MAV_PARAM_TYPE_INT32, 0, len(CONTROL_LAWS) - 1, "", True,
              "control law: " + ", ".join(f"{i} {law}" for i, law in enumerate(CONTROL_LAWS))),
    ParamSpec("DMPFC_TR_S", MAV_PARAM_TYPE_REAL32, 0.01, 999.0, "s", True,
              "DMPFC reference trajectory time T_r (Eq. 18)"),
    ParamSpec("DMPFC_H", MAV_PARAM_TYPE_INT32, 1, 1000, "samples", True,
              "DMPFC coincidence horizon H"),
    ParamSpec("FS_MISSED_CYC", MAV_PARAM_TYPE_INT32, 1, 100000, "cycles", False,
              "cycles without a good gyro sample before failsafe"),
    ParamSpec("ACT_GOOD_SMP", MAV_PARAM_TYPE_INT32, 1, 100000, "samples", False,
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
        # The design stack (scipy, python-control) only where parameters are
        # set: the ground-link process reads this table without it.
        from flightsw.control.design import DesignError
        from flightsw.control.law import build_controller
        self._design_error = DesignError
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
        """Index of parameter ``name``, or -1 if there is none."""
        return self._index.get(name, -1)

    def value(self, index: int) -> float:
        """Current value of parameter ``index`` (pending value for deferred ones)."""
        return float(self._getters[index]())

    def set(self, index: int, value: float) -> ParamSetResult:
        """Check and apply a new value; a refused set leaves everything unchanged."""
        spec = SPECS[index]
        old = self.value(index)
        if not math.isfinite(value):
            return self._refuse(spec, old, f"{value} is not a number")
        if spec.param_type == MAV_PARAM_TYPE_INT32:
            if value != round(value):
                return self._refuse(spec, old, f"{value:g} is not an integer")
            value = int(round(value))
        if not spec.min_value <= value <= spec.max_value:
            return self._refuse(spec, old, f"{value:g} out of range "
                                           f"[{spec.min_value:g}, {spec.max_value:g}]{_unit(spec)}")
        if value == old:
            return ParamSetResult(True, old, "", Severity.INFO)
        try:
            note = self._setters[index](value)
        except self._design_error as exc:
            return self._refuse(spec, old, f"no controller for {value:g}: {exc}")
        new = self.value(index)
        message = f"{spec.name} = {new:g}{_unit(spec)}" + (f" ({note})" if note else "")
        return ParamSetResult(True, new, message, Severity.NOTICE if note else Severity.INFO)

    @staticmethod
    def _refuse(spec: ParamSpec, old: float, why: str) -> ParamSetResult:
        return ParamSetResult(False, old, f"{spec.name} refused: {why}; stays {old:g}{_unit(spec)}",
                              Severity.WARNING)

    # ---------------------------------------------------------------- values
    def _get_pitch_ref(self):
        return self._ground_reference_rad

    def _get_ref_source(self):
        return 0 if self.loop.reference_override is None else 1

    def _get_fin_limit(self):
        return self.loop.fin_limit_rad

    def _get_law(self):
        return CONTROL_LAWS.index(self._law)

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
        return self._redesign(CONTROL_LAWS[value], self._tuning)

    def _set_tr(self, value):
        return self._redesign(self._law, self._tuning.__class__(
            value, self._tuning.coincidence_horizon, self._tuning.reference_pole_convention))

    def _set_h(self, value):
        return self._redesign(self._law, self._tuning.__class__(
            self._tuning.reference_time_s, value, self._tuning.reference_pole_convention))

    def _set_missed(self, value):
        self.loop.rules = self.loop.rules._replace(missed_cycles_to_failsafe=value)
        return ""

    def _set_good(self, value):
        self.loop.rules = self.loop.rules._replace(good_samples_to_activate=value)
        return ""

    def _redesign(self, law: str, tuning) -> str:
        # The DMPFC tuning is checked even while the compensator flies, so a
        # later switch to DMPFC cannot fail.
        controller = self._build(self._airframe, law, tuning)
        if law != "dmpfc":
            self._build(self._airframe, "dmpfc", tuning)
        self._law, self._tuning = law, tuning
        self.loop.pending_controller = controller
        if self.loop.mode_state.mode == Mode.ACTIVE:
            return "pending: applied at the next safe point, when not in active control"
        return "applied at the next cycle (not in active control)"


def _unit(spec: ParamSpec) -> str:
    return f" {spec.unit}" if spec.unit else ""
