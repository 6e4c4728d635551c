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

