"""The timing layer's config sections: [clock] and [realtime]."""

from __future__ import annotations

from dataclasses import dataclass

from flightsw.base.schema import spec
from flightsw.timing.clocks import CLOCK_SOURCES


@dataclass(frozen=True)
class ClockSection:
    source: str = spec(choices=tuple(CLOCK_SOURCES))
    spin_s: float = spec(ge=0.0, lt=0.01, default=0.0002)
    watchdog_s: float = spec(gt=0.0, le=60.0, default=0.015)


@dataclass(frozen=True)
class RealtimeSection:
    sched_fifo_priority: int = spec(ge=0, le=99, default=0)
    cpu_affinity: list[int] = spec(default=[])
    lock_memory: bool = spec(default=False)
