"""The 100 Hz control cycle: newest good gyro sample -> mode -> control step -> mix -> FIN_CMD.

This is the only component with mutable flight state (controller state, mode,
last command). The control law and the mode logic it calls are pure; the
device link and the log are handed in by the topology.

Per cycle, in this order:
 1. take the newest good gyro sample (wall clock: drain the bus first);
 2. advance flight time and the mode machine (:mod:`flightsw.control.modes`);
 3. active: control step and mix; a cycle without a sample repeats the last
    command. Otherwise: neutral fins, the internal model fed the neutral
    command it really gets (Eq. 25);
 4. send FIN_CMD carrying the seq of the sample it was computed from;
 5. write the flight-log record.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Sequence
from typing import Any

from flightsw.base.events import EventReporter
from flightsw.control import events
from flightsw.control.law import ControllerState, PitchController
from flightsw.control.mixer import NEUTRAL_FINS, mix
from flightsw.control.modes import Mode, ModeRules, initial_mode_state, mode_step
from flightsw.control.settings import reference_at

_log = logging.getLogger("flightsw.control.pitch_loop")
_NAN = math.nan
#: Most gyro sample periods one sample's rate is integrated over (see PitchLoop._advance_time).
MAX_INTEGRATED_GAP = 5
_time_ns = time.time_ns


class PitchLoop:
    """The control group's task: one call is one control cycle (see the module docstring).

    Parameters
    ----------
    controller : PitchController
        The designed law (:func:`flightsw.control.law.build_controller`).
    link : device link
        Gives ``take_sample()`` (the newest gyro sample and its receive time),
        ``poll()``, ``send_fin_cmd(fins, seq)`` and ``fin_quantum_rad``.
    fin_limit_rad : float
        Per-fin limit and the law's constraint, rad.
    schedule : sequence of (time_s, pitch_rad)
        The pitch reference schedule (``[reference].schedule``).
    rules : ModeRules
        The mode machine's thresholds.
    auto_arm : bool
        Start armed.
    poll_bus : bool
        Drain the link at the start of each cycle (the wall clock; the gyro
        clock's wait has drained it already).
    flight_log : FlightLogWriter, optional
        Gets one record per cycle; None logs nothing.
    clock_ns : callable, optional
        Monotonic ns for the cycle's execution time (tests pass a fake).
    reporter : EventReporter, optional
        The flight process's one reporter (the topology's); default one of its own.

    Attributes
    ----------
    reference_override : float or None
        A pitch reference set by the ground station, rad; None follows the schedule.
    pending_arm : bool or None
        An arm (True) or disarm (False) command for the next cycle.
    pending_controller : PitchController or None
        New gains or law, taken at the next cycle outside closed loop.
    reporter : EventReporter
        Tells the loop's declared events (`flightsw.control.events`).
    events : collections.deque of (Severity, str)
        Events not yet sent to the ground as STATUSTEXT (the newest 64): the reporter's `queue`.
    """

    def __init__(self, controller: PitchController, link, *, fin_limit_rad: float,
                 schedule: Sequence[Sequence[float]], rules: ModeRules, auto_arm: bool,
                 poll_bus: bool, flight_log=None,
                 clock_ns: Callable[[], int] = time.monotonic_ns,
                 reporter: EventReporter | None = None) -> None:
        self.controller = controller
        self.link = link
        self.fin_limit_rad = fin_limit_rad
        self.schedule = schedule
        self.rules = rules
        self.poll_bus = poll_bus
        self.flight_log = flight_log
        self._clock_ns = clock_ns
        self.sample_time_s = controller.sample_time_s
        # What the link does to a fin command on the wire: FIN_CMD's 1e-4 rad, or none.
        self._fin_quantum_rad = link.fin_quantum_rad
        self.mode_state = initial_mode_state(auto_arm)
        self.ctrl_state: ControllerState = controller.initial_state()
        self.reference_override: float | None = None  # set by the ground station
        self.pending_arm: bool | None = None           # set by a ground command
        self.pending_controller: PitchController | None = None  # new gains, applied when safe
        self.fins = NEUTRAL_FINS
        self.last_pitch_command_rad = 0.0
        self.last_seq = 0
        self.flight_time_s = 0.0
        self._sample_flight_time_s = 0.0  # flight time of the newest sample
        self._started = False          # a first sample arrived
        self._prev_exec_ns = 0
        self.reporter = reporter if reporter is not None else EventReporter(_log)
        self.events = self.reporter.queue  # (severity, text) for STATUSTEXT, the ground link drains it
        self.reference_rad = 0.0
        self.latency_ns = -1
        self.cycles = 0

    # ---------------------------------------------------------------- helpers
    def _advance_time(self, sample) -> int:
        """Advance flight time; return the sample periods the new sample stands for.

        Flight time follows the gyro's sample counter once samples flow, so it
        is simulation time in lockstep and needs no wall clock. Cycles without
        a sample extrapolate by T_s; the next sample puts the time back on its
        own counter (the gap counts once, not twice). The gap is also how many
        periods the sample's rate is integrated over: on the wall clock two
        samples can arrive in one cycle (the newest is used) and none in the
        next, and a lost frame leaves a gap. It is capped, so that a rate is
        never integrated over a long outage. The counter wraps every 256
        samples, so after an outage longer than that the gap is the one, of
        those the counter allows, nearest to the periods extrapolated meanwhile.
        """
        periods = 1
        if sample is not None:
            if self._started:
                gap = (sample.seq - self.last_seq) & 0xFF
                # The 8-bit counter wraps every 256 samples: after a long outage take the
                # gap, of those the counter allows, nearest to the periods extrapolated since.
                extrapolated = round((self.flight_time_s - self._sample_flight_time_s) / self.sample_time_s)
                gap += 256 * max(0, round((extrapolated + 1 - gap) / 256))
                self._sample_flight_time_s += self.sample_time_s * (gap if gap else 1)
                periods = min(max(gap, 1), MAX_INTEGRATED_GAP)
            self._started = True
            self.flight_time_s = self._sample_flight_time_s
        elif self._started:
            self.flight_time_s += self.sample_time_s
        return periods

    # ------------------------------------------------------------- the cycle
    def __call__(self, info) -> None:
        t0 = self._clock_ns()
        link = self.link
        if self.poll_bus:
            link.poll()
        sample, rx_timestamp_s = link.take_sample()
        good = (sample is not None and sample.valid and not sample.sensor_fault
                and not sample.over_range)
        fault = sample is not None and sample.sensor_fault
        periods = self._advance_time(sample)
        if sample is not None:
            self.last_seq = sample.seq

        arm, self.pending_arm = self.pending_arm, None
        previous_mode = self.mode_state.mode
        self.mode_state, reason = mode_step(self.rules, self.mode_state, good, fault, arm, link.stream_invalid)
        mode = self.mode_state.mode
        if reason is not None:
            self.reporter.tell(reason)

        reference = self.reference_override
        if reference is None:
            reference = reference_at(self.schedule, self.flight_time_s)
        self.reference_rad = reference

        if mode != Mode.ACTIVE and self.pending_controller is not None:
            # gains and laws change only outside closed loop (safe point)
            self.controller = self.pending_controller
            self.pending_controller = None
            self.ctrl_state = self.controller.initial_state(self.ctrl_state.pitch_rad)
            self.reporter.emit(events.CONTROLLER_UPDATED, law=self.controller.law)

        rate = sample.pitch_rate_rad_s if good else None
        command = _NAN
        out = None
        if mode == Mode.ACTIVE:
            if previous_mode != Mode.ACTIVE:  # bumpless: model at rest, pitch kept
                self.ctrl_state = self.controller.initial_state(self.ctrl_state.pitch_rad)
            if rate is not None:
                self.ctrl_state, out = self.controller.step(self.ctrl_state, reference, rate,
                                                            self.fin_limit_rad, periods)
                command = out.command_rad
                self.fins, pitch_cmd = mix(out.limited_command_rad, self.fin_limit_rad)
                self.last_pitch_command_rad = pitch_cmd
            else:  # sample missing: hold the last command, model fed what is applied
                self.ctrl_state = self.controller.hold(self.ctrl_state, None,
                                                       self.last_pitch_command_rad)
        else:
            self.fins = NEUTRAL_FINS
            self.last_pitch_command_rad = 0.0
            self.ctrl_state = self.controller.hold(self.ctrl_state, rate, 0.0, periods)

        link.send_fin_cmd(self.fins, self.last_seq)
        # frame arrival (kernel timestamp, realtime clock) -> command sent
        self.latency_ns = (_time_ns() - int(rx_timestamp_s * 1e9)) if sample is not None else -1
        self.cycles += 1

        log = self.flight_log
        if log is not None:
            cs = self.ctrl_state
            states = _flat_states(cs, self.controller.law)
            f1, f2, f3, f4 = self.fins
            q = self._fin_quantum_rad  # log what was sent
            if q:
                f1, f2, f3, f4 = round(f1 / q) * q, round(f2 / q) * q, round(f3 / q) * q, round(f4 / q) * q
            log.write(info.index, self.flight_time_s, info.release_ns, info.period_error_ns,
                      rate if rate is not None else (sample.pitch_rate_rad_s if sample else _NAN),
                      sample.seq if sample is not None else -1, 1 if good else 0,
                      1 if info.watchdog else 0, int(mode), reference, cs.pitch_rad,
                      out.estimated_pitch_rad if out is not None else cs.pitch_rad,
                      states[0], states[1], states[2], command,
                      self.last_pitch_command_rad,
                      f1, f2, f3, f4, self.latency_ns, self._prev_exec_ns)
        self._prev_exec_ns = self._clock_ns() - t0

    def send_neutral(self, repeats: int = 3) -> None:
        """Shutdown: command neutral fins (a few times: one frame may be lost).

        Parameters
        ----------
        repeats : int, optional
            How many FIN_CMD frames to send.
        """
        self.fins = NEUTRAL_FINS
        for _ in range(repeats):
            self.link.send_fin_cmd(NEUTRAL_FINS, self.last_seq)


def _flat_states(cs: ControllerState, law_name: str) -> tuple[float, float, float]:
    # DmpfcState or CompensatorState: the controller's declared `law` says which (no cast() per cycle).
    law: Any = cs.law_state
    if law_name == "dmpfc":
        x = law.x_m1
        return (x[0] if len(x) > 0 else _NAN, x[1] if len(x) > 1 else _NAN, law.x_m2)
    f = law.filter_state
    return (f[0], f[1], _NAN)
