"""Cycle release clocks for the executive: one interface, two sources.

A clock decides *when* a cycle is released and says how that release went in
a reused `CycleInfo` (no allocation per cycle). The executive does the rest.

- `WallClock`: absolute deadlines on CLOCK_MONOTONIC, release k at
  ``t0 + k * period``. Used for real-time flight when the control loop owns
  the sampling instant.
- `TriggerClock`: released by an external event (a new valid gyro sample, a
  simulator tick), with a watchdog release if the event does not come. The
  lockstep simulation uses only this clock, so the flight software runs on
  sample arrival and cannot tell simulated from real time (icd.md).

The interface both implement, and the executive takes, is `Clock`:
``period_ns``, ``absolute_schedule``, ``start()`` called once before the first
cycle, ``wait(info)`` blocking until the next release and filling ``info``.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Protocol, runtime_checkable

from flightsw.base.events import EventReporter
from flightsw.timing import events

if TYPE_CHECKING:  # settings.py takes its choices from here
    from flightsw.timing.settings import ClockSection

__all__ = ["CycleInfo", "Clock", "Interruptible", "WallClock", "TriggerClock", "CLOCK_SOURCES"]

_log = logging.getLogger(__name__)

_monotonic_ns = time.monotonic_ns
_sleep = time.sleep

#: TriggerClock: longest single wait for the trigger, so a stop request (SIGTERM)
#: is seen within it even while the watchdog is long (lockstep simulation).
STOP_POLL_NS = 100_000_000


class CycleInfo:
    """Release information of the current cycle, reused every cycle.

    Attributes
    ----------
    index : int
        Release number. Wall clock: the release point on the grid, so
        ``scheduled_ns == t0 + index * period`` and the index jumps over
        skipped release points. Trigger clock: count of releases.
    release_ns : int
        CLOCK_MONOTONIC time at which the cycle was released.
    scheduled_ns : int
        Wall clock: the scheduled release time. Trigger clock: the time the
        trigger was seen, or the watchdog deadline for a watchdog release.
    late_ns : int
        ``release_ns - scheduled_ns``.
    period_error_ns : int
        Wall clock: ``release_ns - scheduled_ns``. Trigger clock: interval
        since the previous release minus the nominal period (0 on the first).
    triggered : bool
        True when an external event released the cycle.
    watchdog : bool
        True when the trigger did not come and the watchdog released the
        cycle (degraded).
    slips_before : int
        Release points skipped just before this one because the previous cycle
        ran past them (wall clock; always 0 for the trigger clock).
    """

    __slots__ = (
        "index",
        "release_ns",
        "scheduled_ns",
        "late_ns",
        "period_error_ns",
        "triggered",
        "watchdog",
        "slips_before",
    )

    def __init__(self):
        self.index = -1
        self.release_ns = 0
        self.scheduled_ns = 0
        self.late_ns = 0
        self.period_error_ns = 0
        self.triggered = False
        self.watchdog = False
        self.slips_before = 0

    def __repr__(self) -> str:
        fields = ", ".join(f"{name}={getattr(self, name)!r}" for name in self.__slots__)  # its own slots
        return f"CycleInfo({fields})"


@runtime_checkable
class Clock(Protocol):
    """What the executive needs from a clock: `WallClock` and `TriggerClock` implement it.

    Attributes
    ----------
    period_ns : int
        Nominal release period, ns: the deadline of every cycle and the base
        of the load.
    absolute_schedule : bool
        True when releases are due on a grid (``CycleInfo.scheduled_ns`` is
        the grid point), False when an event releases them.

    Notes
    -----
    A clock that waits on an event may also offer ``interrupt()`` (it is then
    `Interruptible`), which the executive calls on a stop request to end a long
    wait early.
    """

    period_ns: int
    absolute_schedule: bool

    def start(self) -> None:
        """Reset the time origin; called once just before the first cycle."""

    def wait(self, info: CycleInfo) -> None:
        """Block until the next release and fill ``info`` in place.

        Parameters
        ----------
        info : CycleInfo
            Reused record, overwritten in place.
        """


@runtime_checkable
class Interruptible(Protocol):
    """A clock whose wait a stop request can end early (`TriggerClock`)."""

    def interrupt(self) -> None:
        """End the current or next wait soon; safe from a signal handler."""


def _check_period_s(name: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise TypeError(f"{name} must be a number of seconds, got {type(value).__name__}")
    if not (math.isfinite(value) and value > 0.0):
        raise ValueError(f"{name} must be finite and > 0 s, got {value!r}")
    return float(value)


class WallClock(Clock):
    """Drift-free periodic releases on absolute CLOCK_MONOTONIC deadlines.

    Release k is due at ``t0 + k * period_ns``, t0 being the first release
    after `start`, so errors never accumulate. `wait` sleeps (``time.sleep``,
    clock_nanosleep on CLOCK_MONOTONIC on Linux) until ``deadline - spin_s``
    and busy-spins the rest, because a sleeping thread wakes with tens to
    hundreds of µs of latency (timer slack, scheduler) while the spin is
    exact to a clock read. The sleep length is recomputed from the absolute
    deadline every cycle; nothing ever sleeps a whole period.

    If the executive comes back after one or more release points already
    passed (an overrun), those release points are skipped, not run back to
    back: a catch-up burst would feed the control law stale samples at the
    wrong spacing. The next release is the first future grid point and the
    number skipped is reported in ``CycleInfo.slips_before``.

    Parameters
    ----------
    period_s : float
        Release period, e.g. 0.01 for the paper's T_s = 10 ms.
    spin_s : float, default 0.0002
        Busy-spin time before each deadline; 0 sleeps all the way.
    """

    absolute_schedule = True

    def __init__(self, period_s: float, spin_s: float = 0.0002):
        period_s = _check_period_s("period_s", period_s)
        if isinstance(spin_s, bool) or not isinstance(spin_s, (int, float)):
            raise TypeError(f"spin_s must be a number of seconds, got {type(spin_s).__name__}")
        if not (math.isfinite(spin_s) and 0.0 <= spin_s < period_s):
            raise ValueError(f"spin_s must be in [0, period_s={period_s}) s, got {spin_s!r}")
        self.period_s = period_s
        self.spin_s = float(spin_s)
        self.period_ns = round(period_s * 1e9)
        self.spin_ns = round(spin_s * 1e9)
        self.t0_ns: int | None = None
        self._next_index = 0
        self._started = False

    def start(self) -> None:
        """Restart the grid: the next `wait` releases index 0 at once and sets t0."""
        self.t0_ns = None
        self._next_index = 0
        self._started = True

    def wait(self, info: CycleInfo) -> None:
        """Block until the next release point and fill `info`.

        Parameters
        ----------
        info : CycleInfo
            Reused record, overwritten in place.
        """
        now_ns = _monotonic_ns()
        if self.t0_ns is None:
            if not self._started:
                raise RuntimeError("WallClock.wait called before start()")
            # t0 is the first release itself, so it cannot be "missed".
            self.t0_ns = now_ns
        period_ns = self.period_ns
        index = self._next_index
        deadline_ns = self.t0_ns + index * period_ns
        skipped = 0
        if now_ns > deadline_ns:
            # Returned past release point `index` (and maybe more): skip every
            # point already in the past, release at the first future one.
            skipped = (now_ns - deadline_ns) // period_ns + 1
            index += skipped
            deadline_ns += skipped * period_ns
        sleep_ns = deadline_ns - self.spin_ns - now_ns
        if sleep_ns > 0:
            _sleep(sleep_ns * 1e-9)
        now_ns = _monotonic_ns()
        while now_ns < deadline_ns:
            now_ns = _monotonic_ns()
        self._next_index = index + 1
        late_ns = now_ns - deadline_ns
        info.index = index
        info.release_ns = now_ns
        info.scheduled_ns = deadline_ns
        info.late_ns = late_ns
        info.period_error_ns = late_ns
        info.triggered = False
        info.watchdog = False
        info.slips_before = skipped


class TriggerClock(Clock):
    """Releases a cycle on an external event, with a watchdog release.

    Parameters
    ----------
    wait_for_trigger : callable(timeout_s: float) -> bool
        Supplied by a driver: blocks up to ``timeout_s`` for the event (e.g.
        "a new valid gyro sample arrived") and returns True if it came. It
        must block rather than return False at once, or this clock polls it
        in a loop until the watchdog deadline.
    period_s : float
        Nominal period of the events, used for the period error
        (interval - nominal) and by the executive for deadlines and load.
    watchdog_s : float
        If no event comes within this time after the previous release, the
        cycle is released anyway and flagged ``watchdog`` (degraded), so
        telemetry and health keep running while the sensor is silent.
        Must be >= period_s. For lockstep simulation choose it longer than the
        simulator's slowest step.
    reporter : EventReporter, optional
        Tells a trigger fault (the flight process's one reporter); default one of its own.

    Notes
    -----
    `interrupt` (the executive's stop request) ends a wait within
    ``STOP_POLL_NS`` as a watchdog release, which the executive does not run.

    An exception from `wait_for_trigger` is counted in `trigger_errors`,
    told once per exception type (``TRIGGER_ERROR``), and treated as "no event": the clock
    sleeps to the watchdog deadline and makes a watchdog release. A failing
    driver thus degrades the rate instead of killing the loop.
    """

    absolute_schedule = False

    def __init__(self, wait_for_trigger: Callable[[float], bool], period_s: float, watchdog_s: float,
                 reporter: EventReporter | None = None):
        if not callable(wait_for_trigger):
            raise TypeError("wait_for_trigger must be callable(timeout_s) -> bool")
        period_s = _check_period_s("period_s", period_s)
        watchdog_s = _check_period_s("watchdog_s", watchdog_s)
        if watchdog_s < period_s:
            raise ValueError(
                f"watchdog_s ({watchdog_s} s) must be >= period_s ({period_s} s), "
                "or the watchdog would pre-empt every normal trigger"
            )
        self._wait_for_trigger = wait_for_trigger
        self.period_s = period_s
        self.watchdog_s = watchdog_s
        self.period_ns = round(period_s * 1e9)
        self.watchdog_ns = round(watchdog_s * 1e9)
        self.trigger_errors = 0
        #: Tells a trigger fault (`flightsw.timing.events.TRIGGER_ERROR`, once per exception type; all
        #: counted in `trigger_errors`).
        self.reporter = reporter if reporter is not None else EventReporter(_log)
        self._last_release_ns: int | None = None
        self._index = 0
        self._first = True
        self._interrupted = False

    def start(self) -> None:
        """Start the watchdog from now; the first event releases index 0."""
        self._last_release_ns = _monotonic_ns()
        self._index = 0
        self._first = True
        self._interrupted = False

    def interrupt(self) -> None:
        """End the current or next wait soon (a flag: safe from a signal handler)."""
        self._interrupted = True

    def wait(self, info: CycleInfo) -> None:
        """Block until the trigger or the watchdog releases a cycle; fill `info`.

        Parameters
        ----------
        info : CycleInfo
            Reused record, overwritten in place.
        """
        if self._last_release_ns is None:
            raise RuntimeError("TriggerClock.wait called before start()")
        previous_ns = self._last_release_ns
        watchdog_deadline_ns = previous_ns + self.watchdog_ns
        wait_for_trigger = self._wait_for_trigger
        triggered = False
        now_ns = _monotonic_ns()
        while True:
            remaining_ns = watchdog_deadline_ns - now_ns
            if remaining_ns > STOP_POLL_NS:
                remaining_ns = STOP_POLL_NS
            try:
                triggered = bool(wait_for_trigger(remaining_ns * 1e-9 if remaining_ns > 0 else 0.0))
            except Exception as exc:  # a driver fault must not kill the loop
                self._count_trigger_error(exc)
                remaining_ns = watchdog_deadline_ns - _monotonic_ns()
                if remaining_ns > 0:
                    _sleep(remaining_ns * 1e-9)
                now_ns = _monotonic_ns()
                break
            now_ns = _monotonic_ns()
            if triggered or now_ns >= watchdog_deadline_ns or self._interrupted:
                break
        info.index = self._index
        info.release_ns = now_ns
        info.scheduled_ns = now_ns if triggered else watchdog_deadline_ns
        info.late_ns = 0 if triggered else now_ns - watchdog_deadline_ns
        if self._first:
            info.period_error_ns = 0
            self._first = False
        else:
            info.period_error_ns = now_ns - previous_ns - self.period_ns
        info.triggered = triggered
        info.watchdog = not triggered
        info.slips_before = 0
        self._index += 1
        self._last_release_ns = now_ns

    def _count_trigger_error(self, exc: Exception) -> None:
        self.trigger_errors += 1
        kind = type(exc).__name__
        self.reporter.emit(events.TRIGGER_ERROR, kind, exc_info=exc, kind=kind, error=exc)


def _wall_clock(section: ClockSection, period_s: float, wait_for_sample: Callable[[float], bool],
                reporter: EventReporter | None = None) -> Clock:
    return WallClock(period_s, section.spin_s)  # it tells nothing: a late release is the executive's slip


def _gyro_clock(section: ClockSection, period_s: float, wait_for_sample: Callable[[float], bool],
                reporter: EventReporter | None = None) -> Clock:
    return TriggerClock(wait_for_sample, period_s, max(section.watchdog_s, period_s), reporter=reporter)


#: The clock sources by name, what ``[clock].source`` and ``--clock`` choose from:
#: ``CLOCK_SOURCES[name](section, period_s, wait_for_sample, reporter)`` -> a `Clock`, ``section``
#: being the config's [clock], ``wait_for_sample`` the device link's and ``reporter`` the
#: flight process's event reporter. "wall": release on CLOCK_MONOTONIC deadlines (the cycle
#: polls the link); "gyro": each new gyro sample releases the cycle, the watchdog at the latest.
CLOCK_SOURCES: dict[str, Callable[[ClockSection, float, Callable[[float], bool], EventReporter | None], Clock]] = {
    "wall": _wall_clock,
    "gyro": _gyro_clock,
}
