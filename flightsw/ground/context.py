"""What the parts of the ground link share: who the link is, how a frame goes out, the clock, the snapshot.

`flightsw.ground.link.GroundLink` composes one part per job (telemetry, the
parameter service, commands, missions and FTP, STATUSTEXT); each writes its
answers through the one `LinkContext`, so that every frame takes the next
sequence number of the one pymavlink ``MAVLink`` object and goes out with the
next write of the one transport.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

os.environ.setdefault("MAVLINK20", "1")  # for any mavutil user in this process

from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from flightsw.base.events import EventReporter  # noqa: E402
from flightsw.ground.vehicle import VehicleState  # noqa: E402

SYSTEM_ID = 1
COMPONENT_ID = mavlink.MAV_COMP_ID_AUTOPILOT1


@dataclass(slots=True)
class LinkContext:
    """The link's shared means, handed to each of its parts.

    Parameters
    ----------
    pack : callable
        ``pack(cls, *wire_fields) -> bytes`` (`flightsw.ground.framing.TelemetryFramer.pack`).
    write : callable
        ``write(frame)``: queues a frame on the transport.
    clock_ns : callable
        Monotonic time in ns.
    start_ns : int
        CLOCK_MONOTONIC at flight-software start: the time since boot the messages carry.
    events : EventReporter
        Tells the ground events (`flightsw.ground.events`); its queue is the link's STATUSTEXT queue.
    state : VehicleState or None
        The snapshot of this tick (None before the first one); the link sets it each call.
    """

    pack: Callable[..., bytes]
    write: Callable[[bytes], None]
    clock_ns: Callable[[], int]
    start_ns: int
    events: EventReporter
    state: VehicleState | None = None

    def boot_ms(self) -> int:
        """Milliseconds since flight-software start, as the messages' ``time_boot_ms`` carries them.

        Returns
        -------
        int
            Wrapped to 32 bits.
        """
        return ((self.clock_ns() - self.start_ns) // 1_000_000) & 0xFFFFFFFF


def for_us(msg: Any) -> bool:
    """Whether a message with a target is addressed to this vehicle (or to all).

    Parameters
    ----------
    msg : MAVLink message
        One with ``target_system`` and ``target_component``.

    Returns
    -------
    bool
        True for this system and component, or a broadcast (0).
    """
    return (msg.target_system in (0, SYSTEM_ID)
            and msg.target_component in (0, COMPONENT_ID))


def is_small_int(value: float) -> bool:
    """A COMMAND_LONG float that is a whole number a mode or flag field can hold.

    Parameters
    ----------
    value : float
        The parameter.

    Returns
    -------
    bool
        True for a finite whole number in [0, 65535].
    """
    return math.isfinite(value) and value == int(value) and 0 <= value <= 0xFFFF


def text_of(field: Any) -> str:
    """A MAVLink char field as text, its NUL padding dropped.

    Parameters
    ----------
    field : bytes or str
        The field as pymavlink or `flightsw.ground.framing.FrameReader` gives it.

    Returns
    -------
    str
        The text.
    """
    if isinstance(field, bytes):
        field = field.decode("ascii", "replace")
    return field.rstrip("\x00")
