"""Gyro in and fins out over MAVLink: PX4's HIL convention instead of CAN (simulation only).

The simulator sends HIL_SENSOR (``ygyro`` = pitch rate, ``time_usec`` =
simulation time); the flight software answers each sample with
HIL_ACTUATOR_CONTROLS (``controls[0..3]`` = fin deflections / fin limit,
``time_usec`` = the sample's, ``flags`` bit 0 = lockstep), on its own endpoint
(default ``udpin:127.0.0.1:4560``), never the ground link (icd.md).

:class:`MavlinkHilLink` is a :class:`~flightsw.devices.link.DeviceLink`, like
:class:`~flightsw.devices.can_link.CanDeviceLink`, so the pitch loop, the
clocks and the control core do not know which transport they fly on.

Checks on every HIL_SENSOR, each rejection counted: garbage and bad CRC
(pymavlink's parser), NaN/inf rate, rate beyond range, ``ygyro`` not flagged in
``fields_updated``, ``time_usec`` not advancing (stale).
"""

from __future__ import annotations

import logging
import math
import os
import select
import socket
import time
from collections.abc import Callable, Sequence

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from flightsw.devices.link import (  # noqa: E402
    STREAM_REJECTION_KINDS,
    DeviceLink,
    GyroSample,
    NodeId,
    NodeState,
    NodeStatus,
)

_log = logging.getLogger(__name__)

DEFAULT_HIL_URL = "udpin:127.0.0.1:4560"
YGYRO_UPDATED = 1 << 4   # HIL_SENSOR.fields_updated bit of ygyro (MAVLink common.xml)
LOCKSTEP_FLAG = 1        # HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP
MAX_DATAGRAM = 2048


def parse_datagram(mav, data: bytes) -> tuple[list, int]:
    """The MAVLink messages of one UDP datagram and the number of errors in it.

    A datagram holds whole packets, so a tail left in pymavlink's buffer is a
    truncated packet: it is counted and dropped, or it would swallow the start
    of the next datagram.

    Parameters
    ----------
    mav : pymavlink MAVLink
        The parser (its buffer is emptied after the datagram).
    data : bytes
        The datagram.

    Returns
    -------
    (messages, errors) : tuple
        The decoded messages and the count of bad or truncated packets.
    """
    before = mav.total_receive_errors
    raised = 0
    try:
        messages = mav.parse_buffer(data) or []
    except mavlink.MAVError:
        messages, raised = [], 1
    errors = mav.total_receive_errors - before + raised
    if mav.buf_index < len(mav.buf):
        errors += 1
    mav.buf = bytearray()  # pymavlink keeps a partial packet in these three
    mav.buf_index = 0
    mav.expected_length = mavlink.HEADER_LEN_V1 + 2
    return messages, errors


def parse_hil_url(url: str) -> tuple[str, int]:
    """``udpin:HOST:PORT`` -> (host, port); the flight software listens, the simulator sends.

    Parameters
    ----------
    url : str
        The endpoint, e.g. ``udpin:127.0.0.1:4560``.

    Returns
    -------
    (host, port) : tuple of str and int
        Where to bind.

    Raises
    ------
    ValueError
        Not of that form.
    """
    kind, _, rest = url.partition(":")
    host, _, port = rest.rpartition(":")
    if kind != "udpin" or not host or not port.isdigit():
        raise ValueError(f"HIL MAVLink endpoint {url!r}: expected udpin:HOST:PORT "
                         f"(e.g. {DEFAULT_HIL_URL})")
    return host, int(port)


#: What this link rejects itself (the stream rules add theirs: STREAM_REJECTION_KINDS).
_OWN_REJECTIONS = ("garbage", "nan", "range", "not_updated", "stale_counter")

class MavlinkHilLink(DeviceLink):
    """HIL_SENSOR in, HIL_ACTUATOR_CONTROLS out, on one UDP socket (see module docstring).

    Parameters
    ----------
    url : str
        The endpoint to listen on, ``udpin:HOST:PORT``.
    max_pitch_rate_rad_s : float
        Plausibility limit on |ygyro|; beyond it a sample is counted as ``range``.
    fin_limit_rad : float
        The fin limit: ``controls[i]`` = fin / fin_limit_rad.
    sample_time_s : float
        The gyro's sample time: a sample's seq is ``time_usec`` in these steps, mod 256.
    lockstep : bool, optional
        Set HIL_ACTUATOR_CONTROLS' lockstep flag (the simulator waits for each answer).
    system_id, component_id : int, optional
        The flight software's MAVLink address.
    clock_ns : callable, optional
        Monotonic time in ns (default ``time.monotonic_ns``).

    Attributes
    ----------
    datagrams_read : int
        UDP datagrams received, whatever they held.
    """

    rejection_kinds = (*_OWN_REJECTIONS, *STREAM_REJECTION_KINDS)
    kind = "HIL"
    #: HIL_ACTUATOR_CONTROLS carries floats: the command goes out as computed.
    fin_quantum_rad: float = 0.0
    provides_fin_position = False  # PX4's HIL convention has no servo feedback

    def __init__(self, url: str, *, max_pitch_rate_rad_s: float, fin_limit_rad: float,
                 sample_time_s: float, lockstep: bool = True, system_id: int = 1,
                 component_id: int = 1, clock_ns: Callable[[], int] = time.monotonic_ns) -> None:
        super().__init__(clock_ns)
        host, port = parse_hil_url(url)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.sock.bind((host, port))
        self.sock.setblocking(False)
        self._readable = (self.sock,)
        self._peer: tuple[str, int] | None = None
        self._mav = mavlink.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self._mav.robust_parsing = True
        self.max_pitch_rate_rad_s = max_pitch_rate_rad_s
        self.fin_limit_rad = fin_limit_rad
        self._period_us = sample_time_s * 1e6
        self._flags = LOCKSTEP_FLAG if lockstep else 0
        self._counts = dict.fromkeys(("accepted", *_OWN_REJECTIONS, "seq_gap", "send_errors",
                                      "other_messages"), 0)
        self.datagrams_read = 0

    # -- receive ---------------------------------------------------------------
    def _receive(self, timeout_s: float) -> bool:
        """Read and check one datagram; see `DeviceLink._receive`.

        Parameters
        ----------
        timeout_s : float
            Longest wait for a datagram, s.

        Returns
        -------
        bool
            False when no datagram came within ``timeout_s``.
        """
        if timeout_s > 0.0:
            ready, _, _ = select.select(self._readable, (), (), timeout_s)
            if not ready:
                return False
        try:
            data, peer = self.sock.recvfrom(MAX_DATAGRAM)
        except BlockingIOError:
            # Readable yet empty is no timeout: the caller waits on. Without a wait, nothing is queued.
            return timeout_s > 0.0
        self.datagrams_read += 1
        arrival = time.time()
        messages, errors = parse_datagram(self._mav, data)
        self._counts["garbage"] += errors
        for msg in messages:
            mtype = msg.get_type()
            if mtype == "HIL_SENSOR":
                self._peer = peer
                self._accept_sensor(msg, arrival)
            elif mtype == "HEARTBEAT":
                if self._peer is None:
                    self._peer = peer
                    self._send_heartbeat()  # answer at once: a lockstep simulator waits for it
                self._peer = peer
                now = self._clock_ns()
                for node in (NodeId.GYRO, NodeId.FIN_SERVOS):
                    self.node_status[int(node)] = (
                        NodeStatus(int(node), 0, int(NodeState.OPERATIONAL), 0), now)
            else:
                self._counts["other_messages"] += 1
        return True

    def _accept_sensor(self, msg, arrival_s: float) -> None:
        counts = self._counts
        rate = msg.ygyro
        kind = None
        if not math.isfinite(rate):
            kind = "nan"
        elif abs(rate) > self.max_pitch_rate_rad_s:
            kind = "range"
        elif not msg.fields_updated & YGYRO_UPDATED:
            kind = "not_updated"
        elif self.sample is not None and msg.time_usec <= self.sample_time_usec:
            kind = "stale_counter"
        if kind is not None:
            counts[kind] += 1
            self.stream_errors += 1  # a bad sample of the gyro stream
            return
        t_us = msg.time_usec
        steps = round(t_us / self._period_us)
        if self.sample is not None and steps - round(self.sample_time_usec / self._period_us) > 1:
            counts["seq_gap"] += 1
        counts["accepted"] += 1
        self._accept_sample(GyroSample(rate, steps & 0xFF, True, False, False), arrival_s, t_us)

    # -- send ------------------------------------------------------------------
    def send_fin_cmd(self, fins_rad: Sequence[float], seq: int) -> bool:
        """HIL_ACTUATOR_CONTROLS answering the sample the command was computed from.

        Parameters
        ----------
        fins_rad : sequence of 4 float
            fin1..fin4, rad; sent as ``controls[0..3]`` = fin / fin limit.
        seq : int
            Unused: the answer carries the taken sample's ``time_usec`` instead.

        Returns
        -------
        bool
            False before the simulator is known, or when the socket refused it (counted).
        """
        if self._peer is None:
            return False
        limit = self.fin_limit_rad
        controls = [f / limit for f in fins_rad] + [0.0] * 12
        return self._send(self._mav.hil_actuator_controls_encode(self.taken_time_usec, controls, 0,
                                                                 self._flags))

    def send_fcc_status(self, uptime_s: int, state: int) -> bool:
        """NODE_STATUS's counterpart here: a HEARTBEAT to the simulator (once it is known).

        Parameters
        ----------
        uptime_s : int
            Unused (HEARTBEAT carries no uptime).
        state : int
            Unused (the heartbeat says MAV_STATE_ACTIVE).

        Returns
        -------
        bool
            False before the simulator is known, or when the socket refused it (counted).
        """
        return self._send_heartbeat()

    def _send_heartbeat(self) -> bool:
        if self._peer is None:
            return False
        return self._send(self._mav.heartbeat_encode(mavlink.MAV_TYPE_FIXED_WING,
                                                     mavlink.MAV_AUTOPILOT_GENERIC, 0, 0,
                                                     mavlink.MAV_STATE_ACTIVE))

    def _send(self, msg) -> bool:
        assert self._peer is not None  # the callers check it
        try:
            self.sock.sendto(msg.pack(self._mav), self._peer)
            return True
        except OSError:  # non-blocking: a full buffer drops the packet, counted
            self._counts["send_errors"] += 1
            return False

    def counters(self) -> dict[str, int]:
        """A copy of the counters.

        Returns
        -------
        dict of str to int
            accepted (passed this link's checks), each of `rejection_kinds`,
            seq_gap, send_errors, other_messages, and the stream rules' notes
            (withheld, stream_invalid).
        """
        return self._add_stream_counters(dict(self._counts))

    def close(self) -> None:
        """Close the socket."""
        self.sock.close()
