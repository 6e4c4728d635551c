"""Each layer's events are declared once, and a cycle slip of a real executive is a told, counted event."""

from __future__ import annotations

import importlib
import json
import logging
import subprocess
import sys
import time
from pathlib import Path

import pytest

from flightsw.base.events import CATALOGUES, EventReporter, Severity, fields_of
from flightsw.timing.clocks import CycleInfo
from flightsw.timing.events import CYCLE_SLIP
from flightsw.timing.executive import Executive, RateGroup

REPO = Path(__file__).resolve().parent.parent
#: Each layer's catalogue module and its block of ids.
LAYERS = {"control": 100, "timing": 200, "devices": 300, "app": 400}


@pytest.mark.parametrize("layer", sorted(LAYERS))
def test_each_layer_catalogue_loads_with_unique_ids_and_names_in_its_block(layer):
    module = importlib.import_module(f"flightsw.{layer}.events")
    catalogue = module.CATALOGUE
    assert CATALOGUES[layer] is catalogue and catalogue.first_id == LAYERS[layer]
    events = list(catalogue)
    assert events, f"{layer}: no events declared"
    assert len({e.id for e in events}) == len(events) and len({e.name for e in events}) == len(events)
    for event in events:
        assert LAYERS[layer] <= event.id < LAYERS[layer] + 100
        event.text(**dict.fromkeys(fields_of(event), 1))  # every template formats


def test_all_catalogues_together_have_unique_ids_and_names():
    for layer in LAYERS:
        importlib.import_module(f"flightsw.{layer}.events")
    events = [e for layer in LAYERS for e in CATALOGUES[layer]]
    assert len({e.id for e in events}) == len(events) and len({e.name for e in events}) == len(events)


def test_todays_texts_are_kept():
    from flightsw.app import events as app
    from flightsw.control import events as control
    from flightsw.devices import events as devices

    assert control.FAILSAFE_NO_SAMPLE.text(missed_run=4) == "FAILSAFE: no good gyro sample for 4 cycles, fins neutral"
    assert control.FIN_NOT_FOLLOWING.text(fin=2, residual_rad=0.01234, cycles=5) == (
        "fin 2 not following its commands: 0.0123 rad off the servo model for 5 cycles; flying on")
    assert app.RX_REJECTED.text(link="CAN", new=1, what="crc", total=3) == "CAN rx: 1 rejected: crc (total 3)"
    assert app.NODE_STATUS_LOST.text(node="gyro", timeout_s=3.0) == "gyro: no NODE_STATUS for 3 s"
    assert devices.STREAM_INVALID.severity == Severity.CRITICAL
    assert devices.STREAM_INVALID.text(oks=1, errors=9, window=10, rejected="crc 9") == (
        "gyro stream INVALID: 1 good and 9 bad of the last 10 cycles (rejected so far: crc 9)")


class _GridClock:
    """A grid clock releasing the given indices at once: a gap is release points skipped (an overrun)."""

    absolute_schedule = True
    period_ns = 10_000_000

    def __init__(self, indices):
        self.indices = list(indices)
        self.position = 0

    def start(self):
        self.position = 0

    def wait(self, info: CycleInfo):
        index = self.indices[self.position]
        previous = self.indices[self.position - 1] if self.position else index
        self.position += 1
        info.index = index
        info.release_ns = info.scheduled_ns = time.monotonic_ns()  # on time: only the gap is a slip
        info.late_ns = info.period_error_ns = 0
        info.triggered = info.watchdog = False
        info.slips_before = max(0, index - previous - 1)


def test_a_cycle_slip_is_counted_every_time_and_told_once_a_second(caplog):
    # Two overruns within a second: release points 3-4 and 8-9 skipped.
    clock = _GridClock([0, 1, 2, 5, 6, 7, 10, 11])
    reporter = EventReporter(logging.getLogger("test.slip"))
    control = RateGroup("control", 1, [lambda info: None])
    executive = Executive(clock, [control], reporter=reporter)
    with caplog.at_level(logging.WARNING, logger="test.slip"):
        executive.run(should_stop=lambda: clock.position >= len(clock.indices))
    assert control.slips == 4 and executive.cycle_slips == 4
    assert reporter.summary() == {"CYCLE_SLIP": 2}  # two late runs, both counted
    told = [r.getMessage() for r in caplog.records if r.event_name == CYCLE_SLIP.name]
    assert told == ["rate group 'control': cycle slip (2 so far)"]  # the second within the second: not told


def test_an_overrunning_flight_process_counts_its_slips_in_the_summary(tmp_path):
    """A real run on the wall clock whose control cycles overrun from 0.3 s on (the debug stall knob):
    its slips are told once (the stall lasts less than a second) and counted in --summary-json."""
    summary = tmp_path / "s.json"
    out = subprocess.run([sys.executable, "-m", "flightsw", "run", "--can-interface", "virtual",
                          "--can-channel", "slip-event", "--clock", "wall", "--duration", "1.0",
                          "--log", "", "--summary-json", str(summary),
                          "--set", "realtime.lock_memory=false",
                          "--set", "debug.stall_control_after_s=0.3", "--set", "debug.stall_cycle_s=0.03"],
                         cwd=REPO, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    result = json.loads(summary.read_text())
    slips = result["events"].get("CYCLE_SLIP", 0)
    assert slips >= 2, result["events"]
    assert result["executive"]["groups"]["control"]["slips"] >= slips // 2
    told = [line for line in out.stderr.splitlines() if "rate group 'control': cycle slip" in line]
    assert len(told) == 1, out.stderr[-3000:]
    # the summary's other keys are unchanged
    assert {"cycles", "mode", "can", "executive", "log", "heavy_modules"} <= set(result)
