"""Telemetry: the streams, their one-second schedule of ticks, and their senders.

Each stream is a telemetry message id with its senders and a rate (Hz; 0 =
off), what SET_MESSAGE_INTERVAL and REQUEST_DATA_STREAM change
(:mod:`flightsw.ground.commands`). `Telemetry.schedule` spreads them over the
``rate_hz`` ticks of one second: a tick either sends telemetry (one write) or
serves the port (`flightsw.ground.link`'s module docstring says why). Fields go
to `flightsw.ground.framing.TelemetryFramer.pack` in wire order (pymavlink's
``ordered_fieldnames``); each sender writes one or two packets.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from flightsw.control.modes import Mode
from flightsw.ground import messages as extra
from flightsw.ground.context import LinkContext
from flightsw.ground.framing import FrameReader
from flightsw.ground.rates import RateRefused, link_budget_bytes_s
from flightsw.ground.signing import SigningPolicy
from flightsw.ground.transport import Transport

HEARTBEAT = mavlink.MAVLink_heartbeat_message
SYS_STATUS = mavlink.MAVLink_sys_status_message
SYSTEM_TIME = mavlink.MAVLink_system_time_message
ATTITUDE = mavlink.MAVLink_attitude_message
ACTUATOR_OUTPUT_STATUS = mavlink.MAVLink_actuator_output_status_message
SERVO_OUTPUT_RAW = mavlink.MAVLink_servo_output_raw_message
NAMED_VALUE_FLOAT = mavlink.MAVLink_named_value_float_message
NAMED_VALUE_INT = mavlink.MAVLink_named_value_int_message
MESSAGE_INTERVAL = mavlink.MAVLink_message_interval_message
_ZEROS_8 = (0,) * 8
_ZEROS_24 = (0.0,) * 24

_SYSTEM_STATUS: dict[int, int] = {Mode.BOOT: mavlink.MAV_STATE_BOOT, Mode.STANDBY: mavlink.MAV_STATE_STANDBY,
                                  Mode.ACTIVE: mavlink.MAV_STATE_ACTIVE, Mode.FAILSAFE: mavlink.MAV_STATE_CRITICAL}
_GYRO = mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
_FINS = mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
_NO_FENCE = mavlink.MAV_SYS_STATUS_GEOFENCE  # health bit only: not present, not enabled

#: REQUEST_DATA_STREAM's stream ids (MAV_DATA_STREAM) -> the streams they set,
#: after ArduPilot's grouping where a message of ours has a counterpart there.
DATA_STREAMS: dict[int, tuple[int, ...]] = {
    mavlink.MAV_DATA_STREAM_EXTENDED_STATUS: (SYS_STATUS.id, NAMED_VALUE_INT.id),
    mavlink.MAV_DATA_STREAM_RC_CHANNELS: (SERVO_OUTPUT_RAW.id,),
    mavlink.MAV_DATA_STREAM_RAW_CONTROLLER: (ACTUATOR_OUTPUT_STATUS.id,),
    mavlink.MAV_DATA_STREAM_EXTRA1: (ATTITUDE.id,),
    mavlink.MAV_DATA_STREAM_EXTRA2: (NAMED_VALUE_FLOAT.id,),
    mavlink.MAV_DATA_STREAM_EXTRA3: (SYSTEM_TIME.id, extra.CURRENT_MODE.id),
}
DATA_STREAMS[mavlink.MAV_DATA_STREAM_ALL] = tuple(i for ids in DATA_STREAMS.values() for i in ids)

#: Packets a stream's senders write per turn, and their class (the radio budget).
_STREAM_PACKETS = {HEARTBEAT.id: (HEARTBEAT, 1), SYS_STATUS.id: (SYS_STATUS, 1),
                   SYSTEM_TIME.id: (SYSTEM_TIME, 1), ATTITUDE.id: (ATTITUDE, 1),
                   ACTUATOR_OUTPUT_STATUS.id: (ACTUATOR_OUTPUT_STATUS, 1),
                   SERVO_OUTPUT_RAW.id: (SERVO_OUTPUT_RAW, 1),
                   NAMED_VALUE_FLOAT.id: (NAMED_VALUE_FLOAT, 2),
                   NAMED_VALUE_INT.id: (NAMED_VALUE_INT, 6),
                   extra.CURRENT_MODE.id: (extra.CURRENT_MODE, 1)}
#: A stream's message name, for the texts.
MSG_NAMES = {k: cls.msgname for k, (cls, _) in _STREAM_PACKETS.items()}
FRAME_OVERHEAD = 12 + mavlink.MAVLINK_SIGNATURE_BLOCK_LEN  # header, CRC, a signature

Streams = dict[int, tuple[tuple[Callable[[], None], ...], int]]


def stream_bytes_s(streams: Mapping[int, tuple[Any, int]], overhead: int = FRAME_OVERHEAD) -> float:
    """Bytes a second the streams send at their rates (whole frames, by default signed: an upper bound).

    Parameters
    ----------
    streams : mapping
        Message id -> (its senders, rate in Hz).
    overhead : int, optional
        Bytes of a frame besides its payload (default `FRAME_OVERHEAD`).

    Returns
    -------
    float
        Bytes a second.
    """
    return sum(rate * _STREAM_PACKETS[k][1] * (_STREAM_PACKETS[k][0].unpacker.size + overhead)
               for k, (_, rate) in streams.items())


class Telemetry:
    """The telemetry streams, their schedule and senders.

    Parameters
    ----------
    ctx : LinkContext
        Frames out, the snapshot, the clock.
    rate_hz : int
        The link's calls a second: the ticks of the schedule.
    stream_hz : int
        The fast streams' rate (``[mavlink].stream_rate_hz``).
    transport : Transport
        The port (its drop count goes out; a serial radio's budget bounds the rates).
    signing : SigningPolicy or None
        Its rejection counts go out.
    once_a_second : callable
        The link's own 1 Hz chore, scheduled with the 1 Hz items.
    baud : int
        A serial radio's baud rate (the streams' budget).

    Attributes
    ----------
    reader : FrameReader
        The link's receiver (set by the link): its rejection counts go out.
    streams : dict
        Message id -> (its senders, rate in Hz).
    slots, serve : tuple
        Per tick: what it sends, and whether it serves the port (`schedule`).
    """

    reader: FrameReader

    def __init__(self, ctx: LinkContext, rate_hz: int, stream_hz: int, transport: Transport,
                 signing: SigningPolicy | None, once_a_second: Callable[[], None], baud: int) -> None:
        self._ctx = ctx
        self.rate_hz = rate_hz
        self._transport = transport
        self._signing = signing
        self._once_a_second = once_a_second
        self._baud = baud
        self._load_mark = (0, 0)
        self.announced: tuple[int, bool] | None = None     # (mode, armed) of the last HEARTBEAT
        self.current_mode_sent = -1
        hz = stream_hz
        self.streams: Streams = {
            HEARTBEAT.id: ((self.send_heartbeat,), 1),
            SYS_STATUS.id: ((self._send_sys_status,), 1),
            SYSTEM_TIME.id: ((self._send_system_time,), 1),
            ATTITUDE.id: ((self._send_attitude,), hz),
            ACTUATOR_OUTPUT_STATUS.id: ((self._send_actuators,), hz),
            SERVO_OUTPUT_RAW.id: ((self._send_servo_raw,), hz),
            NAMED_VALUE_FLOAT.id: ((self._send_reference,), hz),
            NAMED_VALUE_INT.id: ((self._send_executive_counters, self._send_rx_counters,
                                  self._send_link_counters), 1),
            # Sent on every change; streamed only when asked for (its id is outside
            # the common dialect most clients parse with).
            extra.CURRENT_MODE.id: ((self.send_current_mode,), 0),
        }
        self.default_rates = {k: rate for k, (_, rate) in self.streams.items()}
        self.slots, self.serve = self.schedule()

    def schedule(self) -> tuple[tuple[tuple[Callable[[], None], ...], ...], tuple[bool, ...]]:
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

        Returns
        -------
        tuple
            ``(slots, serve)``: per tick, its senders, and whether it serves the port.
        """
        n = self.rate_hz
        slots: list[list] = [[] for _ in range(n)]
        streams = self.streams
        fixed = (self._send_control_exec, self._send_control_period_error, self._send_own_exec,
                 self._once_a_second)
        one_hz: list[tuple[Any, Any]] = [
            (HEARTBEAT.id, 0), (SYS_STATUS.id, 0), (None, fixed[0]), (None, fixed[1]), (None, fixed[2]),
            (NAMED_VALUE_INT.id, 0), (NAMED_VALUE_INT.id, 1), (NAMED_VALUE_INT.id, 2), (None, fixed[3]),
            (SYSTEM_TIME.id, 0), (extra.CURRENT_MODE.id, 0)]
        plan = [(streams[ATTITUDE.id][0][0], streams[ATTITUDE.id][1], 0),
                (streams[NAMED_VALUE_FLOAT.id][0][0], streams[NAMED_VALUE_FLOAT.id][1], 0),
                (streams[ACTUATOR_OUTPUT_STATUS.id][0][0], streams[ACTUATOR_OUTPUT_STATUS.id][1], 2),
                (streams[SERVO_OUTPUT_RAW.id][0][0], streams[SERVO_OUTPUT_RAW.id][1], 2)]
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

    def set_rates(self, rates: dict[int, int]) -> None:
        """New stream rates, if the link can carry them; the schedule is rebuilt.

        Parameters
        ----------
        rates : dict
            Message id -> its new rate in Hz.

        Raises
        ------
        RateRefused
            The streams would be over a serial radio's budget (and more than now).
        """
        new = {k: (senders, rates.get(k, rate)) for k, (senders, rate) in self.streams.items()}
        budget = link_budget_bytes_s(self._transport.datagram, self._baud)
        if budget is not None:
            before, after = stream_bytes_s(self.streams), stream_bytes_s(new)
            if after > budget and after > before:
                raise RateRefused(f"{after:.0f} B/s of streams is over the radio's "
                                  f"{budget:.0f} B/s budget ({self._baud} baud)")
        self.streams = new
        self.slots, self.serve = self.schedule()

    def send_once(self, msg_id: int) -> Callable[[], None]:
        """A sender of one turn of a stream (MAV_CMD_REQUEST_MESSAGE for a streamed message).

        Parameters
        ----------
        msg_id : int
            A stream's message id.

        Returns
        -------
        callable
            Sends the stream's packets once.
        """
        def send() -> None:
            for sender in self.streams[msg_id][0]:
                sender()
        return send

    def send_message_interval(self, msg_id: int) -> None:
        """MESSAGE_INTERVAL of a message: its stream's interval, -1 off, 0 not a stream.

        Parameters
        ----------
        msg_id : int
            The message id asked about.
        """
        stream = self.streams.get(msg_id)
        interval_us = 0 if stream is None else -1 if stream[1] == 0 else 1_000_000 // stream[1]
        self._ctx.write(self._ctx.pack(MESSAGE_INTERVAL, interval_us, max(0, min(msg_id, 0xFFFF))))

    # ------------------------------------------------------------------ senders
    def send_heartbeat(self) -> None:
        """HEARTBEAT (module docstring of `flightsw.ground.link`): mode, arming, status."""
        s = self._ctx.state
        assert s is not None
        self.announced = (s.mode, s.armed)
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if s.mode == Mode.ACTIVE:  # armed = the loop is closed on the fins, not "may close"
            base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
        self._ctx.write(self._ctx.pack(HEARTBEAT, s.mode, mavlink.MAV_TYPE_FIXED_WING,
                                       mavlink.MAV_AUTOPILOT_GENERIC, base,
                                       _SYSTEM_STATUS.get(s.mode, mavlink.MAV_STATE_UNINIT), 3))

    def send_current_mode(self) -> None:
        """CURRENT_MODE: the custom mode (sent on every change, and when asked)."""
        s = self._ctx.state
        if s is None:
            return
        self.current_mode_sent = s.mode
        self._ctx.write(self._ctx.pack(extra.CURRENT_MODE, s.mode, 0, mavlink.MAV_STANDARD_MODE_NON_STANDARD))

    def _send_sys_status(self) -> None:
        s = self._ctx.state
        assert s is not None
        # No geofence, so never breached: MAVProxy says "fence breach" while that bit is 0.
        health = (_GYRO if s.gyro_healthy else 0) | (_FINS if s.fins_fresh else 0) | _NO_FENCE
        load = 0
        d_cycles = s.cycles - self._load_mark[0]
        if d_cycles > 0:
            load = min(1000, (s.busy_ns - self._load_mark[1]) * 1000 // (d_cycles * s.period_ns))
        self._load_mark = (s.cycles, s.busy_ns)
        present = _GYRO | (_FINS if s.has_fin_positions else 0)
        self._ctx.write(self._ctx.pack(SYS_STATUS, present, present, health, load,
                                       0xFFFF, -1, s.bus_drop_rate_cpct,
                                       min(self.reader.bad + self.reader.truncated, 0xFFFF),
                                       min(s.can_rejected, 0xFFFF), min(s.cycle_slips, 0xFFFF),
                                       0, 0, -1, 0, 0, 0))

    def _send_system_time(self) -> None:
        self._ctx.write(self._ctx.pack(SYSTEM_TIME, time.time_ns() // 1000, self._ctx.boot_ms()))

    def _send_attitude(self) -> None:
        s = self._ctx.state
        assert s is not None
        self._ctx.write(self._ctx.pack(ATTITUDE, self._ctx.boot_ms(), 0.0, s.pitch_rad,
                                       0.0, 0.0, s.pitch_rate_rad_s, 0.0))

    def _send_actuators(self) -> None:
        s = self._ctx.state
        assert s is not None
        f1, f2, f3, f4 = s.fins
        m1, m2, m3, m4 = s.fin_positions
        usec = (self._ctx.clock_ns() - self._ctx.start_ns) // 1000
        self._ctx.write(self._ctx.pack(ACTUATOR_OUTPUT_STATUS, usec, 0xFF if s.fins_fresh else 0x0F,
                                       f1, f2, f3, f4, m1, m2, m3, m4, *_ZEROS_24))

    def _send_servo_raw(self) -> None:
        s = self._ctx.state
        assert s is not None
        scale = 500.0 / s.fin_limit_rad
        f1, f2, f3, f4 = s.fins
        m1 = m2 = m3 = m4 = 0
        if s.fins_fresh:
            p1, p2, p3, p4 = s.fin_positions
            m1, m2, m3, m4 = _pwm(p1, scale), _pwm(p2, scale), _pwm(p3, scale), _pwm(p4, scale)
        usec = ((self._ctx.clock_ns() - self._ctx.start_ns) // 1000) & 0xFFFFFFFF
        self._ctx.write(self._ctx.pack(SERVO_OUTPUT_RAW, usec, _pwm(f1, scale), _pwm(f2, scale),
                                       _pwm(f3, scale), _pwm(f4, scale), m1, m2, m3, m4, 0, *_ZEROS_8))

    def _send_reference(self) -> None:
        s = self._ctx.state
        assert s is not None
        ms = self._ctx.boot_ms()
        self._ctx.write(self._ctx.pack(NAMED_VALUE_FLOAT, ms, s.reference_rad, b"pitch_ref"))
        self._ctx.write(self._ctx.pack(NAMED_VALUE_FLOAT, ms, s.reference_rad - s.pitch_rad, b"pitch_err"))

    def _send_control_exec(self) -> None:
        assert self._ctx.state is not None
        last, most, count = self._ctx.state.ctl_exec
        if count:
            self._named_floats(b"ctl_exec", last / 1e3, b"ctl_exmax", most / 1e3)

    def _send_control_period_error(self) -> None:
        assert self._ctx.state is not None
        last, most, count = self._ctx.state.ctl_period_error
        if count:
            self._named_floats(b"ctl_perr", last / 1e3, b"ctl_pemax", most / 1e3)

    def _send_own_exec(self) -> None:
        assert self._ctx.state is not None
        last, most, count = self._ctx.state.link_exec
        if count:
            self._named_floats(b"gl_exec", last / 1e3, b"gl_exmax", most / 1e3)

    def _send_executive_counters(self) -> None:
        s = self._ctx.state
        assert s is not None
        self._named_ints(b"slips", s.cycle_slips, b"overruns", s.overruns)

    def _send_rx_counters(self) -> None:
        s = self._signing
        self._named_ints(b"gl_rx_bad", self.reader.bad + self.reader.truncated,
                         b"gl_unsign", s.unsigned_rejected if s else 0)

    def _send_link_counters(self) -> None:
        s = self._signing
        self._named_ints(b"gl_badsig", s.bad_signature_rejected if s else 0,
                         b"gl_txdrop", self._transport.tx_dropped)

    def _named_floats(self, name1: bytes, value1: float, name2: bytes, value2: float) -> None:
        ms = self._ctx.boot_ms()
        self._ctx.write(self._ctx.pack(NAMED_VALUE_FLOAT, ms, value1, name1))
        self._ctx.write(self._ctx.pack(NAMED_VALUE_FLOAT, ms, value2, name2))

    def _named_ints(self, name1: bytes, value1: int, name2: bytes, value2: int) -> None:
        ms = self._ctx.boot_ms()
        self._ctx.write(self._ctx.pack(NAMED_VALUE_INT, ms, _int32(value1), name1))
        self._ctx.write(self._ctx.pack(NAMED_VALUE_INT, ms, _int32(value2), name2))


def _int32(value: int) -> int:
    return value if value < 0x7FFFFFFF else 0x7FFFFFFF


def _pwm(fin_rad: float, us_per_rad: float) -> int:
    us = 1500 + int(round(fin_rad * us_per_rad))
    return 1000 if us < 1000 else 2000 if us > 2000 else us
