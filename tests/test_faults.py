"""Fault injection in SIL (configs/scenarios/faults/): a faulty node on the real bus, judged end to end.

Each scenario is flown with ``hil run`` as a user would: the simulator, the unmodified flight
software and ``hil inject`` as three processes on one bus (or the simulator's own faults: delayed,
stuck, biased gyro frames, a stuck or slow fin, a node bus-off). Its acceptance criteria say: no gyro
sample the simulator did not send reached the pitch integrator (the flight log against the
simulator's record), the pitch error stayed bounded, the failsafe was entered when the gyro could
not be trusted and left after it (no sample it sent faulty used once detected), a fin not
following was reported while the vehicle flew on. All of them are a qualification run for now
(``pytest -m qualification tests/test_faults.py``): the lockstep ones, which do not depend on the
machine's speed, are to gate CI once they have passed 20 runs in a row on a healthy tree; the
real-time ones (the issue's 5,000 and 200 frames/s babbling nodes among them) take 20 s each.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from hil.scenario import SCENARIO_DIR, load_scenario

FAULTS = sorted(p.stem for p in (SCENARIO_DIR / "faults").glob("*.toml"))
#: The simulator's counters of its own faults ([faults.gyro], [faults.servo], [faults.bus_off]).
_FAULT_COUNTERS = ("frames_corrupted", "samples_dropped", "frames_delayed", "frames_stuck", "frames_biased",
                   "servo_fault_samples", "bus_off_samples")


def _params():
    out = []
    for name in FAULTS:
        # Not yet gating CI: the 20-run check on a healthy tree (DEVELOPERS.md) was not done on this
        # code; run them with -m qualification until it is.
        marks = [pytest.mark.bus, pytest.mark.slow, pytest.mark.qualification]
        out.append(pytest.param(name, marks=marks, id=name))
    return out


@pytest.mark.parametrize("name", _params())
def test_fault_scenario_passes_its_criteria(name, tmp_path):
    if load_scenario(f"faults/{name}").load is not None and shutil.which("stress-ng") is None:
        pytest.skip("stress-ng is not installed (Debian: apt-get install stress-ng)")
    out = subprocess.run([sys.executable, "-m", "hil", "run", f"faults/{name}", "--out", str(tmp_path),
                          "--no-progress"], capture_output=True, text=True, timeout=600, cwd=tmp_path)
    summary = json.loads((Path(tmp_path) / "summary.json").read_text())
    res = summary["results"]
    assert out.returncode == 0, out.stdout + out.stderr
    assert res["foreign_samples_used"] == 0
    sc = load_scenario(f"faults/{name}")
    if sc.injector is not None:
        assert res["injection"]["frames_sent"] > 0  # the fault really was on the bus
    elif sc.load is not None:
        assert summary["load"]["started_at_sim_s"] is not None and summary["load"]["status"] == 0, summary["load"]
    else:  # the simulator's own counters say the fault really happened
        sim = res["sim"]
        assert sum(sim[k] for k in _FAULT_COUNTERS) > 0, sim
    counters = res["flightsw"]["can"]
    if sc.acceptance.failsafe_entries_min:
        # an untrusted stream (INVALID), or a silent gyro (cycles released by the watchdog)
        assert counters["stream_invalid"] >= 1 or res["watchdog_releases"] > 0, counters
    gyro = sc.gyro_faults
    if gyro is not None and gyro.stuck:
        assert counters["stuck"] > 0, counters  # detected by the stuck rule, not by chance
    if gyro is not None and gyro.delay_periods:
        assert counters["insertion"] > 0, counters  # the release of the held frames
    if sc.acceptance.actuator_reports_min:
        assert res["flightsw"]["actuator_monitor"]["losses_reported"] >= 1


def test_every_fault_scenario_states_its_criteria():
    for name in FAULTS:
        acc = load_scenario(f"faults/{name}").acceptance
        assert acc.foreign_samples_used_max == 0 and acc.pitch_error_rad_max is not None, name
        assert acc.final_mode == "ACTIVE", name
        sc = load_scenario(f"faults/{name}")
        if sc.gyro_faults is not None and (sc.gyro_faults.stuck or sc.gyro_faults.delay_periods):
            # detected: no command from a faulty frame once it is
            assert acc.faulty_samples_used_after_detect_max == 0 and acc.failsafe_entries_min, name
        if sc.servo_faults is not None or (sc.bus_off is not None and sc.bus_off.node == "fin_servos"):
            assert acc.actuator_reports_min and acc.time_to_detect_s_max, name  # reported, and flying on
            assert acc.failsafe_entries_max == 0, name
