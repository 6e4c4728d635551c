"""The flight computer's CAN devices: gyro in, fin servos out, node health.

One object per bus, a :class:`~flightsw.devices.link.DeviceLink`. It turns
received frames into typed values through the checked
:class:`~flightsw.devices.can_receiver.FrameReceiver` (bad frames are counted
there, never seen here) and typed commands into frames. It keeps the newest
good gyro sample and its arrival time, the newest FIN_POS, and the last
NODE_STATUS of every device. The receive loops are the base class's; this
module reads one frame (`CanDeviceLink._receive`) and writes frames.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Sequence
from typing import Any

import can

from flightsw.base.events import Severity, Throttle, log_throttled
from flightsw.devices.can_codec import FIN_CMD_ID, FIN_POS_ID, GYRO_PITCH_RATE_ID, FrameCodec, icd_codec, node_status_id
from flightsw.devices.can_receiver import REJECTION_KINDS, FrameReceiver
from flightsw.devices.link import STREAM_REJECTION_KINDS, DeviceLink, NodeId

_log = logging.getLogger(__name__)


def _filter_in_kernel(bus: can.BusABC, ids: Sequence[int]) -> bool:
    """Receive filters for exactly ``ids`` where the interface applies them itself (SocketCAN).

    A flood of other identifiers then costs the flight software nothing. Where
    python-can would filter in software instead, no filter is set: its
    ``recv(0)`` returns None at the first frame it filters out, which would end
    a cycle's drain early with the gyro's frame still queued; the receiver
    counts such frames as ``unknown_id`` instead.

    Parameters
    ----------
    bus : can.BusABC
        The open bus.
    ids : sequence of int
        11-bit identifiers to receive.

    Returns
    -------
    bool
        True when the interface filters (the kernel drops the rest).
    """
    set_filters = getattr(bus, "set_filters", None)  # a bus stand-in may have none
    if set_filters is None:
        return False
    set_filters([{"can_id": i, "can_mask": 0x7FF, "extended": False} for i in ids])
    if getattr(bus, "_is_filtered", False):
        return True
    set_filters(None)
    return False


class CanDeviceLink(DeviceLink):
    """CAN side of the flight computer (see module docstring).

    Parameters
    ----------
    bus : can.BusABC
        An open python-can bus (see `flightsw.devices.can_bus.open_bus`); the
        link owns it and shuts it down on `close`.
    max_pitch_rate_rad_s : float
        The receiver's plausibility limit on |pitch rate|.
    codec : FrameCodec, optional
        Layout to encode and decode with; default the project DBC.
    clock_ns : callable, optional
        Monotonic time in ns (default ``time.monotonic_ns``).

    Attributes
    ----------
    receiver : FrameReceiver
        The checked receive path and its counters.
    consumed_ids : tuple of int
        The identifiers the FCC reads.
    kernel_filtered : bool
        Whether the interface drops every other identifier itself (SocketCAN).
    send_errors : int
        Frames the bus refused.
    """

    rejection_kinds = REJECTION_KINDS + STREAM_REJECTION_KINDS
    kind = "CAN"
    provides_fin_position = True  # FIN_POS from the servo node (ICD)

    def __init__(self, bus: can.BusABC, *, max_pitch_rate_rad_s: float, codec: FrameCodec | None = None,
                 clock_ns: Callable[[], int] = time.monotonic_ns) -> None:
        super().__init__(clock_ns)
        if codec is None:
            codec = icd_codec()
        self.bus = bus
        #: FIN_CMD's resolution (the DBC's fin scale): what the servos get of a command.
        self.fin_quantum_rad: float = codec.fin_quantum_rad
        self._codec = codec
        #: The identifiers the FCC consumes; every other frame is the kernel's to drop.
        self.consumed_ids = (GYRO_PITCH_RATE_ID, FIN_POS_ID, node_status_id(NodeId.GYRO),
                             node_status_id(NodeId.FIN_SERVOS))
        self.receiver = FrameReceiver(self.consumed_ids, max_pitch_rate_rad_s=max_pitch_rate_rad_s, codec=codec)
        self.kernel_filtered = _filter_in_kernel(bus, self.consumed_ids)
        self._gyro_id = GYRO_PITCH_RATE_ID
        self._last_gyro_data = b""  # the last accepted gyro frame's data
        self._fin_pos_id = FIN_POS_ID
        self.send_errors = 0
        self._send_log = Throttle()  # the first send failure is told; all are counted
        self._fcc_status_seq = 0
        self._fin_cmd_id = FIN_CMD_ID
        self._fcc_status_id = node_status_id(NodeId.FCC)
        self._encode_fin_cmd = codec.encode_fin_cmd
        self._msg = can.Message(arbitration_id=FIN_CMD_ID, is_extended_id=False, dlc=8)

    # -- receive ---------------------------------------------------------------
    def _receive(self, timeout_s: float) -> bool:
        """Read and check one frame; see `DeviceLink._receive`.

        The sample's time is the kernel receive time (CLOCK_REALTIME,
        python-can's ``Message.timestamp`` from SO_TIMESTAMP on socketcan and
        udp_multicast): the frame's true arrival, also when the wall clock
        leaves it queued until the next cycle.

        Parameters
        ----------
        timeout_s : float
            Longest wait for a frame, s.

        Returns
        -------
        bool
            False when no frame came within ``timeout_s``.
        """
        msg = self.bus.recv(timeout_s)
        if msg is None:
            return False
        now_ns = self._clock_ns()
        # The receiver's type for this id: GyroSample, FinFrame or NodeStatus (per
        # frame: told apart by the id below, not by cast() calls).
        value: Any = self.receiver.accept(msg.arbitration_id, msg.data, msg.is_extended_id)
        if value is None:
            if (msg.arbitration_id == self._gyro_id and not msg.is_extended_id
                    and msg.data != self._last_gyro_data):
                # A bad frame of the gyro stream (length, CRC, counter, range). An exact copy
                # of the last accepted one (a lockstep simulator repeating its sample, a
                # retransmission) is counted as stale_counter but is no sign of another node.
                self.stream_errors += 1
            return True
        if msg.arbitration_id == self._gyro_id:
            self._last_gyro_data = bytes(msg.data)
            self._accept_sample(value, msg.timestamp)
        elif msg.arbitration_id == self._fin_pos_id:
            self.fin_position = value
            self.fin_position_rx_ns = now_ns
        else:
            self.node_status[value.node] = (value, now_ns)
        return True

    # -- send ------------------------------------------------------------------
    def send_fin_cmd(self, fins_rad: Sequence[float], seq: int) -> bool:
        """Send FIN_CMD; see `DeviceLink.send_fin_cmd`.

        Parameters
        ----------
        fins_rad : sequence of 4 float
            fin1..fin4, rad; encoded to the 1e-4 rad quantum.
        seq : int
            seq of the gyro sample the command was computed from.

        Returns
        -------
        bool
            False (counted, logged once) if the bus refused it.
        """
        msg = self._msg
        msg.data = self._encode_fin_cmd(fins_rad, seq)  # type: ignore[assignment]  # python-can takes bytes too
        return self._send(msg)

    def send_fcc_status(self, uptime_s: int, state: int) -> bool:
        """Send NODE_STATUS of the FCC (node 1), its own alive counter advancing.

        Parameters
        ----------
        uptime_s : int
            Whole seconds since start.
        state : int
            A `NodeState`.

        Returns
        -------
        bool
            False (counted, logged once) if the bus refused it.
        """
        self._fcc_status_seq = (self._fcc_status_seq + 1) & 0xFF
        data = self._codec.encode_node_status(NodeId.FCC, uptime_s, state, self._fcc_status_seq)
        return self._send(can.Message(arbitration_id=self._fcc_status_id, data=data,
                                      is_extended_id=False))

    def _send(self, msg: can.Message) -> bool:
        try:
            self.bus.send(msg, timeout=0.0)
            return True
        except (can.CanError, OSError) as exc:
            self.send_errors += 1
            log_throttled(_log, self._send_log, "send", Severity.ERROR,
                          "CAN send failed (%s); counting further failures silently", exc)
            return False

    def counters(self) -> dict[str, int]:
        """The receiver's counters and ``send_errors``.

        Returns
        -------
        dict of str to int
            accepted (passed the receiver), each of `rejection_kinds`, seq_gap,
            frames_lost, send_errors, and the stream rules' notes (withheld,
            stream_invalid).
        """
        out = self.receiver.counters()
        out["send_errors"] = self.send_errors
        return self._add_stream_counters(out)

    def close(self) -> None:
        """Shut the bus down."""
        self.bus.shutdown()
