"""The devices layer's events (ids 300-399): the bus's health, the gyro stream's state and rate, send failures.

Declared once here (``flightsw.base.events``); the device link tells the
stream's states and its send failures, the health group the bus's verdicts.
"""

from __future__ import annotations

from flightsw.base.events import Catalogue, Event, Severity
from flightsw.devices.bus_health import BusStatus
from flightsw.devices.e2e import StreamState

# -- the bus-health judge's verdict changed (flightsw.devices.bus_health); "why" is its reason
BUS_OK = Event(300, "BUS_OK", Severity.INFO, "{link} bus OK: {why}")
BUS_DEGRADED = Event(301, "BUS_DEGRADED", Severity.WARNING, "{link} bus DEGRADED: {why}")
BUS_FAULT = Event(302, "BUS_FAULT", Severity.CRITICAL, "{link} bus FAULT: {why}")
#: The event of each status.
BUS_STATUS_EVENTS = {BusStatus.OK: BUS_OK, BusStatus.DEGRADED: BUS_DEGRADED, BusStatus.FAULT: BUS_FAULT}

# -- the protected gyro stream's state changed (flightsw.devices.e2e)
_STREAM = "{oks} good and {errors} bad of the last {window} cycles (rejected so far: {rejected})"
STREAM_NODATA = Event(310, "STREAM_NODATA", Severity.WARNING, "gyro stream NODATA: " + _STREAM)
STREAM_INIT = Event(311, "STREAM_INIT", Severity.NOTICE, "gyro stream INIT: " + _STREAM)
STREAM_VALID = Event(312, "STREAM_VALID", Severity.INFO, "gyro stream VALID: " + _STREAM)
STREAM_INVALID = Event(313, "STREAM_INVALID", Severity.CRITICAL, "gyro stream INVALID: " + _STREAM)
#: The event of each state.
STREAM_STATE_EVENTS = {StreamState.NODATA: STREAM_NODATA, StreamState.INIT: STREAM_INIT,
                       StreamState.VALID: STREAM_VALID, StreamState.INVALID: STREAM_INVALID}

# -- the stream judged as a whole (rule 6, flightsw.devices.stream_rate.RateCheck): more frames than the gyro makes
STREAM_OVER_RATE = Event(314, "STREAM_OVER_RATE", Severity.CRITICAL,
                         "gyro stream over rate: more than {burst} frames ahead of the gyro's {rate_hz} Hz; "
                         "every sample refused until {clean} clean periods")
STREAM_RATE_OK = Event(315, "STREAM_RATE_OK", Severity.NOTICE,
                       "gyro stream rate back within the gyro's after {clean} clean periods "
                       "({refused} frames refused so far)")

#: The CAN bus refused a frame: the first is told, all are counted (``send_errors``).
CAN_SEND_FAILED = Event(320, "CAN_SEND_FAILED", Severity.ERROR,
                        "CAN send failed ({error}); counting further failures silently",
                        throttle_s=None, ground=False)

#: The devices layer's catalogue.
CATALOGUE = Catalogue("devices", 300, (BUS_OK, BUS_DEGRADED, BUS_FAULT, STREAM_NODATA, STREAM_INIT,
                                       STREAM_VALID, STREAM_INVALID, STREAM_OVER_RATE, STREAM_RATE_OK,
                                       CAN_SEND_FAILED))
