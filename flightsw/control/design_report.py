"""The design report of ``flightsw design``: the gains, their basis, and the paper's numbers."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import scipy.optimize

from flightsw.control.airframe import AirframeConfig
from flightsw.control.design import PAPER_K_D, PAPER_K_XM1, design_dmpfc, gains_in_basis, ss_zoh_basis_transform
from flightsw.control.linear_model import body_coefficients


def _rel(value: float, reference: float) -> float:
    return (value - reference) / abs(reference)


def _solve_density(cfg: AirframeConfig, tuning, convention: str) -> float | None:
    """Air density at which K_d equals the paper's, or None if none in 0.05-3 kg/m^3."""
    tuning = dataclasses.replace(tuning, reference_pole_convention=convention)

    def gap(rho: float) -> float:
        env = dataclasses.replace(cfg.environment, air_density_kg_m3=rho)
        return design_dmpfc(dataclasses.replace(cfg, environment=env), tuning).k_d - PAPER_K_D

    try:
        return float(scipy.optimize.brentq(gap, 0.05, 3.0, xtol=1e-6))
    except ValueError:
        return None


def design_report(cfg: AirframeConfig) -> dict[str, Any]:
    """Everything ``flightsw design`` prints, as one JSON-ready dict.

    The design of the config's tuning (g0, K_d, K_xm1 in the flown basis and
    in python-control's), the body coefficients, and beside them the paper's
    published gains: K_d of its tuning under both a_r conventions, the air
    density at which each would give the published K_d, and the a_r factor
    that would give it at the config's density.

    Parameters
    ----------
    cfg : AirframeConfig
        The airframe, flying its chosen tuning.

    Returns
    -------
    dict
        Plain numbers, strings, lists and dicts (``json.dumps`` takes it as is).

    Raises
    ------
    DesignError
        If the config's DMPFC cannot be designed.

    References
    ----------
    I. Škrjanc, A Decomposed-model Predictive Functional Control Approach to Air-vehicle
    Pitch-angle Control, 2006: Eq. 10, 22, 24; Sec. 4 (the published K_d and K_xm1).
    """
    design = design_dmpfc(cfg)
    coeffs = body_coefficients(cfg.airframe, cfg.environment)
    transform, other_basis = ss_zoh_basis_transform(cfg)
    paper = cfg.tunings.get("paper")
    # K_d for the published tuning under both a_r conventions: the paper does
    # not say which, and neither reproduces its K_d at a standard density.
    paper_kd: dict[str, dict[str, float | None]] = {}
    paper_kd_factor = float("nan")
    if paper is not None:
        for convention in ("time_constant", "response_time"):
            tuning = dataclasses.replace(paper, reference_pole_convention=convention)
            d = design_dmpfc(cfg, tuning)
            paper_kd[convention] = {"reference_pole": d.reference_pole, "k_d": d.k_d,
                                    "relative_difference": _rel(d.k_d, PAPER_K_D)}
        # The densities at which the published K_d comes out, per convention,
        # and the factor c in a_r = exp(-c T_s/T_r) that gives it at this rho.
        for convention, entry in paper_kd.items():
            entry["density_matching_paper_kg_m3"] = _solve_density(cfg, paper, convention)
        d = design_dmpfc(cfg, paper)
        target = 1.0 - PAPER_K_D * d.g0  # = a_r^H
        paper_kd_factor = (-math.log(target) / paper.coincidence_horizon
                           * paper.reference_time_s / cfg.timing.sample_time_s
                           if 0.0 < target < 1.0 else float("nan"))
    return {
        "config": cfg.source,
        "tuning": cfg.tuning_name,
        "sample_time_s": design.sample_time_s,
        "coincidence_horizon": design.coincidence_horizon,
        "reference_time_s": design.reference_time_s,
        "reference_pole": design.reference_pole,
        "reference_pole_convention": design.reference_pole_convention,
        "delay_samples": design.delay_samples,
        "relative_order": design.relative_order,
        "air_density_kg_m3": cfg.environment.air_density_kg_m3,
        "b1_coefficient": cfg.airframe.b1_coefficient,
        "body": dataclasses.asdict(coeffs),
        "g0": design.g0,
        "k_d": design.k_d,
        "k_xm1": list(design.k_xm1),
        "basis": design.basis,
        "k_xm1_other_basis": {"basis": other_basis,
                              "k_xm1": list(gains_in_basis(design, transform))},
        "paper": {"k_d": PAPER_K_D, "k_xm1": list(PAPER_K_XM1),
                  "k_xm1_relative_difference": [_rel(v, p) for v, p in zip(design.k_xm1, PAPER_K_XM1)],
                  "k_d_for_published_tuning": paper_kd,
                  "reference_pole_factor_matching_paper": paper_kd_factor},
        "model": {"a_m1": [list(r) for r in design.a_m1], "b_m1": list(design.b_m1),
                  "c_m1": list(design.c_m1), "b_m2": design.b_m2, "c_m2": design.c_m2},
    }


def format_design_report(rep: dict[str, Any]) -> str:
    """The design report as the table ``flightsw design`` prints.

    Parameters
    ----------
    rep : dict
        A :func:`design_report`.

    Returns
    -------
    str
        Lines without a trailing newline.
    """
    f = lambda v: f"{v:+.6g}"  # noqa: E731
    lines = [
        f"DMPFC design  ({rep['config']}, tuning '{rep['tuning']}')",
        f"  T_s = {rep['sample_time_s']} s   H = {rep['coincidence_horizon']}   "
        f"T_r = {rep['reference_time_s']} s   d = {rep['delay_samples']} samples   "
        f"relative order = {rep['relative_order']}",
        f"  a_r = {rep['reference_pole']:.6f}  ({rep['reference_pole_convention']}: "
        + ("a_r = exp(-T_s/T_r))" if rep['reference_pole_convention'] == "time_constant"
           else "a_r = exp(-3 T_s/T_r))"),
        f"  rho = {rep['air_density_kg_m3']} kg/m^3, b1 uses "
        + ("C_L_delta (corrected Eq. 10)" if rep['b1_coefficient'] == "control" else "C_L_alpha (as printed)"),
        f"  body (Eq. 10): a1 = {f(rep['body']['a1'])}  a0 = {f(rep['body']['a0'])}  "
        f"b1 = {f(rep['body']['b1'])}  b0 = {f(rep['body']['b0'])}",
        f"  g0   = {f(rep['g0'])}   (Eq. 22)",
        f"  K_d  = {f(rep['k_d'])}   (Eq. 24)",
        f"  K_xm1 = [{f(rep['k_xm1'][0])}, {f(rep['k_xm1'][1])}]   basis: {rep['basis']}",
        f"  K_xm1 = [{', '.join(f(v) for v in rep['k_xm1_other_basis']['k_xm1'])}]   "
        f"basis: {rep['k_xm1_other_basis']['basis']}",
        "",
        "Against the paper (Sec. 4: T_r = 7 s, H = 5, T_s = 0.01 s)",
        f"  {'':24s}{'computed':>12s}{'paper':>12s}{'rel. diff':>12s}",
    ]
    pap = rep["paper"]
    for i, (v, p, r) in enumerate(zip(rep["k_xm1"], pap["k_xm1"], pap["k_xm1_relative_difference"])):
        lines.append(f"  {'K_xm1[' + str(i) + '] (flown basis)':24s}{v:>12.4f}{p:>12.4f}{r:>+11.2%}")
    for conv, entry in pap["k_d_for_published_tuning"].items():
        lines.append(f"  {'K_d, a_r ' + conv:24s}{entry['k_d']:>12.4f}{pap['k_d']:>12.4f}"
                     f"{entry['relative_difference']:>+11.1%}")
    if pap["k_d_for_published_tuning"]:
        dens = ", ".join(f"{c}: {e['density_matching_paper_kg_m3']:.3f}"
                         if e["density_matching_paper_kg_m3"] else f"{c}: none"
                         for c, e in pap["k_d_for_published_tuning"].items())
        lines.append(f"  K_d does not depend on the basis. The paper's K_d needs rho = {dens} kg/m^3,")
        lines.append(f"  or, at this rho, a_r = exp(-c T_s/T_r) with c = "
                     f"{pap['reference_pole_factor_matching_paper']:.3f}: the paper's rho and a_r "
                     "convention are not recoverable.")
    return "\n".join(lines)

