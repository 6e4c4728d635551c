"""The device link: the one interface between the flight software and its devices.

:class:`DeviceLink` is the contract every transport implements (CAN frames,
MAVLink HIL). Modelled on python-can's ``BusABC``, whose public ``recv`` owns
the timeout loop and calls each interface's ``_recv_internal``: here the
public receive methods (:meth:`DeviceLink.poll`,
:meth:`DeviceLink.wait_for_sample`, :meth:`DeviceLink.take_sample`) are
written once, and a transport supplies its read primitive
(:meth:`DeviceLink._receive`) and its write primitives.

Also here: the typed values every transport produces (a gyro sample, the
fins' positions, a node's status) and the ICD's node numbers and states. The
CAN codec and the MAVLink HIL link both build these; neither depends on the
other.
"""

from __future__ import annotations

import abc
import time
from collections.abc import Callable, Sequence
from enum import IntEnum
from typing import ClassVar, NamedTuple

__all__ = ["DeviceLink", "NodeId", "NodeState", "GyroSample", "FinFrame", "NodeStatus"]


class NodeId(IntEnum):
    """Node numbers of icd.md."""

    FCC = 1
    GYRO = 2
    FIN_SERVOS = 3


class NodeState(IntEnum):
    """NODE_STATUS.state values of icd.md."""

    BOOT = 0
    OPERATIONAL = 1
    DEGRADED = 2
    FAULT = 3


class GyroSample(NamedTuple):
    """One gyro sample (a GYRO_PITCH_RATE frame, or a HIL_SENSOR)."""

    pitch_rate_rad_s: float
    seq: int
    valid: bool
    sensor_fault: bool
    over_range: bool


class FinFrame(NamedTuple):
    """Four fin values and their seq: a FIN_CMD or FIN_POS frame; fins in DBC order fin1..fin4."""

    fins_rad: tuple[float, float, float, float]
    seq: int


class NodeStatus(NamedTuple):
    """One NODE_STATUS frame (or what the HIL link makes of a HEARTBEAT)."""

    node: NodeId | int      # a NodeId when decoded; the HIL link fills in plain ints
    uptime_s: int
    state: NodeState | int  # likewise
    seq: int


class DeviceLink(abc.ABC):
    """The flight computer's side of its devices over one transport.

    Holds the newest accepted gyro sample, the fins' newest measured position
    and the last status of each device; sends fin commands and the FCC's own
    status. The receive loops are written here once; a transport implements:

    - :meth:`_receive` (read one unit of input: a frame, a datagram);
    - :meth:`send_fin_cmd`, :meth:`send_fcc_status` (write);
    - :meth:`counters`, :meth:`close`;

    and sets the class attributes `kind`, `rejection_kinds`,
    `provides_fin_position` and (class or instance) `fin_quantum_rad`.

    Two ways to get samples, one per clock source: `wait_for_sample` blocks
    until a new accepted sample arrives (the gyro clock's trigger); `poll`
    reads whatever is queued without blocking (wall clock: the cycle takes
    the newest sample). Either way `take_sample` hands the cycle the newest
    sample once.

    Parameters
    ----------
    clock_ns : callable, optional
        Monotonic time in ns for the receive deadline and the arrival times
        of fin positions and node status (default ``time.monotonic_ns``).

    Attributes
    ----------
    sample : GyroSample or None
        Newest accepted gyro sample (None before the first).
    sample_timestamp_s : float
        Its arrival, CLOCK_REALTIME seconds (the frame's kernel receive time
        where the transport has one).
    sample_time_usec : int
        Its own time stamp where the transport carries one (HIL_SENSOR's
        ``time_usec``, µs); 0 where the sample carries only its seq (CAN).
    taken_time_usec : int
        ``sample_time_usec`` of the sample `take_sample` last handed out:
        what a command computed from it answers.
    fin_position : FinFrame or None
        Newest measured fin positions (FIN_POS); None where the transport has
        none.
    fin_position_rx_ns : int
        When it arrived, ``clock_ns`` time (0 before the first).
    node_status : dict
        ``{node number: (NodeStatus, rx_ns)}``, the last status of each device.
    """

    #: Name of the link in the health texts ("CAN", "HIL").
    kind: ClassVar[str]
    #: The counters that are rejected input (the others are noted, not rejections).
    rejection_kinds: ClassVar[tuple[str, ...]]
    #: Whether the devices report measured fin positions (FIN_POS) on this transport.
    provides_fin_position: ClassVar[bool]
    #: Resolution of a fin command on the wire, rad (0: sent as computed).
    fin_quantum_rad: float

    def __init__(self, clock_ns: Callable[[], int] = time.monotonic_ns) -> None:
        self._clock_ns = clock_ns
        self.sample: GyroSample | None = None
        self.sample_timestamp_s = 0.0
        self.sample_time_usec = 0
        self.taken_time_usec = 0
        # True from a new accepted sample until take_sample hands it out; set by _receive.
        self._fresh = False
        self.fin_position: FinFrame | None = None
        self.fin_position_rx_ns = 0
        self.node_status: dict[int, tuple[NodeStatus, int]] = {}

    # -- what a transport implements ---------------------------------------------
    @abc.abstractmethod
    def _receive(self, timeout_s: float) -> bool:
        """Wait up to ``timeout_s`` for one unit of input (a frame, a datagram) and take it in.

        A new accepted gyro sample sets `sample`, `sample_timestamp_s`,
        `sample_time_usec` (where the transport has one) and ``_fresh =
        True``; fin positions and node status go to `fin_position`,
        `fin_position_rx_ns` and `node_status`. Bad input is counted (see
        `counters`), never raised. With ``timeout_s == 0`` it must not block.

        Parameters
        ----------
        timeout_s : float
            Longest wait, s; 0 reads only what is already queued.

        Returns
        -------
        bool
            False when nothing came within ``timeout_s``; True otherwise,
            whatever the input was (rejected, not a sample, ...).
        """

    @abc.abstractmethod
    def send_fin_cmd(self, fins_rad: Sequence[float], seq: int) -> bool:
        """Send one fin command; never blocks, never raises for a refusal of the transport.

        Parameters
        ----------
        fins_rad : sequence of 4 float
            fin1..fin4 deflections, rad, within the fin limit.
        seq : int
            seq of the gyro sample the command was computed from.

        Returns
        -------
        bool
            False when it was not sent (counted in ``send_errors``, or no peer yet).
        """

    @abc.abstractmethod
    def send_fcc_status(self, uptime_s: int, state: int) -> bool:
        """Send the FCC's own status (NODE_STATUS of node 1, or what stands for it).

        Parameters
        ----------
        uptime_s : int
            Whole seconds since start.
        state : int
            A `NodeState`.

        Returns
        -------
        bool
            False when it was not sent.
        """

    @abc.abstractmethod
    def counters(self) -> dict[str, int]:
        """A copy of the link's counters.

        Returns
        -------
        dict of str to int
            ``accepted``, each of `rejection_kinds`, ``send_errors`` and the
            transport's notes (sequence gaps, other traffic).
        """

    @abc.abstractmethod
    def close(self) -> None:
        """Release the bus or socket."""

    # -- the receive loops, written once ----------------------------------------
    def poll(self) -> int:
        """Take in everything queued, without blocking.

        Returns
        -------
        int
            Units of input read (frames, datagrams).
        """
        receive = self._receive
        n = 0
        while receive(0.0):
            n += 1
        return n

    def wait_for_sample(self, timeout_s: float) -> bool:
        """Block up to ``timeout_s`` for a new accepted gyro sample (the gyro clock's trigger).

        Input that is no new sample is taken in on the way; once a sample
        came, everything queued behind it is too, so the newest sample wins.

        Parameters
        ----------
        timeout_s : float
            Longest wait, s.

        Returns
        -------
        bool
            True when a sample not yet taken is there (also at once, if one was already).
        """
        if self._fresh:
            return True
        clock_ns = self._clock_ns
        deadline_ns = clock_ns() + int(timeout_s * 1e9)
        receive = self._receive
        while True:
            remaining_s = (deadline_ns - clock_ns()) * 1e-9
            if not receive(remaining_s if remaining_s > 0.0 else 0.0):
                return False
            if self._fresh:
                self.poll()
                return True

    def take_sample(self) -> tuple[GyroSample | None, float]:
        """The newest accepted sample, once.

        Returns
        -------
        (sample, timestamp_s) : tuple
            The sample and its arrival (`sample_timestamp_s`) if it was not
            taken yet, else ``(None, 0.0)``.
        """
        if not self._fresh:
            return None, 0.0
        self._fresh = False
        self.taken_time_usec = self.sample_time_usec
        return self.sample, self.sample_timestamp_s
