"""The timing layer's config sections: [clock] and [realtime]."""

from __future__ import annotations

from dataclasses import dataclass

from flightsw.base.schema import spec
from flightsw.timing.clocks import CLOCK_SOURCES


@dataclass(frozen=True)
class ClockSection:
    """[clock]: what releases the cycles.

    Attributes
    ----------
    source : str
        A name of `flightsw.timing.clocks.CLOCK_SOURCES`: ``wall``, absolute
        deadlines on CLOCK_MONOTONIC; ``gyro``, each new valid gyro sample
        (lockstep simulation uses it).
    spin_s : float
        Wall clock: busy-spin before each deadline, s.
    watchdog_s : float
        Gyro clock: release a degraded cycle after this long without a sample, s.
    """

    source: str = spec(choices=tuple(CLOCK_SOURCES))
    spin_s: float = spec(ge=0.0, lt=0.01, default=0.0002)
    watchdog_s: float = spec(gt=0.0, le=60.0, default=0.015)


@dataclass(frozen=True)
class RealtimeSection:
    """[realtime]: what `flightsw.timing.realtime.apply_realtime` asks of the OS, where permitted.

    Attributes
    ----------
    sched_fifo_priority : int
        SCHED_FIFO priority 1..99; 0 stays SCHED_OTHER.
    cpu_affinity : list of int
        CPUs to pin to; empty leaves the affinity as is.
    lock_memory : bool
        ``mlockall(MCL_CURRENT | MCL_FUTURE)``.
    """

    sched_fifo_priority: int = spec(ge=0, le=99, default=0)
    cpu_affinity: list[int] = spec(default=[])
    lock_memory: bool = spec(default=False)
