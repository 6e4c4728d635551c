"""Fault injection in SIL (configs/scenarios/faults/): a faulty node on the real bus, judged end to end.

Each scenario is flown with ``hil run`` as a user would: the simulator, the unmodified flight
software and ``hil inject`` as three processes on one bus. Its acceptance criteria say: no gyro
sample the simulator did not send reached the pitch integrator (the flight log against the
simulator's record), the pitch error stayed bounded, the failsafe was entered within 0.1 s of
the fault and left after it. All of them are a qualification run for now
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
    else:
        sim = res["sim"]
        assert sim["frames_corrupted"] + sim["samples_dropped"] > 0, sim
    counters = res["flightsw"]["can"]
    if sc.acceptance.failsafe_entries_min:
        assert counters["stream_invalid"] >= 1, counters


def test_every_fault_scenario_states_its_criteria():
    for name in FAULTS:
        acc = load_scenario(f"faults/{name}").acceptance
        assert acc.foreign_samples_used_max == 0 and acc.pitch_error_rad_max is not None, name
        assert acc.final_mode == "ACTIVE", name
