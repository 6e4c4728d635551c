"""The MAVLink parameter table (flightsw.ground.params) against the config specs it overrides.

One source for every limit: each parameter's bounds are those of its config key's spec, so a ground
station can set nothing the config file could not, and the module docstring's table says what
`SPECS` holds. No bus, no socket.
"""

from __future__ import annotations

import dataclasses
import math

import pytest

from flightsw.base.errors import ConfigError
from flightsw.base.icd import FIN_CMD_LIMIT_RAD, FIN_CMD_QUANTUM_RAD
from flightsw.base.schema import build_section
from flightsw.control.airframe import DmpfcTuning
from flightsw.control.settings import (
    CONTROL_LAWS,
    PITCH_REFERENCE_LIMIT_RAD,
    ControlSection,
    ModesSection,
    parse_schedule,
)
from flightsw.ground import params as gp

BY_NAME = {s.name: s for s in gp.SPECS}
#: Parameter -> (config section, key, a valid table for the section's other keys), stated here
#: on its own so that the table in params.py is checked, not restated.
OVERRIDES = {
    "FIN_LIMIT_RAD": (ControlSection, "fin_limit_rad", {"law": "dmpfc"}),
    "DMPFC_TR_S": (DmpfcTuning, "reference_time_s",
                   {"coincidence_horizon": 5, "reference_pole_convention": "response_time"}),
    "DMPFC_H": (DmpfcTuning, "coincidence_horizon",
                {"reference_time_s": 7.0, "reference_pole_convention": "response_time"}),
    "FS_MISSED_CYC": (ModesSection, "missed_cycles_to_failsafe", {}),
    "ACT_GOOD_SMP": (ModesSection, "good_samples_to_activate", {}),
}


def _metadata(section: type, key: str):
    return next(f.metadata for f in dataclasses.fields(section) if f.name == key)


@pytest.mark.parametrize("name", sorted(OVERRIDES))
def test_each_parameter_has_the_bounds_of_the_config_key_it_overrides(name):
    section, key, _ = OVERRIDES[name]
    spec, meta = BY_NAME[name], _metadata(section, key)
    low = (meta["ge"], False) if meta["ge"] is not None else (meta["gt"], True)
    high = (meta["le"], False) if meta["le"] is not None else (meta["lt"], True)
    if name == "FIN_LIMIT_RAD":  # one FIN_CMD step, tighter than the config's > 0 (ICD)
        assert low == (0.0, True) and FIN_CMD_QUANTUM_RAD > 0.0
        low = (FIN_CMD_QUANTUM_RAD, False)
        assert high == (FIN_CMD_LIMIT_RAD, False)
    assert (spec.min_value, spec.min_exclusive) == low
    assert (spec.max_value, spec.max_exclusive) == high
    assert spec.config_key.endswith(f".{key}")


def test_the_enumerations_and_the_pitch_reference_follow_their_sources():
    law = BY_NAME["CTRL_LAW"]
    assert law.choices == CONTROL_LAWS == tuple(_metadata(ControlSection, "law")["choices"])
    assert (law.min_value, law.max_value) == (0, len(CONTROL_LAWS) - 1)
    ref = BY_NAME["PITCH_REF_RAD"]
    assert (ref.min_value, ref.max_value) == (-PITCH_REFERENCE_LIMIT_RAD, PITCH_REFERENCE_LIMIT_RAD)
    assert not (ref.min_exclusive or ref.max_exclusive)
    # The schedule takes the same closed bound.
    parse_schedule([[0.0, -PITCH_REFERENCE_LIMIT_RAD], [1.0, PITCH_REFERENCE_LIMIT_RAD]], "t")
    with pytest.raises(ConfigError):
        parse_schedule([[0.0, math.nextafter(PITCH_REFERENCE_LIMIT_RAD, math.inf)]], "t")


@pytest.mark.parametrize("name", sorted(OVERRIDES))
def test_a_parameter_admits_nothing_its_config_key_refuses(name):
    """At each bound and one step beyond it: admitted by the parameter => valid in the config."""
    section, key, others = OVERRIDES[name]
    spec = BY_NAME[name]

    def beside(v: float) -> tuple[float, ...]:
        if spec.param_type == gp.MAV_PARAM_TYPE_INT32:
            return (v - 1, v, v + 1)
        return (math.nextafter(v, -math.inf), v, math.nextafter(v, math.inf))

    for value in beside(spec.min_value) + beside(spec.max_value):
        typed = int(value) if spec.param_type == gp.MAV_PARAM_TYPE_INT32 else value
        try:
            build_section(section, {**others, key: typed}, "test")
            valid = True
        except ConfigError:
            valid = False
        if spec.admits(value):
            assert valid, f"{name} admits {value!r}, [{key}] refuses it"
        elif not (name == "FIN_LIMIT_RAD" and 0.0 < value < FIN_CMD_QUANTUM_RAD):
            assert not valid, f"{name} refuses {value!r}, [{key}] takes it"


def _table(specs) -> str:
    """The module docstring's table, as it must read for ``specs``."""
    rows = [("id", "type", "range", "unit", "effect", "overrides")]
    for s in specs:
        kind = "INT32" if s.param_type == gp.MAV_PARAM_TYPE_INT32 else "REAL32"
        span = ", ".join(f"{i} {c}" for i, c in enumerate(s.choices)) if s.choices else s.interval
        rows.append((s.name, kind, span, s.unit, "next safe point" if s.deferred else "now",
                     s.config_key))
    widths = [max(len(r[k]) for r in rows) for k in range(len(rows[0]))]
    rule = "  ".join("=" * w for w in widths)
    lines = ["  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip() for r in rows]
    return "\n".join([rule, lines[0], rule, *lines[1:], rule])


def test_the_docstring_table_is_the_one_specs_gives():
    expected = _table(gp.SPECS)
    assert expected in gp.__doc__, f"flightsw/ground/params.py's table should read:\n{expected}"
