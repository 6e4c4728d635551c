"""The ground layer's events (ids 500-599): every text the ground link and the ground-link process tell.

Declared once here (`flightsw.base.events.Event`); the link, the log download and
the two sides of the ground-link process tell them through an
`flightsw.base.events.EventReporter`, whose queue is the link's STATUSTEXT queue.
The templates are today's texts to the letter: ground stations, users and tests
read them. Throttles: the texts told once a second (``RX_*``, by the link's
schedule) and the operator's refusals are told each time they occur; a flood's
start and end, told once a flood by `flightsw.ground.flood.FloodDetector` (a
state the link acts on), at most once a second each; a failing handler or
request is logged once per kind, then only counted, as before.
"""

from __future__ import annotations

from flightsw.base.events import Catalogue, Event, Severity

_W, _N, _I, _E, _C = Severity.WARNING, Severity.NOTICE, Severity.INFO, Severity.ERROR, Severity.CRITICAL

# ------------------------------------------------------------------ receive, floods
RX_BAD_PACKETS = Event(500, "GROUND_RX_BAD_PACKETS", _W, "ground rx: {new} bad packet(s) (total {total})")
RX_TRUNCATED = Event(501, "GROUND_RX_TRUNCATED", _W, "ground rx: {new} truncated packet(s) (total {total})")
RX_UNSIGNED = Event(502, "GROUND_RX_UNSIGNED", _W,
                    "ground rx: {new} unsigned command(s)/set(s) ignored (total {total})")
RX_BAD_SIGNATURE = Event(503, "GROUND_RX_BAD_SIGNATURE", _W,
                         "ground rx: {new} badly signed command(s)/set(s) ignored (total {total})")
# At most one a second each: a flood lasts at least its one-second window and the next starts after it
# ended, so two starts (or two ends) are always more than a second apart and none is held back.
FLOOD_STARTED = Event(504, "GROUND_FLOOD_STARTED", _W,
                      "ground rx: flood: over {limit} bad datagrams in 1 s{meanwhile}", throttle_s=1.0)
FLOOD_OVER = Event(505, "GROUND_FLOOD_OVER", _N,
                   "ground rx: flood over after {duration_s:.1f} s: {bad} bad datagrams, "
                   "{dropped} dropped unread", throttle_s=1.0)
HANDLER_FAILED = Event(506, "GROUND_HANDLER_FAILED", _E,
                       "ground link: handling {message} failed (logged once): {error}",
                       throttle_s=None, ground=False)

# ------------------------------------------------------------------ parameters, commands, streams
PARAM_UNKNOWN = Event(510, "GROUND_PARAM_UNKNOWN", _W, "PARAM_SET {name!r}: no such parameter")
ARM_BAD_PARAM = Event(511, "GROUND_ARM_BAD_PARAM", _W, "arm/disarm: param1 must be 1 or 0, got {param1:g}")
SET_MODE_NOT_CUSTOM = Event(512, "GROUND_SET_MODE_NOT_CUSTOM", _W,
                            "set mode: only custom modes (param1 with CUSTOM_MODE_ENABLED)")
SET_MODE_REFUSED = Event(513, "GROUND_SET_MODE_REFUSED", _W,
                         "set mode {mode:g}: only 1 standby and 2 active can be commanded")
STANDARD_MODE_REFUSED = Event(514, "GROUND_STANDARD_MODE_REFUSED", _W,
                              "set standard mode: this vehicle has none; "
                              "use MAV_CMD_DO_SET_MODE (1 STANDBY, 2 ACTIVE)")
INTERVAL_NOT_STREAMED = Event(515, "GROUND_INTERVAL_NOT_STREAMED", _W,
                              "message interval: {message:g} is not a message this link streams")
INTERVAL_REFUSED = Event(516, "GROUND_INTERVAL_REFUSED", _W, "message interval {message}: {reason}")
DATA_STREAM_REFUSED = Event(517, "GROUND_DATA_STREAM_REFUSED", _W, "data stream {stream}: {reason}")

# ------------------------------------------------------------------ log download
LOG_NOT_FOUND = Event(520, "GROUND_LOG_NOT_FOUND", _W, "log request data: no log {log_id} (logs: {known})")
LOG_UNREADABLE = Event(521, "GROUND_LOG_UNREADABLE", _W, "log request data: log {log_id} ({name}): {error}")
LOG_ERASE_NO_DIRECTORY = Event(522, "GROUND_LOG_ERASE_NO_DIRECTORY", _W, "log erase: no log directory")
LOG_ERASED = Event(523, "GROUND_LOG_ERASED", _N, "log erase: {deleted} log(s) deleted ({freed_mb:.1f} MB){kept}")
LOG_DIRECTORY_UNREADABLE = Event(524, "GROUND_LOG_DIRECTORY_UNREADABLE", _W, "log directory {directory}: {error}",
                                 ground=False)
LOG_ERASE_FAILED = Event(525, "GROUND_LOG_ERASE_FAILED", _W, "log erase: {name}: {error}", ground=False)

# ------------------------------------------------------------------ a serial port
SERIAL_UNAVAILABLE = Event(540, "GROUND_SERIAL_UNAVAILABLE", _W,
                           "ground link: {device} not available; retrying every {retry_s:.0f} s", ground=False)
SERIAL_FAILED = Event(541, "GROUND_SERIAL_FAILED", _W,
                      "ground link: {device} failed ({error}); closed, retrying every {retry_s:.0f} s", ground=False)
SERIAL_OPEN_AGAIN = Event(542, "GROUND_SERIAL_OPEN_AGAIN", _I, "ground link: {device} open again", ground=False)

# ------------------------------------------------------------------ the link's life, the ground-link process
LINK_UP = Event(530, "GROUND_LINK_UP", _I, "ground link {link}: {rate_hz} Hz task, {stream_hz} Hz streams, "
                                           "signing {signing}{buffer}", ground=False)
LINK_COUNTERS = Event(531, "GROUND_LINK_COUNTERS", _I, "ground link counters: {counters}", ground=False)
FLIGHT_STALLED = Event(532, "GROUND_FLIGHT_STALLED", _C,
                       "flight software not responding: no new state for {stale_s:g} s; telemetry stopped")
FLIGHT_RESPONDING = Event(533, "GROUND_FLIGHT_RESPONDING", _N, "flight software responding again")
PROCESS_EXITED = Event(534, "GROUND_PROCESS_EXITED", _E,
                       "ground link process exited (status {status}); restarting")
PROCESS_UP_AGAIN = Event(535, "GROUND_PROCESS_UP_AGAIN", _I, "ground link process {pid} up again: {link}",
                         ground=False)
RESTART_FAILED = Event(536, "GROUND_RESTART_FAILED", _E, "ground link restart failed: {reason}", ground=False)
REQUEST_FAILED = Event(537, "GROUND_REQUEST_FAILED", _E,
                       "ground request {kind} failed (logged once, counted after): {error}",
                       throttle_s=None, ground=False)

# ------------------------------------------------------------------ the parameter table (flightsw.ground.params)
PARAM_APPLIED = Event(550, "GROUND_PARAM_APPLIED", _I, "{name} = {value:g}{unit}")
PARAM_APPLIED_NOTED = Event(551, "GROUND_PARAM_APPLIED_NOTED", _N, "{name} = {value:g}{unit} ({note})")
PARAM_REFUSED = Event(552, "GROUND_PARAM_REFUSED", _W, "{name} refused: {why}; stays {old:g}{unit}")
CONTROLLER_REFUSED = Event(553, "GROUND_CONTROLLER_REFUSED", _W,
                           "controller change refused by the designer: {error}; "
                           "the parameters are back to the controller flown")
CONTROLLER_DESIGNED = Event(554, "GROUND_CONTROLLER_DESIGNED", _N, "controller designed: {when}")


CATALOGUE = Catalogue("ground", 500, (
    RX_BAD_PACKETS, RX_TRUNCATED, RX_UNSIGNED, RX_BAD_SIGNATURE, FLOOD_STARTED, FLOOD_OVER, HANDLER_FAILED,
    PARAM_UNKNOWN, ARM_BAD_PARAM, SET_MODE_NOT_CUSTOM, SET_MODE_REFUSED, STANDARD_MODE_REFUSED,
    INTERVAL_NOT_STREAMED, INTERVAL_REFUSED, DATA_STREAM_REFUSED,
    LOG_NOT_FOUND, LOG_UNREADABLE, LOG_ERASE_NO_DIRECTORY, LOG_ERASED, LOG_DIRECTORY_UNREADABLE, LOG_ERASE_FAILED,
    SERIAL_UNAVAILABLE, SERIAL_FAILED, SERIAL_OPEN_AGAIN,
    LINK_UP, LINK_COUNTERS, FLIGHT_STALLED, FLIGHT_RESPONDING, PROCESS_EXITED, PROCESS_UP_AGAIN,
    RESTART_FAILED, REQUEST_FAILED,
    PARAM_APPLIED, PARAM_APPLIED_NOTED, PARAM_REFUSED, CONTROLLER_REFUSED, CONTROLLER_DESIGNED,
))
