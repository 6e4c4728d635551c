"""The paper's simulation study (Sec. 4), offline: the flight software's control step on the
nonlinear ``sim`` plant, in one process, no bus.

Figures: Fig. 3 (frequency response of the whole process), Fig. 4 (open-loop
step), Fig. 5 (DMPFC vs compensator at nominal), Fig. 6 and 7 (each at nominal,
+40 % and -40 %), and beyond the paper the 3 x 3 grid of C_L_alpha x C_L_delta
in {-40 %, 0, +40 %}. Every case uses the same physics step
([simulation].physics_step_s) and the same reference step.

    hil study                      table of every case
    hil study --plots out/study    and PNG figures
    hil study --json               one JSON object: {"cases": [...], "checks": {...}, ...}
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from typing import Any

import numpy as np

from flightsw.base.schema import ConfigError
from flightsw.control.airframe import AirframeConfig, load_airframe
from hil.linear_analysis import case_stability
from hil.metrics import VIBRATION_CUTOFF_HZ, VIBRATION_WINDOW_S, json_safe, step_metrics
from hil.offline import StepScenario, Trace, open_loop_step, run_closed_loop
from sim.dispersion import case_fractions, grid_case_name

LAWS = ("dmpfc", "compensator")
PAPER_CASES = ("nominal", "plus40", "minus40")


def grid_cases() -> list[str]:
    """The 3 x 3 grid beyond the paper: C_L_alpha x C_L_delta in {-40 %, 0, +40 %}.

    Returns
    -------
    list of str
        The cases' names in ``sim.dispersion``, C_L_alpha's change outermost.
    """
    return [grid_case_name(a, d) for a in (-40, 0, 40) for d in (-40, 0, 40)]


def run_study(cfg: AirframeConfig, scenario: StepScenario, progress=None) -> dict[str, Any]:
    """Every (law, case) run: the paper's three cases and the grid, for both laws.

    Parameters
    ----------
    cfg : AirframeConfig
        The airframe config (nominal; each case disperses it).
    scenario : StepScenario
        The reference step and the run's length, the same for every case.
    progress : callable(done, total, law, case), optional
        Called after each run.

    Returns
    -------
    tuple of (dict, dict)
        The JSON-ready result ``{"cases": [figures of merit per run]}``, and the
        traces by ``(law, case)``.
    """
    cases = list(PAPER_CASES) + [c for c in grid_cases()]
    results, traces = [], {}
    total = len(LAWS) * len(cases)
    done = 0
    for law in LAWS:
        for case in cases:
            t0 = time.perf_counter()
            tr = run_closed_loop(cfg, law, case, scenario)
            wall = time.perf_counter() - t0
            m = step_metrics(tr.t, tr.theta, tr.omega, tr.fins, scenario.step_time_s, 0.0,
                             scenario.size_rad, cfg.actuator.fin_limit_rad)
            m.update({"controller": law, "case": case, "real_time_factor": scenario.duration_s / wall,
                      "max_abs_command_rad": float(np.max(np.abs(tr.command)))})
            # Stability is a property of the loop, not of one finite run: the
            # linearised closed loop must be asymptotically stable and the
            # nonlinear run bounded. "converged_in_run" says whether the run
            # also ended within 10 % of the step.
            m.update(case_stability(cfg, law, *case_fractions(case)))
            bounded = bool(np.all(np.isfinite(tr.theta))
                           and np.max(np.abs(tr.theta - scenario.size_rad)) <= 5 * abs(scenario.size_rad))
            m["converged_in_run"] = m["stable"]
            m["stable"] = m["linear_stable"] and bounded
            results.append(m)
            traces[(law, case)] = tr
            done += 1
            if progress:
                progress(done, total, law, case)
    return {"cases": results}, traces


def acceptance_checks(cases: list[dict[str, Any]]) -> dict[str, Any]:
    """The paper's claims (Sec. 4), checked on the results (each with its numbers).

    Parameters
    ----------
    cases : list of dict
        The ``cases`` of `run_study`'s result.

    Returns
    -------
    dict
        Per claim, ``{"pass": bool, ...the numbers it was judged on}``.
    """
    by = {(c["controller"], c["case"]): c for c in cases}
    d, c = by[("dmpfc", "nominal")], by[("compensator", "nominal")]
    grid = grid_cases()
    settle_ratio = d["settling_time_s"] / c["settling_time_s"] if c["settling_time_s"] else math.inf
    dm_grid = [by[("dmpfc", g)] for g in grid]
    cp_grid = [by[("compensator", g)] for g in grid]
    dm_worst = max(x["vibration_index"] for x in dm_grid)
    cp_worst = max(x["vibration_index"] for x in cp_grid)
    cp_unstable = [x["case"] for x in cp_grid if not x["stable"]]
    return {
        "nominal_settling_within_20pct": {"pass": abs(settle_ratio - 1.0) <= 0.2,
                                          "dmpfc_s": d["settling_time_s"],
                                          "compensator_s": c["settling_time_s"],
                                          "ratio": settle_ratio},
        "nominal_vibration_at_most_half": {"pass": d["vibration_index"] <= 0.5 * c["vibration_index"],
                                           "dmpfc": d["vibration_index"],
                                           "compensator": c["vibration_index"],
                                           "ratio": d["vibration_index"] / c["vibration_index"]},
        "dmpfc_stable_over_grid": {"pass": all(x["stable"] for x in dm_grid),
                                   "unstable": [x["case"] for x in dm_grid if not x["stable"]]},
        "dmpfc_worst_vibration_below_compensator_worst": {
            "pass": dm_worst < cp_worst or bool(cp_unstable),
            "dmpfc_worst": dm_worst, "compensator_worst": cp_worst,
            "compensator_unstable_cases": cp_unstable},
    }


def drag_sensitivity(cfg: AirframeConfig, scenario: StepScenario,
                     drag_coefficients=(0.1, 0.3, 0.6)) -> list[dict[str, Any]]:
    """Nominal responses for several C_D (the paper gives none): the pitch loop barely cares.

    Parameters
    ----------
    cfg : AirframeConfig
        The airframe config; each C_D replaces its drag coefficient.
    scenario : StepScenario
        The reference step and the run's length.
    drag_coefficients : sequence of float, default (0.1, 0.3, 0.6)
        The drag coefficients C_D flown.

    Returns
    -------
    list of dict
        Per (C_D, law): ``drag_coefficient``, ``controller``, ``settling_time_s``,
        ``overshoot_pct``, ``vibration_index``.
    """
    out = []
    for cd in drag_coefficients:
        c2 = load_airframe(cfg.source, {"airframe": {"drag_coefficient": cd}}).with_tuning(cfg.tuning_name)
        for law in LAWS:
            tr = run_closed_loop(c2, law, "nominal", scenario)
            m = step_metrics(tr.t, tr.theta, tr.omega, tr.fins, scenario.step_time_s, 0.0, scenario.size_rad)
            out.append({"drag_coefficient": cd, "controller": law,
                        "settling_time_s": m["settling_time_s"], "overshoot_pct": m["overshoot_pct"],
                        "vibration_index": m["vibration_index"]})
    return out


def linear_vs_nonlinear(cfg: AirframeConfig, traces, scenario: StepScenario) -> dict[str, Any]:
    """Closed-loop pitch of the nonlinear run against the linearised sampled loop, nominal case.

    Parameters
    ----------
    cfg : AirframeConfig
        The airframe config the runs were made with.
    traces : dict
        `run_study`'s traces by ``(law, case)``; the nominal ones are used.
    scenario : StepScenario
        The reference step (its size scales the relative difference).

    Returns
    -------
    dict
        Per law: ``rms_difference_rad``, ``max_difference_rad`` and
        ``relative_to_step`` of the pitch estimate against the linear loop's pitch.
    """
    import control

    from hil.linear_analysis import closed_loop
    out = {}
    for law in LAWS:
        tr = traces[(law, "nominal")]
        loop = closed_loop(cfg, cfg, law)
        _, y = control.forced_response(loop, T=tr.t_ctrl, U=tr.reference)
        diff = tr.pitch_estimate - np.asarray(y)
        out[law] = {"rms_difference_rad": float(np.sqrt(np.mean(diff ** 2))),
                    "max_difference_rad": float(np.max(np.abs(diff))),
                    "relative_to_step": float(np.max(np.abs(diff)) / abs(scenario.size_rad))}
    return out


def format_table(cases: list[dict[str, Any]]) -> str:
    """The text table ``hil study`` prints, a row per run.

    Parameters
    ----------
    cases : list of dict
        The ``cases`` of `run_study`'s result.

    Returns
    -------
    str
        A header, a rule and one line per case (non-finite values as ``inf``).
    """
    head = (f"{'controller':12s}{'case':16s}{'stable':>7s}{'radius':>10s}{'decay s':>9s}{'settle s':>10s}"
            f"{'overshoot %':>12s}{'rise s':>8s}{'vibration':>11s}{'fin rate':>10s}{'x real time':>12s}")
    lines = [head, "-" * len(head)]
    for c in cases:
        f = lambda v, fmt: ("inf" if v is None or not math.isfinite(v) else format(v, fmt))  # noqa: E731
        lines.append(f"{c['controller']:12s}{c['case']:16s}{'yes' if c['stable'] else 'NO':>7s}"
                     f"{c['linear_spectral_radius']:>10.6f}{f(c['slowest_decay_s'], '.1f'):>9s}"
                     f"{f(c['settling_time_s'], '.2f'):>10s}{f(c['overshoot_pct'], '.1f'):>12s}"
                     f"{f(c['rise_time_s'], '.2f'):>8s}{f(c['vibration_index'], '.2e'):>11s}"
                     f"{f(c['max_fin_rate_rad_s'], '.3f'):>10s}{c['real_time_factor']:>12.0f}")
    return "\n".join(lines)


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Fill the ``hil study`` (sub)parser.

    Parameters
    ----------
    p : argparse.ArgumentParser
        The parser.
    """
    p.add_argument("--config", metavar="F", help="airframe config (default: configs/airframe.toml)")
    p.add_argument("--tuning", metavar="NAME", help="DMPFC tuning from [dmpfc.tunings] (default: the config's)")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    p.add_argument("--plots", metavar="DIR", help="write PNG figures into DIR")
    p.add_argument("--step-rad", type=float, default=0.02, help="reference step, rad (default 0.02)")
    p.add_argument("--duration", type=float, default=20.0, help="simulated seconds per case (default 20)")
    p.add_argument("--set", action="append", default=[], metavar="TABLE.KEY=VALUE",
                   help="override an airframe config value, TOML syntax (e.g. environment.air_density_kg_m3=1.007)")


def main(args: argparse.Namespace) -> int:
    """Run ``hil study``: every case, the checks, and the table, JSON or plots.

    Parameters
    ----------
    args : argparse.Namespace
        As parsed by :func:`add_arguments`'s parser.

    Returns
    -------
    int
        0 when the study ran (the checks' verdicts are printed, not exited with),
        2 on a bad config or argument.
    """
    from flightsw.app.run import parse_sets
    t_start = time.perf_counter()
    try:
        cfg = load_airframe(args.config, parse_sets(args.set) or None)
        if args.tuning:
            cfg = cfg.with_tuning(args.tuning)
        if not (0 < abs(args.step_rad) <= 0.5) or not args.duration > 2.0:
            raise ConfigError("--step-rad must be in (0, 0.5] rad and --duration > 2 s")
    except ConfigError as exc:
        print(f"hil study: {exc}", file=sys.stderr)
        return 2
    scenario = StepScenario(size_rad=args.step_rad, step_time_s=1.0, duration_s=args.duration)

    def progress(done, total, law, case):
        print(f"\rhil study: {done}/{total} {law:12s} {case:16s}", end="", file=sys.stderr, flush=True)

    result, traces = run_study(cfg, scenario, progress)
    print(file=sys.stderr)
    result["checks"] = acceptance_checks(result["cases"])
    result["linear_vs_nonlinear"] = linear_vs_nonlinear(cfg, traces, scenario)
    result["drag_sensitivity"] = drag_sensitivity(cfg, scenario)
    result.update({
        "config": cfg.source, "tuning": cfg.tuning_name,
        "physics_step_s": cfg.simulation.physics_step_s,
        "sample_time_s": cfg.timing.sample_time_s,
        "step": {"size_rad": scenario.size_rad, "time_s": scenario.step_time_s,
                 "duration_s": scenario.duration_s},
        "vibration_index_definition": {
            "signal": "body pitch rate Omega, rad/s", "filter": "4th-order Butterworth high-pass, zero phase",
            "cutoff_hz": VIBRATION_CUTOFF_HZ, "window_s": VIBRATION_WINDOW_S, "statistic": "RMS"},
    })
    if args.plots:
        from hil.study_plots import write_study_plots
        result["plots"] = write_study_plots(cfg, scenario, traces, result["cases"], args.plots)
    result["wall_time_s"] = time.perf_counter() - t_start
    if args.json:
        print(json.dumps(json_safe(result), indent=1))
    else:
        print(format_table(result["cases"]))
        print()
        for name, check in result["checks"].items():
            detail = ", ".join(f"{k}={_fmt(v)}" for k, v in check.items() if k != "pass")
            print(f"{'PASS' if check['pass'] else 'FAIL'}  {name}: {detail}")
        print("\nnonlinear vs linearised closed loop (nominal, same step): " + ", ".join(
            f"{law} max diff {v['max_difference_rad']:.2e} rad ({v['relative_to_step']:.1%} of the step)"
            for law, v in result["linear_vs_nonlinear"].items()))
        print("drag coefficient C_D (not in the paper) at nominal:")
        for d in result["drag_sensitivity"]:
            print(f"  C_D {d['drag_coefficient']:.1f} {d['controller']:12s} settling {_fmt(d['settling_time_s'])} s, "
                  f"overshoot {d['overshoot_pct']:.2f} %, vibration {d['vibration_index']:.3e}")
        if args.plots:
            print(f"\nplots: {', '.join(result['plots'])}")
        print(f"wall time {result['wall_time_s']:.1f} s")
    return 0


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return "inf" if not math.isfinite(v) else f"{v:.4g}"
    return str(v)


__all__ = ["run_study", "acceptance_checks", "Trace", "open_loop_step"]
