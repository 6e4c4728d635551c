"""The timing suite's PNG plots (matplotlib, Agg), beside its reports.

* ``period_error.png``, ``exec_time.png``, ``latency.png``: histograms and
  tail distributions (1 - CDF) of each phase, the floor overlaid, the
  criterion's p99 limit dotted;
* ``period_error_series.png``: the period error over the window, outliers marked.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

__all__ = ["import_pyplot", "write_plots"]

_COLOURS = {"quiet": "tab:blue", "stress": "tab:red"}
#: (file, title, per-cycle key of the window's figures, criterion whose limit is drawn, floor overlaid)
_DISTRIBUTIONS = (
    ("period_error.png", "period error of the executive (wall clock)", "period_error_ns", "period_error_p99", True),
    ("exec_time.png", "control group execution time", "exec_ns", "exec_time_p99", True),
    ("latency.png", "gyro frame -> FIN_CMD latency (gyro clock, real time)", "latency_ns", "latency_p99", True),
)


def import_pyplot():
    """matplotlib.pyplot on the Agg backend (the suite imports it in a thread during its last window).

    Returns
    -------
    module
        ``matplotlib.pyplot``.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _dist(ax_hist, ax_tail, values_us, label: str, colour: str, dashed: bool = False) -> None:
    import numpy as np

    v = np.sort(np.asarray(values_us, dtype=float))
    if v.size == 0:
        return
    style = "--" if dashed else "-"
    lo, hi = max(v.min(), 1.0), max(v.max(), 2.0)
    bins = np.logspace(np.log10(lo), np.log10(hi * 1.01), 60)
    counts, edges = np.histogram(np.clip(v, lo, None), bins=bins)
    ax_hist.stairs(counts, edges, linestyle=style, color=colour, label=label)
    tail = 1.0 - np.arange(v.size) / v.size
    # The tail on a log scale: every point of the last 1000, log-spaced ranks before (the
    # same curve at this resolution, a tenth of the points to draw).
    keep = np.unique(np.concatenate([np.geomspace(1, v.size, 300).astype(int) - 1,
                                     np.arange(max(0, v.size - 1000), v.size)]))
    ax_tail.step(np.clip(v[keep], lo, None), tail[keep], where="post", linestyle=style, color=colour, label=label)


def write_plots(out_dir: Path, phases: list[dict[str, Any]], limits: dict[tuple[str, str], float]) -> list[str]:
    """The PNG plots (matplotlib, Agg).

    Parameters
    ----------
    out_dir : Path
    phases : list of dict
        `hil.timing.figures.window_figures` results (per-cycle arrays included).
    limits : dict
        (criterion name, phase) -> limit, µs, drawn as vertical lines.

    Returns
    -------
    list of str
        The files written.
    """
    plt = import_pyplot()
    jobs: list[tuple[str, Any]] = []
    for spec in _DISTRIBUTIONS:
        if any(spec[2] in r for r in phases):
            jobs.append((spec[0], lambda spec=spec: _distribution(plt, out_dir, phases, limits, *spec)))
    series = [r for r in phases if "period_error_ns" in r]
    if series:
        jobs.append(("period_error_series.png", lambda: _time_series(plt, out_dir, series)))
    for _, job in jobs:  # (forking half of them to the other CPU saved nothing measurable here)
        job()
    return [name for name, _ in jobs]


def _distribution(plt, out_dir: Path, phases: list[dict[str, Any]], limits: dict[tuple[str, str], float],
                  name: str, title: str, key: str, crit: str, with_floor: bool) -> None:
    """One distribution plot: histogram and tail of ``key`` per phase, the floor dashed, limits dotted."""
    import numpy as np

    fig, (ax_h, ax_t) = plt.subplots(1, 2, figsize=(12, 4.5))
    for r in phases:
        c = _COLOURS.get(r["phase"], "k")
        if key in r:
            _dist(ax_h, ax_t, np.asarray(r[key]) / 1e3, f"flight software, {r['phase']}", c)
        if with_floor and r.get("floor_samples_ns") is not None and len(r["floor_samples_ns"]):
            _dist(ax_h, ax_t, np.asarray(r["floor_samples_ns"]) / 1e3, f"floor: bare loop, {r['phase']}", c,
                  dashed=True)
        if (crit, r["phase"]) in limits:
            for ax in (ax_h, ax_t):
                ax.axvline(limits[(crit, r["phase"])], color=c, linestyle=":", linewidth=1)
    for ax in (ax_h, ax_t):
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.minorticks_off()  # hundreds of minor tick artists: most of the drawing time
        ax.set_xlabel("µs (dotted: the criterion's p99 limit)")
        ax.grid(True, alpha=0.3)
    ax_h.set_ylabel("cycles")
    ax_t.set_ylabel("fraction above (1 - CDF)")
    if ax_t.get_legend_handles_labels()[0]:
        ax_t.legend(fontsize=8)
    fig.suptitle(title)
    fig.subplots_adjust(left=0.06, right=0.98, bottom=0.12, top=0.9, wspace=0.18)  # not tight_layout: a draw
    fig.savefig(out_dir / name, dpi=90)
    plt.close(fig)


def _time_series(plt, out_dir: Path, series: list[dict[str, Any]]) -> None:
    """The period error over each window, one panel per phase, the points above its p99 marked."""
    import numpy as np

    fig, axes = plt.subplots(len(series), 1, figsize=(12, 3.2 * len(series)), squeeze=False)
    for ax, r in zip(axes[:, 0], series):
        t, e = np.asarray(r["release_s"]), np.asarray(r["period_error_ns"]) / 1e3
        ax.plot(t, e, ",", color=_COLOURS.get(r["phase"], "k"))
        thr = float(np.percentile(e, 99)) if e.size else 0.0
        out = e > thr
        ax.plot(t[out], e[out], "x", color="k", markersize=4, label=f"above p99 ({thr:.0f} µs): {out.sum()}")
        ax.set_yscale("symlog", linthresh=100.0)
        ax.minorticks_off()
        ax.set_ylabel("period error, µs")
        ax.set_title(f"{r['phase']}: period error over the window")
        ax.legend(fontsize=8, loc="upper right")
        ax.grid(True, alpha=0.3)
    axes[-1, 0].set_xlabel("s since the first release")
    fig.subplots_adjust(left=0.07, right=0.98, bottom=0.1, top=0.93, hspace=0.35)
    fig.savefig(out_dir / "period_error_series.png", dpi=90)
    plt.close(fig)
