"""The flight computer's CAN devices: gyro in, fin servos out, node health.

One object per bus. It turns received frames into typed values through the
checked :class:`~flightsw.devices.can_receiver.FrameReceiver` (bad frames are counted
there, never seen here) and typed commands into frames. It keeps the newest
good gyro sample and its arrival time, the newest FIN_POS, and the last
NODE_STATUS of every device.

Two ways to get samples, one per clock source:

* ``wait_for_sample(timeout_s)`` blocks on the bus until a new good gyro
  sample arrives (the gyro clock's trigger);
* ``poll()`` drains whatever is queued without blocking (wall clock: the
  cycle takes the newest sample).

Either way ``take_sample()`` hands the cycle the newest sample once.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from typing import Any

import can

from flightsw.devices.can_codec import FIN_CMD_ID, FIN_POS_ID, GYRO_PITCH_RATE_ID, FrameCodec, icd_codec, node_status_id
from flightsw.devices.can_receiver import REJECTION_KINDS, FrameReceiver
from flightsw.devices.link import FinFrame, GyroSample, NodeId, NodeStatus

_log = logging.getLogger(__name__)


class CanDeviceLink:
    """CAN side of the flight computer (see module docstring)."""

    #: Counters that are rejected frames (seq_gap, frames_lost and send_errors are not).
    rejection_kinds: tuple[str, ...] = REJECTION_KINDS
    #: Name of the link in the health texts.
    kind: str = "CAN"
    provides_fin_position = True  # FIN_POS from the servo node (ICD)

    def __init__(self, bus: can.BusABC, *, max_pitch_rate_rad_s: float, codec: FrameCodec | None = None,
                 clock_ns: Callable[[], int] = time.monotonic_ns) -> None:
        if codec is None:
            codec = icd_codec()
        self.bus = bus
        #: FIN_CMD's resolution (the DBC's fin scale): what the servos get of a command.
        self.fin_quantum_rad: float = codec.fin_quantum_rad
        self._codec = codec
        self._clock_ns = clock_ns
        self.receiver = FrameReceiver(
            (GYRO_PITCH_RATE_ID, FIN_POS_ID, node_status_id(NodeId.GYRO),
             node_status_id(NodeId.FIN_SERVOS)),
            max_pitch_rate_rad_s=max_pitch_rate_rad_s, codec=codec)
        self._gyro_id = GYRO_PITCH_RATE_ID
        self._fin_pos_id = FIN_POS_ID
        self.sample: GyroSample | None = None   # newest accepted gyro sample
        # Kernel receive time (CLOCK_REALTIME, python-can's Message.timestamp from
        # SO_TIMESTAMP on socketcan and udp_multicast): the frame's true arrival,
        # also when the wall clock leaves it queued until the next cycle.
        self.sample_timestamp_s = 0.0
        self._fresh = False
        self.fin_position: FinFrame | None = None
        self.fin_position_rx_ns = 0
        self.node_status: dict[int, tuple[NodeStatus, int]] = {}
        self.send_errors = 0
        self._logged_send_error = False
        self._fcc_status_seq = 0
        self._fin_cmd_id = FIN_CMD_ID
        self._fcc_status_id = node_status_id(NodeId.FCC)
        self._encode_fin_cmd = codec.encode_fin_cmd
        self._msg = can.Message(arbitration_id=FIN_CMD_ID, is_extended_id=False, dlc=8)

    # -- receive ---------------------------------------------------------------
    def _dispatch(self, msg: can.Message, now_ns: int) -> bool:
        """Handle one frame; True if it was a new accepted gyro sample."""
        # The receiver's type for this id: GyroSample, FinFrame or NodeStatus (per
        # frame: told apart by the id below, not by cast() calls).
        value: Any = self.receiver.accept(msg.arbitration_id, msg.data, msg.is_extended_id)
        if value is None:
            return False
        if msg.arbitration_id == self._gyro_id:
            self.sample = value
            self.sample_timestamp_s = msg.timestamp
            self._fresh = True
            return True
        if msg.arbitration_id == self._fin_pos_id:
            self.fin_position = value
            self.fin_position_rx_ns = now_ns
        else:
            self.node_status[value.node] = (value, now_ns)
        return False

    def poll(self) -> int:
        """Drain the receive queue without blocking; returns frames read."""
        recv = self.bus.recv
        n = 0
        while True:
            msg = recv(0.0)
            if msg is None:
                return n
            n += 1
            self._dispatch(msg, self._clock_ns())

    def wait_for_sample(self, timeout_s: float) -> bool:
        """Block up to ``timeout_s`` for a new accepted gyro sample."""
        if self._fresh:
            return True
        deadline = self._clock_ns() + int(timeout_s * 1e9)
        recv = self.bus.recv
        while True:
            remaining = (deadline - self._clock_ns()) * 1e-9
            msg = recv(remaining if remaining > 0.0 else 0.0)
            if msg is None:
                return False
            if self._dispatch(msg, self._clock_ns()):
                # take everything queued behind it too, so the newest sample wins
                self.poll()
                return True

    def take_sample(self) -> tuple[GyroSample | None, float]:
        """The newest accepted sample and its kernel receive time (epoch s) if it was not
        taken yet, else (None, 0.0)."""
        if not self._fresh:
            return None, 0.0
        self._fresh = False
        return self.sample, self.sample_timestamp_s

    # -- send ------------------------------------------------------------------
    def send_fin_cmd(self, fins_rad, seq: int) -> bool:
        """Send FIN_CMD; False (counted, logged once) if the bus refused it."""
        msg = self._msg
        msg.data = self._encode_fin_cmd(fins_rad, seq)  # type: ignore[assignment]  # python-can takes bytes too
        return self._send(msg)

    def send_fcc_status(self, uptime_s: int, state: int) -> bool:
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
            if not self._logged_send_error:
                _log.error("CAN send failed (%s); counting further failures silently", exc)
                self._logged_send_error = True
            return False

    def counters(self) -> dict[str, int]:
        out = self.receiver.counters()
        out["send_errors"] = self.send_errors
        return out

    def close(self) -> None:
        self.bus.shutdown()
