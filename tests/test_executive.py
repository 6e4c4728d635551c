"""Behaviour of the executive, its clocks, timing statistics and RT setup.

Timing bounds are generous on purpose: the suite runs on a loaded, shared
2-core machine without real-time priority. Each bound is still far tighter
than what the bug it guards against would produce (noted per test).
"""

from __future__ import annotations

import gc
import logging
import math
import os
import queue
import signal
import statistics
import subprocess
import sys
import threading
import time
import tracemalloc

import numpy as np
import pytest
from host_floor import MachineFloor, StallMeter

from flightsw.timing import realtime
from flightsw.timing.clocks import CycleInfo, TriggerClock, WallClock
from flightsw.timing.executive import Executive, RateGroup
from flightsw.timing.realtime import apply_realtime
from flightsw.timing.stats import TimingStats

PERIOD_S = 0.01
PERIOD_NS = 10_000_000


def _stop_after(cycles: int):
    """should_stop callable that ends the run after `cycles` cycles."""
    calls = [0]

    def should_stop() -> bool:
        calls[0] += 1
        return calls[0] > cycles

    return should_stop


def _free_running_clock() -> TriggerClock:
    """A trigger clock whose event is always there: cycles run back to back."""
    return TriggerClock(lambda timeout_s: True, PERIOD_S, 3 * PERIOD_S)


class _ScriptedClock:
    """Grid clock releasing a given sequence of indices at once (no waiting)."""

    absolute_schedule = True
    period_ns = PERIOD_NS

    def __init__(self, indices):
        self._indices = list(indices)
        self._position = 0

    def start(self):
        self._position = 0

    def wait(self, info: CycleInfo):
        index = self._indices[self._position]
        previous = self._indices[self._position - 1] if self._position else index
        self._position += 1
        now = time.monotonic_ns()
        info.index = index
        info.release_ns = now
        info.scheduled_ns = now
        info.late_ns = 0
        info.period_error_ns = 0
        info.triggered = False
        info.watchdog = False
        info.slips_before = max(0, index - previous - 1)


# -- TimingStats ------------------------------------------------------------------


@pytest.mark.parametrize("capacity, samples", [(4096, 1000), (1000, 2500), (1, 3)])
def test_timing_stats_percentiles_match_numpy(capacity, samples):
    rng = np.random.default_rng(capacity + samples)
    values = [int(v) for v in rng.integers(-50_000, 2_000_000, size=samples)]
    stats = TimingStats(capacity)
    for value in values:
        stats.add(value)
    window = np.array(values[-capacity:], dtype=float)
    summary = stats.summary()
    assert summary["count"] == samples
    for key, percent in (("p50", 50), ("p99", 99), ("p999", 99.9)):
        assert summary[key] == pytest.approx(np.percentile(window, percent) / 1e3, rel=1e-12, abs=1e-9)
    assert summary["mean"] == pytest.approx(window.mean() / 1e3, rel=1e-12)
    # count, max and min are over all time, also after the ring wrapped.
    assert summary["max"] == pytest.approx(max(values) / 1e3)
    assert summary["min"] == pytest.approx(min(values) / 1e3)


def test_timing_stats_keeps_all_time_max_after_wrap():
    stats = TimingStats(capacity=10)
    stats.add(9_000_000)
    for _ in range(100):
        stats.add(1_000)
    summary = stats.summary()
    assert summary["count"] == 101
    assert summary["max"] == pytest.approx(9_000.0)
    assert summary["p999"] == pytest.approx(1.0)  # the spike left the window
    assert len(stats.window_ns()) == 10


def test_timing_stats_add_does_not_allocate():
    stats = TimingStats(capacity=256)
    values = list(range(1_000_000, 1_001_000))
    for value in values:  # warm up: first wrap, attribute slots
        stats.add(value)
    tracemalloc.start()
    try:
        before, _ = tracemalloc.get_traced_memory()
        for value in values * 20:
            stats.add(value)
        after, _ = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert after - before < 1024  # 20,000 adds; a growing list would take > 160 kB


def test_timing_stats_rejects_bad_input():
    with pytest.raises(ValueError):
        TimingStats(0)
    with pytest.raises(TypeError):
        TimingStats(2.5)
    stats = TimingStats(8)
    with pytest.raises(TypeError, match="integer nanoseconds"):
        stats.add(1.5)
    assert stats.summary()["count"] == 0 and stats.summary()["p50"] is None


# -- WallClock --------------------------------------------------------------------


def test_wall_clock_is_drift_free():
    """A sleep(period) loop would drift by the task and wake-up time each cycle
    (~0.1 ms x 100 cycles = ~10 ms, 1 % of the span); absolute deadlines do not."""
    clock = WallClock(PERIOD_S)
    releases = []
    executive = Executive(clock, [RateGroup("control", 1, [lambda info: releases.append(
        (info.index, info.release_ns, info.scheduled_ns))])])
    # A bare loop at this thread's (normal) priority beside it: what lateness the machine gives anyone.
    with MachineFloor(1.5, priority=0) as floor:
        time.sleep(0.2)  # the floor's processes start measuring (~0.1 s)
        executive.run(should_stop=_stop_after(100))
    assert len(releases) == 100
    t0_ns = clock.t0_ns
    for index, release_ns, scheduled_ns in releases:
        assert scheduled_ns == t0_ns + index * PERIOD_NS
        assert release_ns >= scheduled_ns
    # Drift shows in every release, a host stall in a few: medians, not extremes, beyond the floor's.
    late_ms = [(release_ns - t0_ns - index * PERIOD_NS) / 1e6 for index, release_ns, _ in releases]
    p50_ms, p99_ms = floor.result["p50_us"] / 1e3, floor.result["p99_us"] / 1e3
    assert statistics.median(late_ms) < 1.0 + p50_ms
    assert statistics.median(late_ms[-20:]) - statistics.median(late_ms[:20]) < 1.0 + p99_ms  # drift: ~8 ms
    steps = [(b[1] - a[1]) / (b[0] - a[0]) for a, b in zip(releases, releases[1:])]
    assert statistics.median(steps) == pytest.approx(PERIOD_NS, rel=0.005)


def test_overrun_skips_release_points_without_catch_up_burst():
    """A catch-up scheduler would release the missed points microseconds apart."""
    records = []
    position = 5  # the 6th release overruns, whatever index a stall of the host gave it

    def control(info):
        records.append((info.index, info.release_ns, info.slips_before))
        if len(records) == position + 1:
            time.sleep(2.5 * PERIOD_S)  # runs past the next two release points

    executive = Executive(WallClock(PERIOD_S), [RateGroup("control", 1, [control])])
    executive.run(should_stop=_stop_after(15))
    indices = [index for index, _, _ in records]
    long_index = indices[position]
    after_index, _, after_slips = records[position + 1]
    assert after_index >= long_index + 3
    assert after_slips == after_index - long_index - 1
    assert executive.cycle_slips >= 2
    assert executive.groups[0].slips >= 2
    assert executive.groups[0].overruns >= 1
    # No burst: the missed points were skipped (the index jump above), not run late,
    # and releases never repeat or go back.
    assert indices == sorted(set(indices))


def test_wall_clock_stops_after_duration():
    executive = Executive(WallClock(PERIOD_S), [RateGroup("control", 1, [lambda info: None])])
    with StallMeter() as meter:
        started = time.monotonic()
        cycles = executive.run(duration_s=0.3)
        elapsed = time.monotonic() - started
    assert 0.29 < elapsed < 5.0  # the bug guarded against: never stopping
    # 30 release points in 0.3 s: each run, or skipped by a stall of the host and counted;
    # but for those a stall across the end swallowed (the run ends on its first release
    # past the end, before it counts them), as many as the stall the meter saw lasted.
    swallowed = math.ceil(meter.stalled_s(started) / PERIOD_S)
    assert cycles <= 31 and cycles + executive.cycle_slips + swallowed >= 29, (cycles, executive.cycle_slips,
                                                                              swallowed)


# -- the machine's floor ----------------------------------------------------------


def test_sleep_floor_counts_a_stall_as_the_executive_would(monkeypatch):
    """flightsw.timing.sleep_floor on a simulated clock: one 65 ms stall (the 10th sleep made
    long) is one long stall, and its release points are counted as the executive
    counts them: the late release a slip, then the points it spanned, skipped."""
    from flightsw.timing import clocks, sleep_floor
    now_ns = [10**9]
    sleeps = [0]

    def sleep(seconds):
        sleeps[0] += 1
        now_ns[0] += round(seconds * 1e9) + (65_000_000 if sleeps[0] == 10 else 0)

    monkeypatch.setattr(clocks, "_monotonic_ns", lambda: now_ns[0])
    monkeypatch.setattr(clocks, "_sleep", sleep)
    result = sleep_floor.measure(0.4)
    # 40 release points after the origin: the late one (65 ms) and the 6 it spanned.
    assert (result.cycles, result.slips, result.stalls, result.long_stalls) == (34, 7, 7, 1)
    assert result.max_us == 65_000.0 and result.p50_us == 0.0


# -- rate groups ------------------------------------------------------------------


def test_group_order_divisors_and_phases():
    log = []

    def task(label):
        return lambda info: log.append((info.index, label))

    groups = [
        RateGroup("control", 1, [task("gyro"), task("law"), task("fins")]),
        RateGroup("telemetry", 10, [task("tlm")], phase=1),
        RateGroup("params", 10, [task("par")], phase=3),
        RateGroup("health", 100, [task("hlth")], phase=5),
    ]
    executive = Executive(_free_running_clock(), groups)
    executive.run(should_stop=_stop_after(250))
    per_cycle = {}
    for index, label in log:
        per_cycle.setdefault(index, []).append(label)
    assert sorted(per_cycle) == list(range(250))
    for index, labels in per_cycle.items():
        expected = ["gyro", "law", "fins"]
        if index % 10 == 1:
            expected.append("tlm")
        if index % 10 == 3:
            expected.append("par")
        if index % 100 == 5:
            expected.append("hlth")
        assert labels == expected, index
    assert [g.count for g in groups] == [250, 25, 25, 3]


def test_slower_group_runs_on_next_tick_when_its_tick_is_skipped():
    # The grid jumps from 9 to 13: telemetry's tick 11 was skipped.
    indices = list(range(10)) + list(range(13, 40))
    runs = []
    groups = [
        RateGroup("control", 1, [lambda info: None]),
        RateGroup("telemetry", 10, [lambda info: runs.append(info.index)], phase=1),
    ]
    executive = Executive(_ScriptedClock(indices), groups)
    executive.run(should_stop=_stop_after(len(indices)))
    assert runs == [1, 13, 21, 31]
    assert groups[1].slips == 1
    assert groups[0].slips == 3 and executive.cycle_slips == 3


def test_task_exception_is_counted_logged_once_and_loop_keeps_running(caplog):
    after = []

    def failing(info):
        if info.index % 2:
            raise ValueError("bad sample")
        raise KeyError("missing")

    groups = [RateGroup("control", 1, [lambda info: None, failing, lambda info: after.append(info.index)])]
    executive = Executive(_free_running_clock(), groups)
    with caplog.at_level(logging.ERROR, logger="flightsw.timing.executive"):
        cycles = executive.run(should_stop=_stop_after(40))
    assert cycles == 40
    assert after == list(range(40))  # tasks after the failing one still ran
    assert groups[0].errors == 40
    kinds = {kind: n for (_, kind), n in groups[0].errors_by_kind.items()}
    assert kinds == {"ValueError": 20, "KeyError": 20}
    assert len([r for r in caplog.records if r.name == "flightsw.timing.executive"]) == 2
    assert executive.stats()["task_errors"] == 40


def test_gc_disabled_during_run_and_restored_after():
    seen = []
    executive = Executive(_free_running_clock(), [RateGroup(
        "control", 1, [lambda info: seen.append((gc.isenabled(), gc.get_freeze_count()))])])
    assert gc.isenabled()
    executive.run(should_stop=_stop_after(5))
    assert all(not enabled and frozen > 0 for enabled, frozen in seen)
    assert gc.isenabled()
    assert gc.get_freeze_count() == 0

    gc.disable()
    try:
        executive.run(should_stop=_stop_after(2))
        assert not gc.isenabled()  # the previous state is restored, not forced on
    finally:
        gc.enable()


def test_gc_restored_when_base_exception_ends_run():
    def interrupt(info):
        raise KeyboardInterrupt

    executive = Executive(_free_running_clock(), [RateGroup("control", 1, [interrupt])])
    with pytest.raises(KeyboardInterrupt):
        executive.run()
    assert gc.isenabled() and gc.get_freeze_count() == 0
    assert not executive.running


def test_request_stop_from_signal_handler():
    first_ns = []

    def control(info):
        if not first_ns:  # the alarm counts from the first cycle, not from before run()'s gc pass
            first_ns.append(time.monotonic_ns())
            signal.setitimer(signal.ITIMER_REAL, 0.15)

    executive = Executive(WallClock(PERIOD_S), [RateGroup("control", 1, [control])])
    previous = signal.signal(signal.SIGALRM, lambda signum, frame: executive.request_stop())
    try:
        with StallMeter() as meter:
            executive.run(duration_s=10.0)
            elapsed = (time.monotonic_ns() - first_ns[0]) / 1e9
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)
    assert 0.1 < elapsed < 5.0  # stopped by the alarm, long before the 10 s
    # 15 release points before the alarm: run or counted, but for those a stall of the host
    # across the alarm swallowed (the stop comes before the next release counts them).
    swallowed = math.ceil(meter.stalled_s(first_ns[0] / 1e9) / PERIOD_S)
    assert executive.cycles + executive.cycle_slips + swallowed >= 14, (executive.cycles, executive.cycle_slips,
                                                                         swallowed)


def test_stop_request_ends_a_long_trigger_wait():
    """Lockstep runs with a long watchdog: SIGTERM must not wait for it."""
    def never(timeout_s):
        time.sleep(timeout_s)
        return False

    executive = Executive(TriggerClock(never, PERIOD_S, 30.0), [RateGroup("control", 1, [
        lambda info: None])], slip_threshold_s=math.inf)
    previous = signal.signal(signal.SIGALRM, lambda signum, frame: executive.request_stop())
    try:
        signal.setitimer(signal.ITIMER_REAL, 0.15)
        started = time.monotonic()
        executive.run()
        elapsed = time.monotonic() - started
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)
    assert elapsed < 10.0  # the watchdog is 30 s; a stop is seen within STOP_POLL_NS
    assert executive.cycles == 0  # and no degraded cycle on the way out


def test_load_is_busy_fraction_of_period():
    def busy_2ms(info):
        end = time.monotonic_ns() + 2_000_000
        while time.monotonic_ns() < end:
            pass

    executive = Executive(WallClock(PERIOD_S), [RateGroup("control", 1, [busy_2ms])])
    executive.run(should_stop=_stop_after(20))
    # >= 2 ms of each 10 ms by construction; the busy time is the tasks' own wall time
    # (a stall inside one adds to both), over the periods run.
    control = executive.stats()["groups"]["control"]
    spent = control["exec_us"]["mean"] * 1e3 * control["count"]
    assert executive.load >= 0.2
    assert executive.load == pytest.approx(spent / (executive.cycles * PERIOD_NS), rel=0.1)
    assert executive.take_load() == pytest.approx(executive.load)
    assert executive.take_load() == 0.0  # nothing ran since the previous take


def test_stats_and_table_report_every_group():
    groups = [RateGroup("control", 1, [lambda info: None]),
              RateGroup("telemetry", 10, [lambda info: None], phase=1)]
    executive = Executive(_free_running_clock(), groups)  # reporting, not timing
    executive.run(should_stop=_stop_after(12))
    stats = executive.stats()
    assert stats["cycles"] == 12
    assert set(stats["groups"]) == {"control", "telemetry"}
    control = stats["groups"]["control"]
    assert control["count"] == 12
    assert control["exec_us"]["max"] >= control["exec_us"]["p50"] >= control["exec_us"]["min"] >= 0
    counters = executive.counters()
    assert counters["cycles"] == 12 and counters["groups"]["telemetry"]["count"] == 2
    assert counters["groups"]["control"]["exec_max_us"] == pytest.approx(control["exec_us"]["max"])
    table = executive.format_table()
    for word in ("control", "telemetry", "perr p99", "exec max", "overruns", "slips", "load"):
        assert word in table


# -- TriggerClock -----------------------------------------------------------------


def test_trigger_clock_releases_on_events_then_watchdog():
    events = queue.Queue()
    sent_ns = []
    event_count = 15

    def wait_for_trigger(timeout_s):
        try:
            events.get(timeout=timeout_s)
            return True
        except queue.Empty:
            return False

    def producer():
        for _ in range(event_count):
            time.sleep(PERIOD_S)
            sent_ns.append(time.monotonic_ns())
            events.put(None)

    releases = []
    watchdog_s = 0.04
    executive = Executive(
        TriggerClock(wait_for_trigger, PERIOD_S, watchdog_s),
        [RateGroup("control", 1, [lambda info: releases.append(
            (info.release_ns, info.triggered, info.watchdog, info.index, info.scheduled_ns))])],
        slip_threshold_s=math.inf,
    )
    thread = threading.Thread(target=producer, daemon=True)
    give_up = time.monotonic() + 10.0

    def should_stop():
        events_done = not thread.is_alive() and events.empty()
        four_watchdogs_at_end = len(releases) >= 4 and all(r[2] for r in releases[-4:])
        return (events_done and four_watchdogs_at_end) or time.monotonic() > give_up

    with MachineFloor(1.0, priority=0) as floor:  # what a bare loop at normal priority sees meanwhile
        time.sleep(0.2)  # the floor's processes start measuring (~0.1 s)
        thread.start()
        executive.run(should_stop=should_stop)
    thread.join(5.0)

    triggered = [r for r in releases if r[1]]
    assert len(triggered) == event_count  # every event released exactly one cycle
    assert all(r[1] != r[2] for r in releases)  # exactly one of triggered / watchdog
    assert [r[3] for r in releases] == list(range(len(releases)))
    assert executive.watchdog_releases == len(releases) - event_count >= 4
    # Released by the event: median delay well under a period even under load.
    delays_ms = sorted((release[0] - sent) / 1e6 for release, sent in zip(triggered, sent_ns))
    assert delays_ms[0] >= 0.0 and delays_ms[len(delays_ms) // 2] < 5.0 + floor.result["p50_us"] / 1e3
    # Once events stop, releases come at the watchdog interval, never sooner.
    previous_ns = triggered[-1][0]
    after_last_event = [r for r in releases if r[0] > previous_ns]
    assert len(after_last_event) >= 4 and all(r[2] for r in after_last_event)
    for release_ns, _, _, _, scheduled_ns in after_last_event:
        # Due one watchdog interval after the previous release, released no sooner.
        assert scheduled_ns - previous_ns == round(watchdog_s * 1e9)
        assert release_ns >= scheduled_ns
        previous_ns = release_ns


def test_trigger_clock_survives_a_failing_driver(caplog):
    def broken(timeout_s):
        raise OSError("bus off")

    clock = TriggerClock(broken, PERIOD_S, 0.015)
    flags = []
    executive = Executive(clock, [RateGroup("control", 1, [lambda info: flags.append(info.watchdog)])])
    with caplog.at_level(logging.ERROR, logger="flightsw.timing.clocks"):
        started = time.monotonic()
        executive.run(should_stop=_stop_after(4))
        elapsed = time.monotonic() - started
    assert flags == [True] * 4
    assert clock.trigger_errors == 4
    assert len(caplog.records) == 1
    assert elapsed >= 4 * 0.015 * 0.99  # waited for the watchdog, did not spin through


# -- validation -------------------------------------------------------------------


def test_invalid_configuration_is_rejected_with_messages():
    ok = [lambda info: None]
    with pytest.raises(ValueError, match="period_s"):
        WallClock(0.0)
    with pytest.raises(ValueError, match="spin_s"):
        WallClock(0.01, spin_s=0.02)
    with pytest.raises(ValueError, match="watchdog_s"):
        TriggerClock(lambda t: True, 0.01, 0.005)
    with pytest.raises(TypeError):
        TriggerClock(None, 0.01, 0.02)
    with pytest.raises(ValueError, match="phase"):
        RateGroup("tlm", 10, ok, phase=10)
    with pytest.raises(ValueError, match="divisor"):
        RateGroup("tlm", 0, ok)
    with pytest.raises(TypeError, match="not callable"):
        RateGroup("tlm", 1, [42])
    with pytest.raises(ValueError, match="base group"):
        Executive(WallClock(0.01), [RateGroup("tlm", 10, ok)])
    with pytest.raises(ValueError, match="unique"):
        Executive(WallClock(0.01), [RateGroup("a", 1, ok), RateGroup("a", 10, ok)])
    with pytest.raises(ValueError, match="slip_threshold_s"):
        Executive(WallClock(0.01), [RateGroup("a", 1, ok)], slip_threshold_s=0)
    with pytest.raises(ValueError, match="duration_s"):
        Executive(WallClock(0.01), [RateGroup("a", 1, ok)]).run(duration_s=-1)
    with pytest.raises(RuntimeError, match="start"):
        WallClock(0.01).wait(CycleInfo())


# -- apply_realtime -----------------------------------------------------------------


def test_apply_realtime_reports_lines_and_never_raises_in_a_real_process():
    # Its own process: SCHED_FIFO and mlockall must not leak into the test run.
    code = (
        "from flightsw.timing.realtime import apply_realtime\n"
        "lines = apply_realtime(10, [0], True)\n"
        "print(len(lines)); print('\\n'.join(lines))\n"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    count, *lines = result.stdout.splitlines()
    assert int(count) == 3 == len(lines)
    assert lines[0].startswith("SCHED_FIFO 10 ") and ("applied" in lines[0] or "refused" in lines[0])
    assert lines[1].startswith("CPU affinity [0] ")
    assert lines[2].startswith("mlockall")


def test_processes_started_from_the_realtime_loop_run_at_normal_priority():
    """SCHED_RESET_ON_FORK: a child (the ground-link process) must not inherit SCHED_FIFO."""
    code = (
        "import os, subprocess, sys\n"
        "from flightsw.timing.realtime import apply_realtime\n"
        "line = apply_realtime(10, None, False)[0]\n"
        "if 'applied' not in line: print('refused'); sys.exit(0)\n"
        "child = subprocess.run([sys.executable, '-c', 'import os; print(os.sched_getscheduler(0))'],\n"
        "                       capture_output=True, text=True, check=True)\n"
        "print(os.sched_getscheduler(0) & 0xFF, child.stdout.strip())\n"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    if result.stdout.strip() == "refused":
        pytest.skip("SCHED_FIFO not permitted here")
    parent, child = map(int, result.stdout.split())
    assert (parent, child) == (os.SCHED_FIFO, os.SCHED_OTHER)


def test_apply_realtime_refusals_are_reported_not_raised(monkeypatch, caplog):
    def refuse(*args):
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    monkeypatch.setattr(os, "sched_setaffinity", refuse)
    monkeypatch.setattr(realtime, "_mlockall", refuse)
    with caplog.at_level(logging.WARNING, logger="flightsw.timing.realtime"):
        lines = apply_realtime(80, [0], True)
    assert len(lines) == 3
    assert lines[0].startswith("SCHED_FIFO 80 refused: [Errno 1] Operation not permitted; running SCHED_")
    assert all("refused" in line for line in lines)
    assert len(caplog.records) == 3


def test_apply_realtime_validates_arguments():
    assert len(apply_realtime(None, None, False)) == 3
    for bad in (0, 100, -5):
        with pytest.raises(ValueError, match="1..99"):
            apply_realtime(bad, None, False)
    with pytest.raises(TypeError):
        apply_realtime(True, None, False)
    with pytest.raises(ValueError, match="does not exist"):
        apply_realtime(None, [os.cpu_count() + 7], False)
    with pytest.raises(ValueError, match="at least one"):
        apply_realtime(None, [], False)
    with pytest.raises(TypeError):
        apply_realtime(None, None, "yes")


# -- tools/bench_executive.py -------------------------------------------------------

_BENCH_PATH = os.path.join(os.path.dirname(__file__), os.pardir, "tools", "bench_executive.py")


def _load_bench():
    import importlib.util

    spec = importlib.util.spec_from_file_location("bench_executive", _BENCH_PATH)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_bench_reads_cyclictest_histogram_percentiles():
    rng = np.random.default_rng(7)
    latencies_us = rng.gamma(3.0, 12.0, size=5000).astype(int)
    counts = np.bincount(latencies_us)
    lines = ["# /dev/cpu_dma_latency set to 0us", "# Histogram"]
    lines += [f"{us:06d} {n:06d}" for us, n in enumerate(counts)]
    lines += [f"# Total: {counts.sum():09d}", f"# Min Latencies: {latencies_us.min():05d}",
              f"# Max Latencies: {latencies_us.max():05d}", "# Histogram Overflows: 00000"]
    summary = _load_bench().parse_cyclictest_histogram("\n".join(lines))
    assert summary["count"] == 5000
    for key, percent in (("p50", 50), ("p99", 99), ("p999", 99.9)):
        assert summary[key] == np.percentile(latencies_us, percent, method="inverted_cdf")
    assert summary["max"] == latencies_us.max()


def test_bench_runs_and_prints_the_table():
    result = subprocess.run(
        [sys.executable, _BENCH_PATH, "--duration", "0.3", "--priority", "0"],
        capture_output=True, text=True, timeout=60,
    )
    assert result.returncode == 0, result.stderr
    assert "executive control group start" in result.stdout
    assert "cyclictest" in result.stdout
    assert "p99.9" in result.stdout


def test_flight_software_keeps_numpy_to_one_thread():
    """A BLAS worker thread would inherit SCHED_FIFO and the CPU pin and starve the loop."""
    code = ("import flightsw, numpy, os; numpy.ones((300, 300)) @ numpy.ones((300, 300)); "
            "print(len(os.listdir('/proc/self/task')))")
    env = {k: v for k, v in os.environ.items()
           if k not in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                         timeout=60, check=True)
    assert out.stdout.strip() == "1"
