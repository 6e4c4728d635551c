"""The flight computer's CAN devices: gyro in, fin servos out, node health.

One object per bus, a :class:`~flightsw.devices.link.DeviceLink`. It turns
received frames into typed values through the checked
:class:`~flightsw.devices.can_receiver.FrameReceiver` (bad frames are counted
there, never seen here) and typed commands into frames. It keeps the newest
good gyro sample and its arrival time, the newest FIN_POS, and the last
NODE_STATUS of every device. The receive loops are the base class's; this
module reads one frame (`CanDeviceLink._receive`) and writes frames.

For the bus-health judge (:mod:`~flightsw.devices.bus_health`) it also
counts the frames of each identifier the FCC consumes (good or bad: the
load), takes the controller's error frames before the receiver (SocketCAN
reports error-warning, error-passive, bus-off and restarts as error frames;
``open_bus`` keeps them enabled) and reads python-can's ``bus.state`` where
the interface really reports one (pcan, ixxat, etas, systec; SocketCAN's is
python-can's constant ACTIVE, so there the error frames tell the state).
`bus_observation` hands the judge all of it once per health cycle.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Sequence
from typing import Any

import can

from flightsw.base.icd import NODE_STATUS_RATE_HZ
from flightsw.devices import events
from flightsw.devices.bus_health import BusObservation, ControllerState, decode_error_frame
from flightsw.devices.can_codec import FIN_CMD_ID, FIN_POS_ID, GYRO_PITCH_RATE_ID, FrameCodec, icd_codec, node_status_id
from flightsw.devices.can_receiver import REJECTION_KINDS, FrameReceiver
from flightsw.devices.link import STREAM_REJECTION_KINDS, DeviceLink, NodeId

_log = logging.getLogger(__name__)

#: python-can's states where an interface reports one, as controller states.
_BUS_STATES = {can.BusState.ACTIVE: ControllerState.ERROR_ACTIVE,
               can.BusState.PASSIVE: ControllerState.ERROR_PASSIVE,
               can.BusState.ERROR: ControllerState.BUS_OFF}


#: Rejections that judge the gyro's data, not the bus: a value that does not change
#: (the stuck-gyro rule) is the sensor's fault, and says nothing of the frames around it.
_NOT_BUS_KINDS = ("stuck",)


def _reports_state(bus: can.BusABC) -> bool:
    """Whether the interface overrides python-can's constant ``BusABC.state`` (ACTIVE) with its own."""
    # getattr on python-can's class: asking whether this interface has the optional feature.
    return getattr(type(bus), "state", can.BusABC.state) is not can.BusABC.state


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
    # getattr on python-can's bus (third party): the optional features of an interface.
    set_filters = getattr(bus, "set_filters", None)  # a bus stand-in may have none
    if set_filters is None:
        return False
    set_filters([{"can_id": i, "can_mask": 0x7FF, "extended": False} for i in ids])
    if getattr(bus, "_is_filtered", False):  # python-can's own flag: the interface filters itself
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
    id_counts : dict of int to int
        Frames received per consumed identifier, good or bad (the load).
    error_frames : int
        Error frames the controller reported.
    controller_state : ControllerState
        The controller's state as its error frames (and ``bus.state``, where
        the interface reports one) tell it.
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
        self._fcc_status_seq = 0
        self._fin_cmd_id = FIN_CMD_ID
        self._fcc_status_id = node_status_id(NodeId.FCC)
        self._encode_fin_cmd = codec.encode_fin_cmd
        self._msg = can.Message(arbitration_id=FIN_CMD_ID, is_extended_id=False, dlc=8)
        self.id_counts = dict.fromkeys(self.consumed_ids, 0)
        self.error_frames = 0
        self.controller_state = ControllerState.ERROR_ACTIVE
        self._worst_state = ControllerState.ERROR_ACTIVE  # since the last bus_observation
        self._reports_state = _reports_state(bus)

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
        if msg.is_error_frame:  # the controller's report, not a frame of any node
            self._error_frame(msg.arbitration_id, msg.data)
            return True
        frame_id = msg.arbitration_id
        counts = self.id_counts
        count = counts.get(frame_id)
        if count is not None and not msg.is_extended_id:
            counts[frame_id] = count + 1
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

    def _error_frame(self, can_id: int, data: bytes | bytearray) -> None:
        self.error_frames += 1
        state = self.controller_state = decode_error_frame(can_id, data, self.controller_state)
        if state > self._worst_state:
            self._worst_state = state

    # -- bus health --------------------------------------------------------------
    def expected_loads_hz(self, sample_time_s: float) -> dict[int, float]:
        """The ICD's load of each consumed identifier, frames/s.

        Parameters
        ----------
        sample_time_s : float
            T_s: GYRO_PITCH_RATE comes once per sample, FIN_POS once per FIN_CMD (per cycle).

        Returns
        -------
        dict of int to float
            Per identifier of `consumed_ids`; NODE_STATUS at `NODE_STATUS_RATE_HZ` per node.
        """
        per_sample = 1.0 / sample_time_s
        return {frame_id: (per_sample if frame_id in (self._gyro_id, self._fin_pos_id) else NODE_STATUS_RATE_HZ)
                for frame_id in self.consumed_ids}

    def id_names(self) -> dict[int, str]:
        """Names of the consumed identifiers, for texts.

        Returns
        -------
        dict of int to str
            ``GYRO_PITCH_RATE``, ``FIN_POS``, ``NODE_STATUS gyro``, ``NODE_STATUS fin servos``.
        """
        names = {self._gyro_id: "GYRO_PITCH_RATE", self._fin_pos_id: "FIN_POS"}
        for node, name in ((NodeId.GYRO, "gyro"), (NodeId.FIN_SERVOS, "fin servos")):
            names[node_status_id(node)] = f"NODE_STATUS {name}"
        return names

    def bus_observation(self) -> BusObservation:
        """What the bus-health judge needs, once per health cycle.

        Reads ``bus.state`` where the interface reports one; the controller
        state given is the worst since the previous call (a bus-off the
        controller recovered from within the second is not lost).

        Returns
        -------
        BusObservation
            Rejected frames per kind, frames received, frames per consumed
            identifier and error frames since start; the worst controller state.
        """
        if self._reports_state:
            try:
                reported = _BUS_STATES.get(self.bus.state, ControllerState.ERROR_ACTIVE)
            except (can.CanError, OSError, NotImplementedError):
                reported = ControllerState.ERROR_ACTIVE
            if reported > self._worst_state:
                self._worst_state = reported
        counts = self.counters()
        rejected = {k: counts[k] for k in self.rejection_kinds if k not in _NOT_BUS_KINDS}
        received = counts["accepted"] + sum(counts[k] for k in REJECTION_KINDS)
        worst = self._worst_state
        self._worst_state = self.controller_state
        return BusObservation(rejected, received, dict(self.id_counts), self.error_frames, worst)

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
            self.reporter.emit(events.CAN_SEND_FAILED, error=exc)  # the first is told; all are counted
            return False

    def counters(self) -> dict[str, int]:
        """The receiver's counters and ``send_errors``.

        Returns
        -------
        dict of str to int
            accepted (passed the receiver), each of `rejection_kinds`, seq_gap,
            frames_lost, send_errors, error_frames (the controller's reports),
            and the stream rules' notes (withheld, stream_invalid).
        """
        out = self.receiver.counters()
        out["send_errors"] = self.send_errors
        out["error_frames"] = self.error_frames
        return self._add_stream_counters(out)

    def close(self) -> None:
        """Shut the bus down."""
        self.bus.shutdown()
