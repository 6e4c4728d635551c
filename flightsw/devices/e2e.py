"""End-to-end protection of a periodic stream: the counter rule and the stream state machine.

After AUTOSAR's E2E library (profiles 1 and 2 on CAN, and its state machine
E2E_SM), for the ICD's alive-counter frames. Two parts, both pure:

- :func:`check_counter` judges one frame's 8-bit alive counter against the
  last accepted one: advanced by 1 (``OK``), by 2 up to ``max_delta`` (``OK_SOME_LOST``),
  not at all (``REPEATED``), or by more, which includes every counter "from the
  past" in modulo-256 arithmetic (``WRONG_SEQUENCE``).
- :class:`StreamStateMachine` turns one result per receive cycle (``OK``,
  ``ERROR``, ``NO_NEW_DATA``) into the stream's state ``NODATA``, ``INIT``,
  ``VALID`` or ``INVALID`` from the counts of good and bad cycles in a sliding
  window. The consumer uses the stream's data only while it is ``VALID``.

Transitions (evaluated once per cycle, after the cycle's result enters the window):

============  ==========================================================  ==========
from          condition                                                   to
============  ==========================================================  ==========
NODATA        a cycle that is neither NO_NEW_DATA nor ERROR               INIT
INIT          errors <= max_error_init and oks >= min_ok_init             VALID
INIT          errors > max_error_init                                     INVALID
VALID         errors > max_error_valid or oks < min_ok_valid              INVALID
INVALID       errors <= max_error_invalid and oks >= min_ok_invalid       VALID
any           a whole window of NO_NEW_DATA (the stream is gone)          NODATA
============  ==========================================================  ==========

"oks" and "errors" are the OK and ERROR cycles among the last ``window_size``.
Leaving INVALID thus needs a clean window, not one good frame. Unlike AUTOSAR,
the last rule returns a silent stream to NODATA, so that a stream that stops
is told apart from one that is corrupt; the flight software's mode machine
handles a silent gyro on its own (``[modes].missed_cycles_to_failsafe``).

References
----------
AUTOSAR, "Specification of SW-C End-to-End Communication Protection Library"
(E2E_P01/P02 counter check, E2E_SM state machine), R4.x.
"""

from __future__ import annotations

from enum import IntEnum


class CounterCheck(IntEnum):
    """What one frame's alive counter says, against the last accepted counter."""

    INITIAL = 0          # no counter accepted yet: nothing to compare with
    OK = 1               # advanced by 1
    OK_SOME_LOST = 2     # advanced by 2 .. max_delta: frames were lost
    REPEATED = 3         # did not advance: a repeated (replayed, stuck or inserted) frame
    WRONG_SEQUENCE = 4   # jumped by more than max_delta, or went back


def check_counter(last_seq: int | None, seq: int, max_delta: int) -> CounterCheck:
    """Judge an 8-bit alive counter.

    Parameters
    ----------
    last_seq : int or None
        Counter of the last accepted frame of the stream; None before the first.
    seq : int
        This frame's counter, 0..255.
    max_delta : int
        Largest advance accepted as "frames lost" (1..255); a bigger one is a
        wrong sequence.

    Returns
    -------
    CounterCheck
        The verdict. A counter one behind the last (delta 255) is a counter
        from the past, ``WRONG_SEQUENCE`` unless ``max_delta`` is 255.
    """
    if last_seq is None:
        return CounterCheck.INITIAL
    delta = (seq - last_seq) & 0xFF
    if delta == 1:
        return CounterCheck.OK
    if delta == 0:
        return CounterCheck.REPEATED
    if delta <= max_delta:
        return CounterCheck.OK_SOME_LOST
    return CounterCheck.WRONG_SEQUENCE


class CycleStatus(IntEnum):
    """One receive cycle's verdict on a stream, the state machine's input."""

    OK = 0           # new data, every frame of the cycle passed every check
    ERROR = 1        # at least one frame of the stream was rejected in this cycle
    NO_NEW_DATA = 2  # nothing arrived


class StreamState(IntEnum):
    """E2E_SM's states of a stream."""

    NODATA = 0   # nothing received yet, or nothing for a whole window
    INIT = 1     # receiving, not enough good cycles yet to trust it
    VALID = 2    # trusted: its data may be used
    INVALID = 3  # too many errors, or too few good cycles: its data must not be used


_OK, _ERROR = int(CycleStatus.OK), int(CycleStatus.ERROR)
_NODATA, _INIT, _VALID, _INVALID = (int(s) for s in StreamState)


class StreamStateMachine:
    """The stream state machine of the module docstring; one instance per stream.

    Parameters
    ----------
    window_size : int
        Cycles the counts are taken over (1..255).
    min_ok_init, max_error_init : int
        INIT -> VALID needs at least ``min_ok_init`` OK cycles and at most
        ``max_error_init`` ERROR cycles in the window; more errors -> INVALID.
    min_ok_valid, max_error_valid : int
        VALID stays VALID while at least ``min_ok_valid`` OK and at most
        ``max_error_valid`` ERROR cycles are in the window.
    min_ok_invalid, max_error_invalid : int
        INVALID -> VALID needs at least ``min_ok_invalid`` OK and at most
        ``max_error_invalid`` ERROR cycles in the window: a clean window.

    Attributes
    ----------
    state : StreamState
        The state after the last :meth:`step`.
    transitions : int
        How many times the state changed.
    """

    __slots__ = ("window_size", "min_ok_init", "max_error_init", "min_ok_valid", "max_error_valid",
                 "min_ok_invalid", "max_error_invalid", "state", "transitions",
                 "_window", "_next", "_oks", "_errors", "_silent")

    def __init__(self, window_size: int, min_ok_init: int, max_error_init: int, min_ok_valid: int,
                 max_error_valid: int, min_ok_invalid: int, max_error_invalid: int) -> None:
        if not 1 <= window_size <= 255:
            raise ValueError(f"window_size = {window_size!r} must be 1..255")
        for name, value in (("min_ok_init", min_ok_init), ("min_ok_valid", min_ok_valid),
                            ("min_ok_invalid", min_ok_invalid), ("max_error_init", max_error_init),
                            ("max_error_valid", max_error_valid), ("max_error_invalid", max_error_invalid)):
            if not 0 <= value <= window_size:
                raise ValueError(f"{name} = {value!r} must be 0..window_size ({window_size})")
        if min_ok_init < 1 or min_ok_invalid < 1:
            raise ValueError("min_ok_init and min_ok_invalid must be >= 1: VALID needs good data")
        self.window_size = window_size
        self.min_ok_init, self.max_error_init = min_ok_init, max_error_init
        self.min_ok_valid, self.max_error_valid = min_ok_valid, max_error_valid
        self.min_ok_invalid, self.max_error_invalid = min_ok_invalid, max_error_invalid
        self.state = StreamState.NODATA
        self.transitions = 0
        self._window: list[int] = [CycleStatus.NO_NEW_DATA] * window_size
        self._next = 0
        self._oks = 0
        self._errors = 0
        self._silent = window_size  # NO_NEW_DATA cycles in the window

    def reset(self) -> None:
        """Back to NODATA with an empty window (as after boot)."""
        self._window = [CycleStatus.NO_NEW_DATA] * self.window_size
        self._next = 0
        self._oks = self._errors = 0
        self._silent = self.window_size
        self.state = StreamState.NODATA

    def step(self, status: CycleStatus | int) -> StreamState:
        """Take one cycle's result and return the stream's new state.

        Parameters
        ----------
        status : CycleStatus
            This cycle's verdict on the stream.

        Returns
        -------
        StreamState
            The state after this cycle (also in `state`).
        """
        # Once per control cycle: plain int compares (the enums are IntEnums), no allocation.
        window = self._window
        i = self._next
        old = window[i]
        if old != status:
            if old == _OK:
                self._oks -= 1
            elif old == _ERROR:
                self._errors -= 1
            else:
                self._silent -= 1
            if status == _OK:
                self._oks += 1
            elif status == _ERROR:
                self._errors += 1
            else:
                self._silent += 1
            window[i] = status
        self._next = i + 1 if i + 1 < self.window_size else 0
        state = self.state
        new: int = state
        oks, errors = self._oks, self._errors
        if self._silent == self.window_size:
            new = _NODATA
        elif state == _NODATA:
            if status == _OK:
                new = _INIT
        if new == _INIT:
            if errors > self.max_error_init:
                new = _INVALID
            elif oks >= self.min_ok_init:
                new = _VALID
        elif new == _VALID:
            if errors > self.max_error_valid or oks < self.min_ok_valid:
                new = _INVALID
        elif new == _INVALID:
            if errors <= self.max_error_invalid and oks >= self.min_ok_invalid:
                new = _VALID
        if new != state:
            self.state = StreamState(new)
            self.transitions += 1
        return self.state

    def counts(self) -> tuple[int, int, int]:
        """The window's counts.

        Returns
        -------
        tuple of int
            (OK cycles, ERROR cycles, NO_NEW_DATA cycles) among the last ``window_size``.
        """
        return self._oks, self._errors, self._silent


class SampleCheck:
    """The per-sample rules of a protected gyro stream: the counter's maximum delta and plausibility.

    Judges an accepted-so-far sample (its frame passed length, CRC and range)
    against the last sample this check accepted:

    - counter not advanced: ``stale_counter``; advanced by more than
      ``max_counter_delta`` or gone back: ``wrong_sequence``, after which the
      frame's counter and rate become the reference (resynchronisation: a long
      genuine gap costs one frame);
    - rate further from the reference's than ``max_rate_step_rad_s`` times the
      sample periods between them (or not a number): ``implausible``; the
      reference stays.

    Parameters
    ----------
    max_counter_delta : int
        Largest accepted advance of the 8-bit counter, 1..255.
    max_rate_step_rad_s : float
        Largest change of the rate per sample period, rad/s.

    Attributes
    ----------
    ref_seq : int or None
        Counter of the reference sample.
    ref_rate_rad_s : float
        Its rate.
    """

    __slots__ = ("max_counter_delta", "max_rate_step_rad_s", "ref_seq", "ref_rate_rad_s")

    def __init__(self, max_counter_delta: int, max_rate_step_rad_s: float) -> None:
        if not 1 <= max_counter_delta <= 255:
            raise ValueError(f"max_counter_delta = {max_counter_delta!r} must be 1..255")
        if not max_rate_step_rad_s > 0.0:
            raise ValueError(f"max_rate_step_rad_s = {max_rate_step_rad_s!r} must be > 0")
        self.max_counter_delta = max_counter_delta
        self.max_rate_step_rad_s = max_rate_step_rad_s
        self.ref_seq: int | None = None
        self.ref_rate_rad_s = 0.0

    def check(self, seq: int, rate_rad_s: float) -> str | None:
        """Judge one sample; None when it is accepted (and becomes the reference).

        Parameters
        ----------
        seq : int
            Its 8-bit counter.
        rate_rad_s : float
            Its pitch rate.

        Returns
        -------
        str or None
            The rejection kind (``stale_counter``, ``wrong_sequence``,
            ``implausible``), or None.
        """
        ref = self.ref_seq
        if rate_rad_s != rate_rad_s:  # NaN: never a reference
            return "implausible"
        if ref is None:
            self.ref_seq, self.ref_rate_rad_s = seq, rate_rad_s
            return None
        delta = (seq - ref) & 0xFF
        if delta == 0:
            return "stale_counter"
        if delta > self.max_counter_delta:
            self.ref_seq, self.ref_rate_rad_s = seq, rate_rad_s
            return "wrong_sequence"
        if not abs(rate_rad_s - self.ref_rate_rad_s) <= self.max_rate_step_rad_s * delta:
            return "implausible"
        self.ref_seq, self.ref_rate_rad_s = seq, rate_rad_s
        return None


class StuckCheck:
    """A stuck gyro: its value does not change although the fins moved (a frozen sensor, counter still right).

    A frozen sensor behind a healthy bus interface sends well-formed frames
    whose counter advances and whose CRC is right; only its value stops
    changing. An unchanged value alone is no fault: a noiseless vehicle at
    rest (the lockstep simulator's nominal runs) reads the very same
    1e-6 rad/s quantum for hundreds of samples, and so may a coarse real gyro.
    What a real gyro cannot do is keep its value while the vehicle is made to
    move: a change of the commanded fins reaches the body rate through the
    servo (Eq. 11, G_a), the airframe and the gyro within a few samples, and
    a small fin motion changes the rate by far more than one quantum (the
    nominal run: the 0.028 rad fin step at 1.0 s moves the gyro's output three
    samples later; 5e-4 rad of pitch deflection moves the rate by hundreds of
    quanta). So the rule is:

        the value has been identical (to the bit) since some sample s, the
        commanded pitch deflection has moved by more than ``min_motion_rad``
        from the command in force when sample s came, and ``min_samples``
        more samples have come with the same value since it did.

    It cannot false-alarm on a vehicle at rest (no fin motion) nor on a gyro
    with noise (no two values alike); a gyro stuck while nothing moves is not
    told (nothing could tell it). Once it has fired it holds (every further
    sample with the same value is stuck) until the value changes; that first
    new value is accepted.

    The commanded pitch deflection is read from ``command_rad()`` at each
    sample: the command of the cycle before it. A model-based residual (the
    rate the linear model predicts from the fins against the gyro's) was the
    other choice; it needs the model's error bound over the dispersed
    airframes, gusts and the nonlinear model to stay quiet, where this rule
    needs only the physics' sign: motion in, change out.

    Parameters
    ----------
    min_samples : int
        Samples with the same value after the fins moved before it fires.
    min_motion_rad : float
        How far the commanded pitch deflection must move, rad.

    Attributes
    ----------
    stuck : bool
        Fired, and the value has not changed since.
    References
    ----------
    I. Škrjanc, "A Decomposed-model Predictive Functional Control Approach to
    Air-vehicle Pitch-angle Control", J. Intell. Robot. Syst. (2006), Eq. 11.
    """

    __slots__ = ("min_samples", "min_motion_rad", "stuck", "_value", "_count", "_ref_command", "_moved_at")

    def __init__(self, min_samples: int, min_motion_rad: float) -> None:
        if min_samples < 1:
            raise ValueError(f"min_samples = {min_samples!r} must be >= 1")
        if not min_motion_rad > 0.0:
            raise ValueError(f"min_motion_rad = {min_motion_rad!r} must be > 0")
        self.min_samples = min_samples
        self.min_motion_rad = min_motion_rad
        self.stuck = False
        self._value: float | None = None
        self._count = 0              # samples with the present value
        self._ref_command = 0.0      # the command when the present value first came
        self._moved_at = -1          # _count when the command had moved (-1: not yet)

    def check(self, rate_rad_s: float, command_rad: float) -> bool:
        """Judge one accepted sample; True when it is stuck.

        Parameters
        ----------
        rate_rad_s : float
            Its pitch rate, as decoded (identical raw values give identical floats).
        command_rad : float
            The commanded pitch deflection when it came (the last cycle's).

        Returns
        -------
        bool
            True: the value is stuck (reject it).
        """
        if rate_rad_s != self._value:
            self._value = rate_rad_s
            self._count = 1
            self._ref_command = command_rad
            self._moved_at = -1
            self.stuck = False
            return False
        self._count += 1
        if self.stuck:
            return True
        if self._moved_at < 0:
            if abs(command_rad - self._ref_command) > self.min_motion_rad:
                self._moved_at = self._count
            return False
        if self._count - self._moved_at >= self.min_samples:
            self.stuck = True
            return True
        return False


#: :meth:`RateCheck.frame`'s verdicts, as plain ints.
ON_TIME, EARLY, OVER_RATE = 0, 1, 2
#: RateCheck: a FIN_POS read at most this long before a gyro frame leads it (a lockstep simulator's step), ns.
FIN_LEAD_NS = 1_000_000
#: RateCheck: gyro frames in a row, each led by its own FIN_POS, before FIN_POS tells the time.
FIN_CLOCK_RUN = 20


class RateCheck:
    """The stream judged as a whole: no more well-formed frames than the gyro produces (rule 6).

    A token bucket over the stream's own time: each elapsed sample period
    gives one frame of credit (at most ``1 + jitter`` held over, so that a
    late frame does not make the next, on-time one early, and silence earns
    no burst), each well-formed frame of the stream (accepted or not, any
    node's) takes one. A frame that finds no whole credit came before the
    gyro's next sample was due: ``EARLY`` (it waits until due, it is not
    used before). A frame a whole period (less the jitter) after the last
    one is on schedule and pays what the stream owed, so that the late
    frames of a stalled sender, which come out together, do not leave the
    stream in debt for ever. More than ``max_burst`` frames ahead of the periods is a
    stream that delivers more frames than one gyro can: ``OVER_RATE``, from
    then on every frame is refused until ``clean_periods`` periods pass with
    no frame more than half a period early (a clean window; each frame's
    debt is forgiven, so that a clean stream is judged afresh). The caller measures the elapsed
    periods (the receive clock, and where the simulator owns time, its own
    periodic frames); nothing here reads a clock.

    Parameters
    ----------
    jitter : float
        The receive jitter, in sample periods (>= 0): how late a frame may
        be without making the next one early.
    max_burst : float
        Frames ahead of the elapsed periods tolerated (late frames that come
        out together), > 0.
    clean_periods : float
        Periods without a frame a whole period ahead that end ``OVER_RATE``.
    sample_time_s : float
        T_s, the gyro's sample period, s.

    Attributes
    ----------
    over_rate : bool
        The stream is judged to carry frames of another node.
    credit : float
        Frames the stream may still send now (negative: ahead of time).
    """

    __slots__ = ("jitter", "max_burst", "clean_periods", "sample_time_s", "over_rate", "credit", "_cap",
                 "_clean_for", "_rate_hz", "_mark_s", "_mark_fin_ns", "_mark_usec", "_fin_run")

    def __init__(self, jitter: float, max_burst: float, clean_periods: float, sample_time_s: float) -> None:
        if not jitter >= 0.0:
            raise ValueError(f"jitter = {jitter!r} must be >= 0")
        if not max_burst > 0.0:
            raise ValueError(f"max_burst = {max_burst!r} must be > 0")
        if not clean_periods > 0.0:
            raise ValueError(f"clean_periods = {clean_periods!r} must be > 0")
        if not sample_time_s > 0.0:
            raise ValueError(f"sample_time_s = {sample_time_s!r} must be > 0")
        self.jitter = jitter
        self.sample_time_s = sample_time_s
        self._rate_hz = 1.0 / sample_time_s
        self._mark_s = 0.0     # receive time of the last frame (or release check), s
        self._mark_fin_ns = 0  # the last FIN_POS's arrival then
        self._mark_usec = 0    # the frame's own time stamp then (where the transport has one)
        self._fin_run = 0      # gyro frames in a row led by a FIN_POS of their own
        self.max_burst = max_burst
        self.clean_periods = clean_periods
        self._cap = 1.0 + jitter
        self.over_rate = False
        self.credit = 1.0  # the first frame is on time
        self._clean_for = 0.0

    def since(self, now_s: float, fin_pos_rx_ns: int, now_ns: int, time_usec: int) -> float:
        """Sample periods elapsed since the last frame of the stream, by its clocks; moves the marks.

        The receive time elapsed (``now_s``, the clock of the frames'
        timestamps), or one period where a lockstep simulator owns time: it
        sends each step's FIN_POS just before that step's gyro frame, 17-65
        times faster than real time, and only after the flight software
        answered the step before. Once `FIN_CLOCK_RUN` gyro frames in a row
        each came within `FIN_LEAD_NS` after a FIN_POS of their own, a frame
        so led counts one period; one frame without breaks the run (a real-time
        simulator and a vehicle send FIN_POS after the gyro's frame, and a
        node's extra frames have no FIN_POS of their own), and the wall clock
        alone counts again. A transport's own time stamp (``time_usec``) counts
        where it is larger.

        Parameters
        ----------
        now_s : float
            The frame's receive time, s.
        fin_pos_rx_ns : int
            When the newest FIN_POS was read (``now_ns``'s clock), 0: none yet.
        now_ns : int
            Now, the clock of ``fin_pos_rx_ns``.
        time_usec : int
            The frame's own time stamp, µs; 0 where the transport has none.

        Returns
        -------
        float
            Elapsed periods, >= 0 (one for the very first frame).
        """
        periods = self._wall(now_s)
        if fin_pos_rx_ns != self._mark_fin_ns and now_ns - fin_pos_rx_ns <= FIN_LEAD_NS:
            self._mark_fin_ns = fin_pos_rx_ns
            if self._fin_run < FIN_CLOCK_RUN:
                self._fin_run += 1
            elif periods < 1.0:
                periods = 1.0
        else:
            self._fin_run = 0
        if time_usec:
            if self._mark_usec:
                own = (time_usec - self._mark_usec) * 1e-6 * self._rate_hz
                if own > periods:
                    periods = own
            self._mark_usec = time_usec
        return periods

    def _wall(self, now_s: float) -> float:
        """Receive-clock periods since the last mark; moves it."""
        mark = self._mark_s
        periods = (now_s - mark) * self._rate_hz if mark else 1.0
        self._mark_s = now_s
        return periods if periods > 0.0 else 0.0

    def due_in(self, now_s: float) -> float:
        """Seconds until a held frame is due by the receive clock (<= 0: due now).

        Parameters
        ----------
        now_s : float
            Now, the clock of the frames' timestamps.

        Returns
        -------
        float
            Time left, s.
        """
        return (self._mark_s - now_s) - self.credit * self.sample_time_s

    def elapse(self, now_s: float) -> float:
        """Let the receive clock run to ``now_s`` without a frame (a held frame's release check).

        Parameters
        ----------
        now_s : float
            Now, the clock of the frames' timestamps.

        Returns
        -------
        float
            The credit now (>= 0: a held frame is due).
        """
        periods = self._wall(now_s)
        c = self.credit + periods
        self.credit = c if c < self._cap else self._cap
        self._clean_for += periods
        return self.credit

    def frame(self, periods: float) -> int:
        """Judge one well-formed frame of the stream.

        Parameters
        ----------
        periods : float
            Sample periods elapsed since the last call or frame, >= 0.

        Returns
        -------
        int
            ``ON_TIME``, ``EARLY`` (before its period: hold it until due) or
            ``OVER_RATE`` (refuse it).
        """
        # Per frame: plain float arithmetic, no allocation.
        c = self.credit
        if c < 0.0 and periods >= 1.0 - self.jitter:
            c = 0.0  # a whole period (within the jitter) after the last frame: on schedule, debts paid
        c += periods
        if c > self._cap:
            c = self._cap
        c -= 1.0
        if self.over_rate:
            self._clean_for += periods
            if c < -0.5:  # more than half a period early (debts forgiven): still too many frames
                self._clean_for = 0.0
            self.credit = c if c > 0.0 else 0.0
            if self._clean_for >= self.clean_periods:
                self.over_rate = False
                return ON_TIME if c >= 0.0 else EARLY
            return OVER_RATE
        if -c > self.max_burst:
            self.over_rate = True
            self._clean_for = 0.0
            self.credit = 0.0
            return OVER_RATE
        self.credit = c
        return ON_TIME if c >= 0.0 else EARLY
