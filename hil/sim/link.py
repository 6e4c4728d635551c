"""The simulated devices' side of a transport: what the simulator node needs of it.

:class:`SimDeviceLink` is the devices' counterpart of the flight software's
:class:`flightsw.devices.link.DeviceLink`. The simulator node
(:class:`hil.sim.node.SimNode`) runs its lockstep and real-time loops on it
and does not know which transport it plays: CAN frames on a python-can bus
(:class:`hil.sim.can_frames.DeviceFrames`) or PX4's HIL MAVLink messages
(:class:`hil.sim.mavlink_frames.MavlinkDeviceFrames`).
"""

from __future__ import annotations

import abc
import time
from collections.abc import Callable, Sequence

from flightsw.devices.link import FinFrame, NodeId, NodeState, NodeStatus

__all__ = ["SimDeviceLink"]


class SimDeviceLink(abc.ABC):
    """The gyro (node 2) and fin servos (node 3) on one transport: send their output, receive the FCC's.

    A transport implements the sends, :meth:`receive`, :meth:`_rx_counters`
    and :meth:`shutdown`; a send that fails is counted in ``send_errors``,
    never raised.

    Parameters
    ----------
    clock_ns : callable, optional
        Monotonic time in ns for receive times (default ``time.monotonic_ns``).

    Attributes
    ----------
    send_errors : int
        Sends the transport refused.
    fcc_status : NodeStatus or None
        The FCC's last status (NODE_STATUS of node 1, or its HEARTBEAT).
    fcc_status_rx_ns : int
        When it came.
    fcc_heard_ns : int
        When anything accepted last came from the FCC.
    """

    def __init__(self, clock_ns: Callable[[], int] = time.monotonic_ns) -> None:
        self._clock_ns = clock_ns
        self.send_errors = 0
        self.fcc_status: NodeStatus | None = None
        self.fcc_status_rx_ns = 0
        self.fcc_heard_ns = 0

    #: Real time: whether the flight software sends commands before it has a sample. CAN: yes
    #: (its watchdog cycles send FIN_CMD), so the simulator waits for one before its first sample.
    #: A transport that answers only samples (PX4's HIL convention) sets False: the simulator then
    #: streams samples on its own clock from the start (hil.sim.loops, real time).
    commands_before_samples: bool = True

    @abc.abstractmethod
    def send_gyro(self, rate_rad_s: float, seq: int, *, over_range: bool, sensor_fault: bool,
                  t_s: float = 0.0, flip_mask: int = 0) -> bool:
        """Send one gyro sample.

        Parameters
        ----------
        rate_rad_s : float
            The measured pitch rate, rad/s.
        seq : int
            The sample's seq, 0..255.
        over_range, sensor_fault : bool
            The gyro's status; either makes the sample invalid.
        t_s : float, optional
            The sample's simulation time, s (carried where the transport has a time stamp).
        flip_mask : int, optional
            Bits of the frame to flip, as bit errors on the bus would ([faults.gyro]; CAN only).

        Returns
        -------
        bool
            False when the transport refused it (counted).
        """

    @abc.abstractmethod
    def resend_gyro(self) -> bool:
        """Send the last gyro sample again, unchanged (the lockstep handshake).

        Returns
        -------
        bool
            False when the transport refused it (counted).
        """

    @abc.abstractmethod
    def send_fin_pos(self, positions_rad: Sequence[float], seq: int) -> bool:
        """Send the servos' measured positions (FIN_POS), where the transport has them.

        Parameters
        ----------
        positions_rad : sequence of 4 float
            fin1..fin4 positions, rad.
        seq : int
            seq of the last FIN_CMD applied.

        Returns
        -------
        bool
            False when the transport refused it (counted).
        """

    @abc.abstractmethod
    def send_status(self, node: NodeId, uptime_s: int, state: NodeState) -> bool:
        """Send a device's status (NODE_STATUS, or what stands for it).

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
            False when the transport refused it (counted).
        """

    @abc.abstractmethod
    def receive(self, timeout_s: float) -> tuple[FinFrame | None, int]:
        """Take in one unit of input from the FCC within ``timeout_s``.

        A fin command is returned; the FCC's status is kept in `fcc_status`;
        bad input is counted. Either updates `fcc_heard_ns`.

        Parameters
        ----------
        timeout_s : float
            Longest wait, s; 0 reads only what is queued.

        Returns
        -------
        (FinFrame or None, rx_ns) : tuple
            The fin command and its receive time; ``(None, rx_ns)`` for input
            that was no command, ``(None, 0)`` when nothing came in time.
        """

    @abc.abstractmethod
    def _rx_counters(self) -> dict[str, int]:
        """The receive side's counters (accepted, each rejection kind, ...)."""

    @abc.abstractmethod
    def shutdown(self) -> None:
        """Release the bus or socket."""

    def counters(self) -> dict[str, int]:
        """The receive counters and ``send_errors``.

        Returns
        -------
        dict of str to int
            A new dict.
        """
        out = self._rx_counters()
        out["send_errors"] = self.send_errors
        return out

    def realtime_seq_offset(self) -> int:
        """The seq real time's sample 0 goes out with.

        Returns
        -------
        int
            0 here: answers are matched by what the transport carries. A
            transport whose answers echo the seq overrides this (CAN: past the
            last FIN_CMD heard, so a command from before the start does not
            pass for the answer to sample 0).
        """
        return 0
