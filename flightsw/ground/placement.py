"""Where the ground link runs: the placements ``[mavlink].process`` names.

=========  =================================================================================
name       what starts it
=========  =================================================================================
separate   `start_separate`: a `GroundPort` in the telemetry group, feeding the ground-link
           process (:mod:`flightsw.ground.process`) from shared memory; the default
inline     `start_inline`: the `GroundLink` itself in the telemetry group, on a `LocalVehicle`
=========  =================================================================================

Why "separate" is the default: :mod:`flightsw.ground.vehicle`. Each entry
imports what it starts only when it is called, so this table (which the
config reads for its choices) costs the flight process nothing, and pymavlink
is imported in the flight process only by ``inline``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any, Protocol

if TYPE_CHECKING:
    from flightsw.base.events import EventReporter
    from flightsw.ground.vehicle import FlightAccess, GroundSettings


class GroundTask(Protocol):
    """The telemetry group's ground-link task, whichever the placement.

    Attributes
    ----------
    rate_hz : int
        Calls per second the telemetry group must make.
    events : EventReporter
        The ground side's own events in this process (counted into the run's summary).
    """

    rate_hz: int
    events: EventReporter

    def __call__(self, info: Any) -> None:
        ...

    def counters(self) -> dict[str, int]:
        """The ground link's counters since start.

        Returns
        -------
        dict of str to int
            Counter name -> count.
        """
        ...

    def close(self) -> None:
        """Stop the link and release its port (and process), logging the counters."""
        ...


def start_separate(settings: GroundSettings, access: FlightAccess, early: Any = None) -> GroundTask:
    """Start the ground-link process and return the flight side's task for it.

    Parameters
    ----------
    settings : GroundSettings
        What the link needs of the config.
    access : FlightAccess
        The vehicle the task publishes and serves requests on.
    early : flightsw.ground.process.EarlyGroundProcess, optional
        A ground-link process started early in boot, taken over instead of a new one.

    Returns
    -------
    GroundTask
        A `flightsw.ground.port.GroundPort`, once the process reports its link up.
    """
    from flightsw.ground.port import GroundPort  # no pymavlink: that is in the child
    return GroundPort(settings, access, early=early)


#: Log download inline: LOG_DATA frames per link tick (50 Hz × 90 B = 4.5 kB/s, more than a 57,600-baud
#: radio leaves to logs), so a download cannot take the telemetry group's time budget.
INLINE_LOG_FRAMES_PER_TICK = 1

#: A streamed parameter list inline: PARAM_VALUE per link tick, as on a serial radio. Over UDP the link
#: would send the whole list (8 values, ~80 us measured on loopback) in the telemetry group's one tick.
INLINE_PARAMS_PER_TICK = 2


def start_inline(settings: GroundSettings, access: FlightAccess) -> GroundTask:
    """Open the ground link in this process.

    Parameters
    ----------
    settings : GroundSettings
        What the link needs of the config.
    access : FlightAccess
        The vehicle the link reads and asks things of.

    Returns
    -------
    GroundTask
        A `flightsw.ground.link.GroundLink` on a `flightsw.ground.vehicle.LocalVehicle`.
    """
    from flightsw.ground.link import GroundLink  # pymavlink in this process only here
    from flightsw.ground.vehicle import LocalVehicle
    return GroundLink(settings, LocalVehicle(access), log_frames_per_tick=INLINE_LOG_FRAMES_PER_TICK,
                      params_per_tick=INLINE_PARAMS_PER_TICK)


#: Placement name -> what starts it; ``[mavlink].process`` is one of the names.
PLACEMENTS: dict[str, Callable[[GroundSettings, FlightAccess], GroundTask]] = {
    "separate": start_separate,
    "inline": start_inline,
}
