"""The device-link transports by name: what ``[device_link].transport`` and ``--transport`` choose from.

Each entry opens one :class:`~flightsw.devices.link.DeviceLink`. The
transport's module is imported only when that transport is opened, so a
MAVLink flight never imports python-can or the DBC codec, and a CAN flight
never imports pymavlink.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

from flightsw.devices.link import DeviceLink

if TYPE_CHECKING:  # settings.py takes its choices from here
    from flightsw.devices.settings import BusSection, DeviceLinkSection

__all__ = ["Transport", "TRANSPORTS"]


@dataclass(frozen=True)
class Transport:
    """How to open one transport and how to name it.

    Parameters
    ----------
    open : callable
        ``open(bus, device_link, *, fin_limit_rad, sample_time_s, lockstep)``
        -> an open `DeviceLink`. ``bus`` and ``device_link`` are the config's
        [bus] and [device_link]; ``fin_limit_rad`` the control's fin limit, rad;
        ``sample_time_s`` the gyro's sample time, s; ``lockstep`` whether the
        gyro's samples release the cycles (the gyro clock).
    describe : callable
        ``describe(bus, device_link)`` -> the link's name for the flight log
        and the start-up line.
    """

    open: Callable[..., DeviceLink]
    describe: Callable[[BusSection, DeviceLinkSection], str]


def _open_can(bus: BusSection, device_link: DeviceLinkSection, *, fin_limit_rad: float,
              sample_time_s: float, lockstep: bool) -> DeviceLink:
    from flightsw.devices.can_bus import open_bus  # python-can only when CAN is chosen
    from flightsw.devices.can_link import CanDeviceLink

    return CanDeviceLink(open_bus(bus.interface, bus.channel, **bus.bus_options()),
                         max_pitch_rate_rad_s=bus.max_pitch_rate_rad_s)


def _open_mavlink(bus: BusSection, device_link: DeviceLinkSection, *, fin_limit_rad: float,
                  sample_time_s: float, lockstep: bool) -> DeviceLink:
    from flightsw.devices.mavlink_hil import MavlinkHilLink  # pymavlink only when asked for

    return MavlinkHilLink(device_link.mavlink_url, max_pitch_rate_rad_s=bus.max_pitch_rate_rad_s,
                          fin_limit_rad=fin_limit_rad, sample_time_s=sample_time_s, lockstep=lockstep)


#: "can": the ICD's CAN frames on [bus]. "mavlink": PX4-style HIL_SENSOR in,
#: HIL_ACTUATOR_CONTROLS out (simulation only), on [device_link].mavlink_url.
TRANSPORTS: dict[str, Transport] = {
    "can": Transport(_open_can, lambda bus, device_link: f"{bus.interface}:{bus.channel}"),
    "mavlink": Transport(_open_mavlink, lambda bus, device_link: f"mavlink-hil:{device_link.mavlink_url}"),
}
