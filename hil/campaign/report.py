"""The report of a ``hil campaign``: probabilities with Clopper-Pearson intervals, figures, worst cases.

``write_report`` turns the rows (one per case and controller) into
summary.md, the figures under report/ and the summary dict that becomes
summary.json: per controller and criterion the fraction of cases meeting it
with its two-sided Clopper-Pearson interval (a case that failed to run counts
as not meeting it), the paired comparison of the controllers on the same
draws, the worst cases with their rerun commands, and the exit status.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from flightsw.base.errors import EXIT_CHECK_FAILED, EXIT_OK

__all__ = ["clopper_pearson", "probabilities", "write_report"]

HIST_METRICS = ("settling_time_s", "overshoot_pct", "vibration_index")


def clopper_pearson(k: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """Exact two-sided binomial interval for k successes in n trials.

    Parameters
    ----------
    k, n : int
        Successes and trials (n >= 1).
    confidence : float, optional
        Two-sided level.

    Returns
    -------
    (float, float)
        Lower and upper bound of the probability.
    """
    from scipy.stats import beta
    alpha = 1.0 - confidence
    lower = 0.0 if k == 0 else float(beta.ppf(alpha / 2, k, n - k + 1))
    upper = 1.0 if k == n else float(beta.ppf(1 - alpha / 2, k + 1, n - k))
    return lower, upper


def _by_law(rows: list[dict[str, Any]], law: str) -> list[dict[str, Any]]:
    return [r for r in rows if r["controller"] == law]


def _col(rows: list[dict[str, Any]], key: str) -> np.ndarray:
    return np.array([r[key] for r in rows], dtype=float)


def probabilities(campaign, rows) -> dict[str, Any]:
    """Per controller and criterion (and ``all``): cases meeting it, P, its Clopper-Pearson interval, meets.

    Parameters
    ----------
    campaign : Campaign
        The campaign: its controllers, criteria and requirement.
    rows : list of dict
        Rows of :func:`hil.campaign.rows.case_row` (a case that failed to run meets no criterion).

    Returns
    -------
    dict
        Controller to ``{"criteria": {name: {met, cases, probability, ci_low, ci_high, required, meets}},
        "errors", "cases"}``.
    """
    req = campaign.requirement
    out: dict[str, Any] = {}
    for law in campaign.controllers:
        sub = _by_law(rows, law)
        n = len(sub)
        per: dict[str, Any] = {}
        for name in list(campaign.acceptance.criteria()) + ["all"]:
            k = sum(1 for r in sub if (r["verdict"] == "pass" if name == "all" else bool(r[f"ok_{name}"])))
            lo, hi = clopper_pearson(k, n, req.confidence) if n else (0.0, 1.0)
            p = k / n if n else math.nan
            judged = lo if req.judge == "lower_bound" else p
            per[name] = {"met": k, "cases": n, "probability": p, "ci_low": lo, "ci_high": hi,
                         "required": req.probability_min, "meets": bool(judged >= req.probability_min)}
        out[law] = {"criteria": per, "errors": sum(1 for r in sub if r["verdict"] == "error"), "cases": n}
    return out


def _paired(campaign, rows) -> dict[str, Any]:
    if len(campaign.controllers) < 2:
        return {}
    a, b = campaign.controllers[:2]
    pa = {r["case_id"]: r["verdict"] == "pass" for r in _by_law(rows, a)}
    pb = {r["case_id"]: r["verdict"] == "pass" for r in _by_law(rows, b)}
    both = sorted(set(pa) & set(pb))
    return {"controllers": [a, b], "cases": len(both),
            "both_pass": sum(pa[i] and pb[i] for i in both),
            f"only_{a}_passes": sum(pa[i] and not pb[i] for i in both),
            f"only_{b}_passes": sum(pb[i] and not pa[i] for i in both),
            "both_fail": sum(not pa[i] and not pb[i] for i in both)}


def _worst(campaign, rows, n: int) -> list[dict[str, Any]]:
    crit = [f"ok_{c}" for c in campaign.acceptance.criteria()]
    keep = ["case_id", "controller", "verdict", "settling_time_s", "overshoot_pct",
            "vibration_index", "lift_slope_fraction", "control_lift_slope_fraction", "error", "rerun"]
    out = []
    for r in rows:
        if r["controller"] not in campaign.qualify:
            continue
        w = {k: r[k] for k in keep}
        w["failed_criteria"] = sum(not bool(r[c]) for c in crit)
        out.append(w)

    def badness(w):
        settle = w["settling_time_s"]
        settle = math.inf if settle is None or math.isnan(settle) else settle
        vib = w["vibration_index"]
        vib = math.inf if vib is None or math.isnan(vib) else vib
        return (w["verdict"] == "error", w["failed_criteria"], settle, vib)

    return sorted(out, key=badness, reverse=True)[:n]


def _dispersed(campaign) -> list[str]:
    return [k for k, d in campaign.dispersions.items() if d.distribution != "fixed"]


def _plots(campaign, rows, stability_map, report_dir: Path) -> list[str]:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    report_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    fig, axes = plt.subplots(1, 3, figsize=(15, 4))
    for ax, metric in zip(axes, HIST_METRICS):
        for law in campaign.controllers:
            v = _col(_by_law(rows, law), metric)
            v = v[np.isfinite(v)]
            if v.size:
                ax.hist(v, bins=50, alpha=0.6, label=f"{law} ({v.size} finite)")
        ax.set_xlabel(metric)
        ax.set_ylabel("cases")
        ax.legend(fontsize=8)
    fig.suptitle(f"{campaign.name}: {campaign.cases} cases")
    fig.tight_layout()
    path = report_dir / "histograms.png"
    fig.savefig(path, dpi=90)
    plt.close(fig)
    paths.append(str(path))
    quantities = _dispersed(campaign)
    for metric in HIST_METRICS:
        if not quantities:
            break
        cols = min(4, len(quantities))
        nrows = math.ceil(len(quantities) / cols)
        fig, axes = plt.subplots(nrows, cols, figsize=(4 * cols, 3 * nrows), squeeze=False)
        for ax, q in zip(axes.flat, quantities):
            for law in campaign.controllers:
                sub = _by_law(rows, law)
                y = _col(sub, metric)
                x = _col(sub, q)
                fail = np.array([r["verdict"] != "pass" for r in sub], dtype=bool)
                y = np.where(np.isfinite(y), y, np.nan)
                ax.scatter(x, y, s=3, alpha=0.5, label=law)
                ax.scatter(x[fail], y[fail], s=6, marker="x", color="k", alpha=0.5)
            ax.set_xlabel(q, fontsize=8)
            ax.set_ylabel(metric, fontsize=8)
        for ax in list(axes.flat)[len(quantities):]:
            ax.axis("off")
        axes.flat[0].legend(fontsize=7)
        fig.suptitle(f"{metric} against each dispersed quantity (x: case failed)")
        fig.tight_layout()
        path = report_dir / f"scatter_{metric}.png"
        fig.savefig(path, dpi=80)
        plt.close(fig)
        paths.append(str(path))
    if stability_map:
        laws = list(dict.fromkeys(p["controller"] for p in stability_map))
        fig, axes = plt.subplots(1, len(laws), figsize=(6 * len(laws), 5), squeeze=False)
        for ax, law in zip(axes.flat, laws):
            pts = [p for p in stability_map if p["controller"] == law]
            fa = np.array(sorted({p["f_a"] for p in pts}))
            fd = np.array(sorted({p["f_d"] for p in pts}))
            grid = np.full((fd.size, fa.size), np.nan)
            stable = np.zeros((fd.size, fa.size))
            for p in pts:
                i, j = np.searchsorted(fd, p["f_d"]), np.searchsorted(fa, p["f_a"])
                grid[i, j] = p["settling_time_s"] if math.isfinite(p["settling_time_s"]) else np.nan
                stable[i, j] = 1.0 if p["stable"] else 0.0
            im = ax.pcolormesh(100 * fa, 100 * fd, grid, shading="nearest", cmap="viridis")
            fig.colorbar(im, ax=ax, label="2 % settling time, s (blank: not settled in the run)")
            if 0 < stable.sum() < stable.size:
                ax.contour(100 * fa, 100 * fd, stable, levels=[0.5], colors="r")
            ax.set_xlabel("C_L_alpha dispersion, %")
            ax.set_ylabel("C_L_delta dispersion, %")
            ax.set_title(f"{law}: {fa.size} x {fd.size} (red: stable boundary)")
        fig.tight_layout()
        path = report_dir / "stability_map.png"
        fig.savefig(path, dpi=90)
        plt.close(fig)
        paths.append(str(path))
    return paths


def write_report(campaign, rows, out_dir: Path, stability_map: list[dict[str, Any]], *, worst: int = 10,
                 plots: bool = True) -> dict[str, Any]:
    """Write summary.md and the figures; return the summary.

    Parameters
    ----------
    campaign : Campaign
        The campaign.
    rows : list of dict
        Its rows (one per case and controller).
    out_dir : Path
        OUT/<campaign name>.
    stability_map : list of dict
        Points of the (C_L_alpha, C_L_delta) map (may be empty).
    worst : int, optional
        Rows of the worst-cases table.
    plots : bool, optional
        Write the PNGs under report/.

    Returns
    -------
    dict
        probabilities, paired comparison, worst cases, figures, exit_status.
    """
    probs = probabilities(campaign, rows)
    met = all(c["meets"] for law in campaign.qualify for name, c in probs[law]["criteria"].items() if name != "all")
    summary: dict[str, Any] = {
        "campaign": campaign.name, "source": campaign.source, "cases": campaign.cases, "seed": campaign.seed,
        "tier": campaign.tier, "controllers": list(campaign.controllers), "qualify": list(campaign.qualify),
        "requirement": {"probability_min": campaign.requirement.probability_min,
                        "judge": campaign.requirement.judge, "confidence": campaign.requirement.confidence},
        "criteria": campaign.acceptance.criteria(), "probabilities": probs, "paired": _paired(campaign, rows),
        "worst_cases": _worst(campaign, rows, worst), "requirement_met": met,
        "exit_status": EXIT_OK if met else EXIT_CHECK_FAILED,
    }
    if stability_map:
        summary["stability_map"] = {law: {"points": sum(1 for p in stability_map if p["controller"] == law),
                                          "stable": sum(1 for p in stability_map
                                                        if p["controller"] == law and p["stable"])}
                                    for law in campaign.controllers}
    summary["figures"] = _plots(campaign, rows, stability_map, out_dir / "report") if plots else []
    (out_dir / "summary.md").write_text(_markdown(summary))
    return summary


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return "inf" if math.isinf(v) else ("nan" if math.isnan(v) else f"{v:.4g}")
    return str(v)


def _markdown(s: dict[str, Any]) -> str:
    req = s["requirement"]
    lines = [f"# Campaign {s['campaign']}", "",
             f"{s['cases']} cases, seed {s['seed']}, tier {s['tier']}; controllers {', '.join(s['controllers'])} "
             f"on the same draws. Required: P >= {req['probability_min']} for every criterion "
             f"({'95 % Clopper-Pearson lower bound' if req['judge'] == 'lower_bound' else 'estimate'}) "
             f"for {', '.join(s['qualify'])}.", "",
             f"**Requirement {'met' if s['requirement_met'] else 'NOT met'}** (exit {s['exit_status']}).", "",
             "| controller | criterion | met / cases | P | 95 % CI | meets |", "|---|---|---|---|---|---|"]
    for law, p in s["probabilities"].items():
        for name, c in p["criteria"].items():
            lines.append(f"| {law} | {name} | {c['met']} / {c['cases']} | {c['probability']:.4f} | "
                         f"[{c['ci_low']:.4f}, {c['ci_high']:.4f}] | {'yes' if c['meets'] else 'NO'} |")
    lines += ["", "Cases that failed to run: " + ", ".join(f"{law} {p['errors']}" for law, p in
                                                           s["probabilities"].items()), ""]
    if s["paired"]:
        lines += ["Paired on the same draws: " + ", ".join(f"{k} {v}" for k, v in s["paired"].items()
                                                           if k != "controllers"), ""]
    if s.get("stability_map"):
        lines += ["Stability map over (C_L_alpha, C_L_delta), every other quantity nominal: " + ", ".join(
            f"{law} {m['stable']}/{m['points']} stable" for law, m in s["stability_map"].items()), ""]
    lines += ["## Worst cases", "", "| case | controller | verdict | failed | settling s | overshoot % | "
              "vibration | f_a | f_d | rerun |", "|---|---|---|---|---|---|---|---|---|---|"]
    for w in s["worst_cases"]:
        lines.append(f"| {w['case_id']} | {w['controller']} | {w['verdict']} | {w['failed_criteria']} | "
                     f"{_fmt(w['settling_time_s'])} | {_fmt(w['overshoot_pct'])} | {_fmt(w['vibration_index'])} | "
                     f"{_fmt(w['lift_slope_fraction'])} | {_fmt(w['control_lift_slope_fraction'])} | "
                     f"`{w['rerun']}` |" + (f" {w['error']}" if w["error"] else ""))
    if s.get("figures"):
        lines += ["", "## Figures", ""] + [f"![{Path(f).stem}](report/{Path(f).name})" for f in s["figures"]]
    return "\n".join(lines) + "\n"
