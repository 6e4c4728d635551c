"""The timing suite: measure the windows, judge each against its floor, write the reports, one verdict.

`hil.timing.measure` runs the processes, `hil.timing.figures` cuts each
window's figures from their files, `hil.timing.criteria` judges them, and
`hil.timing.report` and `hil.timing.plots` write junit.xml, timing.json,
summary.md and the PNGs. The exit status is the error family's table: 0 every
criterion passed, 1 one failed, 3 the suite could not run (a measurement, a
report).
"""

from __future__ import annotations

import json
import os
import shutil
import sys
import time
from pathlib import Path
from typing import Any

from flightsw.base.errors import EXIT_CANNOT_START, EXIT_CHECK_FAILED, EXIT_OK
from hil.timing.commands import PRIORITY, floor_priority, target_cpu_priority
from hil.timing.criteria import (
    Criterion,
    judge_cycles,
    judge_exec_time,
    judge_latency,
    judge_lockstep_rtf,
    judge_period_error,
    judge_round_trip,
    judge_slips,
    percentiles_us,
)
from hil.timing.figures import window_figures
from hil.timing.measure import finish_pending, run_measurements
from hil.timing.plots import write_plots
from hil.timing.processes import SuiteError
from hil.timing.report import write_reports

__all__ = ["judge_phase", "run_suite", "wall_breakdown", "realtime_run_verdict"]

_VERDICTS = {EXIT_OK: "PASS", EXIT_CHECK_FAILED: "FAIL", EXIT_CANNOT_START: "ERROR"}


def judge_phase(r: dict[str, Any]) -> tuple[list[Criterion], dict[str, Any]]:
    """The criteria of one measured phase, and its figures table.

    Parameters
    ----------
    r : dict
        `hil.timing.figures.window_figures`' result.

    Returns
    -------
    criteria : list of Criterion
    figures : dict
        Percentiles (µs) of every distribution, the floors' summaries, counts.
    """
    phase = r["phase"]
    floor = r.get("floor", {})
    floor_p99 = float(floor.get("p99_us", 0.0))
    figures: dict[str, Any] = {"floor": dict(floor), "load": r.get("load"), "window_s": r["window_s"]}
    if "cyclictest" in r:
        figures["cyclictest"] = {k: v for k, v in r["cyclictest"].items() if k != "histogram_us"}
    crits: list[Criterion] = []
    if "wall" in r:
        pe = percentiles_us(r["period_error_ns"])
        ex = percentiles_us(r["exec_ns"])
        figures.update(period_error_us=pe, exec_us=ex, wall=r["wall"])
        w = r["wall"]
        crits += [judge_cycles("wall_cycles", phase, w["cycles"] + w["cycle_slips"], w["release_points"]),
                  judge_period_error(phase, pe["p99"], floor_p99),
                  judge_slips(phase, w["slip_events"], int(floor.get("stall_events", 0))),
                  judge_exec_time(phase, ex["p99"], floor_p99)]
    if "latency_ns" in r:
        lat = percentiles_us(r["latency_ns"])
        rt = percentiles_us(r["round_trip_ns"])
        figures.update(latency_us=lat, round_trip_us=rt, realtime=r["realtime"])
        crits += [judge_cycles("realtime_samples", phase, r["realtime"]["answered"],
                               r["realtime"]["samples_sent"]),
                  judge_latency(phase, lat["p99"], floor_p99),
                  judge_round_trip(phase, rt["p99"], floor_p99)]
    if "lockstep" in r:
        figures["lockstep"] = r["lockstep"]
        crits.append(judge_lockstep_rtf(phase, r["lockstep"]["real_time_factor"]))
    return crits, figures


def run_suite(out_dir: Path, *, window_s: float, loads: list[str], target: bool,
              regression: str | None, lockstep_quiet: bool = True, config: str | None = None,
              config_bus: bool = False) -> tuple[int, dict[str, Any]]:
    """Run the phases, judge them, write the reports.

    Parameters
    ----------
    out_dir : Path
    window_s : float
        Seconds of each phase's measurement window.
    loads : list of str
        Phases: ``quiet`` and/or ``stress``.
    target : bool
        No simulator.
    regression : str, optional
        A `hil.timing.commands.REGRESSIONS` key.
    lockstep_quiet : bool
        Also a lockstep flight without load, after the windows (with a stress window, one
        flies inside it in any case).
    config : str, optional
        The flight config of the wall-clock flight software (``--target``: also its CPU and
        priority); default the shipped one.
    config_bus : bool
        Fly it on the config's [bus] rather than on a virtual one.

    Returns
    -------
    status : int
        `EXIT_OK`, `EXIT_CHECK_FAILED` (a criterion failed) or `EXIT_CANNOT_START` (the
        suite could not run), of `flightsw.base.errors`.
    report : dict
        What timing.json holds.
    """
    out_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.monotonic()
    cpu, priority = max(os.sched_getaffinity(0)), PRIORITY
    if target:  # the flight config's own CPU and priority, as it flies
        cpu, priority = target_cpu_priority(config)
    print(f"hil timing: {' then '.join(loads)}: {window_s:g} s windows, executive at SCHED_FIFO {priority} "
          f"on CPU {cpu} ...", file=sys.stderr, flush=True)
    try:
        m = run_measurements(out_dir, window_s, loads, target=target, regression=regression, cpu=cpu,
                             lockstep_quiet=lockstep_quiet, priority=priority, config=config,
                             config_bus=config_bus)
    except (SuiteError, OSError) as exc:
        m = {"windows": {}, "errors": [f"could not run: {exc}"]}
    t_measured = time.monotonic()
    phases, criteria, errors = _judge(m, loads)
    t_judged = time.monotonic()
    plot_files, plot_error = _plots(out_dir, phases, criteria)
    t_plotted = time.monotonic()
    finish_pending(m)
    for _, figures in phases:
        if "realtime" in figures:  # its own verdict, reported (not a criterion)
            figures["realtime"].update(realtime_run_verdict(m["dir"]))
    errors = m["errors"] + errors
    passed = bool(criteria) and all(c.passed for c in criteria)
    status = EXIT_CANNOT_START if errors or not criteria else (EXIT_OK if passed else EXIT_CHECK_FAILED)
    report = _report(m, phases, criteria, errors, status, target=target, regression=regression,
                     window_s=window_s, cpu=cpu, priority=priority, config=config, config_bus=config_bus, t0=t0,
                     steps={"measured": round(t_measured - t0, 3), "judged": round(t_judged - t0, 3),
                            "plotted": round(t_plotted - t0, 3)})
    report["breakdown_s"] = wall_breakdown(report["steps_s"], loads)
    try:
        if plot_error:
            raise ValueError(plot_error)
        report["files"] = write_reports(out_dir, report, criteria, [r for r, _ in phases], plots=plot_files)
    except (OSError, ValueError) as exc:
        report["errors"].append(f"reports: {exc}")
        status = EXIT_CANNOT_START
    print("hil timing: wall time: " + ", ".join(f"{k} {v:.1f} s" for k, v in report["breakdown_s"].items())
          + f"; reports written at {time.monotonic() - t0:.1f} s", file=sys.stderr, flush=True)
    return status, report


def _judge(m: dict[str, Any], loads: list[str]) -> tuple[list[tuple[dict[str, Any], dict[str, Any]]],
                                                           list[Criterion], list[str]]:
    """Each measured window's figures and criteria, and the control group's over the whole run; each
    verdict printed as it is reached. Returns (window figures, figures table) per phase, the
    criteria, and what could not be read (per phase)."""
    phases, criteria, errors = [], [], []
    for phase in loads:
        if phase not in m["windows"]:
            continue
        r = window_figures(m, phase)
        crits, figures = judge_phase(r)
        phases.append((r, figures))
        criteria += crits
        errors += [f"{phase}: {e}" for e in r["errors"]]
        for c in crits:
            print(f"hil timing: {c.line()}", file=sys.stderr, flush=True)
    if phases and "group_exec_us" in phases[-1][0]:
        # The control group's own time (the pitch loop and every task after it) is the executive's
        # figure over the whole wall-clock run, both windows: no per-cycle record of it exists.
        group = phases[-1][0]["group_exec_us"]
        worst_floor = max(f["floor"].get("p99_us", 0.0) for _, f in phases)
        c = judge_exec_time("run", group["p99"], worst_floor, name="group_exec_p99")
        criteria.append(c)
        print(f"hil timing: {c.line()}", file=sys.stderr, flush=True)
    return phases, criteria, errors


def _plots(out_dir: Path, phases: list[tuple[dict[str, Any], dict[str, Any]]],
           criteria: list[Criterion]) -> tuple[list[str], str | None]:
    """The plots, while the realtime `hil run` still scores its flight (another process): the files
    written, and what went wrong (None: nothing)."""
    try:
        return write_plots(out_dir, [r for r, _ in phases], {(c.name, c.phase): c.limit for c in criteria}), None
    except (OSError, ValueError) as exc:
        return [], f"plots: {exc}"


def _report(m: dict[str, Any], phases: list[tuple[dict[str, Any], dict[str, Any]]], criteria: list[Criterion],
            errors: list[str], status: int, *, target: bool, regression: str | None, window_s: float, cpu: int,
            priority: int, config: str | None, config_bus: bool, t0: float,
            steps: dict[str, float]) -> dict[str, Any]:
    """What timing.json holds (without ``breakdown_s`` and ``files``); ``steps`` are the suite's
    own step marks (``measured``, ``judged``, ``plotted``), after the measurements' own."""
    sched_fifo = all(p[1]["floor"].get("policy", "").startswith("SCHED_FIFO") for p in phases)
    marks = m.get("marks_s", {})
    return {
        "verdict": _VERDICTS[status], "exit_status": status,
        "sched_fifo_granted": sched_fifo, "target": target, "regression": regression,
        "window_s": window_s, "wall_s": time.monotonic() - t0, "cpu": cpu,
        "priority": priority, "floor_priority": floor_priority(priority), "config": config,
        "bus": "the config's [bus]" if config_bus else "python-can virtual (nothing on a real bus)",
        "cyclictest": shutil.which("cyclictest"), "stress_ng": shutil.which("stress-ng"),
        "errors": errors, "criteria": [c.to_dict() for c in criteria],
        "phases": {r["phase"]: figures for r, figures in phases},
        "control_group_exec_us": phases[-1][0].get("group_exec_us") if phases else None,
        "windows_monotonic_ns": m["windows"],
        "steps_s": {**marks, **steps, "scored": round(time.monotonic() - t0, 3)},
    }


def wall_breakdown(steps_s: dict[str, float], loads: list[str]) -> dict[str, float]:
    """Where the suite's wall time went, from its step marks (s since its start).

    Parameters
    ----------
    steps_s : dict
        `run_suite`'s ``steps_s``.
    loads : list of str
        The phases, in order.

    Returns
    -------
    dict
        ``startup`` (to the first window), one entry per window (``quiet``, ``stress``), ``load
        settle``, ``tail`` (windows closed -> the flights' files written), ``judging``,
        ``plots``, ``scoring wait`` (the realtime run's own scoring past the plots), ``total``.
    """
    out: dict[str, float] = {}
    opened = [steps_s[f"{p}_open"] for p in loads if f"{p}_open" in steps_s]
    if not opened:
        return {"total": steps_s.get("scored", 0.0)}
    out["startup"] = opened[0]
    cursor = opened[0]
    for p in loads:
        if f"{p}_open" in steps_s and f"{p}_close" in steps_s:
            if steps_s[f"{p}_open"] > cursor + 1e-3:
                out["load settle" if p == "stress" else f"before {p}"] = steps_s[f"{p}_open"] - cursor
            out[f"{p} window"] = steps_s[f"{p}_close"] - steps_s[f"{p}_open"]
            cursor = steps_s[f"{p}_close"]
    out["tail"] = steps_s["measured"] - cursor
    out["judging"] = steps_s["judged"] - steps_s["measured"]
    out["plots"] = steps_s["plotted"] - steps_s["judged"]
    out["scoring wait"] = steps_s["scored"] - steps_s["plotted"]
    out["total"] = steps_s["scored"]
    return {k: round(v, 2) for k, v in out.items()}


def realtime_run_verdict(d: Path) -> dict[str, Any]:
    """The realtime ``hil run``'s own verdict (its summary.json), reported beside the criteria.

    Parameters
    ----------
    d : Path
        The raw directory.

    Returns
    -------
    dict
        ``run_passed`` and ``run_errors`` (None and [] when it wrote no summary).
    """
    try:
        rt = json.loads((d / "realtime" / "summary.json").read_text())
    except (OSError, ValueError):
        return {"run_passed": None, "run_errors": ["no summary.json"]}
    return {"run_passed": rt.get("passed"), "run_errors": rt.get("errors", [])}
