"""Every command's --help works and says something (a user's first step)."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
COMMANDS = [
    ["-m", "hil"], ["-m", "hil", "study"], ["-m", "hil", "sim"], ["-m", "hil", "run"],
    ["-m", "flightsw"], ["-m", "flightsw", "design"], ["-m", "flightsw", "run"], ["-m", "flightsw", "preflight"],
    ["-m", "flightsw", "log"], ["-m", "flightsw", "log", "list"], ["-m", "flightsw", "log", "summary"],
    ["-m", "flightsw", "log", "export"],
    ["-m", "flightsw", "service"],
    ["tools/monitor.py"], ["tools/plot_flightlog.py"], ["tools/bench_control.py"], ["tools/bench_sim.py"],
    ["tools/bench_can.py"], ["tools/bench_executive.py"], ["tools/bench_flightsw.py"], ["tools/bench_sil.py"],
    ["tools/bench_ground_link.py"], ["tools/bench_gyro_stream.py"], ["-m", "hil", "inject"], ["-m", "hil", "faults"],
    ["-m", "hil", "timing"], ["tools/bench_stall_knob.py"],
    ["-m", "flightsw", "config"], ["-m", "flightsw", "config", "init"], ["tools/make-bundle"],
    ["-m", "hil.ground_relay"],
    ["-m", "hil", "campaign"], ["tools/bench_campaign.py"], ["tools/bench_log_download.py"],
    ["tools/bench_param_fetch.py"], ["-m", "hil", "tune"],
]


@pytest.mark.parametrize("command", COMMANDS, ids=lambda c: " ".join(c))
def test_help(command):
    out = subprocess.run([sys.executable, *command, "--help"], cwd=REPO, capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 0, out.stderr[-1500:]
    assert "usage:" in out.stdout and len(out.stdout.splitlines()) > 3


def test_every_usage_line_is_the_recorded_one():
    """Options, arguments and subcommands of every command stay as recorded (tests/data/cli_usage.json):
    reshaping the code behind a command never changes what a user types."""
    recorded = json.loads((REPO / "tests" / "data" / "cli_usage.json").read_text())
    env = dict(os.environ, COLUMNS="200")
    changed = {}
    for command in COMMANDS:
        out = subprocess.run([sys.executable, *command, "--help"], cwd=REPO, capture_output=True, text=True,
                             timeout=60, env=env)
        usage = " ".join(out.stdout.split("\n\n")[0].split())
        if usage != recorded[" ".join(command)]:
            changed[" ".join(command)] = usage
    assert set(recorded) == {" ".join(c) for c in COMMANDS}
    assert not changed, changed
