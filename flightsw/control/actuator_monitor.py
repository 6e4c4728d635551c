"""The actuator monitor: does each fin follow its commands? FIN_POS against a model of the servos.

The fin servos report their measured positions in FIN_POS (100 Hz, with the
seq of the last FIN_CMD applied). A fin that is stuck or too slow still gets
its commands, and neutral fins would not free a stuck one, so the flight
software keeps flying and says so: the monitor compares each fin's measured
position with what the servo model G_a (paper Eq. 11, the ``[actuator]`` table
of the airframe config, discretised with a zero-order hold at T_s) makes of
the commands sent, and reports a fin whose residual stays above a tolerance,
and FIN_POS that stops coming.

The residual of fin i at cycle k is the distance of its measured position
from the interval spanned by the model's outputs for the commands delayed by
0 .. ``max_delay_periods`` sample periods: the position FIN_POS reports at
t_k reflects commands that reached the servo after a delay the monitor does
not know exactly (lockstep simulation: T_d = 15 ms in the plant; real time:
the bus latency, and FIN_POS may be seen one cycle late). On the noiseless
nominal lockstep run the measured positions lie inside that interval to
1e-19 rad (delays 0..2), so the tolerance (default 3e-3 rad, 6 % of the fin
limit) is margin for real servos, not for the model.

A fin is reported *not following* after ``persistence_cycles`` FIN_POS in a
row outside the tolerance, and *following again* after as many inside it
once it has moved (by more than ``recover_motion_rad`` from where it was when
reported: a stuck fin whose command happens to come near it is still stuck).
FIN_POS is reported *lost* after ``fin_pos_timeout_cycles`` cycles without a
new one (once one has been seen: a servo node never heard is the health
monitor's NODE_STATUS report), and *back* with the next; the model is then
restarted at rest at the measured positions (a bus-off servo held its
position meanwhile).

Per cycle it is plain float arithmetic: 4 x (a 3-state update and a 4-value
interval), no allocation while nothing is reported.
"""

from __future__ import annotations

from collections.abc import Sequence

from flightsw.base.events import EventReporter, Occurrence, Severity
from flightsw.control import events as ev
from flightsw.control.airframe import Actuator
from flightsw.control.gains import ServoModel

__all__ = ["ServoModel", "servo_model", "ActuatorMonitor"]

_NO_EVENTS: tuple[Occurrence, ...] = ()


def servo_model(actuator: Actuator, sample_time_s: float) -> ServoModel:
    """G_a (paper Eq. 11) of ``[actuator]``, zero-order-hold discretised at ``sample_time_s``.

    Parameters
    ----------
    actuator : Actuator
        The airframe config's ``[actuator]``.
    sample_time_s : float
        T_s, s.

    Returns
    -------
    ServoModel
        Plain floats, for the per-cycle update.
    References
    ----------
    I. Škrjanc, "A Decomposed-model Predictive Functional Control Approach to
    Air-vehicle Pitch-angle Control", J. Intell. Robot. Syst. (2006), Eq. 11.
    """
    # Design time (the designer process, flightsw.app.designer): never in the flight process.
    import control
    import numpy as np

    from flightsw.control.linear_model import actuator_tf

    sysd = control.c2d(control.ss(actuator_tf(actuator)), sample_time_s, "zoh")
    a = np.asarray(sysd.A, dtype=float)
    b = np.asarray(sysd.B, dtype=float).reshape(-1)
    c = np.asarray(sysd.C, dtype=float).reshape(-1)
    if a.shape != (3, 3) or float(np.abs(np.asarray(sysd.D)).max()) != 0.0:
        raise ValueError(f"servo model: expected a strictly proper third-order G_a, got A {a.shape}")
    rest = np.linalg.solve(np.eye(3) - a, b)
    rest = rest / float(c @ rest)  # unit DC gain: y = 1 at rest
    row = tuple(tuple(float(v) for v in r) for r in a)
    return ServoModel(row, (float(b[0]), float(b[1]), float(b[2])),  # type: ignore[arg-type]
                      (float(c[0]), float(c[1]), float(c[2])),
                      (float(rest[0]), float(rest[1]), float(rest[2])))


class ActuatorMonitor:
    """The module docstring's monitor for the four fins; one :meth:`step` per control cycle.

    Parameters
    ----------
    model : ServoModel
        The servo model (:func:`servo_model`).
    tolerance_rad : float
        Largest residual of a following fin, rad.
    persistence_cycles : int
        FIN_POS in a row outside (inside) the tolerance before a fin is reported (cleared).
    max_delay_periods : int
        The command delays the residual allows, 0 .. this many sample periods.
    fin_pos_timeout_cycles : int
        Cycles without a new FIN_POS before it is reported lost.
    recover_motion_rad : float
        How far a reported fin must have moved before it can be cleared, rad.

    Attributes
    ----------
    not_following : list of bool
        Per fin (fin1..fin4): reported and not cleared.
    fin_pos_lost : bool
        FIN_POS reported lost and not back.
    counts : dict of str to int
        ``fin_not_following``, ``fin_following_again``, ``fin_pos_lost``, ``fin_pos_back``: reports made.
    worst_residual_rad : float
        The largest residual seen, rad.
    """

    def __init__(self, model: ServoModel, *, tolerance_rad: float, persistence_cycles: int,
                 max_delay_periods: int, fin_pos_timeout_cycles: int, recover_motion_rad: float) -> None:
        if not tolerance_rad > 0.0:
            raise ValueError(f"tolerance_rad = {tolerance_rad!r} must be > 0")
        if persistence_cycles < 1 or fin_pos_timeout_cycles < 1 or max_delay_periods < 0:
            raise ValueError("persistence_cycles and fin_pos_timeout_cycles must be >= 1, max_delay_periods >= 0")
        if not recover_motion_rad >= 0.0:
            raise ValueError(f"recover_motion_rad = {recover_motion_rad!r} must be >= 0")
        self.model = model
        self.tolerance_rad = tolerance_rad
        self.persistence_cycles = persistence_cycles
        self.fin_pos_timeout_cycles = fin_pos_timeout_cycles
        self.recover_motion_rad = recover_motion_rad
        self._depth = max_delay_periods + 1
        self._x = [[0.0, 0.0, 0.0] for _ in range(4)]
        self._hist = [[0.0] * self._depth for _ in range(4)]  # model outputs, newest at _head
        self._head = 0
        self._outside = [0, 0, 0, 0]       # FIN_POS in a row outside (flagged: inside) the tolerance
        self._flag_position = [0.0, 0.0, 0.0, 0.0]
        self.not_following = [False, False, False, False]
        self.fin_pos_lost = False
        self._seen = False
        self._missing = 0
        self.counts = {"fin_not_following": 0, "fin_following_again": 0, "fin_pos_lost": 0, "fin_pos_back": 0}
        self.worst_residual_rad = 0.0

    def reset_at(self, positions_rad: Sequence[float]) -> None:
        """Restart the model at rest at ``positions_rad`` (fin1..fin4); the reports stand.

        Parameters
        ----------
        positions_rad : sequence of 4 float
            The fins' positions, rad.
        """
        r0, r1, r2 = self.model.rest_state_per_rad
        for i in range(4):
            p = positions_rad[i]
            self._x[i] = [r0 * p, r1 * p, r2 * p]
            self._hist[i] = [p] * self._depth
            self._outside[i] = 0

    def step(self, commanded_rad: Sequence[float],
             measured_rad: Sequence[float] | None) -> tuple[Occurrence, ...]:
        """One control cycle: judge this cycle's FIN_POS, then feed the model the command sent.

        Parameters
        ----------
        commanded_rad : sequence of 4 float
            The fin command sent this cycle, rad.
        measured_rad : sequence of 4 float or None
            The FIN_POS that came since the last cycle, rad; None if none did.

        Returns
        -------
        tuple of Occurrence
            The reports of this cycle (usually none), declared in `flightsw.control.events`.
        """
        events = _NO_EVENTS
        if measured_rad is None:
            if self._seen and not self.fin_pos_lost:
                self._missing += 1
                if self._missing >= self.fin_pos_timeout_cycles:
                    self.fin_pos_lost = True
                    self.counts["fin_pos_lost"] += 1
                    events = (Occurrence(ev.SERVO_FIN_POS_LOST, {"cycles": self._missing}),)
        else:
            self._seen = True
            self._missing = 0
            if self.fin_pos_lost:
                self.fin_pos_lost = False
                self.counts["fin_pos_back"] += 1
                self.reset_at(measured_rad)
                events = (Occurrence(ev.SERVO_FIN_POS_BACK, {}),)
            else:
                events = self._judge(measured_rad, events)
        self._advance(commanded_rad)
        return events

    def _judge(self, measured: Sequence[float],
               events: tuple[Occurrence, ...]) -> tuple[Occurrence, ...]:
        tol = self.tolerance_rad
        for i in range(4):
            h = self._hist[i]
            lo = hi = h[0]
            for y in h:
                if y < lo:
                    lo = y
                elif y > hi:
                    hi = y
            p = measured[i]
            residual = lo - p if p < lo else (p - hi if p > hi else 0.0)
            if residual > self.worst_residual_rad:
                self.worst_residual_rad = residual
            if not self.not_following[i]:
                if residual > tol:
                    self._outside[i] += 1
                    if self._outside[i] >= self.persistence_cycles:
                        self.not_following[i] = True
                        self._outside[i] = 0
                        self._flag_position[i] = p
                        self.counts["fin_not_following"] += 1
                        events = events + (Occurrence(ev.FIN_NOT_FOLLOWING, {
                            "fin": i + 1, "residual_rad": residual, "cycles": self.persistence_cycles}),)
                else:
                    self._outside[i] = 0
            elif residual <= tol and abs(p - self._flag_position[i]) > self.recover_motion_rad:
                self._outside[i] += 1
                if self._outside[i] >= self.persistence_cycles:
                    self.not_following[i] = False
                    self._outside[i] = 0
                    self.counts["fin_following_again"] += 1
                    events = events + (Occurrence(ev.FIN_FOLLOWING_AGAIN, {"fin": i + 1}),)
            else:
                self._outside[i] = 0
        return events

    def _advance(self, commanded: Sequence[float]) -> None:
        (a00, a01, a02), (a10, a11, a12), (a20, a21, a22) = self.model.a
        b0, b1, b2 = self.model.b
        c0, c1, c2 = self.model.c
        head = self._head + 1
        if head == self._depth:
            head = 0
        self._head = head
        for i in range(4):
            x = self._x[i]
            u = commanded[i]
            x0, x1, x2 = x
            n0 = a00 * x0 + a01 * x1 + a02 * x2 + b0 * u
            n1 = a10 * x0 + a11 * x1 + a12 * x2 + b1 * u
            n2 = a20 * x0 + a21 * x1 + a22 * x2 + b2 * u
            x[0], x[1], x[2] = n0, n1, n2
            self._hist[i][head] = c0 * n0 + c1 * n1 + c2 * n2

    def summary(self) -> dict:
        """The monitor's figures for the flight software's summary.

        Returns
        -------
        dict
            `counts`, ``not_following`` (fin numbers now reported), ``fin_pos_lost``,
            ``worst_residual_rad``.
        """
        return {**self.counts, "not_following": [i + 1 for i in range(4) if self.not_following[i]],
                "fin_pos_lost_now": self.fin_pos_lost, "worst_residual_rad": self.worst_residual_rad}


class ActuatorMonitorTask:
    """The monitor as a task of the control group, after the pitch loop: its FIN_POS and command in.

    Reports go out as declared events (STATUSTEXT and the log); losses are counted.

    Parameters
    ----------
    monitor : ActuatorMonitor
        The monitor.
    loop : PitchLoop
        Gives ``fins`` (the command sent this cycle) and ``flight_time_s``.
    link : device link
        Gives ``fin_position`` (a FinFrame or None) and ``fin_position_rx_ns``.
    reporter : EventReporter
        Tells the reports (the flight process's one reporter).

    Attributes
    ----------
    losses_reported : int
        Reports of a fin not following or of FIN_POS lost.
    first_loss_flight_time_s : float or None
        Flight time of the first of them.
    """

    def __init__(self, monitor: ActuatorMonitor, loop, link, reporter: EventReporter) -> None:
        self.monitor = monitor
        self.reporter = reporter
        self.loop = loop
        self.link = link
        self._last_rx_ns = 0
        self.losses_reported = 0
        self.first_loss_flight_time_s: float | None = None

    def __call__(self, info) -> None:
        link = self.link
        rx_ns = link.fin_position_rx_ns
        measured = None
        if rx_ns != self._last_rx_ns and link.fin_position is not None:
            self._last_rx_ns = rx_ns
            measured = link.fin_position.fins_rad
        loop = self.loop
        for occurrence in self.monitor.step(loop.fins, measured):
            self.reporter.tell(occurrence)
            if occurrence.event.severity <= Severity.WARNING:
                self.losses_reported += 1
                if self.first_loss_flight_time_s is None:
                    self.first_loss_flight_time_s = loop.flight_time_s

    def summary(self) -> dict:
        """The monitor's figures, with the losses reported and the first one's flight time.

        Returns
        -------
        dict
            :meth:`ActuatorMonitor.summary` plus ``losses_reported`` and ``first_loss_flight_time_s``.
        """
        return {**self.monitor.summary(), "losses_reported": self.losses_reported,
                "first_loss_flight_time_s": self.first_loss_flight_time_s}
