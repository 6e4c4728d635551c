"""Search-space files (schema "tune/1"): which DMPFC tunings ``hil tune`` flies, and the nominal requirement.

Layout::

    schema = "tune/1"
    name = "tune_space"             # default: the file stem
    description = "..."
    base_tuning = "paper"           # [dmpfc.tunings] entry the fields not searched come from;
                                    # default the campaign's tuning
    cases = 2000                    # per candidate, the campaign's draws 0 .. cases - 1
    samples = 0                     # 0: every combination (the grid); N: a Latin hypercube of N
    seed = 25                       # the Latin hypercube's seed

    [space]                         # per DmpfcTuning field: a list of values, or a range
    reference_time_s = [5.0, 6.0]
    coincidence_horizon = [2, 3]
    model_lift_slope_fraction = {low = -0.3, high = -0.1, n = 3}

    [nominal]                       # the nominal case (no dispersion); defaults: the paper's nominal response
    settling_time_s_max = 8.5
    overshoot_pct_max = 1.0
    vibration_index_max = 6.8e-4

Every table is validated with :func:`flightsw.base.schema.build_section`, and
every candidate's tuning by :class:`~flightsw.control.airframe.DmpfcTuning`'s
own bounds; an unknown key or a value out of bounds is a ``ConfigError``
naming the file and key (exit status 2).

Sampling: the grid is the default, since 2-4 values per field cover the
region the linear closed loop showed and a grid shows each knob's effect with the others
held. With ``samples = N`` the candidates are a Latin hypercube: each field's
range cut into N equal strata, each stratum drawn once, the strata paired by
independent permutations. Against plain random sampling it covers every
field's whole range evenly with N candidates (random draws clump), and unlike
a grid its cost does not multiply with the number of fields. A range is then
drawn continuously in [low, high] (``n`` is not used), a list by index.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from flightsw.base.schema import ConfigError, build_section, load_toml, spec
from flightsw.configs import CONFIG_DIR
from flightsw.control.airframe import DmpfcTuning

__all__ = ["Axis", "Candidate", "NominalRequirement", "TuneSpace", "candidates", "load_space",
           "space_from_dict", "tuning_key", "DEFAULT_SPACE", "TUNING_FIELDS"]

#: The space ``hil tune`` searches unless another is named.
DEFAULT_SPACE = CONFIG_DIR / "campaigns" / "tune_space.toml"
#: The fields a space may search: every field of a DMPFC tuning.
TUNING_FIELDS = tuple(f.name for f in dataclasses.fields(DmpfcTuning))
#: The most candidates a space may hold (a grid's size multiplies).
_MAX_CANDIDATES = 10_000
_TOP_KEYS = {"schema", "name", "description", "base_tuning", "cases", "samples", "seed", "space", "nominal"}


@dataclass(frozen=True)
class NominalRequirement:
    """[nominal]: what the nominal case (no dispersion) must meet.

    The defaults are the paper's nominal response (settling <= 8.5 s, overshoot
    <= 1 %, vibration <= twice the paper tuning's), as ``hil run nominal`` judges it.
    """

    settling_time_s_max: float = spec(gt=0.0, default=8.5, doc="2 % settling time after the step, s")
    overshoot_pct_max: float = spec(ge=0.0, default=1.0, doc="overshoot, % of the step")
    vibration_index_max: float = spec(gt=0.0, default=6.8e-4, doc="vibration index, rad/s RMS")

    def met_by(self, metrics: dict[str, Any]) -> bool:
        """Whether the nominal case's metrics meet every limit (and it is stable).

        Parameters
        ----------
        metrics : dict
            The nominal case's :func:`hil.metrics.step_metrics` keys.

        Returns
        -------
        bool
            True when stable and each metric is finite and within its limit.
        """
        checks = ((metrics.get("settling_time_s"), self.settling_time_s_max),
                  (metrics.get("overshoot_pct"), self.overshoot_pct_max),
                  (metrics.get("vibration_index"), self.vibration_index_max))
        return bool(metrics.get("stable")) and all(
            v is not None and math.isfinite(v) and v <= limit for v, limit in checks)


@dataclass(frozen=True)
class _Range:
    low: float = spec(doc="lowest value")
    high: float = spec(doc="highest value")
    n: int | None = spec(ge=1, le=1000, default=None, doc="values from low to high, ends included (the grid)")


@dataclass(frozen=True)
class _Top:
    name: str = spec(default="", doc="the space's name; default the file stem")
    description: str = spec(default="", doc="what the search is for")
    base_tuning: str = spec(default="", doc="the tuning the fields not searched come from; default the campaign's")
    cases: int = spec(ge=1, le=1_000_000, default=2000, doc="cases per candidate")
    samples: int = spec(ge=0, le=_MAX_CANDIDATES, default=0, doc="0: the grid; N: a Latin hypercube of N")
    seed: int = spec(ge=0, default=0, doc="the Latin hypercube's seed")


@dataclass(frozen=True)
class Axis:
    """One searched field: its values (a list or a grid range), or a range to sample.

    Attributes
    ----------
    field : str
        The DmpfcTuning field.
    values : tuple
        The values of a list, or of a range's grid (empty for a range without ``n``).
    low, high : float or None
        The range, if the file gave one.
    """

    field: str
    values: tuple[Any, ...]
    low: float | None = None
    high: float | None = None


@dataclass(frozen=True)
class TuneSpace:
    """A validated search space; ``source`` is its file."""

    name: str
    source: str
    description: str
    base_tuning: str
    cases: int
    samples: int
    seed: int
    axes: tuple[Axis, ...]
    nominal: NominalRequirement


@dataclass(frozen=True)
class Candidate:
    """One tuning of the search.

    Attributes
    ----------
    index : int
        Its place in the space (0 ..).
    key : str
        ``t`` and 10 hex digits of the tuning's fields: a candidate's rows on
        disk are named by it, so the same tuning is reused on resume.
    tuning : DmpfcTuning
        The tuning flown.
    """

    index: int
    key: str
    tuning: DmpfcTuning

    @property
    def label(self) -> str:
        """The tuning in the paper's symbols, e.g. ``T_r 5 s, H 2, f_a -0.2, f_d +0.2``."""
        t = self.tuning
        conv = "" if t.reference_pole_convention == "response_time" else f", {t.reference_pole_convention}"
        return (f"T_r {t.reference_time_s:.3g} s, H {t.coincidence_horizon}, f_a {t.model_lift_slope_fraction:+.3g}, "
                f"f_d {t.model_control_lift_slope_fraction:+.3g}{conv}")


def _axis(key: str, value: Any, source: str) -> Axis:
    """One [space] entry: a non-empty list, or {low, high, n}."""
    where = f"{source}: [space].{key}"
    if key not in TUNING_FIELDS:
        raise ConfigError(f"{where}: not a DMPFC tuning field (known: {', '.join(TUNING_FIELDS)})")
    kind = dataclasses.fields(DmpfcTuning)[TUNING_FIELDS.index(key)].type
    if isinstance(value, list):
        if not value:
            raise ConfigError(f"{where}: an empty list")
        if len(set(map(repr, value))) != len(value):
            raise ConfigError(f"{where}: a value is listed twice")
        return Axis(key, tuple(value))
    if not isinstance(value, dict):
        raise ConfigError(f"{where}: expected a list of values or a table {{low, high, n}}, got {value!r}")
    if kind == "str":
        raise ConfigError(f"{where}: a string field takes a list of values, not a range")
    rng = build_section(_Range, value, where)
    if not rng.low < rng.high:
        raise ConfigError(f"{where}: low {rng.low!r} must be < high {rng.high!r}")
    if rng.n is None:
        return Axis(key, (), rng.low, rng.high)
    grid = [float(v) for v in np.linspace(rng.low, rng.high, rng.n)]
    if kind == "int":
        grid = sorted({int(round(v)) for v in grid})
    return Axis(key, tuple(grid), rng.low, rng.high)


def space_from_dict(raw: dict[str, Any], source: str = "<memory>", name: str = "tune") -> TuneSpace:
    """Validate a parsed space document.

    Parameters
    ----------
    raw : dict
        The parsed TOML.
    source : str, optional
        Its file, for messages.
    name : str, optional
        The name when the file gives none (its stem).

    Returns
    -------
    TuneSpace
        Every table checked (the values against the tuning's bounds in :func:`candidates`).

    Raises
    ------
    ConfigError
        A wrong schema, an unknown key or field, an empty list, a range with
        low >= high, a grid range without ``n``, too many candidates.
    """
    if raw.get("schema") != "tune/1":
        raise ConfigError(f"{source}: schema: expected \"tune/1\", got {raw.get('schema')!r}")
    unknown = sorted(set(raw) - _TOP_KEYS)
    if unknown:
        raise ConfigError(f"{source}: unknown key(s) {', '.join(unknown)} (known: {', '.join(sorted(_TOP_KEYS))})")
    top = build_section(_Top, {k: v for k, v in raw.items() if k in {f.name for f in dataclasses.fields(_Top)}},
                        source)
    table = raw.get("space")
    if not isinstance(table, dict) or not table:
        raise ConfigError(f"{source}: [space]: give at least one tuning field to search")
    axes = tuple(_axis(key, value, source) for key, value in table.items())
    if top.samples == 0:
        for axis in axes:
            if not axis.values:
                raise ConfigError(f"{source}: [space].{axis.field}: a grid range needs n (or set samples = N)")
        size = math.prod(len(a.values) for a in axes)
        if size > _MAX_CANDIDATES:
            raise ConfigError(f"{source}: [space]: the grid holds {size} candidates, more than {_MAX_CANDIDATES}")
    nominal = build_section(NominalRequirement, raw.get("nominal", {}), f"{source}: [nominal]")
    return TuneSpace(name=top.name or name, source=source, description=top.description,
                     base_tuning=top.base_tuning, cases=top.cases, samples=top.samples, seed=top.seed,
                     axes=axes, nominal=nominal)


def load_space(path: str | Path | None = None) -> TuneSpace:
    """Load and validate a space file.

    Parameters
    ----------
    path : str or Path, optional
        The TOML file; default :data:`DEFAULT_SPACE`.

    Returns
    -------
    TuneSpace
        The validated space.
    """
    p = Path(path) if path is not None else DEFAULT_SPACE
    return space_from_dict(load_toml(p), str(p), p.stem)


def _lhs_values(space: TuneSpace) -> list[dict[str, Any]]:
    """The Latin hypercube: per field N strata, one draw in each, paired by a permutation per field."""
    n = space.samples
    rng = np.random.default_rng(space.seed)
    columns: dict[str, list[Any]] = {}
    for axis in space.axes:
        u = (rng.permutation(n) + rng.random(n)) / n
        if axis.low is not None and axis.high is not None and not _is_list(axis):
            kind = dataclasses.fields(DmpfcTuning)[TUNING_FIELDS.index(axis.field)].type
            vals = [axis.low + (axis.high - axis.low) * float(v) for v in u]
            columns[axis.field] = [int(round(v)) for v in vals] if kind == "int" else vals
        else:
            columns[axis.field] = [axis.values[min(len(axis.values) - 1, int(v * len(axis.values)))] for v in u]
    return [{k: columns[k][i] for k in columns} for i in range(n)]


def _is_list(axis: Axis) -> bool:
    """A list of values (not a range)."""
    return axis.low is None


def _grid_values(space: TuneSpace) -> list[dict[str, Any]]:
    """Every combination, the last field varying fastest."""
    combos: list[dict[str, Any]] = [{}]
    for axis in space.axes:
        combos = [dict(c, **{axis.field: v}) for c in combos for v in axis.values]
    return combos


def tuning_key(tuning: DmpfcTuning) -> str:
    """A tuning's name on disk: ``t`` and 10 hex digits of SHA-256 of its fields' JSON.

    Parameters
    ----------
    tuning : DmpfcTuning
        The tuning.

    Returns
    -------
    str
        The key.
    """
    text = json.dumps(dataclasses.asdict(tuning), sort_keys=True)
    return "t" + hashlib.sha256(text.encode()).hexdigest()[:10]


def candidates(space: TuneSpace, base: DmpfcTuning) -> list[Candidate]:
    """The candidates of a space: the grid (or the Latin hypercube) over ``base``.

    Parameters
    ----------
    space : TuneSpace
        The space.
    base : DmpfcTuning
        The tuning the fields not searched come from.

    Returns
    -------
    list of Candidate
        In the space's order; a tuning that comes twice (rounded integers) is kept once.

    Raises
    ------
    ConfigError
        A value outside the tuning's bounds, naming the space file and field.
    """
    combos = _lhs_values(space) if space.samples else _grid_values(space)
    base_fields = dataclasses.asdict(base)
    out: list[Candidate] = []
    seen: set[str] = set()
    for values in combos:
        tuning = build_section(DmpfcTuning, dict(base_fields, **values), f"{space.source}: [space]")
        key = tuning_key(tuning)
        if key in seen:
            continue
        seen.add(key)
        out.append(Candidate(len(out), key, tuning))
    return out
