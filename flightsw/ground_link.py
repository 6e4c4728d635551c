"""The ground link: MAVLink 2 between the flight software and a ground station.

The FCC is system 1, component 1 (MAV_COMP_ID_AUTOPILOT1). `GroundLink` is
the task of the telemetry rate group: ``rate_hz`` calls a second
(``[mavlink].link_rate_hz``, default 50), each after the control group has
sent its fins in the same cycle. A call does a bounded slice of work and
never waits; it either

- sends the telemetry a fixed one-second schedule puts on that tick (two or
  three packets, one write), or
- serves the port: reads up to ``RX_MAX_READS`` datagrams / reads, stopping
  once ``RX_BUDGET_NS`` is spent (the rest waits in the kernel buffer), acts
  on what it understood, streams up to ``PARAMS_PER_TICK`` values of a
  parameter list and one STATUSTEXT chunk; answers go out with the next
  telemetry write.

Why so spread out: woken from the sleep between cycles with cold caches, a
syscall costs about 20 us and a pymavlink ``*_send`` or ``parse_buffer``
about 50 us per packet on the reference machine (2-core VM), against 2 and
5 us warm. So packets are framed by `TelemetryFramer` and split by
`FrameReader` in a few C calls each, with pymavlink's message classes
(field layout, CRC extra, ids) and enums as the definition of the protocol;
pymavlink's ``MAVLink`` object keeps the sequence number and signing state.
tools/bench_ground_link.py measures the result.

Nothing blocks. The UDP socket and the serial port are non-blocking; what
does not fit the socket or tty buffer, or has no peer yet, is dropped as whole
packets and counted (``tx_dropped``); a serial port that fails (unplugged) is
closed, counted (``link_errors``) and reopened every ``SERIAL_REOPEN_S``.

Messages sent (rates at stream_rate_hz = 10):

=======================  =======  ==================================================
message                  rate     content
=======================  =======  ==================================================
HEARTBEAT                1 Hz     MAV_TYPE_FIXED_WING, MAV_AUTOPILOT_GENERIC;
                                  custom_mode = flightsw.modes.Mode (0 boot,
                                  1 standby, 2 active, 3 failsafe); base_mode
                                  CUSTOM_MODE_ENABLED | SAFETY_ARMED if armed |
                                  STABILIZE_ENABLED if active; system_status BOOT,
                                  STANDBY, ACTIVE, CRITICAL (failsafe)
SYS_STATUS               1 Hz     load = executive busy time / period over the last
                                  second (d%); 3D_GYRO present+enabled, healthy when
                                  good samples flow; MOTOR_OUTPUTS (fin servos, if
                                  the device link has FIN_POS) healthy when FIN_POS
                                  is fresh; errors_comm =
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
                                  last / max |.|, us), gl_exec / gl_exmax (this task)
NAMED_VALUE_INT          1 Hz     slips, overruns (executive); gl_rx_bad, gl_unsign,
                                  gl_badsig, gl_txdrop (the counters below)
STATUSTEXT               events   every PitchLoop.report (mode changes, faults,
                                  parameter changes); long texts in chunks
PARAM_VALUE, COMMAND_ACK, TIMESYNC   answers
=======================  =======  ==================================================

Acted on: TIMESYNC (answered when tc1 = 0), PARAM_REQUEST_LIST /
PARAM_REQUEST_READ / PARAM_SET (:mod:`flightsw.mavlink_params`), COMMAND_LONG:
MAV_CMD_COMPONENT_ARM_DISARM (param1 1 arm / 0 disarm) and MAV_CMD_DO_SET_MODE
(param1 with MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, param2 = 1 standby / 2 active)
answered with COMMAND_ACK ACCEPTED, DENIED or TEMPORARILY_REJECTED (reason in
``result_param2``, see ``DENY_*``, and in a STATUSTEXT), anything else
UNSUPPORTED; COMMAND_INT is answered UNSUPPORTED. Everything else (the ground
station's HEARTBEAT, ...) is CRC-checked, counted and not decoded. Messages
addressed to another system or component are ignored. With a signing key:
:mod:`flightsw.mavlink_signing`.

Counters (`GroundLink.counters`): rx_bytes, rx_messages (good CRC), rx_bad
(garbage runs, bad CRC or flags), rx_truncated (a datagram ending inside a
frame), rx_unknown (ids outside the common dialect), rx_budget_hits (calls
that stopped reading at the read cap or the time budget, leaving any rest
for the next), unsigned_rejected, bad_signature_rejected,
tx_messages, tx_dropped, link_errors, handler_errors.
"""

from __future__ import annotations

import hashlib
import logging
import os
import re
import socket
import struct
import time
from collections import deque
from typing import Callable

os.environ.setdefault("MAVLINK20", "1")  # for any mavutil user in this process

from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from flightsw.config_schema import ConfigError  # noqa: E402
from flightsw.mavlink_params import FlightParameters  # noqa: E402
from flightsw.mavlink_signing import (install_signing, load_signing_key,  # noqa: E402
                                      refresh_timestamp, verify_signature)
from flightsw.modes import Mode  # noqa: E402

_log = logging.getLogger("flightsw.ground_link")

SYSTEM_ID = 1
COMPONENT_ID = mavlink.MAV_COMP_ID_AUTOPILOT1

RX_BUDGET_NS = 50_000         # receive work per call, checked after each read
RX_MAX_READS = 8              # datagrams (UDP) or reads (serial) per call
RX_DATAGRAM_MAX = 1024        # bytes: a few whole MAVLink packets (<= 280 B each)
SERIAL_READ_BYTES = 512       # per read; 57600 baud brings ~115 B per 20 ms
SERIAL_REOPEN_S = 2.0
PARAMS_PER_TICK = 2           # PARAM_VALUE of a list being streamed
FLUSH_PACKETS = 4             # answers queued that are written without waiting for telemetry
FIN_POS_STALE_NS = 200_000_000  # FIN_POS is 100 Hz (ICD): 20 missed frames = stale
STATUSTEXT_CHUNK = 50         # STATUSTEXT.text bytes

# COMMAND_ACK.result_param2 for a refused command (also said in a STATUSTEXT).
DENY_NO_GYRO = 1              # arming needs good gyro samples
DENY_CONTROLLER_PENDING = 2   # a controller change waits for its safe point
DENY_MODE = 3                 # that mode cannot be commanded
DENY_BAD_PARAM = 4            # param1/param2 not understood

_SYSTEM_STATUS = {Mode.BOOT: mavlink.MAV_STATE_BOOT, Mode.STANDBY: mavlink.MAV_STATE_STANDBY,
                  Mode.ACTIVE: mavlink.MAV_STATE_ACTIVE, Mode.FAILSAFE: mavlink.MAV_STATE_CRITICAL}
_GYRO = mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
_FINS = mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS


# ------------------------------------------------------------------ transports
class UdpTransport:
    """A non-blocking UDP socket: ``udpout`` sends to host:port and hears the
    answers on its own port; ``udpin`` listens on host:port and answers the
    last sender.

    The packets of one call go out as one datagram (`flush`): a syscall costs
    more than the encoding, and MAVLink over UDP is a byte stream to its
    parsers (QGroundControl, MAVProxy, pymavlink).
    """

    datagram = True

    def __init__(self, mode: str, host: str, port: int) -> None:
        self.description = f"{mode}:{host}:{port}"
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setblocking(False)
        self.listen = mode == "udpin"
        if self.listen:
            self.sock.bind((host, port))
            self.peer = None
        else:
            self.sock.bind(("", 0))  # the port answers come to, known from the start
            self.peer = (socket.gethostbyname(host), port)  # resolved once, not per packet
        self.sender = None
        self.tx_dropped = 0
        self.link_errors = 0
        self.queue: list[bytes] = []

    def read(self) -> bytes:
        try:
            data, self.sender = self.sock.recvfrom(RX_DATAGRAM_MAX)
        except BlockingIOError:
            return b""
        except OSError:  # e.g. ECONNREFUSED left by an ICMP error
            self.link_errors += 1
            return b""
        return data

    def heard_from_sender(self) -> None:
        """The last datagram proved its sender: ``udpin`` answers it from now on."""
        if self.listen:
            self.peer = self.sender

    def write(self, packet: bytes) -> None:
        self.queue.append(packet)

    def flush(self) -> None:
        batch = self.queue
        if not batch:
            return
        self.queue = []
        if self.peer is None:
            self.tx_dropped += len(batch)
            return
        try:
            self.sock.sendto(b"".join(batch) if len(batch) > 1 else batch[0], self.peer)
        except OSError:  # EAGAIN, ENOBUFS, unreachable: drop, never wait
            self.tx_dropped += len(batch)

    def close(self) -> None:
        self.sock.close()


class SerialTransport:
    """A serial port through pyserial, read and written with non-blocking
    ``os.read``/``os.write`` on its descriptor (pyserial's own ``write`` with
    ``write_timeout=0`` spins while the tty buffer is full).

    The packets of one call are written together (`flush`). What the tty
    buffer takes only in part is finished before anything else is sent, so
    the stream never carries a torn packet; packets written while such a
    remainder is pending are dropped whole.
    """

    datagram = False

    def __init__(self, device: str, baud: int, clock_ns: Callable[[], int] = time.monotonic_ns) -> None:
        self.description = f"{device}@{baud}"
        self.device = device
        self.baud = baud
        self._clock_ns = clock_ns
        self._port = None
        self.fd = -1
        self._pending = b""
        self.queue: list[bytes] = []
        self._next_open_ns = 0
        self.tx_dropped = 0
        self.link_errors = 0
        self._open()
        if self.fd < 0:
            _log.warning("ground link: %s not available; retrying every %.0f s", device, SERIAL_REOPEN_S)

    def _open(self) -> None:
        import serial  # pyserial, only when a serial link is configured
        try:
            port = serial.Serial(self.device, self.baud, timeout=0, write_timeout=0, exclusive=True)
        except (serial.SerialException, OSError, ValueError):
            self._next_open_ns = self._clock_ns() + int(SERIAL_REOPEN_S * 1e9)
            return
        self._port = port
        self.fd = port.fileno()
        self._pending = b""

    def _fail(self, exc: OSError) -> None:
        self.link_errors += 1
        _log.warning("ground link: %s failed (%s); closed, retrying every %.0f s",
                     self.device, exc, SERIAL_REOPEN_S)
        try:
            self._port.close()
        except Exception:  # noqa: BLE001 - the port is gone either way
            pass
        self._port = None
        self.fd = -1
        self._pending = b""
        self._next_open_ns = self._clock_ns() + int(SERIAL_REOPEN_S * 1e9)

    def _push(self, data: bytes) -> bool:
        """Write what the tty takes; False if it took nothing (the rest is not kept then)."""
        try:
            n = os.write(self.fd, data)
        except BlockingIOError:
            return False
        except OSError as exc:
            self._fail(exc)
            return False
        self._pending = data[n:] if 0 < n < len(data) else b""
        return n > 0

    def heard_from_sender(self) -> None:
        pass

    def read(self) -> bytes:
        if self.fd < 0:
            return b""
        try:
            data = os.read(self.fd, SERIAL_READ_BYTES)
        except BlockingIOError:
            return b""
        except OSError as exc:  # EIO: the device or the other end of the pty is gone
            self._fail(exc)
            return b""
        # b"" is no data (raw mode, VMIN 0), not end of file; a hung-up port
        # fails the next write with EIO.
        return data

    def write(self, packet: bytes) -> None:
        self.queue.append(packet)

    def flush(self) -> None:
        """Write this call's packets; reopen a failed port when due."""
        batch = self.queue
        self.queue = []
        if self.fd < 0:
            self.tx_dropped += len(batch)
            if self._clock_ns() >= self._next_open_ns:
                self._open()
                if self.fd >= 0:
                    _log.info("ground link: %s open again", self.device)
            return
        if self._pending:
            self._push(self._pending)
        if not batch:
            return
        if self._pending or not self._push(b"".join(batch)):
            self.tx_dropped += len(batch)

    def close(self) -> None:
        if self._port is not None:
            self._port.close()
            self._port = None
            self.fd = -1


def open_transport(url: str, baud: int):
    """The transport for a ground URL.

    ``udpout:HOST:PORT`` (the default kind: QGroundControl listens on 14550),
    ``udpin:HOST:PORT`` or ``udp:HOST:PORT`` (listen), or a serial device
    ``/dev/ttyUSB0`` / ``serial:/dev/ttyUSB0``, optionally ``,BAUD``.
    """
    kind, sep, rest = url.partition(":")
    if sep and kind in ("udpout", "udpin", "udp"):
        host, sep, port = rest.rpartition(":")
        if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
            raise ConfigError(f"ground link {url!r}: expected {kind}:HOST:PORT")
        return UdpTransport("udpin" if kind == "udp" else kind, host, int(port))
    device = rest if kind == "serial" and sep else url
    if device.startswith("/"):
        path, sep, rate = device.partition(",")
        if sep and not (rate.isdigit() and int(rate) > 0):
            raise ConfigError(f"ground link {url!r}: expected DEVICE,BAUD with a positive baud")
        return SerialTransport(path, int(rate) if sep else baud)
    raise ConfigError(f"ground link {url!r}: expected udpout:HOST:PORT, udpin:HOST:PORT, "
                      f"/dev/DEVICE[,BAUD] or serial:/dev/DEVICE[,BAUD]")


# ------------------------------------------------------------------ framing
_MAGIC = re.compile(b"[\xfd\xfe]")  # MAVLink 2 / MAVLink 1 start bytes
_MAX_FRAME = 280                     # MAVLink 2: 10 header + 255 payload + 2 CRC + 13 signature
_HEADER = struct.Struct("<BBBBBBBHB")   # MAVLink 2: magic, len, incompat, compat, seq, sys, comp, id
_CRC = struct.Struct("<H")
_LINK_TIMESTAMP = struct.Struct("<BQ")  # link id + 48-bit timestamp (first 7 bytes)
if mavlink.mcrf4xx is not None:  # fastcrc, C
    _crc16 = mavlink.mcrf4xx
else:  # pragma: no cover - pymavlink without fastcrc: pure Python, slow
    def _crc16(data: bytes, initial: int) -> int:
        return mavlink.x25crc(data).crc


class FrameReader:
    """Splits received bytes into MAVLink frames and decodes the ones wanted.

    A few C calls per frame: a regex for the start byte, the header bytes,
    CRC-16/MCRF4XX with the CRC extra of pymavlink's message class. Only
    frames whose id is in ``wanted_ids`` are decoded (payload zero-extended
    and unpacked with the class's wire ``Struct`` into a pymavlink message
    object); the rest, e.g. the ground station's 1 Hz HEARTBEAT, is counted
    and skipped. pymavlink's ``parse_buffer`` does the same job through a
    dozen Python layers per packet, about 50 us each woken with cold caches
    on the reference machine. A bad CRC resynchronises at the next byte, not
    after the frame the corrupt header claimed.

    Parameters
    ----------
    wanted_ids : collection of int
        Message ids to decode; their classes must have no numeric arrays.
    datagram : bool
        True for UDP: a frame cut short at the end of a datagram is dropped
        (counted as truncated) instead of swallowing the next datagram's
        start; False for a byte stream: it waits for the rest.
    policy : SigningPolicy, optional
        With signing: every signed frame's signature is checked, and wanted
        frames are judged by the policy (unsigned or badly signed commands
        and sets are dropped and counted there).

    Attributes
    ----------
    messages, bad, truncated, unknown : int
        Frames with a good CRC; garbage runs, bad CRC or flags; datagrams
        ending inside a frame; ids outside the dialect (skipped unchecked).
    trusted : int
        Good frames that prove the sender: all of them without signing, those
        with a good signature with it (``udpin`` answers the last such sender).
    """

    def __init__(self, wanted_ids, datagram: bool, policy=None) -> None:
        self.datagram = datagram
        self.policy = policy
        self._rest = b""
        self._extra = {i: bytes((cls.crc_extra,)) for i, cls in mavlink.mavlink_map.items()}
        self._wanted = {}
        for msg_id in wanted_ids:
            cls = mavlink.mavlink_map[msg_id]
            if any(n != 1 for n in cls.lengths):
                raise ValueError(f"{cls.msgname} has array fields: FrameReader cannot decode it")
            strings = tuple(k for k, f in enumerate(cls.fieldtypes) if f == "char")
            self._wanted[msg_id] = (cls, cls.unpacker, cls.unpacker.size, tuple(cls.orders), strings)
        self.messages = 0
        self.bad = 0
        self.truncated = 0
        self.unknown = 0
        self.trusted = 0

    def feed(self, data: bytes) -> list:
        """Frames in ``data`` (after what an earlier call left): decoded wanted messages."""
        buf = self._rest + data if self._rest else data
        n = len(buf)
        i = 0
        out = []
        extra = self._extra
        while True:
            found = _MAGIC.search(buf, i)
            if found is None:
                if i < n:
                    self.bad += 1
                i = n
                break
            j = found.start()
            if j > i:
                self.bad += 1
            if buf[j] == 0xFD:
                if n - j < 10:
                    i = j
                    break
                length, flags = buf[j + 1], buf[j + 2]
                if flags & ~mavlink.MAVLINK_IFLAG_SIGNED:
                    self.bad += 1
                    i = j + 1
                    continue
                msg_id = buf[j + 7] | buf[j + 8] << 8 | buf[j + 9] << 16
                head = 10
                total = 12 + length + (mavlink.MAVLINK_SIGNATURE_BLOCK_LEN if flags else 0)
            else:
                if n - j < 6:
                    i = j
                    break
                length, flags, msg_id, head = buf[j + 1], 0, buf[j + 5], 6
                total = 8 + length
            if n - j < total:
                i = j
                break
            crc_extra = extra.get(msg_id)
            if crc_extra is None:
                self.unknown += 1
                i = j + total
                continue
            end = j + head + length
            if _crc16(buf[j + 1:end] + crc_extra, 0xFFFF) != buf[end] | buf[end + 1] << 8:
                self.bad += 1
                i = j + 1
                continue
            self.messages += 1
            i = j + total
            if head == 10:
                seq, src_system, src_component = buf[j + 4], buf[j + 5], buf[j + 6]
            else:
                seq, src_system, src_component = buf[j + 2], buf[j + 3], buf[j + 4]
            policy = self.policy
            if policy is None:
                self.trusted += 1
            else:
                good = bool(flags) and verify_signature(policy.signing, buf[j:i], src_system,
                                                        src_component)
                self.trusted += good
            wanted = self._wanted.get(msg_id)
            if wanted is None:
                continue
            if policy is not None and not policy.judge(msg_id, bool(flags), good):
                continue
            cls, unpacker, size, orders, strings = wanted
            payload = buf[j + head:end]
            if length < size:  # MAVLink 2 drops trailing zero bytes
                payload += bytes(size - length)
            wire = unpacker.unpack(payload[:size])
            fields = [wire[k] for k in orders]
            for k in strings:
                fields[k] = fields[k].rstrip(b"\0")
            msg = cls(*fields)
            msg._header = mavlink.MAVLink_header(msg_id, flags, 0, length, seq, src_system,
                                                 src_component)
            out.append(msg)
        rest = buf[i:]
        if self.datagram:
            if rest:
                self.truncated += 1
            self._rest = b""
        else:
            self._rest = rest[-_MAX_FRAME:]
        return out


class TelemetryFramer:
    """MAVLink 2 frames built in a few C calls.

    pymavlink's ``*_send`` creates a message and a header object and runs
    several Python layers per packet (some 60 us woken with cold caches on
    the reference machine). This framer packs the payload with the message
    class's own wire ``Struct`` (fields in wire order, largest type first),
    truncates trailing zero bytes (MAVLink 2), adds the header,
    CRC-16/MCRF4XX with the class's CRC extra and, when signing, the
    signature; sequence number, packet count and signing timestamp are those
    of the pymavlink ``MAVLink`` object it is given. The tests check every
    type sent against pymavlink's parser, signed and unsigned.
    """

    def __init__(self, mav) -> None:
        self.mav = mav
        self._extra = {}

    def pack(self, cls, *wire_fields) -> bytes:
        """One frame of message class ``cls`` (a pymavlink ``MAVLink_*_message``)."""
        mav = self.mav
        payload = cls.unpacker.pack(*wire_fields).rstrip(b"\0") or b"\0"  # MAVLink 2 truncation
        signing = mav.signing
        signed = signing.sign_outgoing
        msg_id = cls.id
        seq = mav.seq
        mav.seq = (seq + 1) & 0xFF
        mav.total_packets_sent += 1
        frame = _HEADER.pack(0xFD, len(payload), 1 if signed else 0, 0, seq, mav.srcSystem,
                             mav.srcComponent, msg_id & 0xFFFF, msg_id >> 16) + payload
        extra = self._extra.get(msg_id)
        if extra is None:
            extra = self._extra[msg_id] = bytes((cls.crc_extra,))
        frame += _CRC.pack(_crc16(frame[1:] + extra, 0xFFFF))
        if signed:  # MAVLink 2 signing: sha256(key + frame + link id + timestamp)[:6]
            frame += _LINK_TIMESTAMP.pack(signing.link_id, signing.timestamp)[:7]
            signing.timestamp += 1
            frame += hashlib.sha256(signing.secret_key + frame).digest()[:6]
        return frame


# ------------------------------------------------------------------ the link
class GroundLink:
    """MAVLink ground link of one flight software instance (module docstring).

    Parameters
    ----------
    url : str
        See `open_transport`.
    cfg : FlightConfig
        ``[mavlink]`` rates and signing key, initial parameter values.
    loop : PitchLoop
        Read for telemetry; parameters and commands act on it.
    baud : int, default 57600
        Serial baud rate unless the URL gives one.
    clock_ns : callable, default time.monotonic_ns

    Attributes
    ----------
    rate_hz : int
        Calls per second the topology must make (``[mavlink].link_rate_hz``).
    executive : Executive or None
        Set by the topology; the source of load and loop timing.
    params : FlightParameters
    """

    def __init__(self, url: str, cfg, loop, *, baud: int = 57600,
                 clock_ns: Callable[[], int] = time.monotonic_ns) -> None:
        m = cfg.mavlink
        base_hz = round(1.0 / cfg.airframe.timing.sample_time_s)
        self.rate_hz = int(getattr(m, "link_rate_hz", 50))
        self.stream_hz = int(getattr(m, "stream_rate_hz", 10))
        if base_hz % self.rate_hz:
            raise ConfigError(f"[mavlink].link_rate_hz = {self.rate_hz} must divide the "
                              f"{base_hz} Hz control rate")
        if self.rate_hz % self.stream_hz:
            raise ConfigError(f"[mavlink].stream_rate_hz = {self.stream_hz} must divide "
                              f"link_rate_hz = {self.rate_hz}")
        key_file = getattr(m, "signing_key_file", "")
        key = load_signing_key(key_file) if key_file else None
        self.loop = loop
        self.link = loop.link
        self.executive = None
        self.params = FlightParameters(cfg, loop)
        self._clock_ns = clock_ns
        self._start_ns = clock_ns()
        self.transport = open_transport(url, baud)
        # Sequence number, ids and signing state; framing is TelemetryFramer's.
        self.mav = mavlink.MAVLink(None, SYSTEM_ID, COMPONENT_ID)
        self._pack = TelemetryFramer(self.mav).pack
        self._write = self.transport.write
        self.signing = install_signing(self.mav, key) if key is not None else None

        self.rx_bytes = 0
        self.rx_budget_hits = 0
        self.handler_errors = 0
        self._logged_handler_error = False
        self._tick = 0
        self._param_cursor = -1
        self._chunks: deque[tuple[int, bytes, int, int]] = deque()
        self._statustext_id = 0
        self._load_mark = (0, 0)
        self._reported = {}
        self._groups = None
        # Fin servos report positions over CAN (FIN_POS), not over the HIL transport.
        self._sensors_present = _GYRO | (_FINS if getattr(loop.link, "provides_fin_position", True)
                                         else 0)
        self._handlers = {
            mavlink.MAVLINK_MSG_ID_TIMESYNC: self._on_timesync,
            mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_LIST: self._on_param_request_list,
            mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_READ: self._on_param_request_read,
            mavlink.MAVLINK_MSG_ID_PARAM_SET: self._on_param_set,
            mavlink.MAVLINK_MSG_ID_COMMAND_LONG: self._on_command_long,
            mavlink.MAVLINK_MSG_ID_COMMAND_INT: self._on_command_int,
        }
        self._slots, self._serve = self._build_schedule()
        self.reader = FrameReader(self._handlers, self.transport.datagram, self.signing)
        _log.info("ground link %s: %d Hz task, %d Hz streams, signing %s",
                  self.transport.description, self.rate_hz, self.stream_hz,
                  "on" if self.signing else "off")

    def _build_schedule(self):
        """One second of ticks: what each sends, and which ticks serve the port.

        Right after the sleep between cycles, caches are cold and a syscall
        costs some 20 us on the reference machine, so a tick either sends
        telemetry (one write) or reads the port (one read, plus one write
        only when there is something to answer). At the default 50 Hz / 10 Hz,
        of every 5 ticks: 0 ATTITUDE + pitch_ref + pitch_err; 2
        ACTUATOR_OUTPUT_STATUS + SERVO_OUTPUT_RAW; 4 one of the 1 Hz items;
        1 and 3 read and answer (20 Hz).
        """
        n = self.rate_hz
        slots: list[list] = [[] for _ in range(n)]
        once_a_second = (self._send_heartbeat, self._send_sys_status, self._send_control_exec,
                         self._send_control_period_error, self._send_own_exec,
                         self._send_executive_counters, self._send_rx_counters,
                         self._send_link_counters, self._once_a_second)
        hz = self.stream_hz
        plan = [(self._send_attitude, hz, 0), (self._send_reference, hz, 0),
                (self._send_actuators, hz, 2), (self._send_servo_raw, hz, 2)]
        plan += [(send, 1, 4 + 5 * k) for k, send in enumerate(once_a_second)]
        for send, rate, offset in plan:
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
        sends = self._slots[tick]
        for send in sends:
            send()
        if self._serve[tick]:
            self._receive(self._clock_ns() + RX_BUDGET_NS)
            if self._param_cursor >= 0:
                self._stream_params()
            self._send_statustext()
        # Answers ride with the next telemetry write: one syscall per call.
        if sends or len(self.transport.queue) >= FLUSH_PACKETS:
            self.transport.flush()

    def counters(self) -> dict[str, int]:
        """Ground-link counters since start (see the module docstring)."""
        s = self.signing
        r = self.reader
        return {"rx_bytes": self.rx_bytes, "rx_messages": r.messages, "rx_bad": r.bad,
                "rx_truncated": r.truncated, "rx_unknown": r.unknown,
                "rx_budget_hits": self.rx_budget_hits,
                "unsigned_rejected": s.unsigned_rejected if s else 0,
                "bad_signature_rejected": s.bad_signature_rejected if s else 0,
                "tx_messages": self.mav.total_packets_sent, "tx_dropped": self.transport.tx_dropped,
                "link_errors": self.transport.link_errors, "handler_errors": self.handler_errors}

    def close(self) -> None:
        _log.info("ground link counters: %s", self.counters())
        self.transport.close()

    # --------------------------------------------------------------- receive
    def _receive(self, deadline_ns: int) -> None:
        transport = self.transport
        reader = self.reader
        for _ in range(RX_MAX_READS):
            data = transport.read()
            if not data:
                return
            self.rx_bytes += len(data)
            trusted = reader.trusted
            messages = reader.feed(data)
            if reader.trusted != trusted:
                transport.heard_from_sender()
            for msg in messages:
                self._dispatch(msg)
            if self._clock_ns() >= deadline_ns:
                break
        self.rx_budget_hits += 1  # stopped with data perhaps left: it waits for the next call

    def _dispatch(self, msg) -> None:
        try:
            self._handlers[msg.get_msgId()](msg)
        except Exception as exc:  # noqa: BLE001 - one bad request must not stop the link
            self.handler_errors += 1
            if not self._logged_handler_error:
                self._logged_handler_error = True
                _log.error("ground link: handling %s failed (logged once): %s",
                           msg.get_type(), exc, exc_info=exc)

    @staticmethod
    def _for_us(msg) -> bool:
        return (msg.target_system in (0, SYSTEM_ID)
                and msg.target_component in (0, COMPONENT_ID))

    def _on_timesync(self, msg) -> None:
        if msg.tc1 == 0:  # a request; tc1 != 0 is someone's answer
            self._write(self._pack(_TIMESYNC, self._clock_ns(), msg.ts1))

    # ------------------------------------------------------------ parameters
    def _on_param_request_list(self, msg) -> None:
        if self._for_us(msg):
            self._param_cursor = 0

    def _on_param_request_read(self, msg) -> None:
        if not self._for_us(msg):
            return
        index = msg.param_index
        if index < 0:
            index = self.params.index_of(_text(msg.param_id))
        if 0 <= index < len(self.params):
            self._send_param(index)

    def _on_param_set(self, msg) -> None:
        if not self._for_us(msg):
            return
        params = self.params
        name = _text(msg.param_id)
        index = params.index_of(name)
        if index < 0:
            self.loop.report(4, f"PARAM_SET {name!r}: no such parameter")
            return
        before = [params.value(i) for i in range(len(params))]
        result = params.set(index, float(msg.param_value))
        self._send_param(index)
        for i, old in enumerate(before):  # e.g. PITCH_REF_RAD also switches REF_SOURCE
            if i != index and params.value(i) != old:
                self._send_param(i)
        if result.message:
            self.loop.report(result.severity, result.message)

    def _send_param(self, index: int) -> None:
        spec = self.params.specs[index]
        self._write(self._pack(_PARAM_VALUE, self.params.value(index), len(self.params), index,
                               spec.name.encode(), spec.param_type))

    def _stream_params(self) -> None:
        n = len(self.params)
        for _ in range(PARAMS_PER_TICK):
            self._send_param(self._param_cursor)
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
                result, reason, text = self._arm()
            elif msg.param1 == 0.0:
                result, reason, text = self._disarm()
            else:
                result, reason, text = (mavlink.MAV_RESULT_DENIED, DENY_BAD_PARAM,
                                        f"arm/disarm: param1 must be 1 or 0, got {msg.param1:g}")
        elif command == mavlink.MAV_CMD_DO_SET_MODE:
            result, reason, text = self._set_mode(msg.param1, msg.param2)
        else:
            result, reason, text = mavlink.MAV_RESULT_UNSUPPORTED, 0, ""
        self._ack(command, result, reason, msg)
        if text:
            self.loop.report(6 if result == mavlink.MAV_RESULT_ACCEPTED else 4, text)

    def _on_command_int(self, msg) -> None:
        if self._for_us(msg):
            self._ack(msg.command, mavlink.MAV_RESULT_UNSUPPORTED, 0, msg)

    def _ack(self, command: int, result: int, reason: int, msg) -> None:
        self._write(self._pack(_COMMAND_ACK, command, result, 0, reason, msg.get_srcSystem(),
                               msg.get_srcComponent()))

    def _arm(self):
        loop = self.loop
        if loop.mode_state.armed and loop.pending_arm is not False:
            return mavlink.MAV_RESULT_ACCEPTED, 0, ""
        if not self._gyro_healthy():
            return (mavlink.MAV_RESULT_DENIED, DENY_NO_GYRO,
                    "arm denied: no good gyro samples")
        if loop.pending_controller is not None:
            return (mavlink.MAV_RESULT_TEMPORARILY_REJECTED, DENY_CONTROLLER_PENDING,
                    "arm rejected: controller change not applied yet, try again")
        loop.pending_arm = True
        return (mavlink.MAV_RESULT_ACCEPTED, 0,
                f"armed by ground: active after {loop.rules.good_samples_to_activate} good samples")

    def _disarm(self):
        self.loop.pending_arm = False
        return mavlink.MAV_RESULT_ACCEPTED, 0, "disarmed by ground: standby, fins neutral"

    def _set_mode(self, base_mode: float, custom_mode: float):
        if not int(base_mode) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return (mavlink.MAV_RESULT_DENIED, DENY_BAD_PARAM,
                    "set mode: only custom modes (param1 with CUSTOM_MODE_ENABLED)")
        if custom_mode == Mode.STANDBY:
            return self._disarm()
        if custom_mode == Mode.ACTIVE:
            if not self._gyro_healthy():  # armed or not, active needs the gyro now
                return (mavlink.MAV_RESULT_DENIED, DENY_NO_GYRO,
                        "active denied: no good gyro samples")
            return self._arm()
        return (mavlink.MAV_RESULT_DENIED, DENY_MODE,
                f"set mode {custom_mode:g}: only 1 standby and 2 active can be commanded")

    def _gyro_healthy(self) -> bool:
        sample = self.link.sample
        st = self.loop.mode_state
        return (sample is not None and sample.valid and not sample.sensor_fault
                and st.missed_run < self.loop.rules.missed_cycles_to_failsafe)

    # ------------------------------------------------------------- telemetry
    # Fields go to TelemetryFramer.pack in wire order (pymavlink's
    # ``ordered_fieldnames``); each sender writes one or two packets.
    def _boot_ms(self) -> int:
        return ((self._clock_ns() - self._start_ns) // 1_000_000) & 0xFFFFFFFF

    def _send_heartbeat(self) -> None:
        st = self.loop.mode_state
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if st.armed:
            base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        if st.mode == Mode.ACTIVE:
            base |= mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
        self._write(self._pack(_HEARTBEAT, int(st.mode), mavlink.MAV_TYPE_FIXED_WING,
                               mavlink.MAV_AUTOPILOT_GENERIC, base, _SYSTEM_STATUS[st.mode], 3))

    def _send_sys_status(self) -> None:
        health = (_GYRO if self._gyro_healthy() else 0) | (_FINS if self._fins_fresh() else 0)
        load = 0
        slips = 0
        ex = self.executive
        if ex is not None:  # own marks: Executive.take_load may belong to someone else
            cycles, busy = ex.cycles, ex.busy_ns
            d_cycles = cycles - self._load_mark[0]
            if d_cycles > 0:
                load = min(1000, (busy - self._load_mark[1]) * 1000 // (d_cycles * ex.period_ns))
            self._load_mark = (cycles, busy)
            slips = ex.cycle_slips
        can_rejected = sum(v for k, v in self.link.counters().items() if k != "accepted")
        present = self._sensors_present
        self._write(self._pack(_SYS_STATUS, present, present, health, load,
                               0xFFFF, -1, 0, min(self.reader.bad + self.reader.truncated, 0xFFFF),
                               min(can_rejected, 0xFFFF), min(slips, 0xFFFF), 0, 0, -1, 0, 0, 0))

    def _fins_fresh(self) -> bool:
        link = self.link
        return (link.fin_position is not None
                and self._clock_ns() - link.fin_position_rx_ns < FIN_POS_STALE_NS)

    def _send_attitude(self) -> None:
        sample = self.link.sample
        rate = sample.pitch_rate_rad_s if sample is not None else 0.0
        self._write(self._pack(_ATTITUDE, self._boot_ms(), 0.0, self.loop.ctrl_state.pitch_rad,
                               0.0, 0.0, rate, 0.0))

    def _send_actuators(self) -> None:
        f1, f2, f3, f4 = self.loop.fins
        m1 = m2 = m3 = m4 = 0.0
        active = 0x0F
        if self._fins_fresh():
            m1, m2, m3, m4 = self.link.fin_position.fins_rad
            active = 0xFF
        usec = (self._clock_ns() - self._start_ns) // 1000
        self._write(self._pack(_ACTUATOR_OUTPUT_STATUS, usec, active, f1, f2, f3, f4,
                               m1, m2, m3, m4, *_ZEROS_24))

    def _send_servo_raw(self) -> None:
        scale = 500.0 / self.loop.fin_limit_rad
        f1, f2, f3, f4 = self.loop.fins
        m1 = m2 = m3 = m4 = 0
        if self._fins_fresh():
            p1, p2, p3, p4 = self.link.fin_position.fins_rad
            m1, m2, m3, m4 = _pwm(p1, scale), _pwm(p2, scale), _pwm(p3, scale), _pwm(p4, scale)
        usec = ((self._clock_ns() - self._start_ns) // 1000) & 0xFFFFFFFF
        self._write(self._pack(_SERVO_OUTPUT_RAW, usec, _pwm(f1, scale), _pwm(f2, scale),
                               _pwm(f3, scale), _pwm(f4, scale), m1, m2, m3, m4, 0, *_ZEROS_8))

    def _send_reference(self) -> None:
        loop = self.loop
        ms = self._boot_ms()
        ref = loop.reference_rad
        self._write(self._pack(_NAMED_VALUE_FLOAT, ms, ref, b"pitch_ref"))
        self._write(self._pack(_NAMED_VALUE_FLOAT, ms, ref - loop.ctrl_state.pitch_rad, b"pitch_err"))

    def _timing_groups(self):
        ex = self.executive
        if ex is None:
            return None, None
        if self._groups is None:  # the executive's base group is the control group
            self._groups = (ex.groups[0], next((g for g in ex.groups if self in g.tasks), None))
        return self._groups

    def _send_control_exec(self) -> None:
        control, _ = self._timing_groups()
        if control is not None and control.exec_time.count:
            self._named_floats(b"ctl_exec", control.exec_time.last_ns / 1e3,
                               b"ctl_exmax", control.exec_time.max_ns / 1e3)

    def _send_control_period_error(self) -> None:
        control, _ = self._timing_groups()
        if control is not None and control.period_error.count:
            perr = control.period_error
            self._named_floats(b"ctl_perr", perr.last_ns / 1e3,
                               b"ctl_pemax", max(perr.max_ns, -perr.min_ns) / 1e3)

    def _send_own_exec(self) -> None:
        _, mine = self._timing_groups()
        if mine is not None and mine.exec_time.count:
            self._named_floats(b"gl_exec", mine.exec_time.last_ns / 1e3,
                               b"gl_exmax", mine.exec_time.max_ns / 1e3)

    def _send_executive_counters(self) -> None:
        ex = self.executive
        if ex is not None:
            self._named_ints(b"slips", ex.cycle_slips,
                             b"overruns", sum(g.overruns for g in ex.groups))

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
            if new > 0:
                self.loop.report(4, f"ground rx: {new} {what} (total {c[key]})")
            self._reported[key] = c[key]

    def _send_statustext(self) -> None:
        chunks = self._chunks
        if not chunks:
            events = self.loop.events
            if not events:
                return
            severity, text = events.popleft()
            self._queue_statustext(severity, text)
        severity, chunk, text_id, seq = chunks.popleft()
        self._write(self._pack(_STATUSTEXT, severity, chunk, text_id, seq))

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


def _int32(value: int) -> int:
    return value if value < 0x7FFFFFFF else 0x7FFFFFFF


def _pwm(fin_rad: float, us_per_rad: float) -> int:
    us = 1500 + int(round(fin_rad * us_per_rad))
    return 1000 if us < 1000 else 2000 if us > 2000 else us


def _text(field) -> str:
    if isinstance(field, bytes):
        field = field.decode("ascii", "replace")
    return field.rstrip("\x00")
