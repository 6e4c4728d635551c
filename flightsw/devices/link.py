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
import logging
import time
from collections.abc import Callable, Sequence
from enum import IntEnum
from typing import ClassVar, NamedTuple, Protocol, runtime_checkable

from flightsw.base.events import EventReporter, Occurrence
from flightsw.devices import events, stream_rate
from flightsw.devices.bus_health import BusHealth, BusObservation
from flightsw.devices.e2e import CycleStatus, SampleCheck, StreamState, StreamStateMachine, StuckCheck
from flightsw.devices.stream_rate import RateCheck

__all__ = ["DeviceLink", "BusObserved", "NodeId", "NodeState", "GyroSample", "FinFrame", "NodeStatus",
           "STREAM_REJECTION_KINDS", "STREAM_NOTES"]

# take_sample's per-cycle compares, as plain ints
_OK, _ERROR, _NO_NEW_DATA = int(CycleStatus.OK), int(CycleStatus.ERROR), int(CycleStatus.NO_NEW_DATA)
_VALID = int(StreamState.VALID)
_EARLY, _OVER_RATE = stream_rate.EARLY, stream_rate.OVER_RATE

#: Rejections of the gyro stream's rules (e2e.SampleCheck, insertion, e2e.StuckCheck), beside a
#: transport's own.
STREAM_REJECTION_KINDS = ("wrong_sequence", "implausible", "insertion", "stuck", "over_rate")
#: Notes of the stream rules: samples not handed out, entries into INVALID, samples held until due
#: (stream_rate.RateCheck's EARLY), entries into the over-rate verdict.
STREAM_NOTES = ("withheld", "stream_invalid", "held", "over_rate_verdicts")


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
    #: The bus-health judge (`flightsw.devices.bus_health.BusHealth`) the health group feeds;
    #: None where the transport has no bus to judge (set by the topology on a CAN link).
    bus_health: BusHealth | None = None
    #: Tells the link's events (`flightsw.devices.events`: the gyro stream's states, send
    #: failures); the topology gives it the flight process's one reporter.
    reporter: EventReporter

    def __init__(self, clock_ns: Callable[[], int] = time.monotonic_ns) -> None:
        self._clock_ns = clock_ns
        self.reporter = EventReporter(logging.getLogger(type(self).__module__))  # the transport's logger
        self.sample: GyroSample | None = None
        self.sample_timestamp_s = 0.0
        self.sample_time_usec = 0
        self.taken_time_usec = 0
        # True from a new accepted sample until take_sample hands it out; set by _receive.
        self._fresh = False
        self.fin_position: FinFrame | None = None
        self.fin_position_rx_ns = 0
        self.node_status: dict[int, tuple[NodeStatus, int]] = {}
        # End-to-end protection of the gyro stream (protect_gyro_stream); None: off.
        self._check: SampleCheck | None = None
        self._stream: StreamStateMachine | None = None
        self._max_samples_per_cycle = 0
        self._samples_since_take = 0
        #: Rejected frames of the gyro stream, every kind (the transport adds its own).
        self.stream_errors = 0
        self._errors_seen = 0
        self._tainted = False  # the last cycle had a rejected frame of the stream
        # A stuck gyro (e2e.StuckCheck): its frames are well-formed, only their value is not trusted.
        self._stuck_check: StuckCheck | None = None
        self._fin_command: Callable[[], float] | None = None
        self._stuck_sample = False  # the fresh sample's value is stuck
        # (plus a repeat the transport did not catch itself, added to its own stale_counter)
        self._stream_counts = dict.fromkeys(("stale_counter", *STREAM_REJECTION_KINDS, *STREAM_NOTES), 0)
        self._on_stream_state: Callable[[StreamState, str], None] | None = None
        # The stream as a whole (stream_rate.RateCheck, rule 6); None: off.
        self._rate: RateCheck | None = None
        self._held = False  # an accepted sample waits until its period is due
        #: Receive-clock "now" for a held sample, the clock of the frames' timestamps (CLOCK_REALTIME).
        self.realtime_s: Callable[[], float] = time.time

    # -- what a transport implements ---------------------------------------------
    @abc.abstractmethod
    def _receive(self, timeout_s: float) -> bool:
        """Wait up to ``timeout_s`` for one unit of input (a frame, a datagram) and take it in.

        A gyro sample that passed the transport's checks goes to
        `_accept_sample` (the stream's rules, then the newest sample); a
        rejected input of the gyro stream adds 1 to `stream_errors`. Fin
        positions and node status go to `fin_position`,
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
            if self._held and self._release_held():
                self.poll()
            if self._fresh:
                return True
            remaining_s = (deadline_ns - clock_ns()) * 1e-9
            wait_s = remaining_s if remaining_s > 0.0 else 0.0
            if self._held:  # wake when it is due (or at the next frame, a FIN_POS among them)
                rate = self._rate
                assert rate is not None
                due_s = rate.due_in(self.realtime_s())
                if due_s < wait_s:
                    wait_s = due_s if due_s > 0.0 else 0.0
            if not receive(wait_s) and (not self._held or remaining_s <= 0.0):
                return False
            if self._fresh:
                self.poll()

    def take_sample(self) -> tuple[GyroSample | None, float]:
        """The newest accepted sample, once.

        With the gyro stream protected (`protect_gyro_stream`), each call is
        one control cycle's verdict on the stream: a sample from a cycle with
        a rejected frame, or from the cycle after one, is withheld (None), and one from a clean cycle while
        the stream is not VALID is handed out with ``valid=False``: not to be
        used, but its seq still counts. A sample rule 6 holds (it came before its
        period) is handed out only once due; none while the stream is over rate.

        Returns
        -------
        (sample, timestamp_s) : tuple
            The sample and its arrival (`sample_timestamp_s`) if it was not
            taken yet, else ``(None, 0.0)``.
        """
        rate = self._rate
        if rate is not None and rate.cycle_clock:
            rate.tick()
        if self._held:
            self._release_held()
        stream = self._stream
        if stream is not None:
            # One verdict per control cycle for the stream state machine (e2e).
            errors = self.stream_errors
            before = stream.state
            stuck = self._stuck_sample
            self._stuck_sample = False
            frame_error = errors != self._errors_seen
            if frame_error:
                status = _ERROR
                # Each rejected frame beyond the cycle's first is a verdict of its own: where
                # an attack leaves few cycles (a gyro clock released only by its watchdog),
                # one verdict per cycle would hide a flood of bad frames.
                for _ in range(min(errors - self._errors_seen, stream.window_size) - 1):
                    stream.step(_ERROR)
                self._errors_seen = errors
            elif stuck:
                status = _ERROR
            else:
                status = _OK if self._fresh else _NO_NEW_DATA
            self._samples_since_take = 0
            state = stream.step(status)
            if state != before:
                self._stream_state_changed(state)
            tainted = self._tainted
            self._tainted = frame_error
            if self._fresh and (frame_error or tainted):
                # No command, and no flight time, from a cycle with a rejected frame, nor
                # from the cycle after it: a sample that passed every rule may still be
                # another node's, and one that follows a resynchronised counter (a
                # masquerader's second frame) is accepted only in the cycle after.
                self._fresh = False
                self._stream_counts["withheld"] += 1
                return None, 0.0
            if self._fresh and (state != _VALID or stuck):
                # A clean cycle of a stream not (yet, or no longer) trusted: the sample
                # goes out marked invalid, so that the loop does not use its rate but
                # keeps its seq (flight time, the FIN_CMD echo a lockstep simulator waits for).
                # So does a stuck sample: its frame is the gyro's own, only its value is not
                # trusted (an ERROR verdict, but no taint on the next cycle).
                self._fresh = False
                self._stream_counts["withheld"] += 1
                self.taken_time_usec = self.sample_time_usec
                assert self.sample is not None  # _fresh: _accept_sample set it
                return self.sample._replace(valid=False), self.sample_timestamp_s
        if not self._fresh:
            return None, 0.0
        self._fresh = False
        self.taken_time_usec = self.sample_time_usec
        return self.sample, self.sample_timestamp_s

    # -- end-to-end protection of the gyro stream --------------------------------
    def protect_gyro_stream(self, max_counter_delta: int, max_rate_step_rad_s: float, max_samples_per_cycle: int,
                            machine: StreamStateMachine,
                            on_state: Callable[[StreamState, str], None] | None = None,
                            stuck: StuckCheck | None = None,
                            fin_command: Callable[[], float] | None = None,
                            rate: RateCheck | None = None) -> None:
        """Judge the gyro's samples as a stream (docs/icd-revision-3.md); off until called.

        From then on a sample must pass `SampleCheck` (counter delta,
        plausibility) and the insertion rule, and `take_sample` hands a sample
        out only while the stream state machine says VALID and only from a
        cycle in which no frame of the stream was rejected.

        Parameters
        ----------
        max_counter_delta : int
            Largest accepted advance of the sample counter.
        max_rate_step_rad_s : float
            Largest change of the rate per sample period, rad/s.
        max_samples_per_cycle : int
            More accepted samples between two `take_sample` calls are an ``insertion``.
        machine : StreamStateMachine
            The stream's state machine, stepped once per `take_sample` (per control cycle).
        on_state : callable, optional
            ``on_state(state, text)`` at each change of the stream's state, besides its
            declared event (which the link's reporter tells): for a tool or test watching it.
        stuck : StuckCheck, optional
            The stuck-gyro rule; a sample it calls stuck is counted as ``stuck``, makes its
            cycle an ERROR verdict and is handed out with ``valid=False`` (its seq counts).
        fin_command : callable, optional
            ``fin_command()``: the commanded pitch deflection now, rad (needed with ``stuck``).
        rate : RateCheck, optional
            The stream judged as a whole (rule 6): every well-formed frame of the stream takes
            a period's credit; an early sample is held until due, an over-rate stream refused
            (``over_rate``) until a clean window.
        """
        if stuck is not None and fin_command is None:
            raise ValueError("protect_gyro_stream: a stuck check needs fin_command")
        self._stuck_check = stuck
        self._fin_command = fin_command
        self._check = SampleCheck(max_counter_delta, max_rate_step_rad_s)
        self._stream = machine
        self._max_samples_per_cycle = max_samples_per_cycle
        self._on_stream_state = on_state
        self._rate = rate

    @property
    def stream_invalid(self) -> bool:
        """True while the protected gyro stream is INVALID or judged over rate (the loop goes to failsafe)."""
        stream = self._stream
        rate = self._rate
        return stream is not None and (stream.state == StreamState.INVALID or (rate is not None and rate.over_rate))

    @property
    def stream_state(self) -> StreamState | None:
        """The gyro stream's state (None when it is not protected)."""
        return None if self._stream is None else self._stream.state

    def _accept_sample(self, sample: GyroSample, timestamp_s: float, time_usec: int = 0) -> bool:
        """Take a sample the transport's own checks passed; the stream's rules first, when on.

        Parameters
        ----------
        sample : GyroSample
            The decoded sample.
        timestamp_s : float
            Its arrival, CLOCK_REALTIME s.
        time_usec : int
            Its own time stamp where the transport carries one, µs.

        Returns
        -------
        bool
            True when it became the newest sample; False when it was rejected (counted).
        """
        check = self._check
        early = False
        if check is not None:
            rate = self._rate
            if rate is not None:
                was = rate.over_rate
                verdict = rate.frame(rate.since(timestamp_s, self.fin_position_rx_ns, self._clock_ns(), time_usec))
                if rate.over_rate != was:
                    self._over_rate_changed(rate.over_rate)
                if verdict == _OVER_RATE:
                    self._held = False  # a sample held from this stream is not to be used either
                    self._stream_counts["over_rate"] += 1
                    self.stream_errors += 1
                    return False
                early = verdict == _EARLY
            kind = check.check(sample.seq, sample.pitch_rate_rad_s)
            if kind is None and self._samples_since_take >= self._max_samples_per_cycle:
                kind = "insertion"
            if kind is not None:
                self._stream_counts[kind] += 1
                self.stream_errors += 1
                return False
            self._samples_since_take += 1
            stuck = self._stuck_check
            if stuck is not None:
                assert self._fin_command is not None
                is_stuck = stuck.check(sample.pitch_rate_rad_s, self._fin_command())
                if is_stuck:
                    self._stream_counts["stuck"] += 1
                self._stuck_sample = is_stuck
        self.sample = sample
        self.sample_timestamp_s = timestamp_s
        self.sample_time_usec = time_usec
        if early:  # before its period: not used until it is due (wait_for_sample, take_sample)
            self._fresh = False
            self._held = True
            self._stream_counts["held"] += 1
        else:
            self._fresh = True
            self._held = False
        return True

    def _release_held(self) -> bool:
        """Hand out the held sample if its period has come (True: it is fresh now)."""
        rate = self._rate
        assert rate is not None
        if rate.elapse(self.realtime_s()) < 0.0:
            return False
        self._held = False
        self._fresh = True
        return True

    def _over_rate_changed(self, over: bool) -> None:
        """Tell the over-rate verdict's start or end (its declared event)."""
        rate = self._rate
        assert rate is not None
        if over:
            self._stream_counts["over_rate_verdicts"] += 1
            self.reporter.tell(Occurrence(events.STREAM_OVER_RATE, {
                "rate_hz": round(1.0 / rate.sample_time_s, 3), "burst": rate.max_burst, "clean": rate.clean_periods}))
        else:
            self.reporter.tell(Occurrence(events.STREAM_RATE_OK, {
                "clean": rate.clean_periods, "refused": self._stream_counts["over_rate"]}))

    def _add_stream_counters(self, out: dict[str, int]) -> dict[str, int]:
        """Add the stream rules' counters to a transport's (for its `counters`).

        Parameters
        ----------
        out : dict of str to int
            The transport's counters; changed in place.

        Returns
        -------
        dict of str to int
            ``out``, with each of `STREAM_REJECTION_KINDS` and `STREAM_NOTES`
            (``withheld``: samples not handed out; ``stream_invalid``: entries
            into INVALID), and repeats it caught added to ``stale_counter``.
        """
        for kind, count in self._stream_counts.items():
            out[kind] = out.get(kind, 0) + count
        return out

    def _stream_state_changed(self, state: StreamState) -> None:
        """Count an entry into INVALID; tell the change (its declared event, and ``on_state``)."""
        if state == StreamState.INVALID:
            self._stream_counts["stream_invalid"] += 1
        stream = self._stream
        assert stream is not None
        oks, errors, _ = stream.counts()
        rejected = {k: v for k, v in self.counters().items() if k in self.rejection_kinds and v}
        why = ", ".join(f"{k} {v}" for k, v in rejected.items()) or "none"
        change = Occurrence(events.STREAM_STATE_EVENTS[state],
                            {"oks": oks, "errors": errors, "window": stream.window_size, "rejected": why})
        self.reporter.tell(change)
        callback = self._on_stream_state
        if callback is not None:
            callback(state, change.text)


@runtime_checkable
class BusObserved(Protocol):
    """A link over a bus whose health can be judged (`CanDeviceLink`): what `BusHealth` is fed from."""

    def expected_loads_hz(self, sample_time_s: float) -> dict[int, float]:
        """The ICD's load of each identifier at ``sample_time_s``.

        Parameters
        ----------
        sample_time_s : float
            The control period, s.

        Returns
        -------
        dict of int to float
            Frames per second by identifier.
        """

    def id_names(self) -> dict[int, str]:
        """The identifiers' names, for the health texts.

        Returns
        -------
        dict of int to str
            Name by identifier.
        """

    def bus_observation(self) -> BusObservation:
        """What the bus did since the last call (counts, loads, the controller's state).

        Returns
        -------
        BusObservation
            One observation for the judge.
        """
