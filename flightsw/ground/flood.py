"""Floods on the ground port: bad datagrams per second, and whether the port is flooded now.

Garbage on the port (a radio's noise, a misconfigured sender, an attack) is
cheap to reject but must not stop the station's requests being read. The link
counts each datagram without a frame (`FloodDetector.bad`); above
``[mavlink].flood_bad_per_s`` in one second the port is flooded, which is said
once and, while it lasts, lets an unsigned link with a known station read only
the station's datagrams (`flightsw.ground.link.GroundLink`).
"""

from __future__ import annotations

from flightsw.base.events import EventReporter
from flightsw.ground import events as ev

FLOOD_WINDOW_NS = 1_000_000_000


class FloodDetector:
    """Bad datagrams per one-second window: a flood above ``limit_per_s``.

    It starts as soon as the window's count passes the limit and ends at the
    end of a window with at most half of it; each start and end is said once
    (``report``), not every second while it lasts. (Not a `Throttle`: while
    it lasts is a state the link acts on, not a text to hold back.)

    Parameters
    ----------
    limit_per_s : int
        Bad datagrams in one second above which the port is flooded
        (``[mavlink].flood_bad_per_s``).
    events : EventReporter
        How a start and an end are said (`flightsw.ground.events.FLOOD_STARTED`, ``FLOOD_OVER``).
    now_ns : int
        Monotonic time in ns: the first window starts here.
    meanwhile : str, optional
        What the link does while a flood lasts, appended to the start's text.

    Attributes
    ----------
    active : bool
        A flood lasts.
    floods : int
        Floods started.
    dropped : int
        Datagrams dropped unread while flooded (the caller counts them here).
    """

    def __init__(self, limit_per_s: int, events: EventReporter, now_ns: int, meanwhile: str = "") -> None:
        self.limit = limit_per_s
        self._events = events
        self._meanwhile = meanwhile  # what the link does while it lasts, for the text
        self.active = False
        self.floods = 0
        self.dropped = 0
        self._bad = 0
        self._window_ns = now_ns
        self._since_ns = 0
        self._bad_in_flood = 0
        self._dropped_at_start = 0

    def bad(self, now_ns: int) -> None:
        """Count one bad datagram (or one dropped unread); a flood starts above the limit.

        Parameters
        ----------
        now_ns : int
            Monotonic time in ns.
        """
        self._bad += 1
        if not self.active and self._bad > self.limit:
            self.active = True
            self.floods += 1
            self._since_ns = now_ns
            self._bad_in_flood = 0
            self._dropped_at_start = self.dropped
            self._events.emit(ev.FLOOD_STARTED, limit=self.limit, meanwhile=self._meanwhile)

    def roll(self, now_ns: int) -> None:
        """Close the window when its second is over (called every tick); a flood may end.

        Parameters
        ----------
        now_ns : int
            Monotonic time in ns.
        """
        if now_ns - self._window_ns < FLOOD_WINDOW_NS:
            return
        if self.active:
            self._bad_in_flood += self._bad
            if self._bad <= self.limit // 2:
                self.active = False
                self._events.emit(ev.FLOOD_OVER, duration_s=(now_ns - self._since_ns) / 1e9,
                                  bad=self._bad_in_flood, dropped=self.dropped - self._dropped_at_start)
        self._bad = 0
        self._window_ns = now_ns
