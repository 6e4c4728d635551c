"""Rule 6 of the gyro stream (ICD revision 3a): the stream judged as a whole, not frame by frame.

The per-frame rules of :mod:`flightsw.devices.e2e` judge each frame against
the last accepted one; a node that sends the gyro's next counter with a
plausible rate passes them all, however fast it sends. One gyro sends one
frame a sample period: :class:`RateCheck` is a token bucket over the
stream's own time that holds a sample come before its period and refuses a
stream that carries more well-formed frames than one gyro makes
(docs/icd-revision-3.md, rule 6). Pure arithmetic: the caller passes the
receive times and what it knows of the other clocks (a lockstep simulator's
FIN_POS, the flight software's own cycles); nothing here reads a clock.
"""

from __future__ import annotations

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
    cycle_clock : bool, optional
        The control cycles are the flight software's own timer (the wall
        clock's, not released by samples): each :meth:`tick` is one period
        too, a clock no node on the bus can speed up (as the bus-health
        judge's bus time).

    Attributes
    ----------
    over_rate : bool
        The stream is judged to carry frames of another node.
    credit : float
        Frames the stream may still send now (negative: ahead of time).
    """

    __slots__ = ("jitter", "max_burst", "clean_periods", "sample_time_s", "over_rate", "credit", "_cap",
                 "_clean_for", "_rate_hz", "_mark_s", "_mark_fin_ns", "_mark_usec", "_fin_run",
                 "cycle_clock", "_ticks")

    def __init__(self, jitter: float, max_burst: float, clean_periods: float, sample_time_s: float,
                 cycle_clock: bool = False) -> None:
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
        self.cycle_clock = cycle_clock
        self._ticks = 0        # control cycles since the last mark (cycle_clock)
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

    def tick(self) -> None:
        """One control cycle of the flight software's own timer passed (``cycle_clock``)."""
        self._ticks += 1

    def _wall(self, now_s: float) -> float:
        """Periods since the last mark by the receive clock (or the own cycles, if more); moves it."""
        mark = self._mark_s
        periods = (now_s - mark) * self._rate_hz if mark else 1.0
        self._mark_s = now_s
        ticks = self._ticks
        if ticks:
            self._ticks = 0
            if ticks > periods:
                periods = float(ticks)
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
