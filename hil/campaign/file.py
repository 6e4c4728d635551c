"""Campaign files (configs/campaigns/*.toml, schema "campaign/1"): a Monte Carlo dispersion campaign.

A campaign names how many cases to fly, the seed, the controllers compared on
the same draws, the reference step, the acceptance per case, the probability
each criterion must reach, and one distribution per dispersed quantity. Every
table is validated with :func:`flightsw.base.schema.build_section`; an unknown
key, a distribution with impossible bounds or zero cases is a
:class:`ConfigError` naming the file and key.

Layout::

    schema = "campaign/1"
    name = "paper_dispersions"      # default: the file stem; the output folder's name
    cases = 1000
    seed = 2006
    controllers = ["dmpfc", "compensator"]
    qualify = ["dmpfc"]             # whose probabilities decide the exit status
    tier = "offline"                # or "sil"
    moment_follows_lift = false     # true: C_M_alpha scales with C_L_alpha (Eq. 5)

    [reference]                     # one pitch step
    size_rad = 0.02
    step_time_s = 1.0
    duration_s = 20.0

    [acceptance]                    # per case; see AcceptanceCriteria
    settling_time_s_max = 15.0

    [requirement]
    probability_min = 0.9           # every criterion, every qualified controller
    judge = "lower_bound"           # or "estimate": the 95 % Clopper-Pearson lower bound must reach it

    [debug]
    raise_on_cases = [3]            # these cases raise on purpose (tests the failure path)

    [dispersions.lift_slope_fraction]     # one table per quantity, see QUANTITIES
    distribution = "uniform"              # uniform, normal, truncated_normal, fixed
    low = -0.4
    high = 0.4

Draws: case ``i`` of a campaign with seed ``s`` draws quantity number ``q``
(its index in :data:`QUANTITIES`, whatever the file's order) from
``numpy.random.SeedSequence([s, i, q])`` by the inverse CDF of one uniform
number, so a case's draw depends only on (seed, case id, that quantity's
distribution): not on the worker, the order, the batch, nor on the other
quantities. The gyro noise of case ``i`` comes from ``SeedSequence([s, i,
NOISE_STREAM])``.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from flightsw.base.schema import ConfigError, build_section, load_toml, spec
from flightsw.configs import CONFIG_DIR

__all__ = ["Campaign", "Distribution", "Quantity", "QUANTITIES", "AcceptanceCriteria", "Requirement",
           "ReferenceStep", "load_campaign", "campaign_from_dict", "draw_case", "draw_cases",
           "CAMPAIGN_DIR", "DEFAULT_CAMPAIGN", "NOISE_STREAM"]

CAMPAIGN_DIR = CONFIG_DIR / "campaigns"
DEFAULT_CAMPAIGN = CAMPAIGN_DIR / "paper_dispersions.toml"
#: The third SeedSequence entry of a case's gyro-noise stream (beyond every quantity's index).
NOISE_STREAM = 1000

_TOP_KEYS = {"schema", "name", "description", "cases", "seed", "controllers", "qualify", "tier",
             "moment_follows_lift", "airframe_config", "tuning", "reference", "acceptance",
             "requirement", "dispersions", "debug"}


@dataclass(frozen=True)
class Quantity:
    """One dispersed quantity: its key, what a draw means, and the values it may physically take.

    Attributes
    ----------
    key : str
        The [dispersions] table name; ``_fraction`` keys scale a nominal value by (1 + draw).
    doc : str
        What it is and what it changes.
    low, high : float
        Open physical bounds on a draw (a distribution must keep inside them).
    nominal : float
        The value when the campaign does not disperse it (NaN: the airframe config's).
    """

    key: str
    doc: str
    low: float
    high: float
    nominal: float = 0.0


#: Every quantity a campaign can disperse, in draw-stream order (never reorder: it is the seed layout).
QUANTITIES: tuple[Quantity, ...] = (
    Quantity("lift_slope_fraction", "C_L_alpha = nominal (1 + f) (Eq. 2)", -1.0, 10.0),
    Quantity("control_lift_slope_fraction", "C_L_delta = nominal (1 + f) (Eq. 6)", -1.0, 10.0),
    Quantity("moment_slope_fraction", "C_M_alpha = nominal (1 + f) (Eq. 4); with moment_follows_lift "
             "it is the lift slope's f instead", -10.0, 10.0),
    Quantity("mass_fraction", "m = nominal (1 + f)", -1.0, 10.0),
    Quantity("pitch_inertia_fraction", "I_y = nominal (1 + f)", -1.0, 10.0),
    Quantity("airspeed_fraction", "v_x of the initial (and held) flight point = nominal (1 + f)", -1.0, 10.0),
    Quantity("air_density_fraction", "rho = nominal (1 + f)", -1.0, 10.0),
    Quantity("computational_delay_s", "the plant's T_d, s, rounded to a whole physics step (the "
             "controller keeps its nominal design d)", -1e-12, 1.0, math.nan),
    Quantity("servo_bandwidth_fraction", "fin-servo natural frequency omega_1 = nominal (1 + f)", -1.0, 10.0),
    Quantity("servo_rate_limit_rad_s", "fin-servo slew limit on the command it follows, rad/s "
             "(inf: none)", 0.0, math.inf, math.inf),
    Quantity("gyro_noise_std_rad_s", "gyro white noise per sample, rad/s", -1e-12, 1.0),
    Quantity("gyro_bias_rad_s", "gyro constant bias, rad/s", -1.0, 1.0),
    Quantity("initial_pitch_rate_rad_s", "body pitch rate at t = 0, rad/s (trimmed at zero rate)", -5.0, 5.0),
)
_BY_KEY = {q.key: q for q in QUANTITIES}


@dataclass(frozen=True)
class Distribution:
    """[dispersions.KEY]: one quantity's distribution; the keys it needs depend on ``distribution``.

    uniform: low, high; normal: mean, std; truncated_normal: mean, std, low, high
    (the normal restricted to [low, high]); fixed: value.
    """

    distribution: str = spec(choices=("uniform", "normal", "truncated_normal", "fixed"),
                             doc="uniform, normal, truncated_normal or fixed")
    low: float | None = spec(default=None, doc="uniform, truncated_normal: lower end")
    high: float | None = spec(default=None, doc="uniform, truncated_normal: upper end")
    mean: float | None = spec(default=None, doc="normal, truncated_normal: mean")
    std: float | None = spec(gt=0.0, default=None, doc="normal, truncated_normal: standard deviation (> 0)")
    value: float | None = spec(default=None, doc="fixed: the value of every case")

    def sample(self, u: float) -> float:
        """The value at cumulative probability ``u`` (inverse CDF).

        Parameters
        ----------
        u : float
            A uniform number in [0, 1).

        Returns
        -------
        float
            The draw.
        """
        kind = self.distribution
        if kind == "fixed":
            assert self.value is not None
            return float(self.value)
        if kind == "uniform":
            assert self.low is not None and self.high is not None
            return float(self.low + (self.high - self.low) * u)
        from scipy.stats import norm, truncnorm
        assert self.mean is not None and self.std is not None
        if kind == "normal":
            return float(norm.ppf(u, loc=self.mean, scale=self.std))
        assert self.low is not None and self.high is not None
        a, b = (self.low - self.mean) / self.std, (self.high - self.mean) / self.std
        return float(truncnorm.ppf(u, a, b, loc=self.mean, scale=self.std))

    def sample_many(self, u: np.ndarray) -> np.ndarray:
        """:meth:`sample` of many uniform numbers in one call (the same values, element by element).

        Parameters
        ----------
        u : numpy.ndarray
            Uniform numbers in [0, 1).

        Returns
        -------
        numpy.ndarray
            The draws, float64.
        """
        u = np.asarray(u, dtype=float)
        kind = self.distribution
        if kind in ("fixed", "uniform"):
            return np.array([self.sample(float(v)) for v in u], dtype=float)
        from scipy.stats import norm, truncnorm
        assert self.mean is not None and self.std is not None
        if kind == "normal":
            return np.asarray(norm.ppf(u, loc=self.mean, scale=self.std), dtype=float)
        assert self.low is not None and self.high is not None
        a, b = (self.low - self.mean) / self.std, (self.high - self.mean) / self.std
        return np.asarray(truncnorm.ppf(u, a, b, loc=self.mean, scale=self.std), dtype=float)

    @property
    def support(self) -> tuple[float, float]:
        """The smallest and largest value a draw can take."""
        if self.distribution == "fixed":
            assert self.value is not None
            return (self.value, self.value)
        if self.distribution == "normal":
            return (-math.inf, math.inf)
        assert self.low is not None and self.high is not None
        return (self.low, self.high)


_NEEDS = {"uniform": {"low", "high"}, "normal": {"mean", "std"},
          "truncated_normal": {"mean", "std", "low", "high"}, "fixed": {"value"}}


def _distribution(table: Any, quantity: Quantity, where: str) -> Distribution:
    dist = build_section(Distribution, table, where)
    given = {k for k in ("low", "high", "mean", "std", "value") if getattr(dist, k) is not None}
    need = _NEEDS[dist.distribution]
    if need - given:
        raise ConfigError(f"{where}: {dist.distribution} needs {', '.join(sorted(need - given))}")
    if given - need:
        raise ConfigError(f"{where}: {', '.join(sorted(given - need))} not used by {dist.distribution}")
    if dist.low is not None and dist.high is not None and not dist.low < dist.high:
        raise ConfigError(f"{where}: low {dist.low!r} must be < high {dist.high!r}")
    if dist.distribution == "truncated_normal":
        assert dist.mean is not None and dist.std is not None and dist.low is not None and dist.high is not None
        from scipy.stats import norm
        mass = norm.cdf((dist.high - dist.mean) / dist.std) - norm.cdf((dist.low - dist.mean) / dist.std)
        if not mass > 1e-9:
            raise ConfigError(f"{where}: [low, high] = [{dist.low}, {dist.high}] holds no probability of "
                              f"normal({dist.mean}, {dist.std}) (mass {mass:.1e})")
    if dist.distribution == "normal":
        assert dist.mean is not None and dist.std is not None
        # Unbounded: accepted only where going past the physical range is beyond 8 sigma (p < 1e-15).
        if not (dist.mean - 8.0 * dist.std > quantity.low and dist.mean + 8.0 * dist.std < quantity.high):
            raise ConfigError(f"{where}: normal({dist.mean}, {dist.std}) reaches past the possible range "
                              f"({quantity.low}, {quantity.high}) of {quantity.key} ({quantity.doc}); "
                              "use truncated_normal")
        return dist
    lo, hi = dist.support
    high_ok = hi < quantity.high or (hi == quantity.high == math.inf)
    if not (lo > quantity.low and high_ok):
        raise ConfigError(f"{where}: draws in [{lo}, {hi}] leave the possible range ({quantity.low}, "
                          f"{quantity.high}) of {quantity.key} ({quantity.doc})")
    return dist


@dataclass(frozen=True)
class ReferenceStep:
    """[reference]: the pitch-reference step every case flies."""

    size_rad: float = spec(gt=-0.5, lt=0.5, default=0.02, doc="step size, rad (not 0)")
    step_time_s: float = spec(ge=0.0, default=1.0, doc="when the step comes, s")
    duration_s: float = spec(gt=2.0, le=600.0, default=20.0, doc="simulated flight per case, s")


@dataclass(frozen=True)
class AcceptanceCriteria:
    """[acceptance]: per-case criteria on :func:`hil.metrics.step_metrics` of the truth; each given one is judged."""

    settling_time_s_max: float | None = spec(gt=0.0, default=None, doc="2 % settling time after the step, s")
    overshoot_pct_max: float | None = spec(ge=0.0, default=None, doc="overshoot, % of the step")
    vibration_index_max: float | None = spec(gt=0.0, default=None, doc="vibration index, rad/s RMS")
    final_error_rad_max: float | None = spec(gt=0.0, default=None, doc="|theta - final| at the end, rad")
    must_be_stable: bool | None = spec(default=None, doc="bounded and ending within 10 % of the step")

    def criteria(self) -> dict[str, float | bool]:
        """The criteria given, by name.

        Returns
        -------
        dict
            Name to limit (or True for must_be_stable).
        """
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)
                if getattr(self, f.name) is not None}


@dataclass(frozen=True)
class Requirement:
    """[requirement]: the probability every criterion must be met with."""

    probability_min: float = spec(gt=0.0, le=1.0, default=0.9, doc="required P(criterion met)")
    judge: str = spec(choices=("estimate", "lower_bound"), default="lower_bound",
                      doc="estimate: the fraction of cases; lower_bound: the 95 % Clopper-Pearson lower bound")
    confidence: float = spec(gt=0.5, lt=1.0, default=0.95, doc="two-sided level of the interval")


@dataclass(frozen=True)
class Campaign:
    """A validated campaign; ``source`` is the file it came from."""

    name: str
    source: str
    description: str
    cases: int
    seed: int
    controllers: tuple[str, ...]
    qualify: tuple[str, ...]
    tier: str
    moment_follows_lift: bool
    airframe_config: str | None
    tuning: str | None
    reference: ReferenceStep
    acceptance: AcceptanceCriteria
    requirement: Requirement
    dispersions: Mapping[str, Distribution]
    raise_on_cases: tuple[int, ...] = ()

    def with_changes(self, **changes) -> Campaign:
        """A copy with some fields replaced (``--cases``, ``--tier``).

        Parameters
        ----------
        **changes
            Field values.

        Returns
        -------
        Campaign
            The copy, checked again for cases >= 1.
        """
        if "cases" in changes and not int(changes["cases"]) >= 1:
            raise ConfigError(f"{self.source}: cases: {changes['cases']!r} out of range, must be >= 1")
        return dataclasses.replace(self, **changes)


@dataclass(frozen=True)
class _Debug:
    raise_on_cases: list[int] = spec(ge=0, default=[], doc="case ids that raise on purpose (the failure path)")


@dataclass(frozen=True)
class _Top:
    cases: int = spec(ge=1, le=10_000_000, doc="number of cases")
    seed: int = spec(ge=0, doc="seed of every draw")
    name: str = spec(default="", doc="campaign name (output folder); default the file stem")
    description: str = spec(default="", doc="what the campaign is for")
    controllers: list[str] = spec(default=["dmpfc", "compensator"], doc="laws flown on the same draws")
    qualify: list[str] = spec(default=[], doc="laws whose probabilities decide the exit status; default the first")
    tier: str = spec(choices=("offline", "sil"), default="offline", doc="offline (batched numpy) or sil")
    moment_follows_lift: bool = spec(default=False, doc="C_M_alpha scales with C_L_alpha (Eq. 5)")
    airframe_config: str = spec(default="", doc="airframe TOML, relative to the file; default the shipped one")
    tuning: str = spec(default="", doc="DMPFC tuning; default the airframe config's")


def campaign_from_dict(raw: Mapping[str, Any], source: str = "<memory>", name: str = "campaign") -> Campaign:
    """Validate a parsed campaign document.

    Parameters
    ----------
    raw : mapping
        The parsed TOML.
    source : str, optional
        Its file, for messages.
    name : str, optional
        The name when the file gives none (its stem).

    Returns
    -------
    Campaign
        Every table checked.

    Raises
    ------
    ConfigError
        On a wrong schema, an unknown key or quantity, a distribution without
        its keys or with impossible bounds, zero cases, an unknown controller.
    """
    if raw.get("schema") != "campaign/1":
        raise ConfigError(f"{source}: schema: expected \"campaign/1\", got {raw.get('schema')!r}")
    unknown = sorted(set(raw) - _TOP_KEYS)
    if unknown:
        raise ConfigError(f"{source}: unknown key(s) {', '.join(unknown)} (known: {', '.join(sorted(_TOP_KEYS))})")
    top = build_section(_Top, {k: v for k, v in raw.items() if k in {f.name for f in dataclasses.fields(_Top)}},
                        source)
    for law in top.controllers:
        if law not in ("dmpfc", "compensator"):
            raise ConfigError(f"{source}.controllers: {law!r} is not one of ['dmpfc', 'compensator']")
    if not top.controllers or len(set(top.controllers)) != len(top.controllers):
        raise ConfigError(f"{source}.controllers: give each law once, at least one")
    qualify = tuple(top.qualify) or (top.controllers[0],)
    for law in qualify:
        if law not in top.controllers:
            raise ConfigError(f"{source}.qualify: {law!r} is not among the controllers {list(top.controllers)}")
    disp_raw = raw.get("dispersions", {})
    if not isinstance(disp_raw, Mapping):
        raise ConfigError(f"{source}: [dispersions]: expected a table")
    dispersions = {}
    for key, table in disp_raw.items():
        if key not in _BY_KEY:
            raise ConfigError(f"{source}: [dispersions.{key}]: unknown quantity (known: {', '.join(_BY_KEY)})")
        dispersions[key] = _distribution(table, _BY_KEY[key], f"{source}: [dispersions.{key}]")
    if top.moment_follows_lift and "moment_slope_fraction" in dispersions:
        raise ConfigError(f"{source}: [dispersions.moment_slope_fraction]: not drawn when moment_follows_lift "
                          "is true (it follows lift_slope_fraction)")
    base = Path(source).parent if source != "<memory>" else Path(".")
    airframe = str(base / top.airframe_config) if top.airframe_config else None
    return Campaign(
        name=top.name or name, source=source, description=top.description, cases=top.cases, seed=top.seed,
        controllers=tuple(top.controllers), qualify=qualify, tier=top.tier,
        moment_follows_lift=top.moment_follows_lift, airframe_config=airframe, tuning=top.tuning or None,
        reference=build_section(ReferenceStep, raw.get("reference", {}), f"{source}: [reference]"),
        acceptance=build_section(AcceptanceCriteria, raw.get("acceptance", {}), f"{source}: [acceptance]"),
        requirement=build_section(Requirement, raw.get("requirement", {}), f"{source}: [requirement]"),
        dispersions=dispersions,
        raise_on_cases=build_section(_Debug, raw.get("debug", {}), f"{source}: [debug]").raise_on_cases)


def load_campaign(path: str | Path | None = None) -> Campaign:
    """Read and validate a campaign file.

    Parameters
    ----------
    path : str or Path, optional
        The TOML file; default :data:`DEFAULT_CAMPAIGN`. A bare name is looked
        up in the shipped campaigns.

    Returns
    -------
    Campaign
        The validated campaign.
    """
    p = Path(path) if path is not None else DEFAULT_CAMPAIGN
    if not p.exists() and not p.suffix and (CAMPAIGN_DIR / f"{p.name}.toml").exists():
        p = CAMPAIGN_DIR / f"{p.name}.toml"
    campaign = campaign_from_dict(load_toml(p), str(p), p.stem)
    if campaign.reference.size_rad == 0.0:
        raise ConfigError(f"{p}: [reference].size_rad: must not be 0")
    return campaign


# numpy.random.SeedSequence and PCG64 constants (numpy/random/bit_generator.pyx, pcg64.h).
_INIT_A, _MULT_A, _INIT_B, _MULT_B = 0x43B0D7E5, 0x931E8875, 0x8B51F9DD, 0x58F38DED
_MIX_L, _MIX_R = 0xCA01F9DD, 0x4973F715
_PCG_MULT = 0x2360ED051FC65DA44385DF649FCCF645
_M128 = (1 << 128) - 1
_M64 = (1 << 64) - 1


def _hashmix(value, hash_const):
    value = value ^ hash_const
    hash_const = (hash_const * np.uint32(_MULT_A)).astype(np.uint32)
    value = (value * hash_const).astype(np.uint32)
    return value ^ (value >> np.uint32(16)), hash_const


def _mix(x, y):
    r = (np.uint32(_MIX_L) * x - np.uint32(_MIX_R) * y).astype(np.uint32)
    return r ^ (r >> np.uint32(16))


def _first_uniforms(entropy: np.ndarray) -> list[float]:
    """``Generator(PCG64(SeedSequence(row))).random()`` for each row of ints in [0, 2**32), bit for bit.

    numpy's SeedSequence mixing (uint32 arithmetic, vectorised over the rows)
    and PCG64's seeding and first XSL-RR output (128-bit, Python ints): about
    20 us a draw instead of 70 us for building the three objects.
    tests/test_campaign.py checks it against numpy on many rows.

    Parameters
    ----------
    entropy : numpy.ndarray
        (n, L) entropy words, L >= 1.

    Returns
    -------
    list of float
        The first uniform number of each row's stream.
    """
    with np.errstate(over="ignore"):
        ent = np.asarray(entropy, dtype=np.uint32)           # (n, L) one word per entry
        n, L = ent.shape
        pool = [None] * 4
        hc = np.full(n, _INIT_A, dtype=np.uint32)
        for i in range(4):
            pool[i], hc = _hashmix(ent[:, i] if i < L else np.zeros(n, np.uint32), hc)
        for s in range(4):
            for d in range(4):
                if s != d:
                    h, hc = _hashmix(pool[s], hc)
                    pool[d] = _mix(pool[d], h)
        for s in range(4, L):
            for d in range(4):
                h, hc = _hashmix(ent[:, s], hc)
                pool[d] = _mix(pool[d], h)
        hb = np.full(n, _INIT_B, dtype=np.uint32)
        words = []
        for i in range(8):
            v = pool[i % 4] ^ hb
            hb = (hb * np.uint32(_MULT_B)).astype(np.uint32)
            v = (v * hb).astype(np.uint32)
            words.append(v ^ (v >> np.uint32(16)))
        w = np.stack(words, axis=1).astype(np.uint64)        # (n, 8) little-endian pairs -> 4 uint64
        u64 = w[:, 0::2] | (w[:, 1::2] << np.uint64(32))
    out = []
    for s0, s1, i0, i1 in u64.tolist():
        seed, inc = (s0 << 64) | s1, (((i0 << 64) | i1) << 1 | 1) & _M128
        st = inc                                             # state 0, one step: 0 * mult + inc
        st = (st + seed) & _M128
        st = (st * _PCG_MULT + inc) & _M128
        st = (st * _PCG_MULT + inc) & _M128                  # random_raw steps, then outputs
        hi, lo = st >> 64, st & _M64
        x, rot = hi ^ lo, hi >> 58
        r = ((x >> rot) | (x << (64 - rot))) & _M64
        out.append((r >> 11) * (1.0 / 9007199254740992.0))
    return out


def draw_case(campaign: Campaign, case_id: int) -> dict[str, float]:
    """The draw of one case: every quantity's value (nominal 0 or inf where not dispersed).

    Parameters
    ----------
    campaign : Campaign
        Gives the seed and the distributions.
    case_id : int
        0 .. cases - 1.

    Returns
    -------
    dict
        Quantity key to value, every key of :data:`QUANTITIES`.
    """
    out: dict[str, float] = {}
    for index, quantity in enumerate(QUANTITIES):
        dist = campaign.dispersions.get(quantity.key)
        if dist is None:
            out[quantity.key] = quantity.nominal
            continue
        u = float(np.random.Generator(np.random.PCG64(np.random.SeedSequence([campaign.seed, case_id, index])))
                  .random())
        out[quantity.key] = dist.sample(u)
    if campaign.moment_follows_lift:
        out["moment_slope_fraction"] = out["lift_slope_fraction"]
    return out


def draw_cases(campaign: Campaign, case_ids) -> list[dict[str, float]]:
    """:func:`draw_case` for each id, the same values, with one inverse-CDF call per quantity.

    (scipy's ``ppf`` costs about 1 ms a call whatever its length: per case it
    was most of a short case's time.)

    Parameters
    ----------
    campaign : Campaign
        The campaign.
    case_ids : iterable of int
        The cases.

    Returns
    -------
    list of dict
        One draw per id, in order.
    """
    ids = [int(i) for i in case_ids]
    columns: dict[str, list[float]] = {}
    small = 0 <= campaign.seed < 2**32 and all(0 <= i < 2**32 for i in ids)

    def uniforms(index: int) -> list[float]:
        if small and ids:
            return _first_uniforms(np.array([[campaign.seed, cid, index] for cid in ids], dtype=np.int64))
        return [float(np.random.Generator(np.random.PCG64(np.random.SeedSequence([campaign.seed, cid, index])))
                      .random()) for cid in ids]

    for index, quantity in enumerate(QUANTITIES):
        dist = campaign.dispersions.get(quantity.key)
        if dist is None:
            columns[quantity.key] = [quantity.nominal] * len(ids)
            continue
        u = np.array(uniforms(index))
        columns[quantity.key] = [float(v) for v in dist.sample_many(u)]
    out = [{k: columns[k][j] for k in columns} for j in range(len(ids))]
    if campaign.moment_follows_lift:
        for d in out:
            d["moment_slope_fraction"] = d["lift_slope_fraction"]
    return out
