"""The simulated devices' side of each flight transport: what ``hil sim --transport`` opens.

:data:`SIM_TRANSPORTS` maps each name of the flight software's transports
(:data:`flightsw.devices.transports.TRANSPORTS`) to what opens the devices'
side of it from ``hil sim``'s arguments: the ICD's CAN frames on a python-can
bus (:class:`hil.sim.can_frames.DeviceFrames`) or PX4's HIL MAVLink messages
(:class:`hil.sim.mavlink_frames.MavlinkDeviceFrames`).
"""

from __future__ import annotations

import argparse
import logging

from flightsw.base.errors import BusUnavailableError, ConfigError
from flightsw.control.airframe import AirframeConfig
from flightsw.devices.can_bus import choose_default_bus, open_bus
from hil.sim.can_frames import DeviceFrames
from hil.sim.link import SimDeviceLink

__all__ = ["SIM_TRANSPORTS"]

_log = logging.getLogger("hil.sim")


def _can_devices(args: argparse.Namespace, cfg: AirframeConfig) -> tuple[SimDeviceLink, str]:
    """The devices as CAN frames on the bus of ``--bus-*`` (chosen as ``hil run`` does when not given)."""
    interface, channel = args.bus_interface, args.bus_channel
    if interface is None:
        interface, default_channel, reason = choose_default_bus()
        channel = channel or default_channel
        _log.info("bus: %s %s (%s)", interface, channel, reason)
    elif channel is None:
        raise ConfigError("--bus-channel is needed with --bus-interface")
    kwargs = {"port": args.bus_port} if args.bus_port is not None and interface == "udp_multicast" else {}
    try:
        frames = DeviceFrames(open_bus(interface, channel, **kwargs))
    except (BusUnavailableError, ValueError) as exc:
        raise BusUnavailableError(f"cannot open the bus: {exc}") from exc
    return frames, f"bus {interface}:{channel}"


def _mavlink_devices(args: argparse.Namespace, cfg: AirframeConfig) -> tuple[SimDeviceLink, str]:
    """The devices as PX4's HIL MAVLink messages to ``--mavlink-url``."""
    from hil.sim.mavlink_frames import MavlinkDeviceFrames  # pymavlink only for this transport

    try:
        frames = MavlinkDeviceFrames(args.mavlink_url, sample_time_s=cfg.timing.sample_time_s,
                                     fin_limit_rad=cfg.actuator.fin_limit_rad)
    except (ValueError, OSError) as exc:
        raise BusUnavailableError(f"cannot open the MAVLink endpoint: {exc}") from exc
    return frames, f"mavlink {args.mavlink_url}"


#: ``--transport`` name -> what opens it, giving the devices and the link's name for the log.
SIM_TRANSPORTS = {"can": _can_devices, "mavlink": _mavlink_devices}
