"""The executive: the one component of the flight software that owns time.

Modelled on F Prime's RateGroupDriver -> ActiveRateGroup (cycle slips counted,
RgMaxTime) and ArduPilot's scheduler performance report (long loops, max loop
time, load), in a single thread:

- a `Clock` releases each base cycle (wall-clock grid or external trigger);
- `RateGroup` s run in fixed list order in that cycle: first the base group
  (divisor 1, the 100 Hz control group: read gyro -> control step -> mix ->
  send fins), then slower groups (telemetry, health) on the ticks where
  ``index % divisor == phase``;
- per group: period error, execution time, overruns, slips and task
  exceptions are recorded without allocating per cycle.

Deadline of every group is ``release + base period``: in one thread any group
still running then delays the next control cycle, whatever its own rate.
"""

from __future__ import annotations

import gc
import logging
import math
import time
import types
from collections.abc import Callable, Sequence

from flightsw.base.events import EventReporter
from flightsw.timing import events
from flightsw.timing.clocks import Clock, CycleInfo, Interruptible
from flightsw.timing.stats import TimingStats

__all__ = ["RateGroup", "Executive"]

_log = logging.getLogger(__name__)

_monotonic_ns = time.monotonic_ns


#: The callables that name themselves (``__qualname__``); any other task (an object such as PitchLoop) has its repr.
_NAMED_CALLABLES = (types.FunctionType, types.MethodType, types.BuiltinFunctionType, type)


def _task_name(task) -> str:
    return task.__qualname__ if isinstance(task, _NAMED_CALLABLES) else repr(task)


class RateGroup:
    """An ordered list of tasks run every `divisor` base cycles.

    Parameters
    ----------
    name : str
        Group name for stats and logs, e.g. "control", "telemetry".
    divisor : int
        Runs on base ticks where ``index % divisor == phase``; 1 is the base
        (control) group, 10 gives 10 Hz and 100 gives 1 Hz at a 100 Hz base.
    tasks : sequence of callable(CycleInfo)
        Run in this order; each receives the reused `CycleInfo` and must not
        keep a reference to it beyond the call (it changes every cycle).
    phase : int, default 0
        Tick offset in [0, divisor) so slower groups do not all land on the
        same base cycle (e.g. telemetry phase 1, health phase 5).
    stats_capacity : int, default 65536
        Samples retained per timing statistic.

    Attributes
    ----------
    count, overruns, slips, errors : int
        Runs, runs that ended past their deadline, late or skipped runs,
        task exceptions.
    errors_by_kind : dict
        ``(task name, exception type name) -> count``.
    reporter : EventReporter
        Tells a task's exception (`flightsw.timing.events.TASK_ERROR`, once per kind) and a
        slip (``CYCLE_SLIP``); the `Executive` gives every group its own reporter.
    period_error, exec_time : TimingStats
        Period error and execution time of each run, ns. Period error is
        ``group start - scheduled release`` of the cycle it runs in for the
        wall clock (so it includes the groups before it), and ``interval
        between its starts - divisor * period`` for the trigger clock.

    Notes
    -----
    If the wall clock skips this group's due tick (an overrun), the group runs
    once on the next released tick instead, counts each skipped due tick as a
    slip, and then returns to its phase.
    """

    __slots__ = (
        "name",
        "divisor",
        "phase",
        "tasks",
        "_task_names",
        "count",
        "overruns",
        "slips",
        "errors",
        "errors_by_kind",
        "reporter",
        "period_error",
        "exec_time",
        "_next_due",
        "_last_start_ns",
    )

    def __init__(self, name: str, divisor: int, tasks: Sequence[Callable], phase: int = 0,
                 stats_capacity: int = 65536):
        if not isinstance(name, str) or not name:
            raise ValueError(f"rate group name must be a non-empty string, got {name!r}")
        for label, value in (("divisor", divisor), ("phase", phase)):
            if isinstance(value, bool) or not isinstance(value, int):
                raise TypeError(f"rate group {name!r}: {label} must be an int, got {type(value).__name__}")
        if divisor < 1:
            raise ValueError(f"rate group {name!r}: divisor must be >= 1, got {divisor}")
        if not 0 <= phase < divisor:
            raise ValueError(f"rate group {name!r}: phase must be in [0, {divisor}), got {phase}")
        tasks = tuple(tasks)
        for task in tasks:
            if not callable(task):
                raise TypeError(f"rate group {name!r}: task {task!r} is not callable")
        self.name = name
        self.divisor = divisor
        self.phase = phase
        self.tasks = tasks
        self._task_names = tuple(_task_name(t) for t in tasks)
        self.period_error = TimingStats(stats_capacity)
        self.exec_time = TimingStats(stats_capacity)
        self.errors_by_kind: dict[tuple[str, str], int] = {}
        self.reporter = EventReporter(_log)  # the executive's replaces it
        self.count = 0
        self.overruns = 0
        self.slips = 0
        self.errors = 0
        self._reset_schedule()

    def _reset_schedule(self) -> None:
        self._next_due = self.phase
        self._last_start_ns: int | None = None

    def _advance_due(self, index: int) -> int:
        """Set the next due tick after `index` (>= the current due tick).

        Returns the due ticks in [current due, index) that the clock skipped:
        the group runs once now, late, and keeps its phase afterwards.
        """
        divisor = self.divisor
        missed = (index - self._next_due + divisor - 1) // divisor
        self._next_due = index + 1 + (self.phase - index - 1) % divisor
        return missed

    def _record_exception(self, task_number: int, exc: Exception) -> None:
        self.errors += 1
        key = (self._task_names[task_number], type(exc).__name__)
        self.errors_by_kind[key] = self.errors_by_kind.get(key, 0) + 1
        self.reporter.emit(events.TASK_ERROR, (self.name, *key), exc_info=exc,
                           group=self.name, task=key[0], kind=key[1], error=exc)

    def _record_slip(self, slipped: int) -> None:
        # Off the 100 Hz path's common case: only a late or skipped run comes here.
        self.slips += slipped
        self.reporter.emit(events.CYCLE_SLIP, self.name, group=self.name, slips=self.slips)

    def summary(self) -> dict:
        """Counters and timing summaries (µs) of this group.

        Returns
        -------
        dict
            divisor, phase, count, overruns, slips, errors, errors_by_kind
            (``"task:ExceptionType" -> count``), and the `TimingStats.summary`
            of period_error_us and exec_us.
        """
        return dict(
            divisor=self.divisor,
            phase=self.phase,
            count=self.count,
            overruns=self.overruns,
            slips=self.slips,
            errors=self.errors,
            errors_by_kind={f"{task}:{kind}": n for (task, kind), n in self.errors_by_kind.items()},
            period_error_us=self.period_error.summary(),
            exec_us=self.exec_time.summary(),
        )


class Executive:
    """Runs rate groups on releases from one clock and keeps their timing.

    Parameters
    ----------
    clock : Clock
        Release source: a `WallClock` or a `TriggerClock` (`flightsw.timing.clocks`).
    groups : sequence of RateGroup
        Run in this order each cycle. The first must be the base group
        (divisor 1); names must be unique.
    slip_threshold_s : float, optional
        A cycle (or group run) whose period error exceeds this counts as a
        cycle slip, as does each release point the wall clock skipped.
        Default: half the clock period. With the trigger clock a late event
        and a watchdog release (interval >= watchdog_s) count too. Pass
        ``math.inf`` to count only skipped releases (e.g. lockstep, where the
        interval is the simulator's pace, not a fault of ours).
    reporter : EventReporter, optional
        Tells the groups' events (`flightsw.timing.events`: task exceptions, cycle slips): the
        flight process's one reporter; default one of the executive's own.

    Notes
    -----
    Garbage collector: `run` does ``gc.collect(); gc.freeze(); gc.disable()``
    before the first cycle and restores the previous state on exit. A
    generation-2 collection walks every tracked object (numpy, scipy,
    cantools and pymavlink bring hundreds of thousands) and can stop the
    thread for milliseconds at an unpredictable cycle; the freeze also moves
    start-up objects out of any collection someone still triggers. Memory is
    still freed by reference counting, so tasks must not build reference
    cycles per cycle: those would only be reclaimed after the run.
    """

    def __init__(self, clock: Clock, groups: Sequence[RateGroup], slip_threshold_s: float | None = None,
                 reporter: EventReporter | None = None):
        if not isinstance(clock, Clock):  # the Protocol's members, for untyped callers
            raise TypeError(f"clock {clock!r} is no Clock (period_ns, absolute_schedule, start, wait); "
                            "use WallClock or TriggerClock")
        groups = tuple(groups)
        if not groups:
            raise ValueError("at least one rate group (the base control group) is required")
        for group in groups:
            if not isinstance(group, RateGroup):
                raise TypeError(f"groups must be RateGroup instances, got {group!r}")
        if groups[0].divisor != 1:
            raise ValueError(
                f"the first rate group is the base group and must have divisor 1; "
                f"{groups[0].name!r} has {groups[0].divisor}"
            )
        names = [g.name for g in groups]
        duplicates = sorted({n for n in names if names.count(n) > 1})
        if duplicates:
            raise ValueError(f"rate group names must be unique, repeated: {duplicates}")
        period_ns = clock.period_ns
        slip_threshold_ns: float  # ns: an int, or math.inf to count only skipped releases
        if slip_threshold_s is None:
            slip_threshold_ns = period_ns // 2
        else:
            if isinstance(slip_threshold_s, bool) or not isinstance(slip_threshold_s, (int, float)):
                raise TypeError("slip_threshold_s must be a number of seconds or None")
            if math.isnan(slip_threshold_s) or slip_threshold_s <= 0.0:
                raise ValueError(f"slip_threshold_s must be > 0 s, got {slip_threshold_s!r}")
            slip_threshold_ns = math.inf if math.isinf(slip_threshold_s) else round(slip_threshold_s * 1e9)
        self.clock = clock
        self._interrupt = clock.interrupt if isinstance(clock, Interruptible) else None
        self.reporter = reporter if reporter is not None else EventReporter(_log)
        for group in groups:
            group.reporter = self.reporter
        self.groups = groups
        self.period_ns = period_ns
        self.slip_threshold_ns = slip_threshold_ns
        self.info = CycleInfo()
        self.cycles = 0
        self.cycle_slips = 0
        self.watchdog_releases = 0
        self.busy_ns = 0
        self._stop_requested = False
        self._load_mark_cycles = 0
        self._load_mark_busy_ns = 0
        self.running = False

    # -- control -------------------------------------------------------------

    def request_stop(self) -> None:
        """Ask `run` to return after the current cycle.

        Only sets a flag, so it is safe from a signal handler or another
        thread. A request made before `run` starts makes it return at once.
        A clock waiting for a trigger is told too (``interrupt``), so the run
        ends within a fraction of a second however long its watchdog.
        """
        self._stop_requested = True
        interrupt = self._interrupt
        if interrupt is not None:
            interrupt()

    def run(self, should_stop: Callable[[], bool] | None = None, duration_s: float | None = None) -> int:
        """Run cycles until stopped.

        Parameters
        ----------
        should_stop : callable() -> bool, optional
            Checked before waiting for every cycle; True ends the run.
        duration_s : float, optional
            End the run at the first release at or after this many seconds.

        Returns
        -------
        int
            Cycles run in this call.

        Notes
        -----
        Exceptions from tasks are counted per group and logged once per kind;
        the cycle goes on with the next task and the period is kept: what a
        failed control step means for safety is the caller's decision (e.g. a
        health task reading the counters). BaseException (KeyboardInterrupt,
        SystemExit) still ends the run.
        """
        if should_stop is not None and not callable(should_stop):
            raise TypeError("should_stop must be callable() -> bool or None")
        if duration_s is not None:
            if isinstance(duration_s, bool) or not isinstance(duration_s, (int, float)):
                raise TypeError("duration_s must be a number of seconds or None")
            if not (math.isfinite(duration_s) and duration_s > 0.0):
                raise ValueError(f"duration_s must be finite and > 0 s, got {duration_s!r}")
        if self.running:
            raise RuntimeError("Executive.run is already running")
        self.running = True
        cycles_before = self.cycles
        gc_was_enabled = gc.isenabled()
        # Only undo a freeze we started: objects someone froze before stay frozen.
        unfreeze_on_exit = gc.get_freeze_count() == 0
        gc.collect()
        gc.freeze()
        gc.disable()
        try:
            for group in self.groups:
                group._reset_schedule()
            end_ns = None if duration_s is None else _monotonic_ns() + round(duration_s * 1e9)
            self.clock.start()
            self._loop(should_stop, end_ns)
        finally:
            if unfreeze_on_exit:
                gc.unfreeze()
            if gc_was_enabled:
                gc.enable()
            self._stop_requested = False
            self.running = False
        return self.cycles - cycles_before

    def _loop(self, should_stop, end_ns) -> None:
        # Locals: attribute lookups are the bulk of the per-cycle overhead.
        clock_wait = self.clock.wait
        info = self.info
        groups = self.groups
        period_ns = self.period_ns
        threshold_ns = self.slip_threshold_ns
        absolute = self.clock.absolute_schedule
        monotonic_ns = _monotonic_ns
        while not self._stop_requested and not (should_stop is not None and should_stop()):
            clock_wait(info)
            if end_ns is not None and info.release_ns >= end_ns:
                break
            if self._stop_requested and info.watchdog:
                break  # stopped while waiting: no degraded cycle on the way out
            index = info.index
            deadline_ns = info.release_ns + period_ns
            self.cycles += 1
            self.cycle_slips += info.slips_before + (info.period_error_ns > threshold_ns)
            if info.watchdog:
                self.watchdog_releases += 1
            cycle_start_ns = start_ns = monotonic_ns()
            for group in groups:
                if index < group._next_due:
                    continue
                missed = group._advance_due(index)
                if absolute:
                    period_error_ns = start_ns - info.scheduled_ns
                elif group._last_start_ns is None:
                    period_error_ns = 0
                else:
                    period_error_ns = start_ns - group._last_start_ns - group.divisor * period_ns
                group._last_start_ns = start_ns
                task_number = 0
                for task in group.tasks:
                    try:
                        task(info)
                    except Exception as exc:  # counted; the caller decides safety
                        group._record_exception(task_number, exc)
                    task_number += 1
                group_end_ns = monotonic_ns()
                group.count += 1
                group.period_error.add(period_error_ns)
                group.exec_time.add(group_end_ns - start_ns)
                slipped = missed + (period_error_ns > threshold_ns)
                if slipped:
                    group._record_slip(slipped)
                if group_end_ns > deadline_ns:
                    group.overruns += 1
                start_ns = group_end_ns
            self.busy_ns += start_ns - cycle_start_ns

    # -- reporting -------------------------------------------------------------

    @property
    def load(self) -> float:
        """Fraction of the nominal period spent running groups, over all cycles."""
        if self.cycles == 0:
            return 0.0
        return self.busy_ns / (self.cycles * self.period_ns)

    def take_load(self) -> float:
        """Load since the previous call (or the start), for SYS_STATUS.

        O(1) and allocation-free, so a 1 Hz health task may call it; each call
        starts a new measuring interval.

        Returns
        -------
        float
            Busy time over cycles times the period since the previous call (0 without cycles).
        """
        cycles = self.cycles - self._load_mark_cycles
        busy_ns = self.busy_ns - self._load_mark_busy_ns
        self._load_mark_cycles = self.cycles
        self._load_mark_busy_ns = self.busy_ns
        if cycles <= 0:
            return 0.0
        return busy_ns / (cycles * self.period_ns)

    def counters(self) -> dict:
        """O(1) telemetry: cycles, slips, watchdog releases, load, per-group maxima.

        Cheap enough for a 1 Hz health/telemetry task (F Prime's RgMaxTime and
        RgCycleSlips, SYS_STATUS load), unlike `stats`. ``load`` here is over
        the whole run; use `take_load` for the load of the last interval.

        Returns
        -------
        dict
            cycles, cycle_slips, watchdog_releases, load, and per group name
            count, overruns, slips, errors, exec_max_us (None before a run).
        """
        return dict(
            cycles=self.cycles,
            cycle_slips=self.cycle_slips,
            watchdog_releases=self.watchdog_releases,
            load=self.load,
            groups={
                g.name: dict(count=g.count, overruns=g.overruns, slips=g.slips, errors=g.errors,
                             exec_max_us=None if g.exec_time.max_ns is None else g.exec_time.max_ns / 1e3)
                for g in self.groups
            },
        )

    def stats(self) -> dict:
        """All counters and per-group timing summaries.

        Computes percentiles by sorting each window (about 9 ms per full
        65536-sample window), so call it after the run or from outside the
        executive thread, never from a task; tasks use `counters`.

        Returns
        -------
        dict
            period_s, slip_threshold_s, cycles, cycle_slips, watchdog_releases,
            overruns, task_errors, load, and per group name its `RateGroup.summary`.
        """
        return dict(
            period_s=self.period_ns / 1e9,
            slip_threshold_s=self.slip_threshold_ns / 1e9,
            cycles=self.cycles,
            cycle_slips=self.cycle_slips,
            watchdog_releases=self.watchdog_releases,
            overruns=sum(g.overruns for g in self.groups),
            task_errors=sum(g.errors for g in self.groups),
            load=self.load,
            groups={g.name: g.summary() for g in self.groups},
        )

    def format_table(self) -> str:
        """Timing table: one row per group, times in µs, then totals.

        Sorts the windows like `stats`: for after the run or another thread.

        Returns
        -------
        str
            The table, lines joined by newlines.
        """
        header = (
            f"{'group':<12} {'div':>4} {'count':>8} "
            f"{'perr p50':>9} {'perr p99':>9} {'perr max':>9} "
            f"{'exec mean':>9} {'exec p50':>9} {'exec p99':>9} {'exec max':>9} "
            f"{'overruns':>8} {'slips':>6} {'errors':>6}"
        )
        lines = [header, "-" * len(header)]
        for group in self.groups:
            perr = group.period_error.summary()
            exe = group.exec_time.summary()
            lines.append(
                f"{group.name:<12.12} {group.divisor:>4} {group.count:>8} "
                f"{_us(perr['p50'])} {_us(perr['p99'])} {_us(perr['max'])} "
                f"{_us(exe['mean'])} {_us(exe['p50'])} {_us(exe['p99'])} {_us(exe['max'])} "
                f"{group.overruns:>8} {group.slips:>6} {group.errors:>6}"
            )
        lines.append(
            f"period {self.period_ns / 1e6:g} ms, cycles {self.cycles}, cycle slips {self.cycle_slips}, "
            f"watchdog releases {self.watchdog_releases}, load {100.0 * self.load:.2f} %"
        )
        return "\n".join(lines)


def _us(value) -> str:
    return f"{'-':>9}" if value is None else f"{value:>9.1f}"
