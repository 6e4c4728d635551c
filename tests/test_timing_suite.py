"""hil timing: the criteria on synthetic distributions, the reports, and two short real runs.

The real runs are judged on what a host stall cannot change: the report files
and their structure, and that an injected regression (every control cycle
4 ms long) FAILs. A PASS on a quiet host is the suite's own business (CI runs
``hil timing --quick``), never asserted here.
"""

from __future__ import annotations

import json
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

from hil.timing.criteria import (
    EXEC_P99_BUDGET_US,
    PERIOD_P99_BUDGET_US,
    judge_cycles,
    judge_exec_time,
    judge_latency,
    judge_lockstep_rtf,
    judge_period_error,
    judge_round_trip,
    judge_slips,
    percentiles_us,
)
from hil.timing.report import junit_xml, markdown_summary

REPO = Path(__file__).resolve().parents[1]
RNG = np.random.default_rng(12)
FILES = ("junit.xml", "timing.json", "summary.md", "period_error.png", "exec_time.png",
         "period_error_series.png")


def _lognormal_us(median_us: float, n: int = 6000) -> np.ndarray:
    return RNG.lognormal(np.log(median_us * 1e3), 0.5, n)  # ns


def test_percentiles_of_a_known_sample():
    p = percentiles_us(np.arange(1, 10001) * 1000)  # 1..10000 us
    assert p["count"] == 10000 and p["max"] == 10000.0
    assert p["p50"] == pytest.approx(5000.5) and p["p99"] == pytest.approx(9900.01, rel=1e-4)
    assert percentiles_us([])["count"] == 0


def test_period_error_is_judged_relative_to_the_floor():
    """The same software figure passes next to a loaded host's floor and fails next to a quiet one's."""
    software = percentiles_us(_lognormal_us(300))["p99"]
    quiet_floor = percentiles_us(_lognormal_us(20))["p99"]
    loaded_floor = percentiles_us(_lognormal_us(600))["p99"]
    assert judge_period_error("stress", software, loaded_floor).passed
    assert not judge_period_error("quiet", 2 * quiet_floor + PERIOD_P99_BUDGET_US + 1.0, quiet_floor).passed
    c = judge_period_error("quiet", 100.0, 50.0, factor=2.0, budget_us=500.0)
    assert c.passed and c.limit == 600.0 and c.figures["floor_p99_us"] == 50.0


def test_slips_may_not_exceed_the_floors_stalls():
    assert judge_slips("quiet", 0, 0).passed
    assert judge_slips("stress", 3, 3).passed
    assert not judge_slips("quiet", 1, 0).passed


def test_exec_latency_round_trip_budgets_follow_the_floor():
    normal = percentiles_us(_lognormal_us(150))["p99"]
    slow = percentiles_us(_lognormal_us(4150))["p99"]  # the slow-control regression's 4 ms
    assert judge_exec_time("quiet", normal, 30.0).passed
    assert not judge_exec_time("stress", slow, 500.0).passed
    assert judge_exec_time("q", EXEC_P99_BUDGET_US + 99.0, 100.0).passed
    assert not judge_latency("q", 1200.0, 100.0).passed and judge_latency("q", 1050.0, 100.0).passed
    assert judge_round_trip("q", 2150.0, 100.0).passed and not judge_round_trip("q", 2250.0, 100.0).passed


def test_lockstep_and_cycle_counts():
    assert judge_lockstep_rtf("quiet", 12.0).passed and not judge_lockstep_rtf("quiet", 0.8).passed
    assert judge_cycles("wall_cycles", "quiet", 5000, 5050).passed
    assert not judge_cycles("wall_cycles", "quiet", 4000, 5050).passed


def test_junit_has_one_testcase_per_criterion_with_figures():
    crits = [judge_period_error("quiet", 10.0, 50.0), judge_slips("quiet", 2, 0),
             judge_exec_time("stress", 300.0, 80.0)]
    root = ET.fromstring(junit_xml(crits, 12.5, ["stress: floor: no result"]))
    cases = root.findall("testcase")
    assert root.get("tests") == "4" and root.get("failures") == "1" and root.get("errors") == "1"
    assert [c.get("name") for c in cases[:3]] == ["period_error_p99", "cycle_slips", "exec_time_p99"]
    assert cases[1].find("failure") is not None and cases[0].find("failure") is None
    props = {p.get("name"): p.get("value") for p in cases[2].find("properties")}
    assert props["exec_p99_us"] == "300.0" and props["floor_p99_us"] == "80.0"
    assert "exec_time_p99" in cases[2].find("system-out").text
    assert cases[3].find("error") is not None


def test_markdown_summary_tables():
    crits = [judge_slips("quiet", 0, 0)]
    report = {"verdict": "PASS", "sched_fifo_granted": False, "cpu": 1, "window_s": 5.0, "wall_s": 20.0,
              "cyclictest": None, "stress_ng": None, "errors": [], "criteria": [c.to_dict() for c in crits],
              "phases": {"quiet": {"floor": {"p50_us": 1, "p99_us": 2, "p999_us": 3, "max_us": 4, "cycles": 5,
                                             "stalls": 0}}}}
    md = markdown_summary(report)
    assert "**PASS**" in md and "NOT granted" in md and "| quiet | cycle_slips |" in md


def _hil_timing(out: Path, *extra: str) -> tuple[subprocess.CompletedProcess, dict]:
    proc = subprocess.run([sys.executable, "-m", "hil", "timing", "--duration", "2", "--out", str(out), *extra],
                          cwd=REPO, capture_output=True, text=True, timeout=180)
    report = json.loads((out / "timing.json").read_text()) if (out / "timing.json").is_file() else {}
    return proc, report


def test_a_short_real_run_writes_every_report(tmp_path):
    """Both phases (stress-ng or the hogs beside it), a 2 s window each: every report file."""
    proc, report = _hil_timing(tmp_path / "t")
    assert proc.returncode in (0, 1), proc.stderr[-2000:]
    for name in (*FILES, "latency.png"):
        assert (tmp_path / "t" / name).stat().st_size > 0, name
    names = {(c["phase"], c["name"]) for c in report["criteria"]}
    for phase in ("quiet", "stress"):
        for name in ("period_error_p99", "cycle_slips", "exec_time_p99", "latency_p99", "round_trip_p99",
                     "lockstep_rtf"):
            assert (phase, name) in names
    cases = ET.parse(tmp_path / "t" / "junit.xml").getroot().findall("testcase")
    assert len(cases) == len(report["criteria"])
    assert report["phases"]["quiet"]["wall"]["cycles"] >= 150  # a 2 s window at 100 Hz


def test_the_injected_slow_control_regression_fails(tmp_path):
    """--inject-regression slow-control: every control cycle 4 ms longer -> the group exec time FAILs, exit 1.

    The target form (no simulator) and the quiet phase keep it short."""
    proc, report = _hil_timing(tmp_path / "r", "--target", "--load", "none", "--inject-regression",
                               "slow-control")
    assert proc.returncode == 1, proc.stderr[-2000:]
    assert report["verdict"] == "FAIL" and report["regression"] == "slow-control"
    failed = {c["name"] for c in report["criteria"] if not c["passed"]}
    assert "group_exec_p99" in failed
    assert report["control_group_exec_us"]["p99"] > 4000.0
    root = ET.parse(tmp_path / "r" / "junit.xml").getroot()
    assert root.find("testcase[@name='group_exec_p99']/failure") is not None


@pytest.mark.parametrize("after_s", [0.0, 5.0])
def test_the_stall_knob_is_wired_only_when_set(after_s):
    """[debug].stall_control_after_s = 0 (the default) adds no task to the control group: the
    fault injection costs a flight without it nothing per cycle."""
    from flightsw.app.config import load_flight
    from flightsw.app.debug_stall import ControlStall
    from flightsw.app.topology import build_flight_software

    cfg = load_flight(overrides={"bus": {"interface": "virtual", "channel": f"stallknob{after_s:g}"},
                                 "log": {"path": ""}, "debug": {"stall_control_after_s": after_s}})
    fs = build_flight_software(cfg)
    try:
        control = next(g for g in fs.executive.groups if g.name == "control")
        stalls = [t for t in control.tasks if isinstance(t, ControlStall)]
        assert len(stalls) == (1 if after_s else 0)
    finally:
        fs.close()


def test_a_stall_is_one_event_whether_it_skips_a_point_or_not():
    """A loop late by more than a period wakes late once, then skips the point it missed:
    one stall, one event, so the executive and the floor count one host stall alike."""
    from hil.timing.figures import stall_events

    half_ns = 5_000_000
    assert stall_events([0, 11_000_000, 0, 0], [0, 0, 1, 0], half_ns) == 1  # late, then the skip
    assert stall_events([0, 8_000_000, 0], [0, 0, 0], half_ns) == 1
    assert stall_events([0, 0, 0], [0, 2, 0], half_ns) == 1  # a skip on its own (woken on time)
    assert stall_events([0, 6_000_000, 0, 0, 6_000_000], [0, 0, 0, 0, 0], half_ns) == 2
    assert stall_events([], [], half_ns) == 0


def test_the_wall_time_breakdown_adds_up():
    """timing.json's breakdown: startup, each window, the settle, tail, judging, plots, scoring wait."""
    from hil.timing.suite import wall_breakdown

    steps = {"quiet_open": 4.0, "quiet_close": 54.5, "stress_open": 55.5, "stress_close": 106.0,
             "measured": 107.5, "judged": 108.0, "plotted": 110.0, "scored": 111.0}
    b = wall_breakdown(steps, ["quiet", "stress"])
    assert b["startup"] == 4.0 and b["quiet window"] == 50.5 and b["load settle"] == 1.0
    assert b["stress window"] == 50.5 and b["tail"] == 1.5 and b["plots"] == 2.0 and b["total"] == 111.0
    parts = sum(v for k, v in b.items() if k != "total")
    assert parts == pytest.approx(b["total"])


def test_target_flies_the_given_config_on_a_virtual_bus(tmp_path):
    """--target --config F: the executive at F's priority and CPU, a virtual bus, no simulator; the
    executive's criteria only (no latency, round trip or lockstep), the phase breakdown recorded."""
    import os

    cfg_dir = tmp_path / "cfg"
    cfg_dir.mkdir()
    (cfg_dir / "airframe.toml").write_text((REPO / "flightsw" / "configs" / "airframe.toml").read_text())
    text = (REPO / "flightsw" / "configs" / "flight.toml").read_text()
    cpu = min(os.sched_getaffinity(0))
    text = text.replace("sched_fifo_priority = 80", "sched_fifo_priority = 71")
    text = text.replace("cpu_affinity = []", f"cpu_affinity = [{cpu}]")
    assert "sched_fifo_priority = 71" in text and f"cpu_affinity = [{cpu}]" in text
    (cfg_dir / "flight.toml").write_text(text)
    proc, report = _hil_timing(tmp_path / "t", "--target", "--load", "none", "--config",
                               str(cfg_dir / "flight.toml"))
    assert proc.returncode in (0, 1), proc.stderr[-2000:]
    assert report["target"] and report["priority"] == 71 and report["floor_priority"] == 72
    assert report["cpu"] == cpu and report["config"] == str(cfg_dir / "flight.toml")
    assert "virtual" in report["bus"]
    names = {c["name"] for c in report["criteria"]}
    assert {"wall_cycles", "period_error_p99", "cycle_slips", "exec_time_p99", "group_exec_p99"} <= names
    assert not names & {"latency_p99", "round_trip_p99", "lockstep_rtf", "realtime_samples"}
    assert not (tmp_path / "t" / "raw" / "realtime").exists()
    assert report["breakdown_s"]["quiet window"] >= 2.0
    wall_err = (tmp_path / "t" / "raw" / "wall.stderr.txt").read_text()
    if report["sched_fifo_granted"]:
        assert "SCHED_FIFO 71 applied" in wall_err


def test_config_options_need_target_and_a_valid_config(tmp_path):
    proc, _ = _hil_timing(tmp_path / "a", "--config", "flight.toml")
    assert proc.returncode == 3 and "are --target options" in proc.stderr
    proc, _ = _hil_timing(tmp_path / "b", "--target", "--config", str(tmp_path / "missing.toml"))
    assert proc.returncode == 2 and proc.stderr.startswith("hil timing: config error")


def test_preflight_points_to_the_target_qualification():
    from flightsw.app.preflight import qualification_hint

    assert "`hil timing --target --config /etc/dmpfc/flight.toml`" in qualification_hint("/etc/dmpfc/flight.toml")
    assert "`hil timing --target`" in qualification_hint(None)


def test_suite_error_is_of_the_error_family():
    """A measurement that could not run exits 3, as every cannot-start error of the family does."""
    from flightsw.base.errors import EXIT_CANNOT_START, FlightSwError, exit_status
    from hil.timing.processes import SuiteError

    assert issubclass(SuiteError, FlightSwError)
    assert exit_status(SuiteError("no record")) == EXIT_CANNOT_START == 3


def test_the_first_records_are_read_with_the_flight_logs_own_reader(tmp_path):
    """wait_for_records sees a flight log's first record (``fresh``: its first with a new gyro sample),
    a torn one not; first_release_ns is that record's release."""
    from flightsw.app.flight_log import FIELD_NAMES, FlightLogWriter
    from hil.timing.processes import SuiteError, first_release_ns, wait_for_records

    def record(k: int, fresh: int) -> list:
        values = dict.fromkeys(FIELD_NAMES, 0)
        values.update(cycle=k, release_ns=1_000_000_000 + 10_000_000 * k, sample_fresh=fresh)
        return [values[n] for n in FIELD_NAMES]

    path = tmp_path / "flight.log"
    FlightLogWriter(path).close()
    with pytest.raises(SuiteError, match="no record"):
        wait_for_records(path, {}, 0.2)  # the header only
    with open(path, "ab") as fh:
        fh.write(b"\x00" * 5)  # a torn first record is none
    with pytest.raises(SuiteError, match="no record"):
        wait_for_records(path, {}, 0.2)
    writer = FlightLogWriter(path)  # truncates: a new log
    writer.write(*record(0, 0))  # released by the watchdog: no gyro sample yet
    assert wait_for_records(path, {}, 1.0) > 0
    with pytest.raises(SuiteError, match="no record"):
        wait_for_records(path, {}, 0.2, fresh=True)
    writer.write(*record(1, 1))
    writer.close()
    assert wait_for_records(path, {}, 1.0, fresh=True) > 0
    assert first_release_ns(path) == 1_000_000_000
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    with pytest.raises(SuiteError, match="exited with status 0 before missing.log"):
        wait_for_records(tmp_path / "missing.log", {"wall": dead}, 5.0)
