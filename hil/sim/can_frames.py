"""The simulated devices' CAN frames: the ICD's gyro (node 2) and fin servos (node 3) on a python-can bus.

:class:`DeviceFrames` is the CAN transport of :class:`hil.sim.link.SimDeviceLink`:
it encodes and sends GYRO_PITCH_RATE, FIN_POS and the devices' NODE_STATUS, and
takes FIN_CMD and the FCC's NODE_STATUS in through the flight software's own
checked receive path, so a bad frame is counted here exactly as it would be there.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Sequence

import can

from flightsw.base.events import Severity, Throttle, log_throttled
from flightsw.devices.can_codec import FIN_CMD_ID, FIN_POS_ID, GYRO_PITCH_RATE_ID, icd_codec, node_status_id
from flightsw.devices.can_receiver import FrameReceiver
from flightsw.devices.link import FinFrame, NodeId, NodeState
from hil.sim.link import SimDeviceLink

__all__ = ["DeviceFrames"]

_log = logging.getLogger("hil.sim")

#: The gyro frame carries int32 * 1e-6 rad/s; a diverging simulation is clipped and flagged.
_GYRO_FRAME_LIMIT_RAD_S = 2147.0


class DeviceFrames(SimDeviceLink):
    """The two simulated devices' frames on one bus: encode and send, receive and check.

    Sends GYRO_PITCH_RATE (node 2), FIN_POS (node 3) and NODE_STATUS of both;
    receives FIN_CMD and the FCC's NODE_STATUS through the ICD's checked
    receive path (:class:`flightsw.devices.can_receiver.FrameReceiver`), whose counters
    say what was dropped. Message objects are reused (no allocation per frame).

    Parameters
    ----------
    bus : can.BusABC
        The open bus (its ``shutdown`` is this link's).
    clock_ns : callable, optional
        Monotonic time in ns for receive times (default ``time.monotonic_ns``).
    """

    def __init__(self, bus: can.BusABC, clock_ns: Callable[[], int] = time.monotonic_ns) -> None:
        super().__init__(clock_ns)
        self.bus = bus
        self._codec = icd_codec()
        self.receiver = FrameReceiver((FIN_CMD_ID, node_status_id(NodeId.FCC)), codec=self._codec)
        self._gyro_msg = can.Message(arbitration_id=GYRO_PITCH_RATE_ID, is_extended_id=False, dlc=8)
        self._pos_msg = can.Message(arbitration_id=FIN_POS_ID, is_extended_id=False, dlc=8)
        self._status_seq = {NodeId.GYRO: 0, NodeId.FIN_SERVOS: 0}
        self._send_log = Throttle()  # the first send failure is told; all are counted

    def _send(self, msg: can.Message) -> bool:
        try:
            self.bus.send(msg, timeout=0.0)
            return True
        except (can.CanError, OSError) as exc:
            log_throttled(_log, self._send_log, "send", Severity.ERROR,
                          "CAN send failed (%s); counting further failures silently", exc)
            self.send_errors += 1
            return False

    def send_gyro(self, rate_rad_s: float, seq: int, *, over_range: bool, sensor_fault: bool,
                  t_s: float = 0.0, flip_mask: int = 0) -> bool:
        """GYRO_PITCH_RATE; a rate beyond the frame's range is clipped and sent as over-range.

        Parameters
        ----------
        rate_rad_s : float
            The measured pitch rate, rad/s.
        seq : int
            The sample's seq, 0..255.
        over_range, sensor_fault : bool
            The gyro's status; either makes the sample invalid.
        t_s : float, optional
            The sample's time; only the MAVLink transport carries it.
        flip_mask : int, optional
            Flips those bits of the 8 data bytes (little-endian), as a noisy bus would.

        Returns
        -------
        bool
            False when the bus refused it (counted).
        """
        if not -_GYRO_FRAME_LIMIT_RAD_S <= rate_rad_s <= _GYRO_FRAME_LIMIT_RAD_S:  # also NaN
            rate_rad_s = math.copysign(_GYRO_FRAME_LIMIT_RAD_S, rate_rad_s) if rate_rad_s == rate_rad_s else 0.0
            over_range = True
        data = self._codec.encode_gyro_pitch_rate(
            rate_rad_s, seq, valid=not (over_range or sensor_fault), sensor_fault=sensor_fault,
            over_range=over_range)
        if flip_mask:
            data = (int.from_bytes(data, "little") ^ flip_mask).to_bytes(8, "little")
        self._gyro_msg.data = data
        return self._send(self._gyro_msg)

    def resend_gyro(self) -> bool:
        """Send the last GYRO_PITCH_RATE frame again, unchanged.

        Returns
        -------
        bool
            False when the bus refused it (counted).
        """
        return self._send(self._gyro_msg)

    def send_fin_pos(self, positions_rad: Sequence[float], seq: int) -> bool:
        """FIN_POS, clipped to the frame's range (the servos may overshoot their command slightly).

        Parameters
        ----------
        positions_rad : sequence of 4 float
            fin1..fin4 positions, rad.
        seq : int
            seq of the last FIN_CMD applied.

        Returns
        -------
        bool
            False when the bus refused it (counted).
        """
        lim = self._codec.fin_encoding_limit_rad  # +-0.2047 rad
        fins = tuple(min(lim, max(-lim, p)) for p in positions_rad)
        self._pos_msg.data = self._codec.encode_fin_pos(fins, seq)
        return self._send(self._pos_msg)

    def send_status(self, node: NodeId, uptime_s: int, state: NodeState) -> bool:
        """NODE_STATUS of ``node``, with its own alive counter.

        Parameters
        ----------
        node : NodeId
            GYRO or FIN_SERVOS.
        uptime_s : int
            Whole seconds of simulated time.
        state : NodeState
            The device's state.

        Returns
        -------
        bool
            False when the bus refused it (counted).
        """
        seq = self._status_seq[node] = (self._status_seq[node] + 1) & 0xFF
        data = self._codec.encode_node_status(node, uptime_s, state, seq)
        return self._send(can.Message(arbitration_id=node_status_id(node), data=data, is_extended_id=False))

    def receive(self, timeout_s: float) -> tuple[FinFrame | None, int]:
        """One checked frame within ``timeout_s``; FCC NODE_STATUS frames are taken in here.

        Parameters
        ----------
        timeout_s : float
            Longest wait, s; 0 reads only what is queued.

        Returns
        -------
        (FinFrame or None, rx_ns) : tuple
            A FIN_CMD and its receive time; ``(None, rx_ns)`` for a frame that
            was no command (or was rejected), ``(None, 0)`` on timeout.
        """
        msg = self.bus.recv(timeout_s)
        if msg is None:
            return None, 0
        rx_ns = self._clock_ns()
        value = self.receiver.accept(msg.arbitration_id, msg.data, msg.is_extended_id)
        if value is None:
            return None, rx_ns
        self.fcc_heard_ns = rx_ns
        if msg.arbitration_id == FIN_CMD_ID:
            return value, rx_ns
        self.fcc_status, self.fcc_status_rx_ns = value, rx_ns
        return None, rx_ns

    def _rx_counters(self) -> dict[str, int]:
        return self.receiver.counters()

    def realtime_seq_offset(self) -> int:
        """The seq real time's sample 0 goes out with: past the last FIN_CMD seq heard.

        Returns
        -------
        int
            0..255: a command the flight software repeats from before the start
            (same seq) must not pass for the answer to sample 0.
        """
        heard = self.receiver.last_seq(FIN_CMD_ID)
        return 0 if heard is None else (heard + 1) & 0xFF

    def shutdown(self) -> None:
        """Shut the bus down."""
        self.bus.shutdown()
