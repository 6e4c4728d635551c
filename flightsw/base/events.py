"""Events declared once: MAVLink's severities, a throttle, each layer's catalogue and the one reporter.

An event of the flight software is declared once, in its layer's catalogue
(``flightsw/<layer>/events.py``): an :class:`Event` with an id, a name, a
severity (:class:`Severity`, MAVLink's ``MAV_SEVERITY`` numbering, which
STATUSTEXT carries as is), a text template and a throttle. An
:class:`EventReporter` (one per process) tells an occurrence: it counts it,
asks the throttle, logs the text at the one level its severity maps to
(`Severity.log_level`) and queues it for the ground link's STATUSTEXT, so the
log record, the ground's text and the run summary's counts come from the same
declaration. A condition that repeats every cycle (a bus error, a task
exception, a flood) must be said, but not at 100 Hz: :class:`Throttle` decides
per kind whether this occurrence is told. This mirrors F Prime's events
(declared in a component's ``.fpp`` with id, severity, format and
``throttle = N``, and a dictionary generated from them); the docs' event
reference is generated from :data:`CATALOGUES`.
"""
from __future__ import annotations

import enum
import logging
import re
import string
import time
from collections import deque
from collections.abc import Callable, Hashable, Iterator
from dataclasses import dataclass
from typing import NamedTuple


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


# ------------------------------------------------------------------ declared events
@dataclass(frozen=True, slots=True)
class Event:
    """One event of the flight software, declared once in its layer's catalogue (as F Prime's ``.fpp`` events).

    Parameters
    ----------
    id : int
        Unique over the whole flight software; each layer's catalogue owns a block of 100.
    name : str
        UPPER_SNAKE_CASE, unique; the key of the event's count in a run's summary.
    severity : Severity
        Its MAV_SEVERITY: what STATUSTEXT carries and, through `Severity.log_level`, the log level.
    template : str
        A :meth:`str.format` template with named fields: the text the log and the ground station show.
    throttle_s : float or None
        0 (the default): every occurrence is told; a positive number: the first occurrence of a key, then
        at most one per ``throttle_s``; ``None``: once per key until :meth:`EventReporter.reset`.
    ground : bool
        Whether the event goes to the ground station as STATUSTEXT (default True); False for what only
        the onboard log needs.
    """

    id: int
    name: str
    severity: Severity
    template: str
    throttle_s: float | None = 0.0
    ground: bool = True

    def text(self, **fields: object) -> str:
        """The event's text with its fields filled in.

        Parameters
        ----------
        **fields : object
            The template's named fields.

        Returns
        -------
        str
            ``template.format(**fields)``.
        """
        return self.template.format(**fields)


class Occurrence(NamedTuple):
    """An event that occurred, with its template's fields: what a pure function hands its caller to tell.

    Parameters
    ----------
    event : Event
        The declared event.
    fields : dict
        The template's named fields.
    """

    event: Event
    fields: dict[str, object]

    @property
    def text(self) -> str:
        """The event's text with the fields filled in."""
        return self.event.text(**self.fields)


_NAME = re.compile(r"^[A-Z][A-Z0-9_]*$")
#: Every catalogue declared, by layer, in the order they were imported; the docs are generated from it.
CATALOGUES: dict[str, Catalogue] = {}


class Catalogue:
    """A layer's events: ids in one block of 100, names and ids unique over all catalogues.

    Parameters
    ----------
    layer : str
        The layer that owns the events ("control", "timing", ...).
    first_id : int
        The first id of the layer's block (a multiple of 100).
    events : tuple of Event
        The layer's events; each id within ``[first_id, first_id + 100)``.

    Raises
    ------
    ValueError
        On a duplicate id or name (in this catalogue or another), an id outside the block, a name that is
        not UPPER_SNAKE_CASE, a template that does not parse, or a second catalogue for the layer.
    """

    layer: str
    first_id: int
    _events: tuple[Event, ...]

    def __init__(self, layer: str, first_id: int, events: tuple[Event, ...]) -> None:
        if first_id % 100:
            raise ValueError(f"catalogue {layer!r}: first_id {first_id} is not a multiple of 100")
        previous = CATALOGUES.get(layer)
        if previous is not None and previous._events != events:
            raise ValueError(f"catalogue {layer!r} is declared twice")
        # The same declaration again (a module imported under a second name) replaces itself.
        others = [c for c in CATALOGUES.values() if c.layer != layer]
        taken_ids = {e.id: c.layer for c in others for e in c}
        taken_names = {e.name: c.layer for c in others for e in c}
        for event in events:
            if not first_id <= event.id < first_id + 100:
                raise ValueError(f"catalogue {layer!r}: {event.name} id {event.id} is outside "
                                 f"[{first_id}, {first_id + 100})")
            if not _NAME.match(event.name):
                raise ValueError(f"catalogue {layer!r}: event name {event.name!r} is not UPPER_SNAKE_CASE")
            if event.id in taken_ids or event.name in taken_names:
                other = taken_ids.get(event.id) or taken_names.get(event.name)
                raise ValueError(f"catalogue {layer!r}: {event.name} (id {event.id}) is declared already "
                                 f"(in {other!r})")
            try:
                list(string.Formatter().parse(event.template))
            except ValueError as exc:
                raise ValueError(f"catalogue {layer!r}: {event.name}: bad template: {exc}") from None
            taken_ids[event.id] = taken_names[event.name] = layer
        self.layer = layer
        self.first_id = first_id
        self._events = events
        CATALOGUES[layer] = self

    def __iter__(self) -> Iterator[Event]:
        return iter(self._events)

    def __len__(self) -> int:
        return len(self._events)


def fields_of(event: Event) -> list[str]:
    """The named fields of an event's template, in order.

    Parameters
    ----------
    event : Event
        The event.

    Returns
    -------
    list of str
        The field names (``"{count}"`` gives ``"count"``).
    """
    return [name for _, name, _, _ in string.Formatter().parse(event.template) if name]


class EventReporter:
    """Tells declared events: counts every occurrence, throttles, logs, and queues them for STATUSTEXT.

    One per process: the flight process's components share one, so that the ground link's STATUSTEXT
    queue, the log and the run's summary all come from the same declarations. Every occurrence is counted
    (`counts`); the event's `Event.throttle_s` decides which are told (logged at `Severity.log_level`,
    and queued for the ground when `Event.ground`).

    Parameters
    ----------
    logger : logging.Logger
        Where told events are logged; the record carries ``event_id`` and ``event_name``.
    clock_ns : callable, optional
        Monotonic time in ns for the throttles (default ``time.monotonic_ns``).
    queue_len : int, optional
        How many told events wait for the ground link at most (default 64; the oldest go first).
    """

    def __init__(self, logger: logging.Logger, clock_ns: Callable[[], int] = time.monotonic_ns,
                 queue_len: int = 64) -> None:
        self.logger = logger
        self._clock_ns = clock_ns
        #: (severity, text) of told ground events, oldest first, for STATUSTEXT.
        self.queue: deque[tuple[Severity, str]] = deque(maxlen=queue_len)
        #: Occurrences per event name, told or not.
        self.counts: dict[str, int] = {}
        self._throttles: dict[float | None, Throttle] = {}

    def emit(self, event: Event, key: Hashable = None, *, exc_info: BaseException | None = None,
             **fields: object) -> bool:
        """Count an occurrence of ``event`` and tell it unless its throttle holds it back.

        Parameters
        ----------
        event : Event
            The declared event.
        key : hashable, optional
            What the throttle tells apart within the event (a task, an exception type); None for one.
        exc_info : BaseException, optional
            An exception whose traceback the log record carries (not the ground's text).
        **fields : object
            The template's named fields.

        Returns
        -------
        bool
            True when it was told (logged, and queued for the ground when the event goes there).
        """
        return self._tell(event, key, exc_info, fields)

    def _tell(self, event: Event, key: Hashable, exc_info: BaseException | None,
              fields: dict[str, object]) -> bool:
        """Count, throttle, log and queue one occurrence (`emit`'s and `tell`'s work)."""
        self.counts[event.name] = self.counts.get(event.name, 0) + 1
        if event.throttle_s != 0.0:
            throttle = self._throttles.get(event.throttle_s)
            if throttle is None:
                throttle = self._throttles[event.throttle_s] = Throttle(event.throttle_s, self._clock_ns)
            if not throttle.allow((event.id, key)):
                return False
        text = event.text(**fields)
        self.logger.log(event.severity.log_level, "%s", text, exc_info=exc_info,
                        extra={"event_id": event.id, "event_name": event.name})
        if event.ground:
            self.queue.append((event.severity, text))
        return True

    def tell(self, occurrence: Occurrence, key: Hashable = None) -> bool:
        """:meth:`emit` an occurrence a pure function returned.

        Parameters
        ----------
        occurrence : Occurrence
            The event and its fields.
        key : hashable, optional
            As for :meth:`emit`.

        Returns
        -------
        bool
            True when it was told.
        """
        return self._tell(occurrence.event, key, None, occurrence.fields)

    def reset(self, event: Event, key: Hashable = None) -> None:
        """The condition behind ``event`` cleared: its next occurrence (for ``key``) is told again.

        Parameters
        ----------
        event : Event
            The declared event.
        key : hashable, optional
            As given to :meth:`emit`.
        """
        throttle = self._throttles.get(event.throttle_s)
        if throttle is not None:
            throttle.reset((event.id, key))

    def summary(self) -> dict[str, int]:
        """Occurrences per event name, for a run's summary.

        Returns
        -------
        dict
            ``{name: count}``, names sorted.
        """
        return dict(sorted(self.counts.items()))
