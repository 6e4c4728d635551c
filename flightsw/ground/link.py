"""The ground link: MAVLink 2 between the flight software and a ground station.

`GroundLink` composes the parts, one job each: :mod:`~flightsw.ground.telemetry`
(streams, schedule, senders), :mod:`~flightsw.ground.param_service`,
:mod:`~flightsw.ground.commands` (with :mod:`~flightsw.ground.identity`),
:mod:`~flightsw.ground.missions` (missions and FTP, not served),
:mod:`~flightsw.ground.statustext`, :mod:`~flightsw.ground.flood` and the log
download (:mod:`~flightsw.ground.log_download`); this module receives, dispatches,
paces the log download and counts.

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
milliseconds (tools/bench_ground_link.py --drain). A `flightsw.ground.flood.FloodDetector` counts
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
STATUSTEXT               events   every declared event told to the ground (mode
                                  changes, faults, parameter changes, the link's
                                  own; docs/reference/events.md); long texts in chunks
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
missions (empty), FTP (NAKed), PING and modes: :mod:`flightsw.ground.commands`,
:mod:`flightsw.ground.identity`, :mod:`flightsw.ground.missions`.
The parameter list also goes out unasked, once when the link starts and on a
ground station's first HEARTBEAT (again after
``flightsw.ground.param_service.GROUND_SILENCE_NS`` without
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

import logging
import os
import time
from collections.abc import Callable
from typing import Any

os.environ.setdefault("MAVLINK20", "1")  # for any mavutil user in this process

from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from flightsw.base.events import EventReporter  # noqa: E402
from flightsw.ground import events as ev  # noqa: E402
from flightsw.ground.commands import Commands  # noqa: E402
from flightsw.ground.context import COMPONENT_ID, SYSTEM_ID, LinkContext, for_us  # noqa: E402
from flightsw.ground.flood import FloodDetector  # noqa: E402
from flightsw.ground.framing import FrameReader, TelemetryFramer  # noqa: E402
from flightsw.ground.identity import Identity, capabilities  # noqa: E402
from flightsw.ground.log_download import LogDownload  # noqa: E402
from flightsw.ground.logs import LogDirectory  # noqa: E402
from flightsw.ground.missions import Unserved  # noqa: E402
from flightsw.ground.param_service import GROUND_SILENCE_NS, ParamService  # noqa: E402
from flightsw.ground.params import int_encoder  # noqa: E402
from flightsw.ground.rates import log_budget_bytes_s  # noqa: E402
from flightsw.ground.signing import install_signing, load_signing_key, refresh_timestamp  # noqa: E402
from flightsw.ground.statustext import StatusTexts  # noqa: E402
from flightsw.ground.telemetry import Telemetry, stream_bytes_s  # noqa: E402
from flightsw.ground.transport import open_transport  # noqa: E402
from flightsw.ground.vehicle import GroundSettings, Vehicle  # noqa: E402

_log = logging.getLogger("flightsw.ground.link")

RX_BUDGET_NS = 50_000         # inline: receive work per call, checked after each read
RX_MAX_READS = 8              # inline: datagrams (UDP) or reads (serial) per call
DRAIN_SLICE_NS = 2_000_000    # ground-link process: reading before telemetry gets a turn
DRAIN_MAX_READS = 100_000     # (the slice ends it first: ~5 us a garbage datagram)
PARAMS_PER_TICK = 2           # PARAM_VALUE of a list being streamed on a serial radio
PARAMS_PER_DATAGRAM_TICK = 16 # ... and over UDP, where 8 values are 300 B of a datagram: the list in one tick
FLUSH_PACKETS = 4             # answers queued that are written without waiting for telemetry
UDP_LOG_PACKETS = 11          # LOG_DATA per datagram: with telemetry, within a 1500-byte MTU

#: The counters told once a second when they grew (not while a flood lasts: it is told at its start and end).
_RX_REPORTS = (("rx_bad", ev.RX_BAD_PACKETS), ("rx_truncated", ev.RX_TRUNCATED),
               ("unsigned_rejected", ev.RX_UNSIGNED), ("bad_signature_rejected", ev.RX_BAD_SIGNATURE))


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
    ground_silence_ns : int, default GROUND_SILENCE_NS
        A ground station's HEARTBEAT after this long without one is a new contact (it gets
        the parameter list); tests set it small.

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
    events : EventReporter
        Tells the link's events (`flightsw.ground.events`); its queue is the STATUSTEXT queue.
    """

    def __init__(self, settings: GroundSettings, vehicle: Vehicle, *,
                 clock_ns: Callable[[], int] = time.monotonic_ns, log_frames_per_tick: int = 0,
                 params_per_tick: int = 0, ground_silence_ns: int = GROUND_SILENCE_NS) -> None:
        self.settings = settings
        self.rate_hz = settings.rate_hz
        self.stream_hz = settings.stream_hz
        key = load_signing_key(settings.signing_key_file) if settings.signing_key_file else None
        self.vehicle = vehicle
        self._clock_ns = clock_ns
        self.events = EventReporter(_log, clock_ns)
        self.transport = open_transport(settings.url, settings.baud, settings.local_port,
                                        settings.rx_buffer_bytes, self.events)
        # Sequence number, ids and signing state; framing is TelemetryFramer's.
        self.mav = mavlink.MAVLink(None, SYSTEM_ID, COMPONENT_ID)
        self.signing = install_signing(self.mav, key) if key is not None else None
        if self.signing is not None:
            for link_id, system, component, timestamp in settings.signing_streams:
                self.mav.signing.stream_timestamps[(link_id, system, component)] = timestamp
                self.mav.signing.timestamp = max(self.mav.signing.timestamp, timestamp)
        ctx = self._ctx = LinkContext(TelemetryFramer(self.mav).pack, self.transport.write, clock_ns,
                                      settings.start_ns, self.events)
        self.rx_bytes = 0
        self.rx_budget_hits = 0
        self.rx_bad_datagrams = 0
        self.handler_errors = 0
        self._tick = 0
        self.capabilities = capabilities(settings.param_encoding)
        self.texts = StatusTexts(ctx, vehicle.take_event)
        self._reported: dict[str, int] = {}
        self.telemetry = Telemetry(ctx, self.rate_hz, self.stream_hz, self.transport, self.signing,
                                   self._once_a_second, settings.baud)
        self.params = ParamService(ctx, vehicle, int_encoder(settings.param_encoding),
                                   params_per_tick or (PARAMS_PER_DATAGRAM_TICK if self.transport.datagram
                                                       else PARAMS_PER_TICK), ground_silence_ns)
        self.commands = Commands(ctx, vehicle, self.telemetry, Identity(ctx, self.capabilities),
                                 self._update_log_budget)
        self.logs = self._log_download()
        self.log_frames_per_tick = log_frames_per_tick
        self._log_packets = 0      # LOG_DATA/LOG_ENTRY queued since the last flush (UDP)
        self._log_credit = 0.0     # bytes the log download may still send
        self._update_log_budget()
        self._handlers = self._handler_table()
        self.reader = self.telemetry.reader = FrameReader(self._handlers, self.transport.datagram,
                                                          self.signing)
        self.flood = FloodDetector(settings.flood_bad_per_s, self.events, clock_ns(),
                                   "" if self.signing else "; other addresses than the station's "
                                                           "are dropped unread")
        granted = self.transport.rx_buffer_granted
        self.events.emit(ev.LINK_UP, link=self.transport.description, rate_hz=self.rate_hz,
                         stream_hz=self.stream_hz, signing="on" if self.signing else "off",
                         buffer=f", receive buffer {granted} bytes" if granted else "")

    def _log_download(self) -> LogDownload:
        s = self.settings
        logs = (LogDirectory(s.log_directory, s.log_pattern, s.log_active, self.events)
                if s.log_directory and s.log_pattern else None)
        return LogDownload(logs, self._ctx.pack, self._write_log, self.events, signed=self.signing is not None)

    def _handler_table(self) -> dict[int, Callable[[Any], None]]:
        """Message id -> its handler: each part's, and the log download's."""
        handlers = {**self.commands.handlers(), **self.params.handlers(),
                    **Unserved(self._ctx, self.params.start_list).handlers()}
        for msg_id, handler in ((mavlink.MAVLINK_MSG_ID_LOG_REQUEST_LIST, self.logs.on_request_list),
                                (mavlink.MAVLINK_MSG_ID_LOG_REQUEST_DATA, self.logs.on_request_data),
                                (mavlink.MAVLINK_MSG_ID_LOG_REQUEST_END, self.logs.on_request_end),
                                (mavlink.MAVLINK_MSG_ID_LOG_ERASE, self.logs.on_erase)):
            handlers[msg_id] = _for_us_only(handler)
        return handlers

    # -------------------------------------------------------------- the task
    def __call__(self, info) -> None:
        tick = self._tick
        self._tick = tick + 1 if tick + 1 < self.rate_hz else 0
        telemetry = self.telemetry
        state = self._ctx.state = self.vehicle.state
        sends = telemetry.slots[tick] if state is not None else ()
        for send in sends:
            send()
        wrote = bool(sends)
        if state is not None and (state.mode, state.armed) != telemetry.announced:
            if telemetry.send_heartbeat not in sends:  # a mode change is told at once, not within 1 s
                telemetry.send_heartbeat()
                wrote = True
        if state is not None and state.mode != telemetry.current_mode_sent:
            telemetry.send_current_mode()
            wrote = True
        self.flood.roll(self._clock_ns())
        if telemetry.serve[tick]:
            self._receive(self._clock_ns() + RX_BUDGET_NS, RX_MAX_READS)
            if self.params.streaming and state is not None:
                self.params.stream()
            self.texts.send_one()
        if self.logs.busy:
            wrote = self._pump_logs() or wrote
        else:
            self._log_credit = 0.0
        # Answers ride with the next telemetry write: one syscall per call.
        if wrote or len(self.transport.queue) >= FLUSH_PACKETS:
            self.transport.flush()

    def _pump_logs(self) -> bool:
        """What telemetry leaves of the link (rates.log_budget_bytes_s), spent as it accrues; True if it sent."""
        per_tick = self._log_per_tick
        credit = min(self._log_credit + per_tick, max(2 * per_tick, per_tick + self.logs.data_frame_bytes))
        if self.log_frames_per_tick:
            credit = min(credit, self.log_frames_per_tick * self.logs.data_frame_bytes)
        used = self.logs.pump(int(credit))
        self._log_credit = credit - used
        return used > 0

    def send_texts(self, limit: int) -> None:
        """Send up to ``limit`` STATUSTEXT chunks now (the ground-link process, as events arrive).

        Parameters
        ----------
        limit : int
            Most chunks to send; the rest go out with later calls.
        """
        self.texts.send(limit)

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
        self.events.emit(ev.LINK_COUNTERS, counters=self.counters())
        self.logs.close()
        self.transport.close()

    def _once_a_second(self) -> None:
        if self.signing is not None:
            refresh_timestamp(self.mav)
        c = self.counters()
        for key, event in _RX_REPORTS:
            new = c[key] - self._reported.get(key, 0)
            if new > 0 and not self.flood.active:  # a flood is told at its start and end
                self.events.emit(event, new=new, total=c[key])
            self._reported[key] = c[key]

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
            self.events.emit(ev.HANDLER_FAILED, key="handler", exc_info=exc, message=msg.get_type(), error=exc)

    # ------------------------------------------------------------ log download
    def _update_log_budget(self) -> None:
        """Log download bytes a tick: what the configured telemetry leaves (serial), or the fixed UDP budget."""
        overhead = 12 + (mavlink.MAVLINK_SIGNATURE_BLOCK_LEN if self.signing is not None else 0)
        per_s = log_budget_bytes_s(self.transport.datagram, self.settings.baud,
                                   stream_bytes_s(self.telemetry.streams, overhead),
                                   self.settings.log_udp_bytes_s, self.logs.data_frame_bytes)
        self._log_per_tick = per_s / self.rate_hz

    def _write_log(self, frame: bytes) -> None:
        """Queue a log frame; on UDP flushed every UDP_LOG_PACKETS (no IP fragments)."""
        self._ctx.write(frame)
        if self.transport.datagram:
            self._log_packets += 1
            if self._log_packets >= UDP_LOG_PACKETS:
                self._log_packets = 0
                self.transport.flush()


def _for_us_only(handler: Callable[[Any], None]) -> Callable[[Any], None]:
    """``handler``, for messages addressed to this vehicle only."""
    def on_message(msg: Any) -> None:
        if for_us(msg):
            handler(msg)
    return on_message
