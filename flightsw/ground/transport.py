"""Ground-link transports: a non-blocking UDP socket or serial port.

Used by :mod:`flightsw.ground.link`; knows nothing of MAVLink, so the flight
process can check a ground URL (`parse_ground_url`) without pymavlink.
"""

from __future__ import annotations

import logging
import os
import socket
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, NamedTuple

from flightsw.base.errors import ConfigError

if TYPE_CHECKING:
    import serial

_log = logging.getLogger("flightsw.ground.link")

RX_DATAGRAM_MAX = 1024        # bytes: a few whole MAVLink packets (<= 280 B each)
SERIAL_READ_BYTES = 4096      # per read: what a tty buffer holds; 57600 baud brings ~115 B per 20 ms
SERIAL_REOPEN_S = 2.0
SO_RCVBUFFORCE = getattr(socket, "SO_RCVBUFFORCE", 33)  # Linux <asm-generic/socket.h>


class UdpTransport:
    """A non-blocking UDP socket: ``udpout`` sends to host:port and hears the
    answers on its own port; ``udpin`` listens on host:port and answers the
    last sender.

    The packets of one call go out as one datagram (`flush`): a syscall costs
    more than the encoding, and MAVLink over UDP is a byte stream to its
    parsers (QGroundControl, MAVProxy, pymavlink).
    """

    datagram = True

    def __init__(self, mode: str, host: str, port: int, local_port: int = 0,
                 rx_buffer_bytes: int = 0) -> None:
        self.description = f"{mode}:{host}:{port}"
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setblocking(False)
        if rx_buffer_bytes:
            # The kernel doubles the size for its bookkeeping and caps SO_RCVBUF at
            # net.core.rmem_max; SO_RCVBUFFORCE (CAP_NET_ADMIN) is not capped.
            # rx_buffer_granted says what it gave.
            try:
                self.sock.setsockopt(socket.SOL_SOCKET, SO_RCVBUFFORCE, rx_buffer_bytes)
            except OSError:
                self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rx_buffer_bytes)
        self.rx_buffer_granted = self.sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
        self.listen = mode == "udpin"
        if self.listen:
            self.sock.bind((host, port))
            self.peer = None
        else:
            # The port answers come to, known from the start (``local_port``:
            # the one a restarted ground-link process had, so stations keep it).
            self.sock.bind(("", local_port))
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

    def from_station(self) -> bool:
        """The last datagram came from the station's address (the one answered)."""
        return self.sender == self.peer

    @property
    def station_known(self) -> bool:
        return self.peer is not None

    def fileno(self) -> int:
        return self.sock.fileno()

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
        self._port: serial.Serial | None = None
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
            assert self._port is not None  # _fail is only reached with the port open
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

    def from_station(self) -> bool:
        return True  # a serial link has one other end

    station_known = True

    def fileno(self) -> int:
        return self.fd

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


class GroundEndpoint(NamedTuple):
    kind: str                  # "udpout", "udpin" or "serial"
    host: str                  # UDP host, or the serial device path
    port: int                  # UDP port, or the baud rate


def parse_ground_url(url: str, baud: int) -> GroundEndpoint:
    """Check a ground URL; a clear ConfigError for a malformed one.

    ``udpout:HOST:PORT`` (the default kind: QGroundControl listens on 14550),
    ``udpin:HOST:PORT`` or ``udp:HOST:PORT`` (listen), or a serial device
    ``/dev/ttyUSB0`` / ``serial:/dev/ttyUSB0``, optionally ``,BAUD``.
    """
    kind, sep, rest = url.partition(":")
    if sep and kind in ("udpout", "udpin", "udp"):
        host, sep, port = rest.rpartition(":")
        if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
            raise ConfigError(f"ground link {url!r}: expected {kind}:HOST:PORT")
        return GroundEndpoint("udpin" if kind == "udp" else kind, host, int(port))
    device = rest if kind == "serial" and sep else url
    if device.startswith("/"):
        path, sep, rate = device.partition(",")
        if sep and not (rate.isdigit() and int(rate) > 0):
            raise ConfigError(f"ground link {url!r}: expected DEVICE,BAUD with a positive baud")
        return GroundEndpoint("serial", path, int(rate) if sep else baud)
    raise ConfigError(f"ground link {url!r}: expected udpout:HOST:PORT, udpin:HOST:PORT, "
                      f"/dev/DEVICE[,BAUD] or serial:/dev/DEVICE[,BAUD]")


def open_transport(url: str, baud: int, local_port: int = 0, rx_buffer_bytes: int = 0):
    """The transport for a ground URL (`parse_ground_url`); ``local_port``: udpout's own
    port; ``rx_buffer_bytes``: UDP receive buffer asked of the kernel (0: its default)."""
    end = parse_ground_url(url, baud)
    if end.kind == "serial":
        return SerialTransport(end.host, end.port)
    try:
        return UdpTransport(end.kind, end.host, end.port, local_port, rx_buffer_bytes)
    except OSError as exc:  # a port in use, an unknown host
        raise ConfigError(f"ground link {url!r}: {exc}") from exc
