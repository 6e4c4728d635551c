"""Designs made outside the flight process (flightsw.app.designer): records, the cache, the designer process.

And the lean flight process that results: a real ``flightsw run`` never loads the design tools.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import os
import subprocess
import sys

import pytest

from flightsw.app.designer import DesignCache, Designer, DesignPending, compute_record, inputs_for
from flightsw.base.errors import DesignError
from flightsw.base.events import EventReporter
from flightsw.control.actuator_monitor import servo_model
from flightsw.control.airframe import load_airframe
from flightsw.control.gains import design_key, designs_from_record
from flightsw.control.law import build_controller

AIRFRAME = load_airframe()
TS = AIRFRAME.timing.sample_time_s


def test_a_record_rebuilds_the_design_to_the_bit():
    for law in ("dmpfc", "compensator"):
        record = json.loads(json.dumps(compute_record(inputs_for(AIRFRAME, law))))  # through JSON text
        designs = designs_from_record(record, record["key"], TS)
        direct = build_controller(AIRFRAME, law)
        assert (designs.dmpfc, designs.compensator) == (direct.dmpfc, direct.compensator)
        assert designs.servo == servo_model(AIRFRAME.actuator, TS)


def _record():
    return json.loads(json.dumps(compute_record(inputs_for(AIRFRAME, "dmpfc"))))


def test_a_record_of_other_inputs_is_refused():
    record = _record()
    other = inputs_for(AIRFRAME, "dmpfc", AIRFRAME.tuning.__class__(3.0, 5, AIRFRAME.tuning.reference_pole_convention))
    with pytest.raises(DesignError, match="other inputs"):
        designs_from_record(record, design_key(other), TS)
    record["inputs"]["tuning"]["reference_time_s"] = 3.0  # inputs edited, key kept
    with pytest.raises(DesignError, match="other inputs"):
        designs_from_record(record, record["key"], TS)


@pytest.mark.parametrize("path, value, match", [
    (("dmpfc", "k_d"), math.inf, "out of bounds"),
    (("dmpfc", "k_d"), "0.5", "not a number"),
    (("dmpfc", "k_d"), 1e9, "out of bounds"),
    (("dmpfc", "k_xm1"), [0.1], "wrong shape"),
    (("dmpfc", "reference_pole"), 1.0, r"not in \[0, 1\)"),
    (("dmpfc", "coincidence_horizon"), 0, "integer"),
    (("dmpfc", "sample_time_s"), 0.02, "designed for T_s"),
    (("format",), "other/1", "not a"),
    (("servo", "a"), [[0.0, 0.0, 0.0]], r"servo.a is not 3 x 3"),
    (("servo", "c"), [0.0, math.nan, 0.0], "out of bounds"),
])
def test_a_broken_record_is_refused(path, value, match):
    record = _record()
    target = record
    for key in path[:-1]:
        target = target[key]
    target[path[-1]] = value
    with pytest.raises(DesignError, match=match):
        designs_from_record(record, record["key"], TS)


def test_the_key_changes_with_every_input():
    base = inputs_for(AIRFRAME, "dmpfc")
    keys = {design_key(base), design_key(inputs_for(AIRFRAME, "compensator"))}
    raw = json.loads(json.dumps(base))
    raw["airframe"]["timing"]["computational_delay_s"] = 0.02
    keys.add(design_key(raw))
    raw = json.loads(json.dumps(base))
    raw["version"] = "another design code"
    keys.add(design_key(raw))
    assert len(keys) == 4


def test_designer_process_cache_and_held_designs(tmp_path):
    designer = Designer(DesignCache(tmp_path))
    try:
        c1 = designer.controller(AIRFRAME, "dmpfc", wait=True)  # a designer process makes it
        assert designer.sources == {"held": 0, "cache": 0, "designer": 1}
        assert c1.dmpfc == build_controller(AIRFRAME, "dmpfc").dmpfc
        assert designer.controller(AIRFRAME, "dmpfc") is c1
        assert designer.sources["held"] == 1
        # inputs the designer cannot design for: its own reason, at once
        raw = json.loads(json.dumps(AIRFRAME.raw))
        raw["timing"]["sample_time_s"] = -0.01
        with pytest.raises(DesignError, match="sample_time_s"):
            designer.controller(dataclasses.replace(AIRFRAME, raw=raw), "dmpfc")
        assert designer.controller(AIRFRAME, "compensator").compensator is not None  # and serves on
    finally:
        designer.close()
    fresh = Designer(DesignCache(tmp_path))  # a new process: the file written above
    try:
        assert fresh.controller(AIRFRAME, "dmpfc").dmpfc == c1.dmpfc
        assert fresh.sources == {"held": 0, "cache": 1, "designer": 0}
    finally:
        fresh.close()


def test_a_corrupt_cache_file_is_designed_anew(tmp_path):
    cache = DesignCache(tmp_path)
    key = design_key(inputs_for(AIRFRAME, "dmpfc"))
    cache.path(key).write_text('{"format": "dmpfc-pitch-design/1", "key": "x"')  # cut short
    designer = Designer(cache)
    try:
        designer.controller(AIRFRAME, "dmpfc", wait=True)
        assert designer.sources["designer"] == 1
        assert json.loads(cache.path(key).read_text())["key"] == key  # replaced by a good one
    finally:
        designer.close()


def test_a_redesign_before_the_designer_is_ready_is_refused_with_the_reason(tmp_path):
    designer = Designer(DesignCache(tmp_path))
    try:
        # a fresh designer process is still importing its tools (about a second)
        with pytest.raises(DesignPending, match="still starting"):
            designer.controller(AIRFRAME, "compensator")
        assert designer.wait_ready()
        assert designer.controller(AIRFRAME, "compensator").compensator is not None
    finally:
        designer.close()


def test_flightsw_design_write_fills_the_cache_run_uses(tmp_path):
    cache = tmp_path / "cache"
    out = subprocess.run([sys.executable, "-m", "flightsw", "design", "--write", "--cache", str(cache)],
                         capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    assert len(list(cache.glob("*.json"))) == 2  # both laws
    assert (cache / f"{design_key(inputs_for(AIRFRAME, 'dmpfc'))}.json").is_file()


def test_a_running_flight_process_never_loads_the_design_tools(tmp_path):
    cache = tmp_path / "cache"
    summary = tmp_path / "s.json"
    env_args = [sys.executable, "-m", "flightsw", "run", "--can-interface", "virtual", "--can-channel",
                f"lean-{tmp_path.name}", "--duration", "0.3", "--log", "", "--summary-json", str(summary),
                "--set", "realtime.lock_memory=false", "--set", "realtime.sched_fifo_priority=0"]
    env = {**os.environ, "FLIGHTSW_DESIGN_CACHE": str(cache)}
    for expected_source in ("designer", "cache"):  # first boot: no design yet; then the cached one
        out = subprocess.run(env_args, capture_output=True, text=True, timeout=120, cwd=tmp_path, env=env)
        assert out.returncode == 0, out.stderr
        s = json.loads(summary.read_text())
        assert s["design_sources"][expected_source] == 1, s["design_sources"]
        assert s["heavy_modules"] == [], s["heavy_modules"]  # numpy too: the hot path is plain floats


class _Loop:
    """What FlightParameters touches of a PitchLoop."""

    def __init__(self):
        from flightsw.control.modes import Mode
        self.mode_state = type("S", (), {"mode": Mode.STANDBY})()
        self.pending_controller = None
        self.reporter = EventReporter(logging.getLogger("test.designer"))

    @property
    def events(self):
        return [text for _, text in self.reporter.queue]


def _params(build):
    from flightsw.app.config import load_flight
    from flightsw.ground.params import FlightParameters
    loop = _Loop()
    return FlightParameters(load_flight(), loop, build), loop


def test_a_redesign_that_waits_for_the_designer_is_taken_then_applied_or_given_back():
    state = {"pending": True, "fail": False}

    def build(airframe, law, tuning):  # a designer process that is starting, then answers
        if state["pending"]:
            raise DesignPending("the designer process is still starting")
        if state["fail"]:
            raise DesignError("g0 = 0")
        return build_controller(airframe, law, tuning)

    params, loop = _params(build)
    i = params.index_of("DMPFC_TR_S")
    before = params.value(i)
    result = params.set(i, 3.0)
    assert result.accepted and params.value(i) == 3.0 and "designer process" in result.message
    assert loop.pending_controller is None and params.poll() is False  # still starting
    state["pending"] = False
    assert params.poll() is False
    assert loop.pending_controller.dmpfc.reference_time_s == 3.0 and "controller designed" in loop.events[-1]
    assert params.poll() is False and len(loop.events) == 1  # done: nothing more
    # the same, but the design then fails: the value goes back, and the operator is told
    loop.pending_controller = None
    state.update(pending=True, fail=True)
    params.set(i, 4.0)
    params.set(i, 5.0)  # a second set while the first waits: the value to go back to stays 3.0
    state["pending"] = False
    assert params.poll() is True
    assert params.value(i) == 3.0 and loop.pending_controller is None
    assert "refused by the designer: g0 = 0" in loop.events[-1]
    assert before != 3.0
