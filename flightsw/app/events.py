"""The application layer's events (ids 400-499): freshness and counter reports, the log's stop, ground commands.

Declared once here (``flightsw.base.events``); the health monitor and the
flight log's stop tell them through the flight process's one `EventReporter`.
"""

from __future__ import annotations

from flightsw.base.events import Catalogue, Event, Severity

# -- freshness (flightsw.app.health_monitor): told once when a source goes stale, once when it is back
NODE_STATUS_LOST = Event(400, "NODE_STATUS_LOST", Severity.WARNING, "{node}: no NODE_STATUS for {timeout_s:.0f} s")
NODE_STATUS_BACK = Event(401, "NODE_STATUS_BACK", Severity.INFO, "{node}: NODE_STATUS back (state {state})")
FIN_POS_STALE = Event(402, "FIN_POS_STALE", Severity.WARNING, "fin servos: no FIN_POS for {timeout_s:.0f} s")
FIN_POS_FRESH = Event(403, "FIN_POS_FRESH", Severity.INFO, "fin servos: FIN_POS back")

# -- new counts of the device link's counters, told each second they grow
TX_SEND_ERRORS = Event(410, "TX_SEND_ERRORS", Severity.WARNING, "{link} tx: {new} send error(s) (total {total})")
RX_REJECTED = Event(411, "RX_REJECTED", Severity.WARNING, "{link} rx: {new} rejected: {what} (total {total})")
#: Lost or superseded samples, other traffic: noted, not rejections.
RX_NOTED = Event(412, "RX_NOTED", Severity.WARNING, "{link} rx: {new} {what} (total {total})")

#: The flight log stopped before the flight (disk full, size cap).
FLIGHT_LOG_STOPPED = Event(420, "FLIGHT_LOG_STOPPED", Severity.WARNING, "flight log stopped: {reason}; flying on")

# -- the operator's commands (flightsw.app.vehicle_access): what a ground command did, for STATUSTEXT
ARMED_BY_GROUND = Event(430, "ARMED_BY_GROUND", Severity.INFO,
                        "armed by ground: active after {good_samples} good samples")
DISARMED_BY_GROUND = Event(431, "DISARMED_BY_GROUND", Severity.INFO, "disarmed by ground: standby, fins neutral")
COMMAND_DENIED_NO_GYRO = Event(432, "COMMAND_DENIED_NO_GYRO", Severity.WARNING, "{what} denied: no good gyro samples")
COMMAND_DENIED_BUS_FAULT = Event(433, "COMMAND_DENIED_BUS_FAULT", Severity.WARNING,
                                 "{what} denied: CAN bus FAULT ({why})")
ARM_REJECTED_CONTROLLER_PENDING = Event(434, "ARM_REJECTED_CONTROLLER_PENDING", Severity.WARNING,
                                        "arm rejected: controller change not applied yet, try again")
MODE_NOT_COMMANDABLE = Event(435, "MODE_NOT_COMMANDABLE", Severity.WARNING,
                             "set mode {mode:g}: only 1 standby and 2 active can be commanded")

#: The application layer's catalogue.
CATALOGUE = Catalogue("app", 400, (NODE_STATUS_LOST, NODE_STATUS_BACK, FIN_POS_STALE, FIN_POS_FRESH,
                                   TX_SEND_ERRORS, RX_REJECTED, RX_NOTED, FLIGHT_LOG_STOPPED,
                                   ARMED_BY_GROUND, DISARMED_BY_GROUND, COMMAND_DENIED_NO_GYRO,
                                   COMMAND_DENIED_BUS_FAULT, ARM_REJECTED_CONTROLLER_PENDING, MODE_NOT_COMMANDABLE))
