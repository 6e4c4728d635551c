"""The devices layer's config sections: [bus] and [device_link]."""

from __future__ import annotations

from dataclasses import dataclass

from flightsw.base.schema import spec
from flightsw.devices.transports import TRANSPORTS


@dataclass(frozen=True)
class BusSection:
    interface: str = spec()
    channel: str = spec()
    max_pitch_rate_rad_s: float = spec(gt=0.0, le=2147.0, default=20.0)
    udp_port: int = spec(ge=0, le=65535, default=0)   # udp_multicast only; 0 = python-can's 43113
    bitrate: int = spec(ge=0, le=8_000_000, default=0)  # slcan/pcan/...; 0 = interface default

    def bus_options(self) -> dict:
        opts = {}
        if self.interface == "udp_multicast" and self.udp_port:
            opts["port"] = self.udp_port
        if self.bitrate:
            opts["bitrate"] = self.bitrate
        return opts


@dataclass(frozen=True)
class DeviceLinkSection:
    # "can": the ICD's CAN frames on [bus]. "mavlink": PX4-style HIL_SENSOR in,
    # HIL_ACTUATOR_CONTROLS out (simulation only), on mavlink_url (flightsw.devices.transports).
    transport: str = spec(choices=tuple(TRANSPORTS), default="can")
    mavlink_url: str = spec(default="udpin:127.0.0.1:4560")
