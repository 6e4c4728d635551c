"""Each candidate judged: P(all) and each criterion's P, the nominal case, the Pareto front, the choice.

The probabilities are :func:`hil.campaign.report.probabilities` of the
candidate's rows, the function ``hil campaign`` reports with, so a candidate
equal to the campaign's tuning gets the campaign's numbers. The front is over
(nominal settling time, to be small; P(all)'s lower bound, to be large): a
candidate is on it when no other is at least as good in both and better in
one.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

from hil.campaign.report import probabilities
from hil.tune.space import Candidate, NominalRequirement

__all__ = ["candidate_results", "mark_front", "choose"]


def _finite(v: Any) -> float:
    """A metric as a float, inf where it is missing or not a number."""
    try:
        x = float(v)
    except (TypeError, ValueError):
        return math.inf
    return x if math.isfinite(x) else math.inf


def candidate_results(campaign, cands: list[Candidate], rows: list[dict[str, Any]],
                      nominals: dict[str, dict[str, Any]], nominal_req: NominalRequirement) -> list[dict[str, Any]]:
    """One flat result per candidate (a row of candidates.csv).

    Parameters
    ----------
    campaign : Campaign
        The campaign flown (its criteria and requirement).
    cands : list of Candidate
        The candidates.
    rows : list of dict
        Their case rows, ``controller`` holding the candidate's key.
    nominals : dict
        Candidate key to its nominal case's metrics (absent: not flown).
    nominal_req : NominalRequirement
        The nominal requirement.

    Returns
    -------
    list of dict
        Per candidate: index, key, label, the tuning's fields, cases, errors,
        ``p_all`` with ``p_all_low`` / ``p_all_high``, ``p_<criterion>``, the
        nominal case's settling, overshoot, vibration and stability,
        ``meets_campaign`` (P(all) judged as the campaign's requirement says),
        ``meets_nominal``, ``meets_both``.
    """
    keys = tuple(c.key for c in cands)
    probs = probabilities(campaign.with_changes(controllers=keys, qualify=keys), rows)
    out = []
    for c in cands:
        p = probs[c.key]
        crit = p["criteria"]
        nom = nominals.get(c.key, {})
        r: dict[str, Any] = {"index": c.index, "key": c.key, "label": c.label}
        r.update(dataclasses.asdict(c.tuning))
        r.update({"cases": p["cases"], "errors": p["errors"], "p_all": crit["all"]["probability"],
                  "p_all_low": crit["all"]["ci_low"], "p_all_high": crit["all"]["ci_high"]})
        r.update({f"p_{name}": v["probability"] for name, v in crit.items() if name != "all"})
        r.update({"nominal_settling_time_s": _finite(nom.get("settling_time_s")),
                  "nominal_overshoot_pct": _finite(nom.get("overshoot_pct")),
                  "nominal_vibration_index": _finite(nom.get("vibration_index")),
                  "nominal_stable": bool(nom.get("stable", False))})
        complete = p["cases"] == campaign.cases
        r["meets_campaign"] = bool(complete and crit["all"]["meets"])
        r["meets_nominal"] = bool(nom) and nominal_req.met_by(nom)
        r["meets_both"] = r["meets_campaign"] and r["meets_nominal"]
        out.append(r)
    return out


def mark_front(results: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Set ``on_front`` in each result: Pareto-optimal in (nominal settling down, P(all) lower bound up).

    Parameters
    ----------
    results : list of dict
        From :func:`candidate_results`.

    Returns
    -------
    list of dict
        The same dicts, ``on_front`` set; a candidate whose nominal case did
        not settle is never on the front.
    """
    for r in results:
        s, p = r["nominal_settling_time_s"], r["p_all_low"]
        dominated = any(
            o is not r and o["nominal_settling_time_s"] <= s and o["p_all_low"] >= p
            and (o["nominal_settling_time_s"] < s or o["p_all_low"] > p) for o in results)
        r["on_front"] = bool(math.isfinite(s) and not dominated)
    return results


def choose(results: list[dict[str, Any]]) -> tuple[dict[str, Any] | None, bool]:
    """The chosen candidate: the best P(all) lower bound among those meeting the nominal requirement.

    Ties go to the faster nominal settling, then the earlier candidate. When
    none meets the nominal requirement, the best P(all) lower bound overall.

    Parameters
    ----------
    results : list of dict
        From :func:`candidate_results`.

    Returns
    -------
    chosen : dict or None
        Its result (None: no candidate).
    meets_nominal : bool
        Whether it meets the nominal requirement (False: none does).
    """
    def rank(r):
        return (-r["p_all_low"], r["nominal_settling_time_s"], r["index"])

    nominal_ok = [r for r in results if r["meets_nominal"]]
    pool = nominal_ok or results
    if not pool:
        return None, False
    return min(pool, key=rank), bool(nominal_ok)
