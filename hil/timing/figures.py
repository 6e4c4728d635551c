"""The figures of one window, cut by CLOCK_MONOTONIC from the files the measurements wrote.

The floor's samples, cyclictest's JSON, the wall-clock flight log and summary,
the realtime flight log and the simulator's trace, the lockstep summary: each
read into per-cycle arrays (ns) and counts, what could not be read named in
``errors``. No processes, no clocks (`hil.timing.measure` ran them).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from flightsw.app.flight_log import read_flight_log
from hil.timing.commands import PERIOD_S
from hil.timing.criteria import percentiles_us

__all__ = ["stall_events", "read_cyclictest", "window_figures"]


def stall_events(late_ns, skipped, threshold_ns: int) -> int:
    """Stalls of a loop on an absolute grid: releases later than ``threshold_ns``, plus releases
    with points skipped before them that do not just follow such a late one (one stall, once).

    Parameters
    ----------
    late_ns : array_like
        Each release's lateness (the wall clock's period error), ns.
    skipped : array_like
        Release points skipped before each release.
    threshold_ns : int

    Returns
    -------
    int
    """
    import numpy as np

    late = np.asarray(late_ns) > threshold_ns
    skip = np.asarray(skipped) > 0
    after_late = np.concatenate([[False], late[:-1]]) if late.size else late
    return int(late.sum() + (skip & ~late & ~after_late).sum())


def read_cyclictest(path: Path) -> dict[str, Any]:
    """cyclictest's JSON: its cycles, max and the histogram's percentiles (µs).

    Parameters
    ----------
    path : Path

    Returns
    -------
    dict
        ``cycles``, ``max_us``, ``p50_us``, ``p99_us``, ``p999_us``, ``stalls`` (wake-ups
        later than a quarter period) and ``histogram_us`` ({latency: count}).
    """
    import numpy as np

    data = json.loads(path.read_text())
    thread = data["thread"]["0"]
    hist = {int(k): int(v) for k, v in thread.get("histogram", {}).items()}
    cycles = int(thread["cycles"])
    overflow = max(0, cycles - sum(hist.values()))  # beyond the histogram's 10 ms
    values = np.repeat(np.array(list(hist), dtype=float), list(hist.values())) if hist else np.zeros(0)
    values = np.concatenate([values, np.full(overflow, float(thread["max"]))])
    pct = np.percentile(values, [50, 99, 99.9]) if values.size else [0.0, 0.0, 0.0]
    quarter_us = PERIOD_S * 1e6 / 4
    return {"cycles": cycles, "max_us": float(thread["max"]), "p50_us": float(pct[0]), "p99_us": float(pct[1]),
            "p999_us": float(pct[2]), "stalls": int(np.count_nonzero(values > quarter_us)),
            "histogram_us": hist}


def _in(times_ns, window: tuple[int, int]):
    return (times_ns >= window[0]) & (times_ns < window[1])


def window_figures(m: dict[str, Any], phase: str) -> dict[str, Any]:
    """The figures and per-cycle arrays of one window, cut from the files of `run_measurements`.

    Parameters
    ----------
    m : dict
        `hil.timing.measure.run_measurements`' result.
    phase : str

    Returns
    -------
    dict
        ``floor`` (as flightsw.timing.sleep_floor prints it, over the window), ``cyclictest``,
        ``wall``, ``realtime``, ``lockstep`` and per-cycle arrays (ns): ``period_error_ns``,
        ``release_s``, ``exec_ns``, ``latency_ns``, ``round_trip_ns``, ``floor_samples_ns``;
        ``errors``: what could not be read.
    """
    d: Path = m["dir"]
    win = m["windows"][phase]
    window_s = (win[1] - win[0]) / 1e9
    errors: list[str] = []
    r: dict[str, Any] = {"phase": phase, "window_s": window_s, "errors": errors,
                         "load": m["load"] if phase == "stress" else None}
    try:
        _floor_figures(d, win, r)
    except (OSError, ValueError, KeyError) as exc:
        errors.append(f"floor: no result ({exc})")
    ct = d / f"cyclictest_{phase}.json"
    if ct.is_file():
        try:
            r["cyclictest"] = read_cyclictest(ct)
        except (OSError, ValueError, KeyError) as exc:
            errors.append(f"cyclictest: unreadable result ({exc})")
    try:
        _wall_figures(d, win, r)
    except (OSError, ValueError, KeyError) as exc:
        errors.append(f"flightsw --clock wall: no result ({exc})")
    if m["target"]:
        return r
    try:
        _realtime_figures(d, win, r)
    except (OSError, ValueError, KeyError) as exc:
        errors.append(f"hil run realtime_nominal: no result ({exc})")
    if phase in m.get("lockstep_phases", ()):
        try:
            ls = json.loads((d / f"lockstep_{phase}" / "summary.json").read_text())
            r["lockstep"] = {"real_time_factor": float(ls["results"]["real_time_factor"]),
                             "cycles": int(ls["results"]["flightsw"]["cycles"])}
        except (OSError, ValueError, KeyError, TypeError) as exc:
            errors.append(f"hil run nominal (lockstep): no result ({exc})")
    return r


def _floor_figures(d: Path, win: tuple[int, int], r: dict[str, Any]) -> None:
    """The bare loop's samples in the window: ``r["floor_samples_ns"]`` and ``r["floor"]``."""
    import numpy as np

    quarter_ns, half_ns = round(PERIOD_S * 1e9 / 4), round(PERIOD_S * 1e9 / 2)
    policy = json.loads((d / "floor.json").read_text())["policy"]
    rows = np.fromfile(d / "floor_samples.bin", dtype="<i8").reshape(-1, 3)  # release_ns, error_ns, skipped
    rows = rows[_in(rows[:, 0], win)]
    err, skipped = rows[:, 1], rows[:, 2]
    p = percentiles_us(err)
    r["floor_samples_ns"] = err
    r["floor"] = {"cycles": int(err.size), "slips": int(skipped.sum() + (err > half_ns).sum()),
                  "stalls": int(skipped.sum() + (err > quarter_ns).sum()),
                  "stall_events": stall_events(err, skipped, quarter_ns), "p50_us": p["p50"],
                  "p99_us": p["p99"], "p999_us": p["p999"], "max_us": p["max"], "policy": policy}


def _wall_figures(d: Path, win: tuple[int, int], r: dict[str, Any]) -> None:
    """The wall-clock executive's cycles in the window (its flight log), its control group's
    execution time over the whole run (its summary) and whether SCHED_FIFO was refused."""
    import numpy as np

    half_ns = round(PERIOD_S * 1e9 / 2)
    _, cols = read_flight_log(d / "wall_flight.log")
    sel = _in(cols["release_ns"], win)
    cycle = cols["cycle"][sel]
    pe = cols["period_error_ns"][sel]
    gaps = np.concatenate([[0], np.clip(np.diff(cycle) - 1, 0, None)]) if cycle.size else np.zeros(0)
    skipped = int(gaps.sum())
    r["period_error_ns"] = pe
    r["release_s"] = (cols["release_ns"][sel] - win[0]) / 1e9
    exec_ns = cols["prev_exec_ns"][sel]
    r["exec_ns"] = exec_ns[exec_ns > 0]
    group = json.loads((d / "wall_summary.json").read_text())["executive"]["groups"]["control"]
    r["group_exec_us"] = {k: group["exec_us"][k] for k in ("count", "p50", "p99", "p999", "max")}
    stderr = (d / "wall.stderr.txt").read_text(errors="replace")
    r["wall"] = {"cycles": int(sel.sum()), "cycle_slips": skipped + int((pe > half_ns).sum()),
                 "slip_events": stall_events(pe, gaps, half_ns),
                 "release_points": round(r["window_s"] / PERIOD_S),
                 "sched_fifo_refused": any("SCHED_FIFO" in line and "refused" in line
                                           for line in stderr.splitlines())}


def _realtime_figures(d: Path, win: tuple[int, int], r: dict[str, Any]) -> None:
    """The realtime flight's gyro frame -> FIN_CMD latency (its flight log) and the simulator's
    round trip per sample (its trace), in the window."""
    import numpy as np

    _, cols = read_flight_log(d / "realtime" / "flight.log")
    sel = _in(cols["release_ns"], win)
    lat = cols["latency_ns"][sel]
    r["latency_ns"] = lat[lat >= 0]
    trace = np.load(d / "realtime" / "sim_trace.npz")
    sent = trace["sample_sent_ns"]
    answered = trace["sample_answered"].astype(bool) & _in(sent, win)
    r["round_trip_ns"] = trace["sample_answer_rx_ns"][answered] - sent[answered]
    r["realtime"] = {"samples_sent": int(_in(sent, win).sum()), "answered": int(answered.sum())}
