"""The ground layer's config section: [mavlink]."""

from __future__ import annotations

from dataclasses import dataclass

from flightsw.base.schema import spec
from flightsw.ground.placement import PLACEMENTS

#: How INT32 parameters travel in PARAM_VALUE's float field (flightsw.ground.params).
PARAM_ENCODINGS = ("bytewise", "c_cast")


@dataclass(frozen=True)
class MavlinkSection:
    """[mavlink]: the ground link's port, rates, signing key, placement and flood limit.

    configs/flight.toml explains each key; an empty ``ground_url`` means no ground link.
    """

    ground_url: str = spec(default="")
    baud: int = spec(gt=0, default=57600, doc="serial ground link (a telemetry radio): its baud rate")
    # Ground link (flightsw.ground.link): how often its task serves the port,
    # how often the fast telemetry streams go out, the signing key (see
    # flightsw.ground.signing; "" = no signing).
    link_rate_hz: int = spec(choices=(10, 20, 25, 50, 100), default=50)
    stream_rate_hz: int = spec(choices=(1, 2, 5, 10, 25, 50), default=10)
    signing_key_file: str = spec(default="")
    # Where the ground link runs (flightsw.ground.placement): "separate", its own
    # process fed from shared memory; "inline", in the telemetry group.
    process: str = spec(choices=tuple(PLACEMENTS), default="separate")
    # UDP receive buffer asked of the kernel (0: its default): what a burst,
    # or a flood while this process waits for a CPU, may queue before it is read.
    rx_buffer_bytes: int = spec(ge=0, le=64 * 1024 * 1024, default=1024 * 1024)
    # Bad datagrams (serial: reads of garbage without a frame) in one second
    # above which the port is flooded: said once, and while it lasts datagrams
    # from other addresses than the station's are dropped unread (unsigned
    # links with a known station).
    flood_bad_per_s: int = spec(ge=1, le=1_000_000, default=50)
    # Log download over UDP (flightsw.ground.log_download): LOG_DATA frame bytes
    # a second; on a serial radio the budget is what telemetry leaves of the baud rate.
    log_udp_bytes_s: int = spec(ge=1000, le=10_000_000, default=262144,
                                doc="log download over UDP: LOG_DATA frame bytes a second (serial: what "
                                    "telemetry leaves of the baud rate)")
    param_encoding: str = spec(
        choices=PARAM_ENCODINGS, default="bytewise",
        doc="INT32 parameters in PARAM_VALUE: 'bytewise' (the int32's bytes, as QGroundControl "
            "and MAVSDK decode) or 'c_cast' (the value as a float, as MAVProxy shows it); "
            "AUTOPILOT_VERSION declares the one used, sets are read in either")
