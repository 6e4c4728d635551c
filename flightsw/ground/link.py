"""The ground link: MAVLink 2 between the flight software and a ground station.

The FCC is system 1, component 1 (MAV_COMP_ID_AUTOPILOT1). `GroundLink`
reads the vehicle only through a `VehicleState` snapshot and asks things of
it only through requests (:mod:`flightsw.ground.vehicle`), so the same link
runs in the ground-link process (default, :mod:`flightsw.ground.process`) or
inline as the telemetry group's task. Either way it is called ``rate_hz``
times a second (``[mavlink].link_rate_hz``, default 50); a call does a
bounded slice of work and never waits; it either

- sends the telemetry a fixed one-second schedule puts on that tick (two or
  three packets, one write), or
- serves the port: reads up to ``RX_MAX_READS`` datagrams / reads, stopping
  once ``RX_BUDGET_NS`` is spent (the rest waits in the kernel buffer), acts
  on what it understood, streams up to ``PARAMS_PER_TICK`` values of a
  parameter list (``PARAMS_PER_DATAGRAM_TICK`` over UDP) and one STATUSTEXT
  chunk; answers go out with the next
  telemetry write.

A HEARTBEAT also goes out at once on a change of mode or arming.

That budget is for the link inline in the 100 Hz process. The ground-link
process also calls `GroundLink.drain` whenever the port is readable: it
reads everything queued (for up to ``DRAIN_SLICE_NS`` at a time, so
telemetry keeps its ticks), rejects garbage cheaply and answers the station
at once, so a flood that filled the kernel buffer is cleared in
milliseconds (tools/bench_ground_link.py --drain). A `FloodDetector` counts
datagrams without a frame (bad datagrams) per second; above
``[mavlink].flood_bad_per_s`` the port is flooded: that is said once in a
STATUSTEXT and counted, and while it lasts an unsigned link with a known
station reads only the station's datagrams (the others are dropped unread,
``rx_flood_dropped``). It ends by itself after a second with at most half
as many.

Why so spread out (it matters inline): woken from the sleep between cycles
with cold caches, a syscall costs about 20 us and a pymavlink ``*_send`` or
``parse_buffer`` about 50 us per packet on the reference machine (2-core
VM), against 2 and 5 us warm. So packets are framed by `TelemetryFramer` and
split by `FrameReader` in a few C calls each (:mod:`flightsw.ground.framing`),
with pymavlink's message classes (field layout, CRC extra, ids) and enums as
the definition of the protocol; pymavlink's ``MAVLink`` object keeps the
sequence number and signing state. tools/bench_ground_link.py measures both
placements.

Nothing blocks. The UDP socket and the serial port are non-blocking; what
does not fit the socket or tty buffer, or has no peer yet, is dropped as whole
packets and counted (``tx_dropped``); a serial port that fails (unplugged) is
closed, counted (``link_errors``) and reopened every ``SERIAL_REOPEN_S``.

Messages sent (rates at stream_rate_hz = 10):

=======================  =======  ==================================================
message                  rate     content
=======================  =======  ==================================================
HEARTBEAT                1 Hz     MAV_TYPE_FIXED_WING, MAV_AUTOPILOT_GENERIC;
                                  custom_mode = flightsw.control.modes.Mode (0 boot,
                                  1 standby, 2 active, 3 failsafe); base_mode
                                  CUSTOM_MODE_ENABLED | SAFETY_ARMED if armed |
                                  STABILIZE_ENABLED if active; system_status BOOT,
                                  STANDBY, ACTIVE, CRITICAL (failsafe)
SYS_STATUS               1 Hz     load = executive busy time / period over the last
                                  second (d%); 3D_GYRO present+enabled, healthy when
                                  good samples flow and the CAN bus is not FAULT;
                                  MOTOR_OUTPUTS (fin servos, if the device link has
                                  FIN_POS) healthy when FIN_POS is fresh;
                                  drop_rate_comm = CAN frames rejected / received over
                                  the bus-health window (c%); errors_comm =
                                  bad ground packets; errors_count1 = CAN frames
                                  rejected; errors_count2 = cycle slips
ATTITUDE                 10 Hz    pitch = Theta_s (integrated gyro), pitchspeed =
                                  newest gyro rate; roll, yaw and their rates 0
ACTUATOR_OUTPUT_STATUS   10 Hz    actuator[0..3] commanded fins, [4..7] measured
                                  (FIN_POS), rad; ``active`` bit i set when i is valid
SERVO_OUTPUT_RAW         10 Hz    servo1..4 commanded, servo5..8 measured fins as
                                  1500 +- 500 us at +- the fin limit (0 = none)
NAMED_VALUE_FLOAT        10 Hz    pitch_ref (rad), pitch_err = ref - pitch (rad)
NAMED_VALUE_FLOAT        1 Hz     ctl_exec / ctl_exmax (control exec, last / max,
                                  us), ctl_perr / ctl_pemax (control period error,
                                  last / max |.|, us), gl_exec / gl_exmax (the
                                  telemetry group's task: what the link costs
                                  the flight software)
NAMED_VALUE_INT          1 Hz     slips, overruns (executive); gl_rx_bad, gl_unsign,
                                  gl_badsig, gl_txdrop (the counters below)
STATUSTEXT               events   every PitchLoop.report (mode changes, faults,
                                  parameter changes); long texts in chunks
PARAM_VALUE, COMMAND_ACK, TIMESYNC   answers
LOG_ENTRY, LOG_DATA      answers  log download (:mod:`flightsw.ground.log_download`),
                                  paced: see below
=======================  =======  ==================================================

Acted on: TIMESYNC (answered when tc1 = 0), PARAM_REQUEST_LIST /
PARAM_REQUEST_READ / PARAM_SET (:mod:`flightsw.ground.params`), COMMAND_LONG:
MAV_CMD_COMPONENT_ARM_DISARM (param1 1 arm / 0 disarm) and MAV_CMD_DO_SET_MODE
(param1 with MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, param2 = 1 standby / 2 active)
answered with COMMAND_ACK ACCEPTED, DENIED or TEMPORARILY_REJECTED (reason in
``result_param2``, see ``flightsw.ground.vehicle.DENY_*``, and in a STATUSTEXT), anything else
UNSUPPORTED; COMMAND_INT is handled as COMMAND_LONG. Identity, intervals,
missions (empty), FTP (NAKed), PING and modes: see the services section.
The parameter list also goes out unasked, once when the link starts and on a
ground station's first HEARTBEAT (again after ``GROUND_SILENCE_NS`` without
one), so a client has it before its own fetch asks.
LOG_REQUEST_LIST / LOG_REQUEST_DATA / LOG_REQUEST_END / LOG_ERASE serve the
flight logs of the settings' log directory (:mod:`flightsw.ground.log_download`,
:mod:`flightsw.ground.logs`). Every tick grants the download a byte budget:
on a serial radio ``rates.LOG_SERIAL_SHARE`` of the baud rate's bytes a
second minus what the streams take at their current rates, so telemetry keeps
them; on UDP ``[mavlink].log_udp_bytes_s``, sent ``UDP_LOG_PACKETS`` frames a
datagram. Everything else (the ground
station's HEARTBEAT, ...) is CRC-checked, counted and not decoded. Messages
addressed to another system or component are ignored. With a signing key:
:mod:`flightsw.ground.signing`.

Counters (`GroundLink.counters`): rx_bytes, rx_messages (good CRC), rx_bad
(garbage runs, bad CRC or flags), rx_truncated (a datagram ending inside a
frame), rx_unknown (ids outside the common dialect), rx_budget_hits (calls
that stopped reading at the read cap or the time budget, leaving any rest
for the next), rx_bad_datagrams (datagrams, or serial reads of garbage,
without a frame), rx_floods (floods started), rx_flood_dropped (datagrams
dropped unread while flooded), unsigned_rejected, bad_signature_rejected,
tx_messages, tx_dropped, link_errors, handler_errors.
"""

from __future__ import annotations

import hashlib
import logging
import math
import os
import socket
import struct
import time
from collections import deque
from collections.abc import Callable
from typing import Any

os.environ.setdefault("MAVLINK20", "1")  # for any mavutil user in this process

from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from flightsw.base.events import Severity, Throttle, log_throttled  # noqa: E402
from flightsw.control.modes import Mode  # noqa: E402
from flightsw.ground import messages as extra  # noqa: E402
from flightsw.ground.framing import FrameReader, TelemetryFramer  # noqa: E402
from flightsw.ground.log_download import LogDownload  # noqa: E402
from flightsw.ground.logs import LogDirectory  # noqa: E402
from flightsw.ground.params import MAV_PARAM_TYPE_INT32, SPECS, int_encoder, param_from_wire  # noqa: E402
from flightsw.ground.rates import (  # noqa: E402
    RateRefused,
    link_budget_bytes_s,
    log_budget_bytes_s,
    rate_for_hz,
    rate_for_interval,
)
from flightsw.ground.signing import install_signing, load_signing_key, refresh_timestamp  # noqa: E402
from flightsw.ground.transport import open_transport  # noqa: E402
from flightsw.ground.vehicle import (  # noqa: E402
    DENY_BAD_PARAM,
    DENY_MODE,
    REQ_ARM,
    REQ_DISARM,
    REQ_PARAM_SET,
    REQ_SET_MODE,
    GroundSettings,
    Vehicle,
    VehicleState,
)

_log = logging.getLogger("flightsw.ground.link")

SYSTEM_ID = 1
COMPONENT_ID = mavlink.MAV_COMP_ID_AUTOPILOT1

RX_BUDGET_NS = 50_000         # inline: receive work per call, checked after each read
RX_MAX_READS = 8              # inline: datagrams (UDP) or reads (serial) per call
DRAIN_SLICE_NS = 2_000_000    # ground-link process: reading before telemetry gets a turn
DRAIN_MAX_READS = 100_000     # (the slice ends it first: ~5 us a garbage datagram)
FLOOD_WINDOW_NS = 1_000_000_000
PARAMS_PER_TICK = 2           # PARAM_VALUE of a list being streamed on a serial radio
PARAMS_PER_DATAGRAM_TICK = 16 # ... and over UDP, where 8 values are 300 B of a datagram: the list in one tick
FLUSH_PACKETS = 4             # answers queued that are written without waiting for telemetry
STATUSTEXT_CHUNK = 50         # STATUSTEXT.text bytes
GROUND_SILENCE_NS = 5_000_000_000  # a GCS HEARTBEAT after this long (or the first) is a new contact
UDP_LOG_PACKETS = 11          # LOG_DATA per datagram: with telemetry, within a 1500-byte MTU

_SYSTEM_STATUS: dict[int, int] = {Mode.BOOT: mavlink.MAV_STATE_BOOT, Mode.STANDBY: mavlink.MAV_STATE_STANDBY,
                                  Mode.ACTIVE: mavlink.MAV_STATE_ACTIVE, Mode.FAILSAFE: mavlink.MAV_STATE_CRITICAL}
_GYRO = mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
_FINS = mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
_NO_FENCE = mavlink.MAV_SYS_STATUS_GEOFENCE  # health bit only: not present, not enabled


# ------------------------------------------------------------------ floods
class FloodDetector:
    """Bad datagrams per one-second window: a flood above ``limit_per_s``.

    It starts as soon as the window's count passes the limit and ends at the
    end of a window with at most half of it; each start and end is said once
    (``report``), not every second while it lasts. (Not a `Throttle`: while
    it lasts is a state the link acts on, not a text to hold back.)

    Parameters
    ----------
    limit_per_s : int
        Bad datagrams in one second above which the port is flooded
        (``[mavlink].flood_bad_per_s``).
    report : callable
        ``report(severity, text)``: how a start and an end are said.
    now_ns : int
        Monotonic time in ns: the first window starts here.
    meanwhile : str, optional
        What the link does while a flood lasts, appended to the start's text.

    Attributes
    ----------
    active : bool
        A flood lasts.
    floods : int
        Floods started.
    dropped : int
        Datagrams dropped unread while flooded (the caller counts them here).
    """

    def __init__(self, limit_per_s: int, report: Callable[[Severity, str], None], now_ns: int,
                 meanwhile: str = "") -> None:
        self.limit = limit_per_s
        self._report = report
        self._meanwhile = meanwhile  # what the link does while it lasts, for the text
        self.active = False
        self.floods = 0
        self.dropped = 0
        self._bad = 0
        self._window_ns = now_ns
        self._since_ns = 0
        self._bad_in_flood = 0
        self._dropped_at_start = 0

    def bad(self, now_ns: int) -> None:
        """Count one bad datagram (or one dropped unread); a flood starts above the limit.

        Parameters
        ----------
        now_ns : int
            Monotonic time in ns.
        """
        self._bad += 1
        if not self.active and self._bad > self.limit:
            self.active = True
            self.floods += 1
            self._since_ns = now_ns
            self._bad_in_flood = 0
            self._dropped_at_start = self.dropped
            self._report(Severity.WARNING, f"ground rx: flood: over {self.limit} bad datagrams "
                                           f"in 1 s{self._meanwhile}")

    def roll(self, now_ns: int) -> None:
        """Close the window when its second is over (called every tick); a flood may end.

        Parameters
        ----------
        now_ns : int
            Monotonic time in ns.
        """
        if now_ns - self._window_ns < FLOOD_WINDOW_NS:
            return
        if self.active:
            self._bad_in_flood += self._bad
            if self._bad <= self.limit // 2:
                self.active = False
                self._report(Severity.NOTICE, f"ground rx: flood over after "
                                              f"{(now_ns - self._since_ns) / 1e9:.1f} s: "
                                              f"{self._bad_in_flood} bad datagrams, "
                                              f"{self.dropped - self._dropped_at_start} "
                                              f"dropped unread")
        self._bad = 0
        self._window_ns = now_ns


# ------------------------------------------------------------------ the link
class GroundLink:
    """MAVLink ground link (module docstring): the telemetry group's task, or the ground-link process's.

    Parameters
    ----------
    settings : GroundSettings
        What the link needs of the config (port, rates, signing key, flood limit).
    vehicle : Vehicle
        ``state`` (a `VehicleState` or None before the first one), ``request``
        and ``take_event`` (:mod:`flightsw.ground.vehicle`): a `LocalVehicle`
        inline, a `flightsw.ground.process.RemoteVehicle` in its own process.
    clock_ns : callable, default time.monotonic_ns
        Monotonic time in ns (telemetry time stamps, the receive budget, floods).
    log_frames_per_tick : int, default 0
        At most this many LOG_DATA frames a call (inline, in the flight process, so a
        download cannot take the telemetry group's time budget); 0: the byte budget alone.
    params_per_tick : int, default 0
        At most this many PARAM_VALUE of a streamed list a call (inline, for the same
        reason); 0: the transport's own (``PARAMS_PER_DATAGRAM_TICK`` or ``PARAMS_PER_TICK``).

    Raises
    ------
    ConfigError
        The port cannot be opened (a UDP port in use, an unknown host).
    SigningKeyError
        The signing key file is refused.

    Attributes
    ----------
    rate_hz : int
        Calls per second the caller must make.
    capabilities : int
        AUTOPILOT_VERSION.capabilities (`capabilities`: the parameter encoding used).
    """

    def __init__(self, settings: GroundSettings, vehicle: Vehicle, *,
                 clock_ns: Callable[[], int] = time.monotonic_ns, log_frames_per_tick: int = 0,
                 params_per_tick: int = 0) -> None:
        self.settings = settings
        self.rate_hz = settings.rate_hz
        self.stream_hz = settings.stream_hz
        key = load_signing_key(settings.signing_key_file) if settings.signing_key_file else None
        self.vehicle = vehicle
        self._state: VehicleState | None = None
        self._clock_ns = clock_ns
        self._start_ns = settings.start_ns
        self.transport = open_transport(settings.url, settings.baud, settings.local_port,
                                        settings.rx_buffer_bytes)
        # Sequence number, ids and signing state; framing is TelemetryFramer's.
        self.mav = mavlink.MAVLink(None, SYSTEM_ID, COMPONENT_ID)
        self._pack = TelemetryFramer(self.mav).pack
        self._write = self.transport.write
        self.signing = install_signing(self.mav, key) if key is not None else None
        if self.signing is not None:
            for link_id, system, component, timestamp in settings.signing_streams:
                self.mav.signing.stream_timestamps[(link_id, system, component)] = timestamp
                self.mav.signing.timestamp = max(self.mav.signing.timestamp, timestamp)

        self.rx_bytes = 0
        self.rx_budget_hits = 0
        self.handler_errors = 0
        self._tell_once = Throttle()  # a failing handler is logged once, then only counted
        self._tick = 0
        # The list goes out unasked when the link starts and on a ground station's first HEARTBEAT (or
        # its first after GROUND_SILENCE_NS): one listening before the vehicle starts (MAVProxy started
        # first) has it from first contact, and one that connects later before its own 1 Hz fetch asks
        # (MAVProxy's HEARTBEAT comes some 0.1 s before its request, on timers of the same phase).
        self._param_cursor = 0
        self._gcs_heartbeat_ns: int | None = None
        self._int_to_wire = int_encoder(settings.param_encoding)
        self.capabilities = capabilities(settings.param_encoding)
        self._events: deque[tuple[int, str]] = deque(maxlen=64)  # the link's own texts
        self._chunks: deque[tuple[int, bytes, int, int]] = deque()
        self._statustext_id = 0
        self._load_mark = (0, 0)
        self._reported: dict[str, int] = {}
        self._announced: tuple[int, bool] | None = None     # (mode, armed) of the last HEARTBEAT
        logs = (LogDirectory(settings.log_directory, settings.log_pattern, settings.log_active)
                if settings.log_directory and settings.log_pattern else None)
        self.logs = LogDownload(logs, self._pack, self._write_log, self._report,
                                signed=self.signing is not None)
        self._log_packets = 0      # LOG_DATA/LOG_ENTRY queued since the last flush (UDP)
        self._log_credit = 0.0     # bytes the log download may still send
        self._handlers = {
            mavlink.MAVLINK_MSG_ID_TIMESYNC: self._on_timesync,
            mavlink.MAVLINK_MSG_ID_HEARTBEAT: self._on_heartbeat,
            mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_LIST: self._on_param_request_list,
            mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_READ: self._on_param_request_read,
            mavlink.MAVLINK_MSG_ID_PARAM_SET: self._on_param_set,
            mavlink.MAVLINK_MSG_ID_COMMAND_LONG: self._on_command_long,
            mavlink.MAVLINK_MSG_ID_COMMAND_INT: self._on_command_long,  # same params 1-4
            mavlink.MAVLINK_MSG_ID_PING: self._on_ping,
            mavlink.MAVLINK_MSG_ID_REQUEST_DATA_STREAM: self._on_request_data_stream,
            mavlink.MAVLINK_MSG_ID_MISSION_REQUEST_LIST: self._on_mission_request_list,
            mavlink.MAVLINK_MSG_ID_MISSION_CLEAR_ALL: self._on_mission_clear_all,
            mavlink.MAVLINK_MSG_ID_MISSION_COUNT: self._on_mission_count,
            mavlink.MAVLINK_MSG_ID_MISSION_ITEM: self._on_mission_item,
            mavlink.MAVLINK_MSG_ID_MISSION_ITEM_INT: self._on_mission_item,
            mavlink.MAVLINK_MSG_ID_MISSION_REQUEST: self._on_mission_item,
            mavlink.MAVLINK_MSG_ID_MISSION_REQUEST_INT: self._on_mission_item,
            mavlink.MAVLINK_MSG_ID_FILE_TRANSFER_PROTOCOL: self._on_ftp,
            mavlink.MAVLINK_MSG_ID_LOG_REQUEST_LIST: self._for_logs(self.logs.on_request_list),
            mavlink.MAVLINK_MSG_ID_LOG_REQUEST_DATA: self._for_logs(self.logs.on_request_data),
            mavlink.MAVLINK_MSG_ID_LOG_REQUEST_END: self._for_logs(self.logs.on_request_end),
            mavlink.MAVLINK_MSG_ID_LOG_ERASE: self._for_logs(self.logs.on_erase),
        }
        # Telemetry message id -> (its senders, rate in Hz; 0 = off): what
        # SET_MESSAGE_INTERVAL and REQUEST_DATA_STREAM change.
        hz = self.stream_hz
        self._streams: dict[int, tuple[tuple[Callable[[], None], ...], int]] = {
            _HEARTBEAT.id: ((self._send_heartbeat,), 1),
            _SYS_STATUS.id: ((self._send_sys_status,), 1),
            _SYSTEM_TIME.id: ((self._send_system_time,), 1),
            _ATTITUDE.id: ((self._send_attitude,), hz),
            _ACTUATOR_OUTPUT_STATUS.id: ((self._send_actuators,), hz),
            _SERVO_OUTPUT_RAW.id: ((self._send_servo_raw,), hz),
            _NAMED_VALUE_FLOAT.id: ((self._send_reference,), hz),
            _NAMED_VALUE_INT.id: ((self._send_executive_counters, self._send_rx_counters,
                                   self._send_link_counters), 1),
            # Sent on every change; streamed only when asked for (its id is outside
            # the common dialect most clients parse with).
            extra.CURRENT_MODE.id: ((self._send_current_mode,), 0),
        }
        self._default_rates = {k: rate for k, (_, rate) in self._streams.items()}
        self._uid = _vehicle_uid()
        self._services = {
            mavlink.MAV_CMD_REQUEST_MESSAGE: self._on_request_message,
            mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: self._on_request_capabilities,
            mavlink.MAV_CMD_REQUEST_PROTOCOL_VERSION: self._on_request_protocol_version,
            mavlink.MAV_CMD_SET_MESSAGE_INTERVAL: self._on_set_message_interval,
            mavlink.MAV_CMD_GET_MESSAGE_INTERVAL: self._on_get_message_interval,
            mavlink.MAV_CMD_DO_SET_STANDARD_MODE: self._on_set_standard_mode,
        }
        self._slots, self._serve = self._build_schedule()
        self.log_frames_per_tick = log_frames_per_tick
        self.params_per_tick = params_per_tick or (PARAMS_PER_DATAGRAM_TICK if self.transport.datagram
                                                   else PARAMS_PER_TICK)
        self._log_per_tick = self._log_budget_bytes_s() / self.rate_hz
        self._current_mode_sent = -1
        self.reader = FrameReader(self._handlers, self.transport.datagram, self.signing)
        self.flood = FloodDetector(settings.flood_bad_per_s, self._report, clock_ns(),
                                   "" if self.signing else "; other addresses than the station's "
                                                           "are dropped unread")
        self.rx_bad_datagrams = 0
        granted = getattr(self.transport, "rx_buffer_granted", None)
        _log.info("ground link %s: %d Hz task, %d Hz streams, signing %s%s",
                  self.transport.description, self.rate_hz, self.stream_hz,
                  "on" if self.signing else "off",
                  f", receive buffer {granted} bytes" if granted else "")

    def _build_schedule(self) -> tuple[tuple[tuple[Callable[[], None], ...], ...], tuple[bool, ...]]:
        """One second of ticks: what each sends, and which ticks serve the port.

        Inline in the flight process, right after the sleep between cycles,
        caches are cold and a syscall costs some 20 us on the reference
        machine, so a tick either sends telemetry (one write) or reads the
        port (one read, plus one write only when there is something to
        answer). At the default 50 Hz / 10 Hz, of every 5 ticks: 0 ATTITUDE +
        pitch_ref + pitch_err; 2 ACTUATOR_OUTPUT_STATUS + SERVO_OUTPUT_RAW; 4
        one of the 1 Hz items; 1 and 3 read and answer (20 Hz). A rate a ground
        station set (SET_MESSAGE_INTERVAL, REQUEST_DATA_STREAM) keeps its
        stream's offset; 0 Hz leaves it out.
        """
        n = self.rate_hz
        slots: list[list] = [[] for _ in range(n)]
        streams = self._streams
        fixed = (self._send_control_exec, self._send_control_period_error, self._send_own_exec,
                 self._once_a_second)
        one_hz: list[tuple[Any, Any]] = [(_HEARTBEAT.id, 0), (_SYS_STATUS.id, 0), (None, fixed[0]), (None, fixed[1]),
                  (None, fixed[2]), (_NAMED_VALUE_INT.id, 0), (_NAMED_VALUE_INT.id, 1),
                  (_NAMED_VALUE_INT.id, 2), (None, fixed[3]), (_SYSTEM_TIME.id, 0),
                  (extra.CURRENT_MODE.id, 0)]
        plan = [(streams[_ATTITUDE.id][0][0], streams[_ATTITUDE.id][1], 0),
                (streams[_NAMED_VALUE_FLOAT.id][0][0], streams[_NAMED_VALUE_FLOAT.id][1], 0),
                (streams[_ACTUATOR_OUTPUT_STATUS.id][0][0], streams[_ACTUATOR_OUTPUT_STATUS.id][1], 2),
                (streams[_SERVO_OUTPUT_RAW.id][0][0], streams[_SERVO_OUTPUT_RAW.id][1], 2)]
        for k, (msg_id, which) in enumerate(one_hz):
            if msg_id is None:
                plan.append((which, 1, 4 + 5 * k))
            else:
                senders, rate = streams[msg_id]
                plan.append((senders[which], rate, 4 + 5 * k))
        for send, rate, offset in plan:
            if rate <= 0:
                continue
            step = n // rate
            for k in range(rate):
                slots[(offset + k * step) % n].append(send)
        serve = [not s for s in slots]
        if sum(serve) < max(1, n // 5):  # streams leave too few free ticks: read on all
            serve = [True] * n
        return tuple(tuple(s) for s in slots), tuple(serve)

    # -------------------------------------------------------------- the task
    def __call__(self, info) -> None:
        tick = self._tick
        self._tick = tick + 1 if tick + 1 < self.rate_hz else 0
        state = self._state = self.vehicle.state
        sends = self._slots[tick] if state is not None else ()
        for send in sends:
            send()
        wrote = bool(sends)
        if state is not None and (state.mode, state.armed) != self._announced:
            if self._send_heartbeat not in sends:  # a mode change is told at once, not within 1 s
                self._send_heartbeat()
                wrote = True
        if state is not None and state.mode != self._current_mode_sent:
            self._send_current_mode()
            wrote = True
        self.flood.roll(self._clock_ns())
        if self._serve[tick]:
            self._receive(self._clock_ns() + RX_BUDGET_NS, RX_MAX_READS)
            if self._param_cursor >= 0 and state is not None:
                self._stream_params()
            self._send_statustext()
        if self.logs.busy:
            # What telemetry leaves of the link (rates.log_budget_bytes_s), spent as it accrues.
            per_tick = self._log_per_tick
            credit = min(self._log_credit + per_tick, max(2 * per_tick, per_tick + self.logs.data_frame_bytes))
            if self.log_frames_per_tick:
                credit = min(credit, self.log_frames_per_tick * self.logs.data_frame_bytes)
            used = self.logs.pump(int(credit))
            self._log_credit = credit - used
            wrote = wrote or used > 0
        else:
            self._log_credit = 0.0
        # Answers ride with the next telemetry write: one syscall per call.
        if wrote or len(self.transport.queue) >= FLUSH_PACKETS:
            self.transport.flush()

    def counters(self) -> dict[str, int]:
        """The link's counters since start.

        Returns
        -------
        dict of str to int
            The counters the module docstring lists, by name.
        """
        s = self.signing
        r = self.reader
        return {"rx_bytes": self.rx_bytes, "rx_messages": r.messages, "rx_bad": r.bad,
                "rx_truncated": r.truncated, "rx_unknown": r.unknown,
                "rx_budget_hits": self.rx_budget_hits, "rx_bad_datagrams": self.rx_bad_datagrams,
                "rx_floods": self.flood.floods, "rx_flood_dropped": self.flood.dropped,
                "unsigned_rejected": s.unsigned_rejected if s else 0,
                "bad_signature_rejected": s.bad_signature_rejected if s else 0,
                "tx_messages": self.mav.total_packets_sent, "tx_dropped": self.transport.tx_dropped,
                "link_errors": self.transport.link_errors, "handler_errors": self.handler_errors}

    def signing_streams(self) -> tuple:
        """The signed streams heard, so that a restarted link refuses their replays.

        Returns
        -------
        tuple
            ``(link id, system, component, newest timestamp)`` per stream; empty
            without signing.
        """
        if self.signing is None:
            return ()
        return tuple((*key, ts) for key, ts in self.mav.signing.stream_timestamps.items())

    def close(self) -> None:
        """Log the counters and close the port."""
        _log.info("ground link counters: %s", self.counters())
        self.logs.close()
        self.transport.close()

    def _report(self, severity: Severity, text: str) -> None:
        """A text of the link's own, for STATUSTEXT and the log."""
        self._events.append((severity, text))
        _log.log(severity.log_level, text)

    # --------------------------------------------------------------- receive
    def drain(self, slice_ns: int = DRAIN_SLICE_NS) -> None:
        """Read everything queued on the port, for up to ``slice_ns``.

        The ground-link process calls it each time the port is readable: a
        flood is cleared in milliseconds, and what the station asks is
        answered as soon as it is read, not with the next telemetry.

        Parameters
        ----------
        slice_ns : int, default DRAIN_SLICE_NS
            Reading time after which the rest waits for the next call, so
            that telemetry keeps its ticks.
        """
        self._receive(self._clock_ns() + slice_ns, DRAIN_MAX_READS, answer_now=True)

    def _receive(self, deadline_ns: int, max_reads: int, answer_now: bool = False) -> None:
        transport = self.transport
        reader = self.reader
        flood = self.flood
        clock_ns = self._clock_ns
        strangers_unread = self._strangers_unread()
        for _ in range(max_reads):
            data = transport.read()
            if not data:
                return
            self.rx_bytes += len(data)
            station = transport.from_station()
            if strangers_unread and not station:
                flood.dropped += 1
                flood.bad(clock_ns())
            else:
                good, junk, trusted = reader.messages, reader.bad + reader.truncated, reader.trusted
                messages = reader.feed(data)
                if reader.trusted != trusted:
                    transport.heard_from_sender()
                # No frame with a good CRC in it (on serial: and garbage, since a read
                # may hold just part of a frame).
                if reader.messages == good and (reader.datagram
                                                or reader.bad + reader.truncated != junk):
                    self.rx_bad_datagrams += 1
                    flood.bad(clock_ns())
                    strangers_unread = self._strangers_unread()
                for msg in messages:
                    self._dispatch(msg)
                if answer_now and transport.queue:
                    transport.flush()
            if clock_ns() >= deadline_ns:
                break
        self.rx_budget_hits += 1  # stopped with data perhaps left: it waits for the next call

    def _strangers_unread(self) -> bool:
        """Flooded, an unsigned link with a known station reads only the station's
        datagrams; with signing, a good signature from anywhere counts."""
        return self.flood.active and self.signing is None and self.transport.station_known

    def _dispatch(self, msg) -> None:
        try:
            self._handlers[msg.get_msgId()](msg)
        except Exception as exc:  # noqa: BLE001 - one bad request must not stop the link
            self.handler_errors += 1
            log_throttled(_log, self._tell_once, "handler", Severity.ERROR,
                          "ground link: handling %s failed (logged once): %s", msg.get_type(), exc,
                          exc_info=exc)

    @staticmethod
    def _for_us(msg) -> bool:
        return (msg.target_system in (0, SYSTEM_ID)
                and msg.target_component in (0, COMPONENT_ID))

    def _on_heartbeat(self, msg) -> None:
        # A ground station's HEARTBEAT, first or after a silence: a new contact gets the parameter list.
        if msg.type != mavlink.MAV_TYPE_GCS:
            return
        now_ns, last_ns = self._clock_ns(), self._gcs_heartbeat_ns
        if (last_ns is None or now_ns - last_ns > GROUND_SILENCE_NS) and self._param_cursor < 0:
            self._param_cursor = 0
        self._gcs_heartbeat_ns = now_ns

    def _on_timesync(self, msg) -> None:
        if msg.tc1 == 0:  # a request; tc1 != 0 is someone's answer
            self._write(self._pack(_TIMESYNC, self._clock_ns(), msg.ts1))

    # ------------------------------------------------------------ parameters
    def _on_param_request_list(self, msg) -> None:
        if self._for_us(msg) and self._state is not None:
            self._param_cursor = 0

    def _on_param_request_read(self, msg) -> None:
        if not self._for_us(msg) or self._state is None:
            return
        index = msg.param_index
        if index < 0:
            index = _PARAM_INDEX.get(_text(msg.param_id), -1)
        if 0 <= index < len(SPECS):
            self._send_param(index, self._state.params)

    def _on_param_set(self, msg) -> None:
        if not self._for_us(msg):
            return
        name = _text(msg.param_id)
        index = _PARAM_INDEX.get(name, -1)
        if index < 0:
            self._report(Severity.WARNING, f"PARAM_SET {name!r}: no such parameter")
            return

        def answer(reply) -> None:
            # The value now set (unchanged if refused), then any it moved too
            # (PITCH_REF_RAD also switches REF_SOURCE).
            self._send_param(index, reply.params)
            for i in range(len(SPECS)):
                if i != index and reply.reason >> i & 1:
                    self._send_param(i, reply.params)

        value = float(msg.param_value)
        if SPECS[index].param_type == MAV_PARAM_TYPE_INT32:
            value = param_from_wire(value)
        self.vehicle.request(REQ_PARAM_SET, index, value, answer)

    def _send_param(self, index: int, values) -> None:
        spec = SPECS[index]
        value = values[index]
        if spec.param_type == MAV_PARAM_TYPE_INT32:
            value = self._int_to_wire(value)
        self._write(self._pack(_PARAM_VALUE, value, len(SPECS), index,
                               spec.name.encode(), spec.param_type))

    def _stream_params(self) -> None:
        n = len(SPECS)
        assert self._state is not None  # called only with a state (__call__)
        values = self._state.params
        for _ in range(self.params_per_tick):
            self._send_param(self._param_cursor, values)
            self._param_cursor += 1
            if self._param_cursor >= n:
                self._param_cursor = -1
                return

    # -------------------------------------------------------------- commands
    def _on_command_long(self, msg) -> None:
        if not self._for_us(msg):
            return
        command = msg.command
        if command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            if msg.param1 == 1.0:
                self._forward(REQ_ARM, 0, msg)
            elif msg.param1 == 0.0:
                self._forward(REQ_DISARM, 0, msg)
            else:
                self._refuse(msg, DENY_BAD_PARAM,
                             f"arm/disarm: param1 must be 1 or 0, got {msg.param1:g}")
        elif command == mavlink.MAV_CMD_DO_SET_MODE:
            base, custom = msg.param1, msg.param2
            if not (_is_small_int(base) and int(base) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED):
                self._refuse(msg, DENY_BAD_PARAM,
                             "set mode: only custom modes (param1 with CUSTOM_MODE_ENABLED)")
            elif not _is_small_int(custom):
                self._refuse(msg, DENY_MODE, f"set mode {custom:g}: only 1 standby and "
                                             f"2 active can be commanded")
            else:
                self._forward(REQ_SET_MODE, int(custom), msg)
        elif command in self._services:
            self._services[command](msg)
        else:
            self._ack(command, mavlink.MAV_RESULT_UNSUPPORTED, 0, msg)

    def _forward(self, kind: int, index: int, msg) -> None:
        """The vehicle decides; its texts come back as events."""
        command, system, component = msg.command, msg.get_srcSystem(), msg.get_srcComponent()

        def answer(reply) -> None:
            self._write(self._pack(_COMMAND_ACK, command, reply.result, 0, reply.reason,
                                   system, component))

        self.vehicle.request(kind, index, 0.0, answer)

    def _refuse(self, msg, reason: int, text: str) -> None:
        self._ack(msg.command, mavlink.MAV_RESULT_DENIED, reason, msg)
        self._report(Severity.WARNING, text)

    def _ack(self, command: int, result: int, reason: int, msg) -> None:
        self._write(self._pack(_COMMAND_ACK, command, result, 0, reason, msg.get_srcSystem(),
                               msg.get_srcComponent()))

    # ------------------------------------------------------------ services
    def _on_ping(self, msg) -> None:
        if msg.target_system == 0 and msg.target_component == 0:  # a request; else someone's answer
            self._write(self._pack(_PING, msg.time_usec, msg.seq, msg.get_srcSystem(),
                                   msg.get_srcComponent()))

    def _on_request_message(self, msg) -> None:
        msg_id = int(msg.param1) if _is_small_int(msg.param1) else -1
        send = {_AUTOPILOT_VERSION.id: self._send_autopilot_version,
                extra.PROTOCOL_VERSION.id: self._send_protocol_version,
                extra.AVAILABLE_MODES.id: lambda: self._send_available_modes(msg.param2),
                extra.CURRENT_MODE.id: self._send_current_mode}.get(msg_id)
        if send is None and msg_id in self._streams and self._state is not None:
            send = self._send_stream_once(msg_id)
        if send is None:
            self._ack(msg.command, mavlink.MAV_RESULT_DENIED, 0, msg)
            return
        self._ack(msg.command, mavlink.MAV_RESULT_ACCEPTED, 0, msg)
        send()

    def _send_stream_once(self, msg_id: int) -> Callable[[], None]:
        def send() -> None:
            for sender in self._streams[msg_id][0]:
                sender()
        return send

    def _on_request_capabilities(self, msg) -> None:
        if msg.param1 == 1.0 or msg.param1 == 0.0:  # 0: MAVSDK's older form; 1: request
            self._ack(msg.command, mavlink.MAV_RESULT_ACCEPTED, 0, msg)
            self._send_autopilot_version()
        else:
            self._ack(msg.command, mavlink.MAV_RESULT_DENIED, 0, msg)

    def _on_request_protocol_version(self, msg) -> None:
        self._ack(msg.command, mavlink.MAV_RESULT_ACCEPTED, 0, msg)
        self._send_protocol_version()

    def _on_set_standard_mode(self, msg) -> None:
        # None of MAV_STANDARD_MODE (position hold, orbit, cruise, ...) is a mode of a
        # pitch-axis loop: AVAILABLE_MODES lists the custom ones.
        self._refuse(msg, DENY_MODE, "set standard mode: this vehicle has none; "
                                     "use MAV_CMD_DO_SET_MODE (1 STANDBY, 2 ACTIVE)")

    def _on_get_message_interval(self, msg) -> None:
        msg_id = int(msg.param1) if _is_small_int(msg.param1) else -1
        self._ack(msg.command, mavlink.MAV_RESULT_ACCEPTED, 0, msg)
        self._send_message_interval(msg_id)

    def _on_set_message_interval(self, msg) -> None:
        msg_id = int(msg.param1) if _is_small_int(msg.param1) else -1
        if msg_id not in self._streams:
            self._refuse(msg, DENY_BAD_PARAM, f"message interval: {msg.param1:g} is not a "
                                              "message this link streams")
            return
        try:
            rate = (self._default_rates[msg_id] if msg.param2 == 0
                    else rate_for_interval(msg.param2, self.rate_hz))
            self._set_rates({msg_id: rate})
        except RateRefused as exc:
            self._refuse(msg, DENY_BAD_PARAM, f"message interval {_MSG_NAMES.get(msg_id)}: {exc}")
            return
        self._ack(msg.command, mavlink.MAV_RESULT_ACCEPTED, 0, msg)
        self._send_message_interval(msg_id)

    def _on_request_data_stream(self, msg) -> None:
        if not self._for_us(msg):
            return
        ids = _DATA_STREAMS.get(msg.req_stream_id)
        if ids is None:
            return
        try:
            rate = rate_for_hz(msg.req_message_rate, self.rate_hz) if msg.start_stop else 0
            self._set_rates(dict.fromkeys(ids, rate))
        except RateRefused as exc:
            self._report(Severity.WARNING, f"data stream {msg.req_stream_id}: {exc}")

    def _set_rates(self, rates: dict[int, int]) -> None:
        """New stream rates, if the link can carry them (else RateRefused); the schedule is rebuilt."""
        new = {k: (senders, rates.get(k, rate)) for k, (senders, rate) in self._streams.items()}
        budget = link_budget_bytes_s(self.transport.datagram, self.settings.baud)
        if budget is not None:
            before, after = _stream_bytes_s(self._streams), _stream_bytes_s(new)
            if after > budget and after > before:
                raise RateRefused(f"{after:.0f} B/s of streams is over the radio's "
                                  f"{budget:.0f} B/s budget ({self.settings.baud} baud)")
        self._streams = new
        self._slots, self._serve = self._build_schedule()
        self._log_per_tick = self._log_budget_bytes_s() / self.rate_hz

    def _log_budget_bytes_s(self) -> float:
        """Log download bytes a second: what the configured telemetry leaves (serial), or the fixed UDP budget."""
        overhead = 12 + (mavlink.MAVLINK_SIGNATURE_BLOCK_LEN if self.signing is not None else 0)
        return log_budget_bytes_s(self.transport.datagram, self.settings.baud,
                                  _stream_bytes_s(self._streams, overhead), self.settings.log_udp_bytes_s,
                                  self.logs.data_frame_bytes)

    def _for_logs(self, handler: Callable[[Any], None]) -> Callable[[Any], None]:
        def on_log_message(msg) -> None:
            if self._for_us(msg):
                handler(msg)
        return on_log_message

    def _write_log(self, frame: bytes) -> None:
        """Queue a log frame; on UDP flushed every UDP_LOG_PACKETS (no IP fragments)."""
        self._write(frame)
        if self.transport.datagram:
            self._log_packets += 1
            if self._log_packets >= UDP_LOG_PACKETS:
                self._log_packets = 0
                self.transport.flush()

    def _send_message_interval(self, msg_id: int) -> None:
        stream = self._streams.get(msg_id)
        interval_us = 0 if stream is None else -1 if stream[1] == 0 else 1_000_000 // stream[1]
        self._write(self._pack(_MESSAGE_INTERVAL, interval_us, max(0, min(msg_id, 0xFFFF))))

    def _send_autopilot_version(self) -> None:
        self._write(self._pack(_AUTOPILOT_VERSION, self.capabilities, self._uid, _FLIGHT_SW_VERSION,
                               0, 0, 0, 0, 0, *_VERSION_TEXT, *_ZEROS_8, *_ZEROS_8, *_ZEROS_18))

    def _send_protocol_version(self) -> None:
        self._write(self._pack(extra.PROTOCOL_VERSION, 200, 100, 200, *_ZEROS_8, *_ZEROS_8))

    def _send_available_modes(self, index: float) -> None:
        if _is_small_int(index) and 1 <= index <= len(_MODES):
            which = [int(index)]
        else:  # 0 (or anything else): all of them
            which = list(range(1, len(_MODES) + 1))
        for k in which:
            mode, properties = _MODES[k - 1]
            self._write(self._pack(extra.AVAILABLE_MODES, int(mode), properties, len(_MODES), k,
                                   mavlink.MAV_STANDARD_MODE_NON_STANDARD, mode.name.encode()))

    def _send_current_mode(self) -> None:
        s = self._state
        if s is None:
            return
        self._current_mode_sent = s.mode
        self._write(self._pack(extra.CURRENT_MODE, s.mode, 0, mavlink.MAV_STANDARD_MODE_NON_STANDARD))

    def _send_system_time(self) -> None:
        self._write(self._pack(_SYSTEM_TIME, time.time_ns() // 1000, self._boot_ms()))

    # -------------------------------------------------------------- missions
    # No mission, fence or rally: lists are empty, uploads refused, so that
    # a ground station stops asking (QGroundControl asks on every connect).
    def _on_mission_request_list(self, msg) -> None:
        if self._for_us(msg):
            self._write(self._pack(_MISSION_COUNT, 0, msg.get_srcSystem(), msg.get_srcComponent(),
                                   msg.mission_type))

    def _on_mission_clear_all(self, msg) -> None:
        if self._for_us(msg):
            self._mission_ack(msg, mavlink.MAV_MISSION_ACCEPTED)

    def _on_mission_count(self, msg) -> None:
        if self._for_us(msg):
            self._mission_ack(msg, mavlink.MAV_MISSION_ACCEPTED if msg.count == 0
                              else mavlink.MAV_MISSION_UNSUPPORTED)

    def _on_mission_item(self, msg) -> None:
        if self._for_us(msg):
            self._mission_ack(msg, mavlink.MAV_MISSION_UNSUPPORTED)

    def _mission_ack(self, msg, result: int) -> None:
        self._write(self._pack(_MISSION_ACK, msg.get_srcSystem(), msg.get_srcComponent(), result,
                               msg.mission_type))

    def _on_ftp(self, msg) -> None:
        """MAVLink FTP: not served. Every request is NAKed at once (ERR_UnknownCommand),
        so that a client falls back (MAVProxy's ``param fetch`` to PARAM_REQUEST_LIST).
        A request for ArduPilot's parameter file also starts the parameter list, as a
        PARAM_REQUEST_LIST would: MAVProxy asks for the list only at its next 1 Hz
        check after the NAK, a second more from first contact to the full list."""
        if not self._for_us(msg):
            return
        payload = bytes(msg.payload)
        seq = payload[0] | payload[1] << 8
        session, opcode = payload[2], payload[3]
        if (opcode == _FTP_OPEN_FILE_RO and payload[12:12 + len(_FTP_PARAM_FILE)] == _FTP_PARAM_FILE
                and self._state is not None and self._param_cursor < 0):
            self._param_cursor = 0
        if opcode in (_FTP_TERMINATE_SESSION, _FTP_RESET_SESSIONS):
            reply = struct.pack("<HBBBBBBI", (seq + 1) & 0xFFFF, session, _FTP_ACK, 0, opcode, 0, 0, 0)
        else:
            reply = struct.pack("<HBBBBBBIB", (seq + 1) & 0xFFFF, session, _FTP_NAK, 1, opcode, 0, 0,
                                0, _FTP_ERR_UNKNOWN_COMMAND)
        reply += bytes(251 - len(reply))
        self._write(self._pack(_FILE_TRANSFER_PROTOCOL, 0, msg.get_srcSystem(),
                               msg.get_srcComponent(), *reply))

    # ------------------------------------------------------------- telemetry
    # Fields go to TelemetryFramer.pack in wire order (pymavlink's
    # ``ordered_fieldnames``); each sender writes one or two packets.
    def _boot_ms(self) -> int:
        return ((self._clock_ns() - self._start_ns) // 1_000_000) & 0xFFFFFFFF

    def _send_heartbeat(self) -> None:
        s = self._state
        assert s is not None
        self._announced = (s.mode, s.armed)
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if s.mode == Mode.ACTIVE:  # armed = the loop is closed on the fins, not "may close"
            base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
        self._write(self._pack(_HEARTBEAT, s.mode, mavlink.MAV_TYPE_FIXED_WING,
                               mavlink.MAV_AUTOPILOT_GENERIC, base,
                               _SYSTEM_STATUS.get(s.mode, mavlink.MAV_STATE_UNINIT), 3))

    def _send_sys_status(self) -> None:
        s = self._state
        assert s is not None
        # No geofence, so never breached: MAVProxy says "fence breach" while that bit is 0.
        health = (_GYRO if s.gyro_healthy else 0) | (_FINS if s.fins_fresh else 0) | _NO_FENCE
        load = 0
        d_cycles = s.cycles - self._load_mark[0]
        if d_cycles > 0:
            load = min(1000, (s.busy_ns - self._load_mark[1]) * 1000 // (d_cycles * s.period_ns))
        self._load_mark = (s.cycles, s.busy_ns)
        present = _GYRO | (_FINS if s.has_fin_positions else 0)
        self._write(self._pack(_SYS_STATUS, present, present, health, load,
                               0xFFFF, -1, s.bus_drop_rate_cpct, min(self.reader.bad + self.reader.truncated, 0xFFFF),
                               min(s.can_rejected, 0xFFFF), min(s.cycle_slips, 0xFFFF),
                               0, 0, -1, 0, 0, 0))

    def _send_attitude(self) -> None:
        s = self._state
        assert s is not None
        self._write(self._pack(_ATTITUDE, self._boot_ms(), 0.0, s.pitch_rad,
                               0.0, 0.0, s.pitch_rate_rad_s, 0.0))

    def _send_actuators(self) -> None:
        s = self._state
        assert s is not None
        f1, f2, f3, f4 = s.fins
        m1, m2, m3, m4 = s.fin_positions
        usec = (self._clock_ns() - self._start_ns) // 1000
        self._write(self._pack(_ACTUATOR_OUTPUT_STATUS, usec, 0xFF if s.fins_fresh else 0x0F,
                               f1, f2, f3, f4, m1, m2, m3, m4, *_ZEROS_24))

    def _send_servo_raw(self) -> None:
        s = self._state
        assert s is not None
        scale = 500.0 / s.fin_limit_rad
        f1, f2, f3, f4 = s.fins
        m1 = m2 = m3 = m4 = 0
        if s.fins_fresh:
            p1, p2, p3, p4 = s.fin_positions
            m1, m2, m3, m4 = _pwm(p1, scale), _pwm(p2, scale), _pwm(p3, scale), _pwm(p4, scale)
        usec = ((self._clock_ns() - self._start_ns) // 1000) & 0xFFFFFFFF
        self._write(self._pack(_SERVO_OUTPUT_RAW, usec, _pwm(f1, scale), _pwm(f2, scale),
                               _pwm(f3, scale), _pwm(f4, scale), m1, m2, m3, m4, 0, *_ZEROS_8))

    def _send_reference(self) -> None:
        s = self._state
        assert s is not None
        ms = self._boot_ms()
        self._write(self._pack(_NAMED_VALUE_FLOAT, ms, s.reference_rad, b"pitch_ref"))
        self._write(self._pack(_NAMED_VALUE_FLOAT, ms, s.reference_rad - s.pitch_rad,
                               b"pitch_err"))

    def _send_control_exec(self) -> None:
        assert self._state is not None
        last, most, count = self._state.ctl_exec
        if count:
            self._named_floats(b"ctl_exec", last / 1e3, b"ctl_exmax", most / 1e3)

    def _send_control_period_error(self) -> None:
        assert self._state is not None
        last, most, count = self._state.ctl_period_error
        if count:
            self._named_floats(b"ctl_perr", last / 1e3, b"ctl_pemax", most / 1e3)

    def _send_own_exec(self) -> None:
        assert self._state is not None
        last, most, count = self._state.link_exec
        if count:
            self._named_floats(b"gl_exec", last / 1e3, b"gl_exmax", most / 1e3)

    def _send_executive_counters(self) -> None:
        s = self._state
        assert s is not None
        self._named_ints(b"slips", s.cycle_slips, b"overruns", s.overruns)

    def _send_rx_counters(self) -> None:
        s = self.signing
        self._named_ints(b"gl_rx_bad", self.reader.bad + self.reader.truncated,
                         b"gl_unsign", s.unsigned_rejected if s else 0)

    def _send_link_counters(self) -> None:
        s = self.signing
        self._named_ints(b"gl_badsig", s.bad_signature_rejected if s else 0,
                         b"gl_txdrop", self.transport.tx_dropped)

    def _named_floats(self, name1: bytes, value1: float, name2: bytes, value2: float) -> None:
        ms = self._boot_ms()
        self._write(self._pack(_NAMED_VALUE_FLOAT, ms, value1, name1))
        self._write(self._pack(_NAMED_VALUE_FLOAT, ms, value2, name2))

    def _named_ints(self, name1: bytes, value1: int, name2: bytes, value2: int) -> None:
        ms = self._boot_ms()
        self._write(self._pack(_NAMED_VALUE_INT, ms, _int32(value1), name1))
        self._write(self._pack(_NAMED_VALUE_INT, ms, _int32(value2), name2))

    def _once_a_second(self) -> None:
        if self.signing is not None:
            refresh_timestamp(self.mav)
        c = self.counters()
        for key, what in (("rx_bad", "bad packet(s)"), ("rx_truncated", "truncated packet(s)"),
                          ("unsigned_rejected", "unsigned command(s)/set(s) ignored"),
                          ("bad_signature_rejected", "badly signed command(s)/set(s) ignored")):
            new = c[key] - self._reported.get(key, 0)
            if new > 0 and not self.flood.active:  # a flood is told at its start and end
                self._report(Severity.WARNING, f"ground rx: {new} {what} (total {c[key]})")
            self._reported[key] = c[key]

    def send_texts(self, limit: int) -> None:
        """Send up to ``limit`` STATUSTEXT chunks now (the ground-link process, as events arrive).

        Parameters
        ----------
        limit : int
            Most chunks to send; the rest go out with later calls.
        """
        for _ in range(limit):
            if not self._send_statustext():
                return

    def _send_statustext(self) -> bool:
        chunks = self._chunks
        if not chunks:
            event = self._events.popleft() if self._events else self.vehicle.take_event()
            if event is None:
                return False
            self._queue_statustext(*event)
        severity, chunk, text_id, seq = chunks.popleft()
        self._write(self._pack(_STATUSTEXT, severity, chunk, text_id, seq))
        return True

    def _queue_statustext(self, severity: int, text: str) -> None:
        data = text.encode("utf-8", "replace")
        n = STATUSTEXT_CHUNK
        if len(data) <= n:
            self._chunks.append((severity, data, 0, 0))
            return
        self._statustext_id = self._statustext_id % 0xFFFF + 1
        parts = [data[i:i + n] for i in range(0, len(data), n)]
        if len(parts[-1]) == n:
            parts.append(b"")  # the last chunk must end with a NUL (MAVLink STATUSTEXT)
        for seq, part in enumerate(parts):
            self._chunks.append((severity, part, self._statustext_id, seq))


_PARAM_INDEX = {s.name: i for i, s in enumerate(SPECS)}

_HEARTBEAT = mavlink.MAVLink_heartbeat_message
_SYS_STATUS = mavlink.MAVLink_sys_status_message
_ATTITUDE = mavlink.MAVLink_attitude_message
_ACTUATOR_OUTPUT_STATUS = mavlink.MAVLink_actuator_output_status_message
_SERVO_OUTPUT_RAW = mavlink.MAVLink_servo_output_raw_message
_NAMED_VALUE_FLOAT = mavlink.MAVLink_named_value_float_message
_NAMED_VALUE_INT = mavlink.MAVLink_named_value_int_message
_PARAM_VALUE = mavlink.MAVLink_param_value_message
_COMMAND_ACK = mavlink.MAVLink_command_ack_message
_TIMESYNC = mavlink.MAVLink_timesync_message
_STATUSTEXT = mavlink.MAVLink_statustext_message
_ZEROS_8 = (0,) * 8
_ZEROS_24 = (0.0,) * 24

_SYSTEM_TIME = mavlink.MAVLink_system_time_message
_PING = mavlink.MAVLink_ping_message
_AUTOPILOT_VERSION = mavlink.MAVLink_autopilot_version_message
_MESSAGE_INTERVAL = mavlink.MAVLink_message_interval_message
_MISSION_COUNT = mavlink.MAVLink_mission_count_message
_MISSION_ACK = mavlink.MAVLink_mission_ack_message
_FILE_TRANSFER_PROTOCOL = mavlink.MAVLink_file_transfer_protocol_message
_ZEROS_18 = (0,) * 18
# MAVLink FTP opcodes and error (mavlink.io/en/services/ftp.html).
_FTP_TERMINATE_SESSION = 1
_FTP_RESET_SESSIONS = 2
_FTP_OPEN_FILE_RO = 4
_FTP_PARAM_FILE = b"@PARAM/param.pck"  # ArduPilot's parameter file (MAVProxy's param fetch)
_FTP_ACK = 128
_FTP_NAK = 129
_FTP_ERR_UNKNOWN_COMMAND = 7

#: AUTOPILOT_VERSION.capabilities: what this link does, with the default
#: parameter encoding. Integer parameters go byte-wise (the int32's bytes in the
#: float field), as PX4 does and MAVSDK and QGroundControl decode for a
#: non-ArduPilot autopilot; sets are read either way (`param_from_wire`).
#: Missions are answered (empty), so MISSION_INT.
CAPABILITIES = (mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
                | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT)


def capabilities(param_encoding: str) -> int:
    """AUTOPILOT_VERSION.capabilities for ``[mavlink].param_encoding``.

    Parameters
    ----------
    param_encoding : str
        "bytewise" or "c_cast".

    Returns
    -------
    int
        `CAPABILITIES`, with PARAM_ENCODE_C_CAST instead of _BYTEWISE for "c_cast".
    """
    if param_encoding == "c_cast":
        return ((CAPABILITIES & ~mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE)
                | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST)
    return CAPABILITIES

#: The modes, AVAILABLE_MODES index order (from 1); BOOT and FAILSAFE cannot be commanded.
_NOT_USER_SELECTABLE = 2  # MAV_MODE_PROPERTY_NOT_USER_SELECTABLE (development dialect)
_MODES = ((Mode.BOOT, _NOT_USER_SELECTABLE), (Mode.STANDBY, 0), (Mode.ACTIVE, 0),
          (Mode.FAILSAFE, _NOT_USER_SELECTABLE))

#: REQUEST_DATA_STREAM's stream ids (MAV_DATA_STREAM) -> the streams they set,
#: after ArduPilot's grouping where a message of ours has a counterpart there.
_DATA_STREAMS: dict[int, tuple[int, ...]] = {
    mavlink.MAV_DATA_STREAM_EXTENDED_STATUS: (_SYS_STATUS.id, _NAMED_VALUE_INT.id),
    mavlink.MAV_DATA_STREAM_RC_CHANNELS: (_SERVO_OUTPUT_RAW.id,),
    mavlink.MAV_DATA_STREAM_RAW_CONTROLLER: (_ACTUATOR_OUTPUT_STATUS.id,),
    mavlink.MAV_DATA_STREAM_EXTRA1: (_ATTITUDE.id,),
    mavlink.MAV_DATA_STREAM_EXTRA2: (_NAMED_VALUE_FLOAT.id,),
    mavlink.MAV_DATA_STREAM_EXTRA3: (_SYSTEM_TIME.id, extra.CURRENT_MODE.id),
}
_DATA_STREAMS[mavlink.MAV_DATA_STREAM_ALL] = tuple(i for ids in _DATA_STREAMS.values() for i in ids)

#: Packets a stream's senders write per turn, and their class (the radio budget).
_STREAM_PACKETS = {_HEARTBEAT.id: (_HEARTBEAT, 1), _SYS_STATUS.id: (_SYS_STATUS, 1),
                   _SYSTEM_TIME.id: (_SYSTEM_TIME, 1), _ATTITUDE.id: (_ATTITUDE, 1),
                   _ACTUATOR_OUTPUT_STATUS.id: (_ACTUATOR_OUTPUT_STATUS, 1),
                   _SERVO_OUTPUT_RAW.id: (_SERVO_OUTPUT_RAW, 1),
                   _NAMED_VALUE_FLOAT.id: (_NAMED_VALUE_FLOAT, 2),
                   _NAMED_VALUE_INT.id: (_NAMED_VALUE_INT, 6),
                   extra.CURRENT_MODE.id: (extra.CURRENT_MODE, 1)}
_MSG_NAMES = {k: cls.msgname for k, (cls, _) in _STREAM_PACKETS.items()}
_FRAME_OVERHEAD = 12 + mavlink.MAVLINK_SIGNATURE_BLOCK_LEN  # header, CRC, a signature


def _stream_bytes_s(streams, overhead: int = _FRAME_OVERHEAD) -> float:
    """Bytes a second the streams send at their rates (whole frames, by default signed: an upper bound)."""
    return sum(rate * _STREAM_PACKETS[k][1] * (_STREAM_PACKETS[k][0].unpacker.size + overhead)
               for k, (_, rate) in streams.items())


def _project_version() -> tuple[int, tuple[int, ...]]:
    """AUTOPILOT_VERSION's flight_sw_version (major, minor, patch, FIRMWARE_VERSION_TYPE)
    and flight_custom_version (the version text, 8 bytes) from the installed
    distribution; 0.0.0 dev when run from a source tree without one."""
    try:
        from importlib.metadata import PackageNotFoundError, version
        text = version("dmpfc-pitch")
    except PackageNotFoundError:
        text = "0.0.0"
    parts = [int(p) if p.isdigit() else 0 for p in (text.split(".") + ["0", "0"])[:3]]
    kind = mavlink.FIRMWARE_VERSION_TYPE_DEV if "dev" in text else mavlink.FIRMWARE_VERSION_TYPE_OFFICIAL
    number = (min(parts[0], 255) << 24 | min(parts[1], 255) << 16 | min(parts[2], 255) << 8 | kind)
    return number, tuple(text.encode()[:8].ljust(8, b"\0"))


_FLIGHT_SW_VERSION, _VERSION_TEXT = _project_version()


def _vehicle_uid() -> int:
    """A uid stable across restarts of this computer: from /etc/machine-id (the host name without one)."""
    try:
        with open("/etc/machine-id", "rb") as f:
            seed = f.read().strip()
    except OSError:
        seed = b""
    seed = seed or socket.gethostname().encode()
    return int.from_bytes(hashlib.blake2b(b"flightsw-uid:" + seed, digest_size=8).digest(), "little") or 1




def _is_small_int(value: float) -> bool:
    """A COMMAND_LONG float that is a whole number a mode or flag field can hold."""
    return math.isfinite(value) and value == int(value) and 0 <= value <= 0xFFFF


def _int32(value: int) -> int:
    return value if value < 0x7FFFFFFF else 0x7FFFFFFF


def _pwm(fin_rad: float, us_per_rad: float) -> int:
    us = 1500 + int(round(fin_rad * us_per_rad))
    return 1000 if us < 1000 else 2000 if us > 2000 else us


def _text(field) -> str:
    if isinstance(field, bytes):
        field = field.decode("ascii", "replace")
    return field.rstrip("\x00")
