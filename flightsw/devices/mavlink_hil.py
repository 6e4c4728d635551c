"""Gyro in and fins out over MAVLink: PX4's HIL convention instead of CAN (simulation only).

The simulator sends HIL_SENSOR (``ygyro`` = pitch rate, ``time_usec`` =
simulation time); the flight software answers each sample with
HIL_ACTUATOR_CONTROLS (``controls[0..3]`` = fin deflections / fin limit,
``time_usec`` = the sample's, ``flags`` bit 0 = lockstep), on its own endpoint
(default ``udpin:127.0.0.1:4560``), never the ground link (icd.md).

:class:`MavlinkHilLink` has the same face as
:class:`~flightsw.devices.can_link.CanDeviceLink` (``poll``, ``wait_for_sample``,
``take_sample``, ``send_fin_cmd``, ``counters`` ...), so the pitch loop, the
clocks and the control core do not know which transport they fly on.

Checks on every HIL_SENSOR, each rejection counted: garbage and bad CRC
(pymavlink's parser), NaN/inf rate, rate beyond range, ``ygyro`` not flagged in
``fields_updated``, ``time_usec`` not advancing (stale).
"""

from __future__ import annotations

import errno
import logging
import math
import os
import select
import socket
import time

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from flightsw.devices.link import GyroSample, NodeId, NodeState, NodeStatus  # noqa: E402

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
    """``udpin:HOST:PORT`` -> (host, port); the flight software listens, the simulator sends."""
    kind, _, rest = url.partition(":")
    host, _, port = rest.rpartition(":")
    if kind != "udpin" or not host or not port.isdigit():
        raise ValueError(f"HIL MAVLink endpoint {url!r}: expected udpin:HOST:PORT "
                         f"(e.g. {DEFAULT_HIL_URL})")
    return host, int(port)


class MavlinkHilLink:
    """HIL_SENSOR in, HIL_ACTUATOR_CONTROLS out, on one UDP socket."""

    #: Counters that are rejected input (seq_gap, send_errors and other_messages are not).
    rejection_kinds: tuple[str, ...] = ("garbage", "nan", "range", "not_updated", "stale_counter")
    #: Name of the link in the health texts.
    kind: str = "HIL"
    #: HIL_ACTUATOR_CONTROLS carries floats: the command goes out as computed.
    fin_quantum_rad: float = 0.0

    provides_fin_position = False  # PX4's HIL convention has no servo feedback

    def __init__(self, url: str, *, max_pitch_rate_rad_s: float, fin_limit_rad: float,
                 sample_time_s: float, lockstep: bool = True, system_id: int = 1,
                 component_id: int = 1) -> None:
        host, port = parse_hil_url(url)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.sock.bind((host, port))
        self.sock.setblocking(False)
        self._peer: tuple[str, int] | None = None
        self._mav = mavlink.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self._mav.robust_parsing = True
        self.max_pitch_rate_rad_s = max_pitch_rate_rad_s
        self.fin_limit_rad = fin_limit_rad
        self._period_us = sample_time_s * 1e6
        self._flags = LOCKSTEP_FLAG if lockstep else 0
        self.sample: GyroSample | None = None
        self.sample_timestamp_s = 0.0
        self.sample_time_usec = 0
        self._taken_time_usec = 0
        self._fresh = False
        self.fin_position = None          # no FIN_POS over this transport
        self.fin_position_rx_ns = 0
        self.node_status: dict[int, tuple[NodeStatus, int]] = {}
        self._counts = dict.fromkeys(("accepted", *self.rejection_kinds, "seq_gap", "send_errors",
                                      "other_messages"), 0)
        self.datagrams_read = 0

    # -- receive ---------------------------------------------------------------
    def _read_datagrams(self) -> bool:
        """Parse every queued datagram; True if a new accepted sample arrived."""
        new = False
        while True:
            try:
                data, peer = self.sock.recvfrom(MAX_DATAGRAM)
            except BlockingIOError:
                return new
            except OSError as exc:
                if exc.errno in (errno.EAGAIN, errno.EWOULDBLOCK):
                    return new
                raise
            self.datagrams_read += 1
            arrival = time.time()
            messages, errors = parse_datagram(self._mav, data)
            self._counts["garbage"] += errors
            for msg in messages:
                mtype = msg.get_type()
                if mtype == "HIL_SENSOR":
                    self._peer = peer
                    new |= self._accept_sensor(msg, arrival)
                elif mtype == "HEARTBEAT":
                    if self._peer is None:
                        self._peer = peer
                        self._send_heartbeat()  # answer at once: a lockstep simulator waits for it
                    self._peer = peer
                    now = time.monotonic_ns()
                    for node in (NodeId.GYRO, NodeId.FIN_SERVOS):
                        self.node_status[int(node)] = (
                            NodeStatus(int(node), 0, int(NodeState.OPERATIONAL), 0), now)
                else:
                    self._counts["other_messages"] += 1

    def _accept_sensor(self, msg, arrival_s: float) -> bool:
        counts = self._counts
        rate = msg.ygyro
        if not math.isfinite(rate):
            counts["nan"] += 1
            return False
        if abs(rate) > self.max_pitch_rate_rad_s:
            counts["range"] += 1
            return False
        if not msg.fields_updated & YGYRO_UPDATED:
            counts["not_updated"] += 1
            return False
        t_us = msg.time_usec
        if self.sample is not None and t_us <= self.sample_time_usec:
            counts["stale_counter"] += 1
            return False
        steps = round(t_us / self._period_us)
        if self.sample is not None and steps - round(self.sample_time_usec / self._period_us) > 1:
            counts["seq_gap"] += 1
        counts["accepted"] += 1
        self.sample = GyroSample(rate, steps & 0xFF, True, False, False)
        self.sample_time_usec = t_us
        self.sample_timestamp_s = arrival_s
        self._fresh = True
        return True

    def poll(self) -> int:
        """Read everything queued without blocking; returns datagrams read."""
        before = self.datagrams_read
        self._read_datagrams()
        return self.datagrams_read - before

    def wait_for_sample(self, timeout_s: float) -> bool:
        if self._fresh:
            return True
        deadline = time.monotonic() + timeout_s
        while True:
            remaining = deadline - time.monotonic()
            ready, _, _ = select.select((self.sock,), (), (), remaining if remaining > 0 else 0.0)
            if ready and self._read_datagrams():
                return True
            if remaining <= 0:
                return self._fresh

    def take_sample(self):
        if not self._fresh:
            return None, 0.0
        self._fresh = False
        self._taken_time_usec = self.sample_time_usec
        return self.sample, self.sample_timestamp_s

    # -- send ------------------------------------------------------------------
    def send_fin_cmd(self, fins_rad, seq: int) -> bool:
        """HIL_ACTUATOR_CONTROLS answering the sample the command was computed from."""
        if self._peer is None:
            return False
        limit = self.fin_limit_rad
        controls = [f / limit for f in fins_rad] + [0.0] * 12
        return self._send(self._mav.hil_actuator_controls_encode(self._taken_time_usec, controls, 0,
                                                                 self._flags))

    def send_fcc_status(self, uptime_s: int, state: int) -> bool:
        """NODE_STATUS's counterpart here: a HEARTBEAT to the simulator (once it is known)."""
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
        return dict(self._counts)

    def close(self) -> None:
        self.sock.close()
