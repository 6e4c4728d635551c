"""End to end: a node faster than the gyro that continues its counter (faults/counter_insert_*), flown by ``hil run``.

Three real processes on one bus in tools/netns-run (the simulator, the unmodified flight software,
``hil inject --kind counter_insert``), in real time as the issue's report (and in lockstep). Judged in counts and the
vehicle's own cycles: no sample the simulator did not send reached the integrator (the flight log
against the simulator's record), the pitch stayed within 0.03 rad of its 0.02 rad reference from the
fault's start on (before and after the node stops), rule 6 said over rate, and the loop flew the
gyro again within a stated number of its cycles after the node's last frame.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from flightsw.app.flight_log import read_flight_log
from flightsw.control.modes import Mode
from hil.scenario import load_scenario

#: Cycles from the node's last frame to ACTIVE again: the clean window (50 periods), the state
#: machine's (10) and the mode's good samples (10), with room for the watchdog cycles before.
RECOVERY_CYCLES_MAX = 150
T_S = 0.01


@pytest.mark.bus
@pytest.mark.slow
@pytest.mark.parametrize("case", ["5000", "1000", "lockstep"])
def test_a_counter_continuing_node_gets_no_sample_used(case, tmp_path):
    name = f"faults/counter_insert_{case}"
    sc = load_scenario(name)
    rate = sc.injector.rate_hz
    out = subprocess.run([sys.executable, "-m", "hil", "run", name, "--out", str(tmp_path), "--no-progress"],
                         capture_output=True, text=True, timeout=600, cwd=tmp_path)
    summary = json.loads((Path(tmp_path) / "summary.json").read_text())
    res = summary["results"]
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    assert res["injection"]["frames_sent"] > 0.5 * rate * sc.injector.duration_s  # the node really flooded
    assert res["foreign_samples_used"] == 0
    assert res["worst_pitch_error_rad"] <= 0.03
    counters = res["flightsw"]["can"]
    assert counters["over_rate"] > 0 and counters["over_rate_verdicts"] >= 1, counters
    # In the vehicle's own cycles (the flight log's records), not wall seconds: ACTIVE until the node's
    # first frame, one failsafe for as long as it sent, and flying the gyro again for all but the
    # recovery of the cycles after it stopped.
    _, cols = read_flight_log(Path(tmp_path) / "flight.log")
    active = cols["mode"] == int(Mode.ACTIVE)
    assert res["failsafe_entries"] == 1
    first_failsafe = int(np.argmax(~active[100:])) + 100  # after the start-up's standby
    # in the node's first periods, by the flight time its own gyro counter gives; the injector times its
    # start from its own process's start, which stands a few milliseconds off the gyro's first sample
    assert -2 * T_S <= cols["flight_time_s"][first_failsafe] - sc.injector.start_s <= 2 * T_S
    assert active[-1]
    trailing = int(np.argmax(~active[::-1]))  # ACTIVE cycles at the end
    after_s = sc.duration_s - sc.injector.start_s - sc.injector.duration_s
    assert trailing >= after_s / T_S - RECOVERY_CYCLES_MAX
    assert not active[first_failsafe:len(active) - trailing].any()
