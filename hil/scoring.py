"""Scoring of one ``hil run``: the run's figures, the acceptance verdicts, the verdict table.

:func:`score_run` reads what a finished run left in its output directory (the
simulator's truth trace and summary, the flight log, the flight software's
summary) and returns the figures ``summary.json`` holds under ``results`` (the
list is in :mod:`hil.orchestrator`'s docstring). :func:`judge` checks them
against the scenario's ``[acceptance]`` criteria; :func:`format_verdict` prints
figures, criteria and PASS/FAIL as one table.
"""

from __future__ import annotations

import json
import math
from typing import TYPE_CHECKING, Any

import numpy as np

from hil.acceptance import evaluate_acceptance
from hil.scenario import Scenario, first_step

if TYPE_CHECKING:
    from hil.run_commands import RunPaths

__all__ = ["score_run", "flown_reference", "judge", "format_verdict"]

#: A flight-log reference further than this from the schedule's was not the schedule's (rad).
REFERENCE_TOLERANCE_RAD = 1e-9
#: At most this many reference changes are listed in summary.json.
MAX_LISTED_CHANGES = 100


# ---------------------------------------------------------------------------------- figures
def _percentiles_ms(values_ns: np.ndarray) -> dict[str, float] | None:
    if values_ns.size == 0:
        return None
    ms = values_ns.astype(float) / 1e6
    return {"p50": float(np.percentile(ms, 50)), "p99": float(np.percentile(ms, 99)),
            "max": float(ms.max()), "n": int(ms.size)}


def flown_reference(schedule: tuple[tuple[float, float], ...], flight_time_s: np.ndarray,
                    reference_rad: np.ndarray) -> dict[str, Any]:
    """The reference the flight software flew (its log) against the scenario's schedule.

    A reference set from the ground (PITCH_REF_RAD, REF_SOURCE) shows in the
    flight log's ``reference_rad`` and not in the schedule.

    Parameters
    ----------
    schedule : tuple of (time_s, pitch_rad)
        The scenario's [reference].schedule.
    flight_time_s, reference_rad : ndarray
        The flight log's columns.

    Returns
    -------
    dict
        ``source``: "schedule" (the log follows it) or "flight_log" (it does not);
        ``differs_from_s``: the first flight time at which it does not (None);
        ``changes``: [time_s, pitch_rad] of each change of the logged reference
        (the first value included; at most MAX_LISTED_CHANGES), ``n_changes``;
        ``scored_step``: (time_s, initial_rad, size_rad) of the step to score, None if none:
        the schedule's first step, or with "flight_log" the last change flown.
    """
    times = np.array([t for t, _ in schedule], dtype=float)
    values = np.array([0.0] + [p for _, p in schedule], dtype=float)
    planned = values[np.searchsorted(times, flight_time_s, side="right")]  # as reference_at
    differs = np.abs(reference_rad - planned) > REFERENCE_TOLERANCE_RAD
    at = np.flatnonzero(np.diff(reference_rad) != 0.0) + 1
    changes = [[float(flight_time_s[0]), float(reference_rad[0])]] if reference_rad.size else []
    changes += [[float(flight_time_s[i]), float(reference_rad[i])] for i in at]
    out: dict[str, Any] = {"source": "flight_log" if differs.any() else "schedule",
                           "differs_from_s": float(flight_time_s[np.argmax(differs)]) if differs.any() else None,
                           "n_changes": len(changes), "changes": changes[:MAX_LISTED_CHANGES]}
    if differs.any():
        last = at[-1] if at.size else None
        out["scored_step"] = (None if last is None else
                              (float(flight_time_s[last]), float(reference_rad[last - 1]),
                               float(reference_rad[last] - reference_rad[last - 1])))
    else:
        out["scored_step"] = first_step(schedule)
    return out


def score_run(scenario: Scenario, paths: RunPaths, fin_limit_rad: float) -> dict[str, Any]:
    """Figures of merit of a finished run from the truth trace, the flight log and both summaries.

    The step response is scored against the reference flown: the schedule's
    first step, or, when the flight log's reference differs from the schedule
    (set from the ground during the run), the last step the flight log shows,
    on the record from that step on (``results["reference"]`` says which).

    Parameters
    ----------
    scenario : Scenario
        The scenario flown (its schedule and faults).
    paths : RunPaths
        The run's files.
    fin_limit_rad : float
        The flight config's fin limit (limit hits, the step metrics' saturation).

    Returns
    -------
    dict
        The figures ``summary.json`` holds under ``results``.
    """
    from hil.sim.truth import load_trace

    out: dict[str, Any] = {}
    meta, trace = load_trace(paths.sim_trace)
    sim = meta["summary"]
    t = trace["t_s"]
    keep = t > 0.0  # the same grid as hil study (its record starts one physics step in)
    step, flown_schedule, from_s = _reference_flown(scenario, paths, out)
    if from_s is not None:
        keep &= t >= from_s  # the response to what was asked last, from then on
    if step is not None and keep.sum() > 10:
        out.update(_step_figures(trace, keep, step, fin_limit_rad))
    out["sim"] = sim
    out["missed_cycles"] = sim["missed_cycles"]
    out["real_time_factor"] = sim["real_time_factor"]
    out["sim_round_trip_ms"] = sim["round_trip_ms"]
    out["sim_time_s"] = sim["sim_time_s"]
    out["events"] = meta.get("events", [])
    fcc = json.loads(paths.fcc_summary.read_text()) if paths.fcc_summary.is_file() else None
    out["flightsw"] = fcc
    if fcc is not None:
        out.update(_flight_software_figures(fcc, sim))
    if paths.flight_log.is_file():
        out.update(_flight_log_figures(scenario, paths, meta, trace, fin_limit_rad, flown_schedule))
    monitor = (fcc or {}).get("actuator_monitor")
    out["actuator_reports"] = monitor["losses_reported"] if monitor else None
    if monitor and _servo_fault(scenario) and "fault_start_s" in out:
        # a fin-servo fault is detected by the actuator monitor, not by a failsafe
        first = monitor.get("first_loss_flight_time_s")
        out["time_to_detect_s"] = (max(0.0, first - out["fault_start_s"])
                                   if first is not None and first >= out["fault_start_s"] else None)
    return out


def _reference_flown(scenario: Scenario, paths: RunPaths, out: dict[str, Any]):
    """The step to score, the schedule flown and the time to score from (None: the whole record).

    The schedule's first step, unless the flight log's reference differs from
    the schedule (`flown_reference`, written to ``out["reference"]``).
    """
    step = first_step(scenario.schedule)
    flown_schedule = scenario.schedule
    from_s = None
    if paths.flight_log.is_file():
        from flightsw.app.flight_log import read_flight_log
        try:
            _, log_cols = read_flight_log(paths.flight_log)
        except (OSError, ValueError):
            log_cols = None
        if log_cols is not None and log_cols["reference_rad"].size:
            reference = flown_reference(scenario.schedule, log_cols["flight_time_s"], log_cols["reference_rad"])
            out["reference"] = reference
            if reference["source"] == "flight_log":
                step = reference["scored_step"]
                flown_schedule = tuple((a, b) for a, b in reference["changes"])
                if step is not None:
                    from_s = step[0]
    return step, flown_schedule, from_s


def _step_figures(trace: dict[str, np.ndarray], keep: np.ndarray, step, fin_limit_rad: float) -> dict[str, Any]:
    """The step response's metrics (:func:`hil.metrics.step_metrics`, as ``hil study``) on the truth kept."""
    from hil.metrics import step_metrics

    t_step, initial, size = step
    m = step_metrics(trace["t_s"][keep], trace["theta_rad"][keep], trace["omega_rad_s"][keep],
                     trace["fins_rad"][keep], t_step, initial, size, fin_limit_rad)
    m["abs_final_error_rad"] = abs(m["final_error_rad"])
    m["step"] = {"time_s": t_step, "initial_rad": initial, "size_rad": size}
    return m


def _flight_software_figures(fcc: dict[str, Any], sim: dict[str, Any]) -> dict[str, Any]:
    """Cycles, slips, watchdog releases, the mode at the stop and bus health, from its --summary-json."""
    ex = fcc["executive"]
    bus = fcc.get("bus_health")
    return {"cycles": ex["cycles"], "watchdog_releases": ex["watchdog_releases"],
            "fcc_cycle_slips": ex["cycle_slips"],
            "cycle_slips": ex["cycle_slips"] + sim.get("realtime_slips", 0),
            "final_mode_at_stop": fcc["mode"],
            "bus_worst_status": bus["worst"] if bus else None,
            "bus_status_changes": bus["history"] if bus else None}


def _flight_log_figures(scenario: Scenario, paths: RunPaths, meta: dict[str, Any], trace: dict[str, np.ndarray],
                        fin_limit_rad: float, flown_schedule) -> dict[str, Any]:
    """Latency, limit hits, failsafes, period error, digest, foreign and faulty samples, fault figures."""
    from flightsw.app.flight_log import deterministic_digest, read_flight_log
    from flightsw.control.modes import Mode

    out: dict[str, Any] = {}
    _, cols = read_flight_log(paths.flight_log)
    # Judge the flight, not the stop: records after the last sample's period (the
    # flight software's watchdog noticing the silent simulator) are left out. Both
    # processes read the same CLOCK_MONOTONIC.
    sent_ns = trace["sample_sent_ns"]
    sent_ns = sent_ns[sent_ns > 0]
    if sent_ns.size:
        end_ns = sent_ns.max() + round(meta["sample_time_s"] * 1e9)
        cols = {k: v[cols["release_ns"] <= end_ns] for k, v in cols.items()}
    lat = cols["latency_ns"]
    out["latency_ms"] = _percentiles_ms(lat[lat >= 0])
    out["latency_p99_ms"] = out["latency_ms"]["p99"] if out["latency_ms"] else None
    command = cols["command_rad"]
    finite = np.isfinite(command)
    out["fin_limit_hits"] = int(np.sum(np.abs(command[finite]) > fin_limit_rad))
    mode = cols["mode"]
    out["failsafe_entries"] = int(np.sum((mode[1:] == Mode.FAILSAFE) & (mode[:-1] != Mode.FAILSAFE)))
    if mode.size:
        out["final_mode"] = Mode(int(mode[-1])).name
    perr = cols["period_error_ns"][1:]
    out["fcc_period_error_ms"] = _percentiles_ms(np.abs(perr)) if perr.size else None
    out["flight_log_records_scored"] = int(mode.size)
    out["flight_log_digest"] = deterministic_digest(paths.flight_log)  # the whole file
    out["foreign_samples_used"] = foreign_samples_used(cols, trace)
    injection = json.loads(paths.injection.read_text()) if paths.injection.is_file() else None
    out["injection"] = injection
    out.update(fault_figures(scenario, cols, trace["t_s"], trace["theta_rad"],
                             injection.get("first_sent_ns") if injection else None, flown_schedule))
    out["faulty_samples_used_after_detect"] = faulty_samples_used_after(
        cols, trace, out["fault_start_s"] + out["time_to_detect_s"]
        if out.get("time_to_detect_s") is not None else None)
    return out


def _servo_fault(scenario: Scenario) -> bool:
    return scenario.servo_faults is not None or (scenario.bus_off is not None
                                                 and scenario.bus_off.node == "fin_servos")


def faulty_samples_used_after(cols: dict[str, np.ndarray], trace: dict[str, np.ndarray],
                              detected_s: float | None) -> int | None:
    """Cycles from the detection on that used a sample the simulated gyro sent faulty (stuck, biased, delayed).

    Parameters
    ----------
    cols : dict of ndarray
        The flight log's columns.
    trace : dict of ndarray
        The simulator's trace (``sample_faulty`` marks the faulty samples; older traces have none).
    detected_s : float or None
        Flight time of the detection (None: never detected, nothing is counted).

    Returns
    -------
    int or None
        How many cycles used one, matched by seq, rate (to the 1e-6 rad/s quantum) and time
        (within 1 s: the counter wraps every 256 samples); None
        when the trace does not mark faulty samples or the fault was not detected.
    """
    if "sample_faulty" not in trace or detected_s is None:
        return None
    faulty: dict[int, list[tuple[float, float]]] = {}
    marked = (trace["sample_faulty"] > 0) & (trace["sample_sent"] > 0)
    for t_s, seq, rate in zip(trace["sample_t_s"][marked], trace["sample_seq"][marked].astype(int),
                              trace["sample_gyro_rad_s"][marked]):
        faulty.setdefault(int(seq), []).append((float(t_s), float(rate)))
    used = (cols["sample_fresh"] > 0) & (cols["flight_time_s"] >= detected_s)
    # the 8-bit counter wraps every 2.56 s at 100 Hz: a genuine sample of a later lap may carry the
    # same seq and, by chance, the same rate; the flight time tells the laps apart
    n = 0
    for t_s, seq, rate in zip(cols["flight_time_s"][used], cols["gyro_seq"][used].astype(int),
                              cols["gyro_rate_rad_s"][used]):
        if any(abs(rate - r) <= 1.5e-6 and abs(t_s - ft) < 1.0 for ft, r in faulty.get(int(seq), ())):
            n += 1
    return n


def foreign_samples_used(cols: dict[str, np.ndarray], trace: dict[str, np.ndarray]) -> int:
    """Cycles whose gyro sample is not one the simulated gyro sent: garbage that reached the integrator.

    A sample used by the flight software (``sample_fresh``) must match, by its
    seq and its rate to the GYRO_PITCH_RATE quantum (1e-6 rad/s), a sample the
    simulator really sent. Anything else came from another node on the bus.

    Parameters
    ----------
    cols : dict of ndarray
        The flight log's columns.
    trace : dict of ndarray
        The simulator's trace (``sample_seq``, ``sample_gyro_rad_s``, ``sample_sent``).

    Returns
    -------
    int
        How many cycles used a foreign sample.
    """
    sent = trace["sample_sent"] > 0
    genuine: dict[int, list[float]] = {}
    for seq, rate in zip(trace["sample_seq"][sent].astype(int), trace["sample_gyro_rad_s"][sent]):
        genuine.setdefault(int(seq), []).append(float(rate))
    fresh = cols["sample_fresh"] > 0
    foreign = 0
    for seq, rate in zip(cols["gyro_seq"][fresh].astype(int), cols["gyro_rate_rad_s"][fresh]):
        if not any(abs(rate - r) <= 1.5e-6 for r in genuine.get(int(seq), ())):
            foreign += 1
    return foreign


def fault_figures(scenario: Scenario, cols: dict[str, np.ndarray], t_s: np.ndarray, theta_rad: np.ndarray,
                  first_injected_ns: int | None = None,
                  schedule: tuple[tuple[float, float], ...] | None = None) -> dict[str, Any]:
    """Worst pitch error, time to detect and time in failsafe, from the fault's start on.

    Parameters
    ----------
    scenario : Scenario
        Its fault's start (:meth:`Scenario.fault_start_s`; none: 0 s).
    cols : dict of ndarray
        The flight log's columns (flight time, mode).
    t_s, theta_rad : ndarray
        The simulator's truth: time and body pitch.
    first_injected_ns : int, optional
        CLOCK_MONOTONIC of the injector's first frame: the fault's true start
        (the injector's own simulated time may lag the flight's).
    schedule : tuple of (time_s, pitch_rad), optional
        The reference flown (default the scenario's schedule; `flown_reference` when set from the ground).

    Returns
    -------
    dict
        ``fault_start_s`` (flight time); ``worst_pitch_error_rad`` (max |theta - reference| of the
        truth from the fault's start to the end); ``time_to_detect_s`` (first
        failsafe at or after the start, None if none); ``time_in_failsafe_s``.
    """
    from flightsw.control.modes import Mode
    from flightsw.control.settings import reference_at

    flight_t = cols["flight_time_s"]
    if first_injected_ns is not None and (cols["release_ns"] >= first_injected_ns).any():
        start = float(flight_t[np.argmax(cols["release_ns"] >= first_injected_ns)])
    else:
        start = scenario.fault_start_s() or 0.0
    after = t_s >= start
    reference = np.array([reference_at(schedule or scenario.schedule, x) for x in t_s[after]])
    worst = float(np.abs(theta_rad[after] - reference).max()) if after.any() else None
    failsafe = cols["mode"] == Mode.FAILSAFE
    detected = flight_t[failsafe & (flight_t >= start)]
    # cycles come at the sample rate or the watchdog's: weigh each by its flight time
    durations = np.diff(flight_t, append=flight_t[-1]) if flight_t.size else flight_t
    return {"fault_start_s": start, "worst_pitch_error_rad": worst,
            "time_to_detect_s": float(detected[0] - start) if detected.size else None,
            "time_in_failsafe_s": float(durations[failsafe].sum())}


def judge(scenario: Scenario, results: dict[str, Any], errors: list[str]) -> tuple[list[dict[str, Any]], bool]:
    """The acceptance verdicts of a run and whether it passed.

    Parameters
    ----------
    scenario : Scenario
        Its ``[acceptance]`` criteria.
    results : dict
        The run's figures (:func:`score_run`; empty when nothing could be scored).
    errors : list of str
        What went wrong running it; any error fails the run.

    Returns
    -------
    acceptance : list of dict
        ``{"criterion", "limit", "measured", "pass"}`` per criterion set.
    passed : bool
        No run error and every criterion holds.
    """
    acceptance = evaluate_acceptance(scenario.acceptance, results)
    return acceptance, not errors and all(c["pass"] for c in acceptance)


# ---------------------------------------------------------------------------------- verdict
def _fmt(value: Any, fmt: str = ".3g", unit: str = "") -> str:
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "NO"
    if isinstance(value, float):
        if not math.isfinite(value):
            return "inf"
        return f"{value:{fmt}}{unit}"
    return f"{value}{unit}"


def _fmt_pcts(d: dict | None) -> str:
    if not d:
        return "-"
    return f"{d['p50']:.3f} / {d['p99']:.3f} / {d['max']:.3f} ms"


def format_verdict(summary: dict[str, Any]) -> str:
    """The verdict table: figures, their criteria and PASS/FAIL.

    Parameters
    ----------
    summary : dict
        A run's summary (what ``hil run`` writes to summary.json).

    Returns
    -------
    str
        The table, one line per figure and criterion, then events, errors and the verdict.
    """
    sc = summary["scenario"]
    res = summary["results"]
    checks = {c["criterion"]: c for c in summary["acceptance"]}
    rows = [
        ("settling time", _fmt(res.get("settling_time_s"), ".2f", " s"), ("settling_time_s_max",)),
        ("overshoot", _fmt(res.get("overshoot_pct"), ".2f", " %"), ("overshoot_pct_max",)),
        ("vibration index", _fmt(res.get("vibration_index"), ".3e", " rad/s"),
         ("vibration_index_max", "vibration_index_min")),
        ("stable", _fmt(res.get("stable")), ("must_be_stable", "must_be_unstable")),
        ("final error", _fmt(res.get("final_error_rad"), ".2e", " rad"), ("final_error_rad_max",)),
        ("fin limit hits (cycles)", _fmt(res.get("fin_limit_hits")), ("fin_limit_hits_max",)),
        ("cycles (flight software)", _fmt(res.get("cycles")), ()),
        ("missed cycles", _fmt(res.get("missed_cycles")), ("missed_cycles_max",)),
        ("cycle slips", _fmt(res.get("cycle_slips")), ("cycle_slips_max",)),
        ("watchdog releases", _fmt(res.get("watchdog_releases")), ()),
        ("failsafe entries", _fmt(res.get("failsafe_entries")), ("failsafe_entries_min", "failsafe_entries_max")),
        ("final mode", _fmt(res.get("final_mode")), ("final_mode",)),
        ("bus health, worst", _fmt(res.get("bus_worst_status")), ("bus_worst_status",)),
        ("foreign gyro samples used", _fmt(res.get("foreign_samples_used")), ("foreign_samples_used_max",)),
        ("worst pitch error from fault", _fmt(res.get("worst_pitch_error_rad"), ".3g", " rad"),
         ("pitch_error_rad_max",)),
        ("time to detect", _fmt(res.get("time_to_detect_s"), ".3g", " s"), ("time_to_detect_s_max",)),
        ("actuator monitor reports", _fmt(res.get("actuator_reports")), ("actuator_reports_min",)),
        ("faulty samples used after detection", _fmt(res.get("faulty_samples_used_after_detect")),
         ("faulty_samples_used_after_detect_max",)),
        ("time in failsafe", _fmt(res.get("time_in_failsafe_s"), ".3g", " s"), ()),
        ("gyro->fin latency p50/p99/max", _fmt_pcts(res.get("latency_ms")), ("latency_p99_ms_max",)),
        ("sim round trip p50/p99/max", _fmt_pcts(res.get("sim_round_trip_ms")), ()),
        ("real-time factor", _fmt(res.get("real_time_factor"), ".1f", " x"), ()),
    ]
    head = f"{'figure':32s}{'value':32s}{'criterion':26s}verdict"
    lines = [f"hil run {sc['name']}: {sc['law']}, {sc['dispersion_case']}, {sc['time_mode']}, "
             f"{summary['results'].get('sim_time_s', 0):.1f} s simulated"
             + (f" — {sc['description']}" if sc.get("description") else ""),
             f"bus: {summary['bus']}", head, "-" * len(head)]
    for label, value, names in rows:
        crit = [checks[n] for n in names if n in checks]
        if not crit:
            lines.append(f"{label:32s}{value:32s}")
        for c in crit:
            text = _criterion_text(c)
            lines.append(f"{label:32s}{value:32s}{text:26s}{'PASS' if c['pass'] else 'FAIL'}")
    if res.get("flight_log_digest"):
        lines.append(f"{'flight-log digest':32s}{res['flight_log_digest'][:16]}...")
    for t_s, text in res.get("events", []):
        lines.append(f"simulator at t = {t_s:.2f} s: {text}")
    ref = res.get("reference")
    if ref and ref["source"] == "flight_log":
        step = ref["scored_step"]
        lines.append(f"reference: not the schedule's from t = {ref['differs_from_s']:.2f} s (set from the ground); "
                     + ("scored against the flight log's last step" + (
                         f", {step[1]:g} -> {step[1] + step[2]:g} rad at t = {step[0]:.2f} s" if step else "")))
    load = summary.get("load")
    if load and load.get("started_at_sim_s") is not None:
        lines.append(f"load from t = {load['started_at_sim_s']:.1f} s: {' '.join(load['command'])} "
                     f"(exit status {load['status']})")
    for err in summary["errors"]:
        lines.append(f"ERROR: {err}")
    n_fail = sum(not c["pass"] for c in summary["acceptance"])
    verdict = "PASS" if summary["passed"] else "FAIL"
    lines.append(f"verdict: {verdict} ({len(summary['acceptance']) - n_fail}/{len(summary['acceptance'])} "
                 f"criteria{', run errors' if summary['errors'] else ''}); results in {summary['out_dir']}")
    return "\n".join(lines)


def _criterion_text(c: dict[str, Any]) -> str:
    name, limit = c["criterion"], c["limit"]
    if name == "must_be_stable":
        return "must be stable"
    if name == "must_be_unstable":
        return "must lose stability"
    if name in ("final_mode", "bus_worst_status"):
        return f"== {limit}"
    op = "<=" if name.endswith("_max") else ">="
    return f"{op} {limit:g}" if isinstance(limit, (int, float)) else f"{op} {limit}"
