"""The designed controller as data: what the 100 Hz step needs, and its record on disk.

The design procedure (:mod:`flightsw.control.design`, python-control and
scipy) runs outside the flight process (:mod:`flightsw.app.designer`). What it
hands over is a *design record*: a JSON document with the design's inputs
(the airframe config, the law, the DMPFC tuning), their hash, and the gains
as plain numbers. The flight process turns a record back into the classes of
this module only after checking it: the hash of the inputs matches the
config it flies, every number is finite and within bounds, every shape fits.
Nothing here imports numpy.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, NamedTuple

from flightsw.base.errors import DesignError

__all__ = ["DmpfcDesign", "CompensatorDesign", "ServoModel", "Designs", "RECORD_FORMAT", "design_inputs",
           "design_key", "design_record", "designs_from_record"]

#: The record's format; a record of another format is not read (recomputed instead).
RECORD_FORMAT = "dmpfc-pitch-design/1"
#: Largest magnitude a design number may have: anything beyond is a broken record.
_MAX_ABS = 1e6
#: Largest order of the proportional part's model (the paper's is 3rd order).
_MAX_ORDER = 20


@dataclass(frozen=True)
class DmpfcDesign:
    """Everything the DMPFC step needs, as plain floats and tuples (see the module docstring).

    Attributes
    ----------
    sample_time_s : float
        T_s, s.
    coincidence_horizon : int
        H, samples.
    reference_time_s : float
        T_r, s.
    reference_pole : float
        a_r (Eq. 18), from T_r by `reference_pole_convention`.
    reference_pole_convention : str
        ``"time_constant"`` or ``"response_time"``.
    delay_samples : int
        d = round(T_d / T_s) (Eq. 23).
    g0 : float
        g0 of Eq. 22.
    k_d : float
        K_d of Eq. 24, rad of fin per rad of pitch error.
    k_xm1 : tuple of float
        K_xm1 of Eq. 24, in `basis`.
    a_m1, b_m1, c_m1 : tuple
        The proportional part's model, A_m1 by rows.
    b_m2, c_m2 : float
        The integrating part's B_m2 = T_s and C_m2 = K.
    relative_order : int
        rho of the design model.
    basis : str
        The state basis of x_m1 and K_xm1, in words.

    References
    ----------
    I. Škrjanc, A Decomposed-model Predictive Functional Control Approach to Air-vehicle
    Pitch-angle Control, 2006: Eq. 18, 22-24.
    """

    sample_time_s: float
    coincidence_horizon: int          # H
    reference_time_s: float           # T_r
    reference_pole: float             # a_r
    reference_pole_convention: str
    delay_samples: int                # d = round(T_d / T_s)
    g0: float                         # Eq. 22
    k_d: float                        # Eq. 24
    k_xm1: tuple[float, ...]          # Eq. 24, in `basis`
    a_m1: tuple[tuple[float, ...], ...]
    b_m1: tuple[float, ...]
    c_m1: tuple[float, ...]
    b_m2: float
    c_m2: float
    relative_order: int
    basis: str


@dataclass(frozen=True)
class CompensatorDesign:
    """The compensator as the 100 Hz step uses it: the gains and the discrete rate filter.

    Attributes
    ----------
    pitch_gain : float
        K_p of Eq. 29, rad of fin per rad of pitch error.
    rate_gain : float
        K_r of Eq. 29, rad of fin per rad/s of filtered pitch rate.
    b : tuple of float
        Numerator of the Tustin-discretised G_f, coefficients of z^0, z^-1, z^-2.
    a : tuple of float
        Its denominator's a1, a2 (a0 = 1).
    sample_time_s : float
        T_s the filter was discretised at, s.

    References
    ----------
    I. Škrjanc, A Decomposed-model Predictive Functional Control Approach to Air-vehicle
    Pitch-angle Control, 2006: Eq. 29-30.
    """

    pitch_gain: float          # K_p
    rate_gain: float           # K_r
    b: tuple[float, float, float]  # Tustin G_f numerator, z^0 z^-1 z^-2
    a: tuple[float, float]         # Tustin G_f denominator a1, a2 (a0 = 1)
    sample_time_s: float


class ServoModel(NamedTuple):
    """One fin servo, discretised at the sample time: x' = A x + B u, y = C x (G_a is strictly proper)."""

    a: tuple[tuple[float, float, float], tuple[float, float, float], tuple[float, float, float]]
    b: tuple[float, float, float]
    c: tuple[float, float, float]
    rest_state_per_rad: tuple[float, float, float]  # the state at rest with u = y = 1 rad


class Designs(NamedTuple):
    """What a design record holds: the law's design (the other None) and the fin servo's model."""

    dmpfc: DmpfcDesign | None
    compensator: CompensatorDesign | None
    servo: ServoModel


def design_inputs(airframe_raw: Mapping[str, Any], law: str, tuning: Any, version: str) -> dict[str, Any]:
    """The design's inputs as one JSON-ready document (what the hash is taken of).

    Parameters
    ----------
    airframe_raw : mapping
        The airframe config document as flown (``AirframeConfig.raw``, overrides merged).
    law : str
        ``"dmpfc"`` or ``"compensator"``.
    tuning : DmpfcTuning
        The DMPFC tuning (a dataclass).
    version : str
        The design code's version: a record of another version is another design.

    Returns
    -------
    dict
        ``{"format", "version", "law", "tuning", "airframe"}``.
    """
    return {"format": RECORD_FORMAT, "version": version, "law": law,
            "tuning": dataclasses.asdict(tuning), "airframe": json.loads(json.dumps(airframe_raw, default=str))}


def design_key(inputs: Mapping[str, Any]) -> str:
    """SHA-256 of the inputs' canonical JSON (sorted keys, no spaces).

    Parameters
    ----------
    inputs : mapping
        From :func:`design_inputs`.

    Returns
    -------
    str
        64 hex digits.
    """
    text = json.dumps(inputs, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(text.encode()).hexdigest()


def design_record(inputs: Mapping[str, Any], designs: Designs) -> dict[str, Any]:
    """The record of a design: inputs, their key, the gains and the servo model.

    Parameters
    ----------
    inputs : mapping
        From :func:`design_inputs`.
    designs : Designs
        The law's design (the other None) and the servo model (the actuator monitor's).

    Returns
    -------
    dict
        JSON-ready.
    """
    dmpfc, compensator, servo = designs
    return {"format": RECORD_FORMAT, "key": design_key(inputs), "inputs": dict(inputs),
            "dmpfc": dataclasses.asdict(dmpfc) if dmpfc is not None else None,
            "compensator": dataclasses.asdict(compensator) if compensator is not None else None,
            "servo": servo._asdict()}


def _number(where: str, value: Any, *, positive: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise DesignError(f"design record: {where} = {value!r} is not a number")
    x = float(value)
    if not math.isfinite(x) or abs(x) > _MAX_ABS or (positive and not x > 0.0):
        raise DesignError(f"design record: {where} = {value!r} is out of bounds")
    return x


def _integer(where: str, value: Any, low: int, high: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= high:
        raise DesignError(f"design record: {where} = {value!r} must be an integer in {low}..{high}")
    return value


def _vector(where: str, value: Any, n: int | None = None) -> tuple[float, ...]:
    if not isinstance(value, list) or not value or len(value) > _MAX_ORDER or (n is not None and len(value) != n):
        raise DesignError(f"design record: {where} has the wrong shape ({value!r})")
    return tuple(_number(f"{where}[{i}]", v) for i, v in enumerate(value))


def _law_table(name: str, table: Any, sample_time_s: float) -> tuple[Mapping[str, Any], float]:
    """A law's table of a record and its T_s, which must be the config's."""
    if not isinstance(table, Mapping):
        raise DesignError(f"design record: {name} is not a table")
    ts = _number(f"{name}.sample_time_s", table.get("sample_time_s"), positive=True)
    if abs(ts - sample_time_s) > 1e-12:
        raise DesignError(f"design record: designed for T_s = {ts} s, the config flies {sample_time_s} s")
    return table, ts


def _dmpfc_from(table: Any, sample_time_s: float) -> DmpfcDesign:
    d, ts = _law_table("dmpfc", table, sample_time_s)
    b_m1 = _vector("dmpfc.b_m1", d.get("b_m1"))
    n = len(b_m1)
    a_raw = d.get("a_m1")
    if not isinstance(a_raw, list) or len(a_raw) != n:
        raise DesignError("design record: dmpfc.a_m1 is not n x n")
    pole = _number("dmpfc.reference_pole", d.get("reference_pole"))
    if not 0.0 <= pole < 1.0:
        raise DesignError(f"design record: dmpfc.reference_pole = {pole} is not in [0, 1)")
    for key in ("reference_pole_convention", "basis"):
        if not isinstance(d.get(key), str):
            raise DesignError(f"design record: dmpfc.{key} is not a string")
    return DmpfcDesign(
        sample_time_s=ts,
        coincidence_horizon=_integer("dmpfc.coincidence_horizon", d.get("coincidence_horizon"), 1, 10_000),
        reference_time_s=_number("dmpfc.reference_time_s", d.get("reference_time_s"), positive=True),
        reference_pole=pole, reference_pole_convention=d["reference_pole_convention"],
        delay_samples=_integer("dmpfc.delay_samples", d.get("delay_samples"), 0, 10_000),
        g0=_number("dmpfc.g0", d.get("g0")), k_d=_number("dmpfc.k_d", d.get("k_d")),
        k_xm1=_vector("dmpfc.k_xm1", d.get("k_xm1"), n),
        a_m1=tuple(_vector(f"dmpfc.a_m1[{i}]", row, n) for i, row in enumerate(a_raw)),
        b_m1=b_m1, c_m1=_vector("dmpfc.c_m1", d.get("c_m1"), n),
        b_m2=_number("dmpfc.b_m2", d.get("b_m2")), c_m2=_number("dmpfc.c_m2", d.get("c_m2")),
        relative_order=_integer("dmpfc.relative_order", d.get("relative_order"), 0, _MAX_ORDER),
        basis=d["basis"])


def _compensator_from(table: Any, sample_time_s: float) -> CompensatorDesign:
    c, ts = _law_table("compensator", table, sample_time_s)
    b = _vector("compensator.b", c.get("b"), 3)
    a = _vector("compensator.a", c.get("a"), 2)
    return CompensatorDesign(_number("compensator.pitch_gain", c.get("pitch_gain")),
                             _number("compensator.rate_gain", c.get("rate_gain")),
                             (b[0], b[1], b[2]), (a[0], a[1]), ts)


def _servo_from(v: Any) -> ServoModel:
    if not isinstance(v, Mapping):
        raise DesignError("design record: servo is not a table")
    a_raw = v.get("a")
    if not isinstance(a_raw, list) or len(a_raw) != 3:
        raise DesignError("design record: servo.a is not 3 x 3")
    a = tuple(_vector(f"servo.a[{i}]", row, 3) for i, row in enumerate(a_raw))
    b, c, rest = (_vector(f"servo.{k}", v.get(k), 3) for k in ("b", "c", "rest_state_per_rad"))
    return ServoModel((a[0], a[1], a[2]), (b[0], b[1], b[2]), (c[0], c[1], c[2]),  # type: ignore[arg-type]
                      (rest[0], rest[1], rest[2]))


def designs_from_record(record: Any, expected_key: str, sample_time_s: float) -> Designs:
    """Check a design record and rebuild its designs.

    Parameters
    ----------
    record : object
        A parsed record (:func:`design_record`'s form).
    expected_key : str
        :func:`design_key` of the inputs the flight software flies.
    sample_time_s : float
        The config's T_s.

    Returns
    -------
    Designs
        The law's design (exactly one of ``dmpfc`` and ``compensator``, the one
        ``inputs.law`` names) and the servo model.

    Raises
    ------
    DesignError
        A record of another format, of other inputs (its key, or the hash of
        its inputs, is not ``expected_key``), or with a number that is not
        finite, out of bounds or of the wrong shape.
    """
    if not isinstance(record, Mapping) or record.get("format") != RECORD_FORMAT:
        raise DesignError(f"design record: not a {RECORD_FORMAT} record")
    inputs = record.get("inputs")
    if not isinstance(inputs, Mapping):
        raise DesignError("design record: no inputs")
    if record.get("key") != expected_key or design_key(inputs) != expected_key:
        raise DesignError("design record: made for other inputs (its hash does not match the config flown)")
    law = inputs.get("law")
    servo = _servo_from(record.get("servo"))
    if law == "dmpfc":
        return Designs(_dmpfc_from(record.get("dmpfc"), sample_time_s), None, servo)
    if law == "compensator":
        return Designs(None, _compensator_from(record.get("compensator"), sample_time_s), servo)
    raise DesignError(f"design record: unknown law {law!r}")
