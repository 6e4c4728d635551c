"""Debug fault injection for tests of the supervision: control cycles that overrun from inside.

``[debug].stall_control_after_s`` (test use only; 0 = off, and then nothing
is wired): see `ControlStall`.
"""

from __future__ import annotations

import logging
import time

_log = logging.getLogger("flightsw")


class ControlStall:
    """Debug fault injection (``[debug].stall_control_after_s``): control cycles that overrun.

    Runs in the control group after the loop; from ``after_s`` after its
    first call, each cycle sleeps ``cycle_s`` (longer than the period: every
    cycle overruns; several seconds: the loop hangs). Wired only when set, so
    a flight without it pays nothing. Test use only.

    Parameters
    ----------
    after_s : float
        Seconds after the first control cycle when the stall starts.
    cycle_s : float
        Sleep per stalled cycle, s.
    """

    def __init__(self, after_s: float, cycle_s: float) -> None:
        self.after_ns = round(after_s * 1e9)
        self.cycle_s = cycle_s
        self.first_ns: int | None = None
        self.stalling = False

    def __call__(self, info) -> None:
        now = time.monotonic_ns()
        if self.first_ns is None:
            self.first_ns = now
        if not self.stalling:
            if now - self.first_ns < self.after_ns:
                return
            self.stalling = True
            # Both clocks: a test compares the unix time with the kernel's receive stamps.
            _log.warning("debug: control stall starts at monotonic %.6f s, unix %.6f s (%.3f s per cycle)",
                         now * 1e-9, time.time(), self.cycle_s)
        time.sleep(self.cycle_s)
