"""The sd_notify protocol: tell systemd (or any supervisor on ``$NOTIFY_SOCKET``) how the service is.

One datagram per message on a Unix datagram socket (a path, or an abstract
name written ``@name``): ``READY=1`` when boot is complete, ``STATUS=...``
with the mode, ``WATCHDOG=1`` while the control loop keeps its deadlines,
``STOPPING=1`` on the way out. Sends never block and never raise: a
supervisor that is gone or slow costs a counted error, not a cycle.

The watchdog ping is a rate-group task (`WatchdogTask`), so it comes from
the executive's own thread: a hung loop sends nothing, and a loop that runs
but misses its deadlines (the control group's ``overruns`` and ``slips``)
holds the ping back too, so that systemd restarts the service.
"""

from __future__ import annotations

import logging
import os
import socket
import time
from collections.abc import Callable, MutableMapping

from flightsw.timing.executive import RateGroup

_log = logging.getLogger("flightsw")

#: The environment the protocol reads; removed once read, so child processes do not speak for us.
NOTIFY_ENV = ("NOTIFY_SOCKET", "WATCHDOG_USEC", "WATCHDOG_PID")
#: Pings per watchdog period (systemd asks for at least two; sd_watchdog_enabled(3) suggests half).
PINGS_PER_PERIOD = 3
#: Late control cycles (overruns + slips) tolerated in a ping's window, as a fraction of its cycles:
#: one late cycle on a busy host does not cost the ping; a loop late on a tenth of its cycles does.
MAX_LATE_FRACTION = 0.1


class Notifier:
    """A non-blocking sender of sd_notify messages to one socket.

    Parameters
    ----------
    address : str
        ``$NOTIFY_SOCKET``: a filesystem path, or ``@name`` for an abstract socket.

    Attributes
    ----------
    sent, errors : int
        Messages sent, and sends that failed (counted, never raised).
    """

    def __init__(self, address: str) -> None:
        self.address = "\0" + address[1:] if address.startswith("@") else address
        self.sent = 0
        self.errors = 0
        self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
        self._sock.setblocking(False)

    @classmethod
    def from_env(cls, env: MutableMapping[str, str] | None = None) -> tuple[Notifier | None, float | None]:
        """The notifier and the watchdog period the environment asks for; the variables are removed.

        Parameters
        ----------
        env : mutable mapping, optional
            Default ``os.environ``.

        Returns
        -------
        tuple
            (`Notifier` or None without ``NOTIFY_SOCKET``, the watchdog period
            in s or None: no ``WATCHDOG_USEC``, a malformed one, or a
            ``WATCHDOG_PID`` that is not this process).
        """
        env = os.environ if env is None else env
        address, usec, pid = (env.pop(name, "") for name in NOTIFY_ENV)
        if not address or address[0] not in "/@":
            return None, None
        period_s = None
        try:
            if usec and (not pid or int(pid) == os.getpid()) and int(usec) > 0:
                period_s = int(usec) * 1e-6
        except ValueError:
            _log.warning("sd_notify: ignoring WATCHDOG_USEC=%r / WATCHDOG_PID=%r", usec, pid)
        return cls(address), period_s

    def send(self, message: str) -> bool:
        """Send one message (``KEY=value`` lines).

        Parameters
        ----------
        message : str
            E.g. ``"READY=1\\nSTATUS=mode STANDBY"``.

        Returns
        -------
        bool
            Whether the datagram went out; a failure is counted in `errors`.
        """
        try:
            self._sock.sendto(message.encode(), self.address)
        except OSError:  # no listener, a full queue (non-blocking), a refused peer
            self.errors += 1
            return False
        self.sent += 1
        return True

    def close(self) -> None:
        """Close the socket."""
        self._sock.close()


class WatchdogTask:
    """A rate-group task: ``WATCHDOG=1`` while the control group keeps time, ``STATUS=`` on a mode change.

    Each run looks at the control group's counters since the previous run:
    the ping goes only if it ran at least half the cycles the time since
    then holds and at most `MAX_LATE_FRACTION` of them were late (overruns
    plus slips). A stalled or hung loop therefore stops the pings within one
    window, and a loop back from a hang does not ping for it. The first run
    (just after start) pings if the control group has run.

    Parameters
    ----------
    notifier : Notifier
        Where the messages go.
    control : RateGroup
        The control group watched.
    period_s : float
        Its period.
    status : callable() -> str
        The status line (the mode and what flies); sent when it changes.
    watchdog : bool
        Whether to ping (``WATCHDOG_USEC`` was given); else only the status.

    Attributes
    ----------
    pings, held : int
        Pings sent, and runs that held the ping back (a late or stalled loop).
    """

    def __init__(self, notifier: Notifier, control: RateGroup, period_s: float, status: Callable[[], str],
                 watchdog: bool) -> None:
        self.notifier = notifier
        self.control = control
        self.status = status
        self.watchdog = watchdog
        self.pings = 0
        self.held = 0
        self.last_status = ""
        self.period_ns = period_s * 1e9
        self._mark: tuple[int, int, int] | None = None  # (count, late, monotonic ns) at the last run

    def ready(self) -> None:
        """Boot is complete: ``READY=1`` with the status line."""
        self.last_status = self.status()
        self.notifier.send(f"READY=1\nSTATUS={self.last_status}")

    def stopping(self) -> None:
        """The clean stop has begun: ``STOPPING=1``."""
        self.notifier.send("STOPPING=1\nSTATUS=stopping")

    def counters(self) -> dict[str, int]:
        """The counts, for the run's summary.

        Returns
        -------
        dict
            pings, held (pings held back), sent (messages), errors (failed sends).
        """
        return {"pings": self.pings, "held": self.held, "sent": self.notifier.sent,
                "errors": self.notifier.errors}

    def __call__(self, info) -> None:
        text = self.status()
        if text != self.last_status:
            self.last_status = text
            self.notifier.send("STATUS=" + text)
        if not self.watchdog:
            return
        g = self.control
        count, late, now_ns = g.count, g.overruns + g.slips, time.monotonic_ns()
        mark, self._mark = self._mark, (count, late, now_ns)
        if mark is None:  # the first run, just after start: the window begins here
            mark = (0, 0, now_ns)
        cycles, late_cycles, elapsed_ns = count - mark[0], late - mark[1], now_ns - mark[2]
        at_half_rate = 2 * cycles * self.period_ns >= elapsed_ns
        if cycles > 0 and at_half_rate and late_cycles <= MAX_LATE_FRACTION * cycles:
            self.pings += 1
            self.notifier.send("WATCHDOG=1")
        else:
            self.held += 1


def watchdog_divisor(watchdog_period_s: float | None, period_s: float) -> int:
    """The notifier group's divisor: `PINGS_PER_PERIOD` pings per watchdog period, else 1 Hz.

    Parameters
    ----------
    watchdog_period_s : float or None
        ``WATCHDOG_USEC`` in s; None: no watchdog (status only, 1 Hz).
    period_s : float
        The control period.

    Returns
    -------
    int
        Base cycles between the task's runs, >= 1.
    """
    base_hz = round(1.0 / period_s)
    if watchdog_period_s is None:
        return base_hz
    divisor = int(watchdog_period_s / PINGS_PER_PERIOD / period_s)
    if watchdog_period_s < 2 * period_s:
        _log.warning("sd_notify: WATCHDOG_USEC %.3f s is too short to ping twice in it at %d Hz",
                     watchdog_period_s, base_hz)
    return max(1, min(divisor, base_hz))
