"""What ``hil tune`` writes: the candidates table, the summary, the front's figure and the chosen tuning.

In the search's folder: candidates.csv (one row per candidate, the columns of
:func:`hil.tune.front.candidate_results` and ``on_front``), summary.md,
front.png (nominal settling against P(all), the Pareto front and the
requirement lines), tuning.toml (the chosen candidate as a
``[dmpfc.tunings.NAME]`` table) and tune.json (all of it, with the exit status).
"""

from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import Any

from flightsw.base.errors import EXIT_CHECK_FAILED, EXIT_OK
from hil.tune.space import TUNING_FIELDS

__all__ = ["exit_status", "tuning_toml", "write_table", "write_plot", "markdown"]


def exit_status(results: list[dict[str, Any]]) -> int:
    """0 when a candidate meets both the campaign's requirement and the nominal one, else 1.

    Parameters
    ----------
    results : list of dict
        The candidates' results.

    Returns
    -------
    int
        ``EXIT_OK`` or ``EXIT_CHECK_FAILED`` (:mod:`flightsw.base.errors`).
    """
    return EXIT_OK if any(r["meets_both"] for r in results) else EXIT_CHECK_FAILED


def _toml_value(v: Any) -> str:
    """A tuning value in TOML: repr of a float (it reads back to the same bits), a quoted string."""
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    return repr(v)


def tuning_toml(chosen: dict[str, Any], name: str, context: dict[str, Any]) -> str:
    """The chosen candidate as a ``[dmpfc.tunings.NAME]`` table, with what it was judged on as comments.

    Parameters
    ----------
    chosen : dict
        Its result.
    name : str
        NAME of the table.
    context : dict
        ``campaign``, ``space``, ``cases``, ``seed`` and ``meets_nominal``.

    Returns
    -------
    str
        The TOML text.
    """
    c = chosen
    verdict = ("meets the nominal requirement" if context["meets_nominal"] else
               "NO candidate met the nominal requirement: this is the best P(all) lower bound overall")
    sets = " ".join(f"--set airframe_overrides.dmpfc.tunings.{name}.{f}={_toml_value(c[f])}" for f in TUNING_FIELDS)
    lines = [
        f"# hil tune: candidate {c['index']} ({c['label']}) of {context['space']}",
        f"# on {context['campaign']}, {context['cases']} cases of seed {context['seed']}:",
        f"# P(all) = {c['p_all']:.4f}, 95 % Clopper-Pearson [{c['p_all_low']:.4f}, {c['p_all_high']:.4f}]; nominal "
        f"settling {c['nominal_settling_time_s']:.3f} s, overshoot {c['nominal_overshoot_pct']:.3f} %, "
        f"vibration {c['nominal_vibration_index']:.3g} rad/s.",
        f"# It {verdict}; the campaign's requirement is {'met' if c['meets_campaign'] else 'NOT met'}.",
        "# Paste this table into the airframe config (configs/airframe.toml) and fly it with",
        f"# [dmpfc].tuning = \"{name}\", or without editing the file:",
        f"#   flightsw run ... {sets} --set airframe_overrides.dmpfc.tuning={name}",
        "",
        f"[dmpfc.tunings.{name}]",
    ]
    lines += [f"{f} = {_toml_value(c[f])}" for f in TUNING_FIELDS]
    return "\n".join(lines) + "\n"


def write_table(results: list[dict[str, Any]], path: Path) -> Path:
    """candidates.csv: one row per candidate.

    Parameters
    ----------
    results : list of dict
        The candidates' results.
    path : Path
        The file.

    Returns
    -------
    Path
        ``path``.
    """
    with path.open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(results[0]))
        writer.writeheader()
        writer.writerows(results)
    return path


def write_plot(results: list[dict[str, Any]], path: Path, requirement: dict[str, float], title: str,
               chosen: dict[str, Any] | None = None) -> Path:
    """front.png: nominal settling against P(all) (lower bound, bar to the upper), the front, the limits.

    Parameters
    ----------
    results : list of dict
        The candidates' results (``on_front`` set).
    path : Path
        The PNG.
    requirement : dict
        ``probability_min`` and ``settling_time_s_max`` (the lines drawn).
    title : str
        The figure's title.
    chosen : dict, optional
        The chosen candidate's result, marked with a star.

    Returns
    -------
    Path
        ``path``.
    """
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(8, 5.5))
    shown = [r for r in results if math.isfinite(r["nominal_settling_time_s"])]
    for ok, style in ((True, {"color": "tab:blue", "label": "meets the nominal requirement"}),
                      (False, {"color": "tab:gray", "label": "does not", "alpha": 0.6})):
        sub = [r for r in shown if r["meets_nominal"] == ok]
        if not sub:
            continue
        x = [r["nominal_settling_time_s"] for r in sub]
        y = [r["p_all_low"] for r in sub]
        up = [r["p_all_high"] - r["p_all_low"] for r in sub]
        ax.errorbar(x, y, yerr=[[0.0] * len(sub), up], fmt="o", ms=5, capsize=2, **style)
    front = sorted((r for r in shown if r["on_front"]), key=lambda r: r["nominal_settling_time_s"])
    if front:
        ax.step([r["nominal_settling_time_s"] for r in front], [r["p_all_low"] for r in front], where="post",
                color="tab:red", lw=1.5, label="Pareto front")
        for r in front:
            ax.annotate(str(r["index"]), (r["nominal_settling_time_s"], r["p_all_low"]), fontsize=7,
                        xytext=(3, 3), textcoords="offset points")
    if chosen is not None and math.isfinite(chosen["nominal_settling_time_s"]):
        ax.plot([chosen["nominal_settling_time_s"]], [chosen["p_all_low"]], marker="*", ms=16, mfc="none",
                mec="tab:orange", mew=1.5, ls="none", label=f"chosen ({chosen['index']})")
    ax.axhline(requirement["probability_min"], color="k", ls="--", lw=1,
               label=f"P(all) >= {requirement['probability_min']:g} (campaign)")
    ax.axvline(requirement["settling_time_s_max"], color="k", ls=":", lw=1,
               label=f"nominal settling <= {requirement['settling_time_s_max']:g} s")
    ax.set_xlabel("nominal 2 % settling time, s")
    ax.set_ylabel("P(all criteria): 95 % Clopper-Pearson lower bound (bar: to the upper)")
    hidden = len(results) - len(shown)
    ax.set_title(title + (f" ({hidden} not settled at nominal, not shown)" if hidden else ""), fontsize=9)
    ax.legend(fontsize=7, loc="lower right")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def _fmt(v: float, spec: str) -> str:
    """A number for the table; inf as 'not settled'."""
    return "not settled" if isinstance(v, float) and math.isinf(v) else format(v, spec)


def markdown(summary: dict[str, Any]) -> str:
    """summary.md: the verdict in plain words, the chosen tuning, the table (front first).

    Parameters
    ----------
    summary : dict
        The search's summary (tune.json).

    Returns
    -------
    str
        Markdown.
    """
    s, req, nom = summary, summary["requirement"], summary["nominal_requirement"]
    results = s["candidates"]
    n_both = sum(r["meets_both"] for r in results)
    chosen = s["chosen"]
    lines = [f"# hil tune: {s['campaign']} over {s['space']}", "",
             f"{len(results)} candidates x {s['cases']} cases (seed {s['seed']}, the same draws for each), "
             f"offline tier, plus each candidate's nominal case. Campaign requirement: P(all criteria) >= "
             f"{req['probability_min']} ({req['judge'].replace('_', ' ')}, {req['confidence']:.0%} Clopper-Pearson). "
             f"Nominal requirement: settling <= {nom['settling_time_s_max']} s, overshoot <= "
             f"{nom['overshoot_pct_max']} %, vibration <= {nom['vibration_index_max']:g} rad/s.", "",
             f"**{n_both} candidate(s) meet both requirements** (exit {s['exit_status']}); "
             f"{sum(r['meets_campaign'] for r in results)} meet the campaign's, "
             f"{sum(r['meets_nominal'] for r in results)} the nominal one.", ""]
    if chosen is not None:
        lines += [f"Chosen: candidate {chosen['index']} ({chosen['label']}), P(all) {chosen['p_all']:.4f} "
                  f"[{chosen['p_all_low']:.4f}, {chosen['p_all_high']:.4f}], nominal settling "
                  f"{_fmt(chosen['nominal_settling_time_s'], '.2f')} s"
                  + ("" if s["chosen_meets_nominal"] else
                     " - NO candidate meets the nominal requirement; this is the best P(all) lower bound overall")
                  + f". Written to tuning.toml as [dmpfc.tunings.{s['name']}].", ""]
    crit = [k for k in results[0] if k.startswith("p_") and k not in ("p_all", "p_all_low", "p_all_high")]
    lines += ["| # | tuning | P(all) | 95 % CI | " + " | ".join(crit) + " | nominal settling s | overshoot % "
              "| vibration | nominal | both | front |",
              "|---" * (10 + len(crit)) + "|"]
    for r in sorted(results, key=lambda r: (not r["on_front"], -r["p_all_low"], r["index"])):
        lines.append(f"| {r['index']} | {r['label']} | {r['p_all']:.4f} | [{r['p_all_low']:.4f}, "
                     f"{r['p_all_high']:.4f}] | " + " | ".join(f"{r[k]:.4f}" for k in crit)
                     + f" | {_fmt(r['nominal_settling_time_s'], '.2f')} | {_fmt(r['nominal_overshoot_pct'], '.2f')} "
                     f"| {_fmt(r['nominal_vibration_index'], '.3g')} | {'yes' if r['meets_nominal'] else 'no'} | "
                     f"{'YES' if r['meets_both'] else 'no'} | {'front' if r['on_front'] else ''} |")
    lines += ["", f"Wall time {s['wall_time_s']:.0f} s on {s['workers']} worker(s), "
              f"{s['rows_flown_this_run']} flights this run (cases and nominal cases), {s['candidates_reused']} "
              "candidates reused from an earlier run.",
              "", "![front](front.png)" if s.get("figure") else ""]
    return "\n".join(lines) + "\n"
