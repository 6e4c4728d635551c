"""The simulator node's two time modes: the lockstep loop and the real-time loop, with their start-ups.

lockstep
    Simulated time is the only clock (icd.md, "Lockstep over CAN"). For each
    sample k the node sends GYRO_PITCH_RATE seq k, waits up to
    ``--fin-cmd-timeout`` for FIN_CMD seq k (a timeout is a counted missed
    cycle and keeps the previous command; several in a row are reported as
    'flight software not answering'), hands the command to the plant, whose
    delay line applies it T_d later, and advances one FCC period. Simulated
    time starts only when the flight software has answered the first sample
    (sample 0 is repeated until then), so runs are bit-identical.
realtime
    Follows CLOCK_MONOTONIC: a gyro sample every T_s on absolute deadlines,
    commands applied at the physics step at which they arrive. Simulated time
    starts when the flight software's first FIN_CMD is heard, or, on a
    transport whose flight software answers only samples (MAVLink HIL), at the
    first answer to the samples streamed at rest from the start.

:class:`SimLoops` holds both loops; :class:`hil.sim.node.SimNode` is built on
it and gives the per-sample steps they share. A flight software never heard
ends either start-up with :class:`StartupTimeout`.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from flightsw.base.errors import EXIT_PEER_NOT_HEARD, FlightSwError
from flightsw.devices.link import NodeId, NodeState
from hil.sim.truth import ANSWER_RX_NS, ANSWERED, CMD_FIN1, NFIELDS

if TYPE_CHECKING:
    from hil.sim.node import SimNode

__all__ = ["SimLoops", "StartupTimeout", "HANDSHAKE_REPEAT_S", "REALTIME_SPIN_S"]

_log = logging.getLogger("hil.sim")

#: Lockstep start-up: sample 0 is re-sent this often until the flight software answers it.
#: The flight software drops the copies it already has as stale (GYRO_PITCH_RATE's seq is an
#: alive counter; counted), nothing else.
HANDSHAKE_REPEAT_S = 0.2
#: Real time: busy-spin this long before each gyro deadline (sleep wake-up jitter is larger).
REALTIME_SPIN_S = 0.0002


class StartupTimeout(FlightSwError, RuntimeError):
    """The flight software was not heard within the start-up timeout (``hil sim`` exits 4)."""

    exit_status = EXIT_PEER_NOT_HEARD
    label = "flight software not heard"


@dataclass(slots=True)
class _Pending:
    """Real time: the last sample sent, until its period ends."""

    k: int          # sample index
    seq: int        # its GYRO_PITCH_RATE seq
    sent_ns: int    # when it went out (0: not sent)
    row: int        # its row in the truth recorder's samples
    answered: bool = False


class SimLoops:
    """The lockstep and real-time loops of :class:`hil.sim.node.SimNode` (its base; see the module docstring)."""

    # -- lockstep ------------------------------------------------------------------------------
    def _wait_answer(self: SimNode, seq: int, timeout_s: float, hold_seq: int | None = None):
        """FIN_CMD with ``seq`` (or a hold: ``hold_seq``) within ``timeout_s``.

        A flight software that withholds the sample (a cycle with a rejected
        frame: the stream rules) answers with the seq of the last sample it
        used, which is the last answer applied here (``hold_seq``, given when
        the previous sample was answered): that is its answer to this cycle, a
        hold, and no other will come. Without this rule every withheld cycle
        would cost the whole timeout.

        Returns (FinFrame, rx_ns, late) or (None, 0, late); ``late`` counts
        answers to earlier samples that came in meanwhile (not applied).
        """
        frames = self.frames
        deadline = time.monotonic() + timeout_s
        late = 0
        while True:
            remaining = deadline - time.monotonic()
            value, rx_ns = frames.receive(remaining if remaining > 0.0 else 0.0)
            if value is not None:
                if value.seq == seq or (hold_seq is not None and value.seq == hold_seq):
                    return value, rx_ns, late
                late += 1  # an answer to an earlier sample, after we gave up on it
                continue
            if rx_ns == 0:
                return None, 0, late

    def _handshake(self: SimNode) -> tuple[Any, int, int, float]:
        """Lockstep start: send sample 0 until the flight software answers it."""
        t_start = time.monotonic()
        deadline = t_start + self.options.startup_timeout_s
        # Frames of a flight software that was up before us (watchdog cycles, FIN_CMD seq 0)
        # are no part of the exchange: forget them, or one could pass for the answer to sample 0.
        while self.frames.receive(0.0)[1]:
            pass
        # No FIN_POS yet: its seq (the last FIN_CMD applied) would repeat at sample 1.
        self.faults.update(self.plant, 0.0)
        self._device_frames(0, 0.0, fin_pos=False)
        rate, _, sent_ns, _ = self._send_sample(0, 0.0)
        while True:
            answer, rx_ns, late = self._wait_answer(0, HANDSHAKE_REPEAT_S)
            if answer is not None:
                self.startup_wait_s = time.monotonic() - t_start
                return answer, rx_ns, sent_ns, rate
            if self._stop:
                raise StartupTimeout("stopped before the flight software answered")
            if time.monotonic() > deadline:
                raise StartupTimeout(
                    f"the flight software did not answer the first gyro sample within "
                    f"{self.options.startup_timeout_s:g} s; is `flightsw run --clock gyro` on the same bus?")
            # Re-send the very same frame (no new sample: the noise stream must not depend on
            # how long the flight software took to start).
            self.frames.resend_gyro()
            self.counters.handshake_repeats += 1

    def run_lockstep(self: SimNode) -> None:
        """Run the ICD's lockstep until ``duration_s`` of simulated time or a stop request."""
        opts, c, rec = self.options, self.counters, self.recorder
        ts, n_sub = self.sample_time_s, self.steps_per_sample
        n_samples = self._n_samples()
        rec.physics_point(self.plant)
        k = 0
        loop_start = None
        nan = math.nan
        while (n_samples is None or k < n_samples) and not self._stop:
            t_s = k * ts
            if k == 0:  # (scenarios refuse a lockstep dropout at t = 0: no handshake then)
                answer, rx_ns, sent_ns, rate = self._handshake()
                loop_start = time.perf_counter()
                sent, late, answer_seq = True, 0, self._seq(0)
            else:
                self.faults.update(self.plant, t_s)
                self._device_frames(k, t_s)
                rate, sent, sent_ns, answer_seq = self._send_sample(k, t_s)
                answer, rx_ns, late = (None, 0, 0)
                if answer_seq is not None:
                    hold = self._last_applied_seq if self._misses_in_row == 0 else None
                    answer, rx_ns, late = self._wait_answer(answer_seq, opts.fin_cmd_timeout_s, hold)
            c.late_answers += late
            if answer is not None:
                self._apply(answer)
                self._answered(t_s)
                if k:  # sample 0 waited for the flight software to start: not a latency
                    c.latency_ns.append(rx_ns - sent_ns)
                f = answer.fins_rad
                rec.sample_row(t_s, k, self._seq(k), rate, 1.0 if sent else 0.0, sent_ns if sent else 0, 1.0,
                               rx_ns, f[0], f[1], f[2], f[3], late, self.faults.row_faulty)
            else:
                if answer_seq is not None:
                    self._miss(t_s)
                rec.sample_row(t_s, k, self._seq(k), rate, 1.0 if sent else 0.0, sent_ns if sent else 0, 0.0, 0,
                               nan, nan, nan, nan, late, self.faults.row_faulty)
            self._step(n_sub)
            k += 1
            self._report_progress(k * ts)
        self.loop_wall_s = time.perf_counter() - loop_start if loop_start is not None else 0.0
        self._report_progress(k * ts, force=True)

    # -- real time -----------------------------------------------------------------------------
    def _wait_for_fcc(self: SimNode) -> None:
        """Real time: wait until the flight software is cycling (its first FIN_CMD).

        Its NODE_STATUS is not enough: it may come before the executive runs,
        and samples sent then would queue up and go unanswered.
        """
        t_start = time.monotonic()
        deadline = t_start + self.options.startup_timeout_s
        while not self._stop:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise StartupTimeout(f"no FIN_CMD from the flight software within "
                                     f"{self.options.startup_timeout_s:g} s; is `flightsw run` on the same bus?")
            value, _ = self.frames.receive(min(remaining, 0.1))
            if value is not None:
                _log.info("flight software heard (FIN_CMD seq %d) after %.2f s; starting the clock",
                          value.seq, time.monotonic() - t_start)
                break
        self.startup_wait_s = time.monotonic() - t_start

    def _stream_until_answered(self: SimNode) -> None:
        """Real time on a transport that answers only samples: stream them until one is answered.

        The samples go out every T_s on the simulator's own clock (a late one
        skips periods, as a free-running gyro would), carrying the plant at
        rest without noise (the noise stream starts with the flight), and the
        devices' status once a second. The first answer names the sample the
        flight software took first, its flight time 0: simulated time is
        aligned on it, and the loop goes on with the next sample to send.
        """
        frames, plant = self.frames, self.plant
        ts = self.sample_time_s
        ts_ns = round(ts * 1e9)
        per_second = max(1, round(1.0 / ts))
        mono = time.monotonic_ns
        t_start = time.monotonic()
        deadline_ns = mono() + round(self.options.startup_timeout_s * 1e9)
        t0 = mono()
        j = 0
        while not self._stop:
            if mono() > deadline_ns:
                raise StartupTimeout(f"no answer from the flight software to the samples streamed for "
                                     f"{self.options.startup_timeout_s:g} s; is `flightsw run` listening?")
            if j % per_second == 0:
                frames.send_status(NodeId.GYRO, 0, NodeState.OPERATIONAL)
            frames.send_gyro(plant.sensor_rate_rad_s, j & 0xFF, over_range=False, sensor_fault=False, t_s=j * ts)
            self.counters.startup_samples += 1
            next_ns = t0 + (j + 1) * ts_ns
            while (remaining := next_ns - mono()) > 0:
                value, _ = frames.receive(remaining * 1e-9)
                if value is None:
                    continue
                answered = j - ((j - value.seq) & 0xFF)  # the sample answered, within the last 256
                _log.info("flight software answered streamed sample %d after %.2f s; starting the clock",
                          answered, time.monotonic() - t_start)
                self._seq_offset = answered & 0xFF
                self._stamp_offset_s = answered * ts
                self._first_k = j + 1 - answered
                self.startup_wait_s = time.monotonic() - t_start
                return
            j = max(j + 1, (mono() - t0) // ts_ns)

    def _realtime_start(self: SimNode) -> None:
        """Real time: wait for the flight software as the transport needs, and take the seq offset."""
        if self.options.wait_for_fcc and not self.frames.commands_before_samples:
            self._stream_until_answered()
        else:
            if self.options.wait_for_fcc:
                self._wait_for_fcc()
            self._seq_offset = self.frames.realtime_seq_offset()

    def _receive_until(self: SimNode, deadline_ns: int, t0_ns: int, k: int, pending: _Pending | None) -> None:
        """Real time: take in FIN_CMDs until just before the gyro deadline of sample ``k``.

        Each is applied at the physics step at which it arrived (the physics is
        advanced to that step first); the answer to ``pending`` is written into
        its truth row, anything else is a late answer.
        """
        c, rec, frames, plant = self.counters, self.recorder, self.frames, self.plant
        n_sub, ts = self.steps_per_sample, self.sample_time_s
        h_ns = round(self.physics_step_s * 1e9)
        spin_ns = round(REALTIME_SPIN_S * 1e9)
        mono = time.monotonic_ns
        while True:
            remaining = deadline_ns - spin_ns - mono()
            if remaining <= 0:
                return
            value, rx_ns = frames.receive(remaining * 1e-9)
            if value is None:
                continue
            target = min(k * n_sub, -(-(rx_ns - t0_ns) // h_ns))
            if target > plant.step_count:
                self._step(target - plant.step_count)
            self._apply(value)
            if pending is not None and value.seq == pending.seq and not pending.answered:
                pending.answered = True
                c.latency_ns.append(rx_ns - pending.sent_ns)
                row = pending.row * NFIELDS
                rec.samples[row + ANSWERED] = 1.0
                rec.samples[row + ANSWER_RX_NS] = rx_ns
                for i, fin in enumerate(value.fins_rad):
                    rec.samples[row + CMD_FIN1 + i] = fin
                self._answered(pending.k * ts)
            else:
                c.late_answers += 1

    def _account_lateness(self: SimNode, k: int, late_ns: int) -> int:
        """Real time: count how late sample ``k``'s deadline was met; returns the sample to send.

        Later than half a period is a cycle slip (told); a whole period or more
        skips whole periods, like a gyro that kept its own rate.
        """
        c, ts = self.counters, self.sample_time_s
        ts_ns = round(ts * 1e9)
        c.max_deadline_late_us = max(c.max_deadline_late_us, late_ns / 1e3)
        if late_ns > ts_ns // 2:
            c.realtime_slips += 1
            text = f"gyro deadline missed by {late_ns / 1e6:.1f} ms (cycle slip)"
            _log.warning("t = %.2f s: %s", k * ts, text)
            self.recorder.event(k * ts, text)
        if late_ns >= ts_ns:
            skipped = late_ns // ts_ns
            c.realtime_skipped_samples += skipped
            k += skipped
        return k

    def run_realtime(self: SimNode) -> None:
        """Follow the wall clock until ``duration_s`` or a stop request (see module docstring)."""
        self._realtime_start()
        rec, plant = self.recorder, self.plant
        ts, n_sub = self.sample_time_s, self.steps_per_sample
        ts_ns = round(ts * 1e9)
        n_samples = self._n_samples()
        rec.physics_point(plant)
        mono = time.monotonic_ns
        k = self._first_k  # the samples before it were streamed with the plant at rest
        t0 = mono() + 1_000_000 - k * ts_ns
        loop_start = time.perf_counter()
        pending: _Pending | None = None  # the last sample sent, until its period ends
        nan = math.nan
        while not self._stop:
            deadline = t0 + k * ts_ns
            self._receive_until(deadline, t0, k, pending)
            now = mono()
            while now < deadline:
                now = mono()
            if pending is not None and not pending.answered and pending.sent_ns:
                self._miss(pending.k * ts)
            pending = None
            if n_samples is not None and k >= n_samples:
                break
            k = self._account_lateness(k, now - deadline)
            if n_samples is not None and k >= n_samples:
                break
            t_s = k * ts
            if k * n_sub > plant.step_count:
                self._step(k * n_sub - plant.step_count)
            self.faults.update(plant, t_s)
            rate, sent, sent_ns, answer_seq = self._send_sample(k, t_s)
            self._device_frames(k, t_s)
            if answer_seq is not None:
                pending = _Pending(k, answer_seq, sent_ns, len(rec.samples) // NFIELDS)
            rec.sample_row(t_s, k, self._seq(k), rate, 1.0 if sent else 0.0, sent_ns if sent else 0, 0.0, 0,
                           nan, nan, nan, nan, 0, self.faults.row_faulty)
            k += 1
            self._report_progress(t_s)
        # bring the physics up to the end of the last sample period
        if k * n_sub > plant.step_count:
            self._step(k * n_sub - plant.step_count)
        self.loop_wall_s = time.perf_counter() - loop_start
        self._report_progress(plant.time_s, force=True)
