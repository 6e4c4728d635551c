"""The timing suite's reports: JUnit XML, JSON, a Markdown summary and PNG plots, in one directory.

* ``junit.xml``: one testcase per criterion (classname ``timing.<phase>``), its
  figures in ``<properties>`` and its verdict line in ``<system-out>``; a
  failed criterion has a ``<failure>``.
* ``timing.json``: everything the suite measured and judged.
* ``summary.md``: the verdict, the criteria and the figures table (a CI job summary).
* ``period_error.png``, ``exec_time.png``, ``latency.png``: histograms and
  tail distributions (1 - CDF) of each phase, the floor overlaid;
  ``period_error_series.png``: the period error over the window, outliers marked.
"""

from __future__ import annotations

import json
import math
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any

from hil.timing_criteria import Criterion

__all__ = ["import_pyplot", "junit_xml", "markdown_summary", "write_reports", "write_plots"]

_COLOURS = {"quiet": "tab:blue", "stress": "tab:red"}


def _json_safe(value: Any) -> Any:
    """inf/nan to None for strict JSON consumers, recursively (hil.metrics.json_safe's rule; that
    module imports scipy.signal, 2 s of the suite's wall time)."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    return value


def junit_xml(criteria: list[Criterion], wall_s: float, errors: list[str]) -> str:
    """JUnit XML with one testcase per criterion (and one erroring testcase per run error).

    Parameters
    ----------
    criteria : list of Criterion
    wall_s : float
        The suite's wall time, s.
    errors : list of str
        Measurements that could not run.

    Returns
    -------
    str
        The XML document.
    """
    failures = sum(not c.passed for c in criteria)
    suite = ET.Element("testsuite", name="hil timing", tests=str(len(criteria) + len(errors)),
                       failures=str(failures), errors=str(len(errors)), time=f"{wall_s:.3f}")
    for c in criteria:
        case = ET.SubElement(suite, "testcase", classname=f"timing.{c.phase}", name=c.name, time="0")
        props = ET.SubElement(case, "properties")
        for key, value in [("value", c.value), ("limit", c.limit), ("unit", c.unit), ("rule", c.rule),
                           *sorted(c.figures.items())]:
            ET.SubElement(props, "property", name=str(key), value=str(value))
        if not c.passed:
            ET.SubElement(case, "failure", message=c.line(), type="TimingCriterion").text = c.line()
        ET.SubElement(case, "system-out").text = c.line() + "\n" + json.dumps(c.figures, default=str)
    for i, e in enumerate(errors):
        case = ET.SubElement(suite, "testcase", classname="timing.run", name=f"measurement_{i}", time="0")
        ET.SubElement(case, "error", message=e, type="CouldNotRun").text = e
    ET.indent(suite)
    return '<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(suite, encoding="unicode") + "\n"


def _pct(figs: dict[str, Any], key: str) -> str:
    p = figs.get(key)
    if not p:
        return "-"
    return f"{p['p50']:.0f} / {p['p99']:.0f} / {p['p999']:.0f} / {p['max']:.0f} ({p['count']})"


def markdown_summary(report: dict[str, Any]) -> str:
    """The CI job summary: verdict, criteria table, figures table.

    Parameters
    ----------
    report : dict
        What timing.json holds.

    Returns
    -------
    str
        Markdown.
    """
    lines = [f"## Timing qualification: **{report['verdict']}**", ""]
    fifo = "granted" if report["sched_fifo_granted"] else "NOT granted (figures are SCHED_OTHER; reported, not failed)"
    lines += [f"- SCHED_FIFO: {fifo}; flight software and cyclictest (priority {report.get('priority', '-')}), "
              f"floor (priority {report.get('floor_priority')}) on CPU {report['cpu']}; window "
              f"{report['window_s']:g} s per phase; suite wall time {report['wall_s']:.0f} s",
              f"- cyclictest: {report['cyclictest'] or 'not installed'}; stress-ng: "
              f"{report['stress_ng'] or 'not installed (own hogs)'}"]
    if report.get("regression"):
        lines.append(f"- injected regression: `{report['regression']}` (the suite must FAIL)")
    if report.get("target"):
        lines.append(f"- target form: no simulator; config {report.get('config') or 'the shipped flight.toml'}, "
                     f"bus {report.get('bus', '-')}")
    if report.get("breakdown_s"):
        lines.append("- wall time: " + ", ".join(f"{k} {v:.1f} s" for k, v in report["breakdown_s"].items()))
    lines += ["", "| phase | criterion | value | limit | rule | verdict |", "|---|---|---|---|---|---|"]
    for c in report["criteria"]:
        lines.append(f"| {c['phase']} | {c['name']} | {c['value']:.1f} {c['unit']} | {c['limit']:.1f} {c['unit']} "
                     f"| {c['rule']} | {'PASS' if c['passed'] else '**FAIL**'} |")
    lines += ["", "Figures, µs: p50 / p99 / p99.9 / max (count)", "",
              "| phase | period error | floor (bare loop) | cyclictest | exec time | latency | round trip "
              "| lockstep RTF |", "|---|---|---|---|---|---|---|---|"]
    for phase, f in report["phases"].items():
        fl = f.get("floor") or {}
        floor = (f"{fl.get('p50_us', 0):.0f} / {fl.get('p99_us', 0):.0f} / {fl.get('p999_us', 0):.0f} / "
                 f"{fl.get('max_us', 0):.0f} ({fl.get('cycles', 0)}, {fl.get('stalls', 0)} stalls)") if fl else "-"
        ct = f.get("cyclictest")
        cyc = (f"{ct['p50_us']:.0f} / {ct['p99_us']:.0f} / {ct['p999_us']:.0f} / {ct['max_us']:.0f} "
               f"({ct['cycles']})") if ct else "-"
        rtf = f"{f['lockstep']['real_time_factor']:.1f} x" if "lockstep" in f else "-"
        lines.append(f"| {phase} | {_pct(f, 'period_error_us')} | {floor} | {cyc} | {_pct(f, 'exec_us')} | "
                     f"{_pct(f, 'latency_us')} | {_pct(f, 'round_trip_us')} | {rtf} |")
    group = report.get("control_group_exec_us")
    if group:
        lines += ["", f"Control group execution (the executive, whole wall-clock run), µs: p50 {group['p50']:.0f}, "
                      f"p99 {group['p99']:.0f}, p99.9 {group['p999']:.0f}, max {group['max']:.0f} "
                      f"({group['count']} cycles)"]
    if report["errors"]:
        lines += ["", "Could not run:", *[f"- {e}" for e in report["errors"]]]
    return "\n".join(lines) + "\n"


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
        `hil.timing_suite.run_phase` results (per-cycle arrays included).
    limits : dict
        (criterion name, phase) -> limit, µs, drawn as vertical lines.

    Returns
    -------
    list of str
        The files written.
    """
    plt = import_pyplot()
    import numpy as np

    jobs: list[tuple[str, Any]] = []
    specs = [("period_error.png", "period error of the executive (wall clock)", "period_error_ns",
              "period_error_p99", True),
             ("exec_time.png", "control group execution time", "exec_ns", "exec_time_p99", True),
             ("latency.png", "gyro frame -> FIN_CMD latency (gyro clock, real time)", "latency_ns",
              "latency_p99", True)]

    def distribution(name: str, title: str, key: str, crit: str, with_floor: bool) -> None:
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

    for spec in specs:
        if any(spec[2] in r for r in phases):
            jobs.append((spec[0], lambda spec=spec: distribution(*spec)))
    series = [r for r in phases if "period_error_ns" in r]

    def time_series() -> None:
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

    if series:
        jobs.append(("period_error_series.png", time_series))
    for _, job in jobs:  # (forking half of them to the other CPU saved nothing measurable here)
        job()
    return [name for name, _ in jobs]


def write_reports(out_dir: Path, report: dict[str, Any], criteria: list[Criterion],
                  phases: list[dict[str, Any]], plots: list[str] | None = None) -> list[str]:
    """Write junit.xml, timing.json, summary.md and the plots into ``out_dir``.

    Parameters
    ----------
    out_dir : Path
    report : dict
        The suite's report (becomes timing.json).
    criteria : list of Criterion
    phases : list of dict
        `hil.timing_suite.window_figures` results.
    plots : list of str, optional
        The plots, written already (`write_plots`); default: write them here.

    Returns
    -------
    list of str
        File names written.
    """
    limits = {(c.name, c.phase): c.limit for c in criteria}
    files = write_plots(out_dir, phases, limits) if plots is None else plots
    files = ["junit.xml", "timing.json", "summary.md", *files]
    report["files"] = files
    (out_dir / "junit.xml").write_text(junit_xml(criteria, report["wall_s"], report["errors"]))
    (out_dir / "summary.md").write_text(markdown_summary(report))
    (out_dir / "timing.json").write_text(json.dumps(_json_safe(report), indent=1, default=str))
    return files
