"""Named events: MAVLink's severities and one throttle for "say it once / at most every N s".

A flight-software event has a severity (:class:`Severity`, MAVLink's
``MAV_SEVERITY`` numbering, which STATUSTEXT carries as is) and a kind. A
condition that repeats every cycle (a bus error, a task exception, a flood)
must be said, but not at 100 Hz: :class:`Throttle` decides, per kind, whether
this occurrence is told. The caller counts every occurrence itself; the
throttle only decides what reaches the log and the ground. This mirrors F
Prime's throttled events (``throttle = N`` on an event, reset by command).
"""

from __future__ import annotations

import enum
import logging
import time
from collections.abc import Callable, Hashable


class Severity(enum.IntEnum):
    """MAV_SEVERITY (MAVLink common.xml): lower is more urgent."""

    EMERGENCY = 0
    ALERT = 1
    CRITICAL = 2
    ERROR = 3
    WARNING = 4
    NOTICE = 5
    INFO = 6
    DEBUG = 7

    @property
    def log_level(self) -> int:
        """The Python logging level an event of this severity is logged at."""
        if self <= Severity.ERROR:
            return logging.ERROR
        if self == Severity.WARNING:
            return logging.WARNING
        if self == Severity.DEBUG:
            return logging.DEBUG
        return logging.INFO


class Throttle:
    """Per-kind gate: tell the first occurrence of a kind, then at most one per ``interval_s``.

    Parameters
    ----------
    interval_s : float or None
        Least time between two told occurrences of one kind; ``None`` (the
        default) tells each kind once only, until :meth:`reset`.
    clock_ns : callable, optional
        Monotonic time in ns (default ``time.monotonic_ns``); tests pass a
        simulated clock.

    Examples
    --------
    >>> t = Throttle()
    >>> [t.allow("crc"), t.allow("crc"), t.allow("range")]
    [True, False, True]
    """

    __slots__ = ("_interval_ns", "_clock_ns", "_last_ns", "suppressed")

    def __init__(self, interval_s: float | None = None,
                 clock_ns: Callable[[], int] = time.monotonic_ns) -> None:
        self._interval_ns = None if interval_s is None else int(interval_s * 1e9)
        self._clock_ns = clock_ns
        self._last_ns: dict[Hashable, int] = {}
        #: Occurrences per kind not told since the last told one.
        self.suppressed: dict[Hashable, int] = {}

    def allow(self, kind: Hashable = None) -> bool:
        """Whether this occurrence of ``kind`` is to be told (logged, sent).

        Parameters
        ----------
        kind : hashable, optional
            What occurred ("crc", an exception's type name, ...).

        Returns
        -------
        bool
            True for the first occurrence, and after ``interval_s`` since the
            last told one; False otherwise (counted in `suppressed`).
        """
        last = self._last_ns.get(kind)
        if last is not None:
            if self._interval_ns is None or self._clock_ns() - last < self._interval_ns:
                self.suppressed[kind] = self.suppressed.get(kind, 0) + 1
                return False
        self._last_ns[kind] = self._clock_ns() if self._interval_ns is not None else 0
        self.suppressed.pop(kind, None)
        return True

    def reset(self, kind: Hashable = None) -> None:
        """Forget ``kind`` (the condition cleared): its next occurrence is told again.

        Parameters
        ----------
        kind : hashable, optional
            The kind to forget.
        """
        self._last_ns.pop(kind, None)
        self.suppressed.pop(kind, None)


def log_throttled(logger: logging.Logger, throttle: Throttle, kind: Hashable, severity: Severity,
                  message: str, *args: object, exc_info: BaseException | None = None) -> bool:
    """Log ``message % args`` at ``severity`` if ``throttle`` allows ``kind``.

    Parameters
    ----------
    logger : logging.Logger
        Where to log.
    throttle : Throttle
        The gate, owned by the caller (one per component).
    kind : hashable
        What occurred.
    severity : Severity
        Its severity; the log level follows (`Severity.log_level`).
    message : str
        A %-format; the note "(logged once per kind, counted after)" is the
        caller's to write, since only it knows where the count is.
    *args : object
        The format's arguments.
    exc_info : BaseException, optional
        An exception whose traceback to log.

    Returns
    -------
    bool
        True when it was logged.
    """
    if not throttle.allow(kind):
        return False
    logger.log(severity.log_level, message, *args, exc_info=exc_info)
    return True
