"""Ground-link transports: a non-blocking UDP socket or serial port, behind one `Transport` interface.

Used by :mod:`flightsw.ground.link`; knows nothing of MAVLink, so the flight
process can check a ground URL (`parse_ground_url`) without pymavlink.
"""

from __future__ import annotations

import logging
import os
import socket
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, NamedTuple, Protocol

from flightsw.base.errors import ConfigError, GroundLinkStartError
from flightsw.base.events import EventReporter
from flightsw.ground import events as ev

if TYPE_CHECKING:
    import serial

_log = logging.getLogger("flightsw.ground.link")

RX_DATAGRAM_MAX = 1024        # bytes: a few whole MAVLink packets (<= 280 B each)
SERIAL_READ_BYTES = 4096      # per read: what a tty buffer holds; 57600 baud brings ~115 B per 20 ms
SERIAL_REOPEN_S = 2.0
SO_RCVBUFFORCE = getattr(socket, "SO_RCVBUFFORCE", 33)  # Linux <asm-generic/socket.h>


class Transport(Protocol):
    """What the ground link needs of its port; nothing of it ever waits.

    Attributes
    ----------
    datagram : bool
        True when a read is one whole datagram (UDP), False for a byte stream.
    description : str
        The port, for the log.
    queue : list of bytes
        Packets written since the last `flush`.
    tx_dropped : int
        Packets dropped whole: no peer yet, a full buffer, a closed port.
    link_errors : int
        Reads and writes that failed (a serial port closed and reopened, an
        ICMP error on UDP).
    rx_buffer_granted : int
        The receive buffer the kernel gave, in bytes (UDP); 0 where there is none to ask for.
    """

    datagram: bool
    description: str
    queue: list[bytes]
    tx_dropped: int
    link_errors: int
    rx_buffer_granted: int

    @property
    def local_port(self) -> int | None:
        """The UDP port this end sends from and listens on; None on a serial port."""
        ...

    @property
    def station_known(self) -> bool:
        """Whether there is a station to answer (``udpin``: once one was heard)."""
        ...

    def read(self) -> bytes:
        """One datagram, or what one read of the stream gives.

        Returns
        -------
        bytes
            b"" when nothing is waiting or the port is closed.
        """
        ...

    def heard_from_sender(self) -> None:
        """Note that the last read proved its sender (a good frame, or a good signature)."""
        ...

    def from_station(self) -> bool:
        """Whether the last read came from the station answered.

        Returns
        -------
        bool
            True for the station's address (always, on a serial link).
        """
        ...

    def fileno(self) -> int:
        """The descriptor to wait on for reading.

        Returns
        -------
        int
            The descriptor, -1 while the port is closed.
        """
        ...

    def write(self, packet: bytes) -> None:
        """Queue one packet for the next `flush`.

        Parameters
        ----------
        packet : bytes
            A whole MAVLink frame.
        """
        ...

    def flush(self) -> None:
        """Send the queued packets together; what does not go now is dropped whole and counted."""
        ...

    def close(self) -> None:
        """Close the port."""
        ...


class UdpTransport:
    """A non-blocking UDP socket: a `Transport`.

    ``udpout`` sends to host:port and hears the answers on its own port;
    ``udpin`` listens on host:port and answers the last sender. The packets
    of one call go out as one datagram (`flush`): a syscall costs more than
    the encoding, and MAVLink over UDP is a byte stream to its parsers
    (QGroundControl, MAVProxy, pymavlink).

    Parameters
    ----------
    mode : str
        "udpout" or "udpin".
    host : str
        Where to send (udpout) or the address to listen on (udpin).
    port : int
        Its UDP port.
    local_port : int, optional
        udpout: the port to send from and hear answers on (0: any).
    rx_buffer_bytes : int, optional
        The receive buffer asked of the kernel (0: its default); what it gave
        is ``rx_buffer_granted``.

    Raises
    ------
    OSError
        The socket cannot be bound (a port in use) or the host is unknown.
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

    @property
    def local_port(self) -> int | None:
        """The UDP port this end sends from and listens on (the kernel's pick for port 0)."""
        return self.sock.getsockname()[1]

    def read(self) -> bytes:
        """One datagram (up to ``RX_DATAGRAM_MAX`` bytes), noting its sender.

        Returns
        -------
        bytes
            b"" when none is waiting (or the socket reported an error).
        """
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
        """Whether the last datagram came from the station's address (the one answered).

        Returns
        -------
        bool
            True when the sender is the peer.
        """
        return self.sender == self.peer

    @property
    def station_known(self) -> bool:
        """Whether there is a peer to answer: udpout always, udpin once one was heard."""
        return self.peer is not None

    def fileno(self) -> int:
        """The socket's descriptor.

        Returns
        -------
        int
            The descriptor.
        """
        return self.sock.fileno()

    def write(self, packet: bytes) -> None:
        """Queue one packet for the next `flush`.

        Parameters
        ----------
        packet : bytes
            A whole MAVLink frame.
        """
        self.queue.append(packet)

    def flush(self) -> None:
        """Send the queued packets as one datagram; without a peer, or refused, they are dropped."""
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
        """Close the socket."""
        self.sock.close()


class SerialTransport:
    """A serial port: a `Transport`.

    Opened through pyserial, read and written with non-blocking
    ``os.read``/``os.write`` on its descriptor (pyserial's own ``write`` with
    ``write_timeout=0`` spins while the tty buffer is full). The packets of
    one call are written together (`flush`). What the tty buffer takes only
    in part is finished before anything else is sent, so the stream never
    carries a torn packet; packets written while such a remainder is pending
    are dropped whole. A port that cannot be opened or fails is retried every
    ``SERIAL_REOPEN_S``.

    Parameters
    ----------
    device : str
        The device path (/dev/ttyUSB0, a pty).
    baud : int
        Its baud rate.
    clock_ns : callable, default time.monotonic_ns
        Monotonic time in ns, for the reopen back-off.
    events : EventReporter, optional
        Tells the port's failures and recoveries (`flightsw.ground.events`); default one of its own.
    """

    datagram = False
    rx_buffer_granted = 0  # no receive buffer to ask the kernel for
    local_port = None      # not UDP

    def __init__(self, device: str, baud: int, clock_ns: Callable[[], int] = time.monotonic_ns,
                 events: EventReporter | None = None) -> None:
        self.description = f"{device}@{baud}"
        self._events = events if events is not None else EventReporter(_log, clock_ns)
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
            self._events.emit(ev.SERIAL_UNAVAILABLE, device=device, retry_s=SERIAL_REOPEN_S)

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
        self._events.emit(ev.SERIAL_FAILED, device=self.device, error=exc, retry_s=SERIAL_REOPEN_S)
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
        """Nothing to note: a serial link has one other end."""

    def from_station(self) -> bool:
        """Whether the last read came from the station: always (one other end).

        Returns
        -------
        bool
            True.
        """
        return True

    station_known = True

    def fileno(self) -> int:
        """The port's descriptor.

        Returns
        -------
        int
            The descriptor, -1 while the port is closed.
        """
        return self.fd

    def read(self) -> bytes:
        """What the tty holds, up to ``SERIAL_READ_BYTES``; a failed port is closed.

        Returns
        -------
        bytes
            b"" when nothing is waiting or the port is closed.
        """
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
        """Queue one packet for the next `flush`.

        Parameters
        ----------
        packet : bytes
            A whole MAVLink frame.
        """
        self.queue.append(packet)

    def flush(self) -> None:
        """Write this call's packets (dropped whole if the tty cannot take them); reopen a failed port when due."""
        batch = self.queue
        self.queue = []
        if self.fd < 0:
            self.tx_dropped += len(batch)
            if self._clock_ns() >= self._next_open_ns:
                self._open()
                if self.fd >= 0:
                    self._events.emit(ev.SERIAL_OPEN_AGAIN, device=self.device)
            return
        if self._pending:
            self._push(self._pending)
        if not batch:
            return
        if self._pending or not self._push(b"".join(batch)):
            self.tx_dropped += len(batch)

    def close(self) -> None:
        """Close the port."""
        if self._port is not None:
            self._port.close()
            self._port = None
            self.fd = -1


class GroundEndpoint(NamedTuple):
    """A ground URL, parsed."""

    kind: str                  # "udpout", "udpin" or "serial"
    host: str                  # UDP host, or the serial device path
    port: int                  # UDP port, or the baud rate


def parse_ground_url(url: str, baud: int) -> GroundEndpoint:
    """Check a ground URL and say what it names.

    Parameters
    ----------
    url : str
        ``udpout:HOST:PORT`` (QGroundControl listens on 14550),
        ``udpin:HOST:PORT`` or ``udp:HOST:PORT`` (listen), or a serial device
        ``/dev/ttyUSB0`` / ``serial:/dev/ttyUSB0``, optionally ``,BAUD``.
    baud : int
        The serial baud rate when the URL gives none.

    Returns
    -------
    GroundEndpoint
        Kind, host (or device) and port (or baud).

    Raises
    ------
    ConfigError
        A malformed URL; the message says what was expected.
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


def open_transport(url: str, baud: int, local_port: int = 0, rx_buffer_bytes: int = 0,
                   events: EventReporter | None = None) -> Transport:
    """Open the transport a ground URL names.

    Parameters
    ----------
    url : str
        The ground URL (`parse_ground_url`).
    baud : int
        The serial baud rate when the URL gives none.
    local_port : int, optional
        udpout: its own UDP port (0: any).
    rx_buffer_bytes : int, optional
        UDP receive buffer asked of the kernel (0: its default).
    events : EventReporter, optional
        Where a serial port tells its failures (the link's; default one of its own).

    Returns
    -------
    Transport
        A `UdpTransport` or a `SerialTransport` (which retries a port that is
        not there yet rather than fail).

    Raises
    ------
    ConfigError
        A malformed URL, or a UDP socket that cannot be opened (a port in
        use, an unknown host).
    """
    end = parse_ground_url(url, baud)
    if end.kind == "serial":
        return SerialTransport(end.host, end.port, events=events)
    try:
        return UdpTransport(end.kind, end.host, end.port, local_port, rx_buffer_bytes)
    except OSError as exc:  # a port in use, an unknown host: the URL was valid, the system refused
        raise GroundLinkStartError(f"ground link {url!r}: {exc}") from exc
