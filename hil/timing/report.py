"""The timing suite's reports: JUnit XML, JSON and a Markdown summary, in one directory.

* ``junit.xml``: one testcase per criterion (classname ``timing.<phase>``), its
  figures in ``<properties>`` and its verdict line in ``<system-out>``; a
  failed criterion has a ``<failure>``.
* ``timing.json``: everything the suite measured and judged.
* ``summary.md``: the verdict, the criteria and the figures table (a CI job summary).

The PNG plots beside them are `hil.timing.plots`'.
"""

from __future__ import annotations

import json
import math
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any

from hil.timing.criteria import Criterion

__all__ = ["junit_xml", "markdown_summary", "write_reports"]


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
        `hil.timing.figures.window_figures` results.
    plots : list of str, optional
        The plots, written already (`hil.timing.plots.write_plots`); default: write them here.

    Returns
    -------
    list of str
        File names written.
    """
    if plots is None:
        from hil.timing.plots import write_plots

        plots = write_plots(out_dir, phases, {(c.name, c.phase): c.limit for c in criteria})
    files = plots
    files = ["junit.xml", "timing.json", "summary.md", *files]
    report["files"] = files
    (out_dir / "junit.xml").write_text(junit_xml(criteria, report["wall_s"], report["errors"]))
    (out_dir / "summary.md").write_text(markdown_summary(report))
    (out_dir / "timing.json").write_text(json.dumps(_json_safe(report), indent=1, default=str))
    return files
