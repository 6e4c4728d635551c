"""The scenario's faults on the simulated devices: what the gyro's frames and the servos suffer.

:class:`DeviceFaults` is the gyro's fault channel between the plant's sample and
the transport: dropout windows and a node gone from the bus ([faults.bus_off])
send nothing; in a [faults.gyro] window frames are dropped, get flipped bits,
carry the value of the window's start (stuck) or a bias step, or go out some
periods late through a delay line. It also opens and closes the [faults.servo]
window (one fin stuck or slow) and counts each fault in the run's counters.
Its random draws come from their own generator (``[faults.gyro].seed``), so a
fault never moves the gyro's noise stream.
"""

from __future__ import annotations

import time
from collections import deque

import numpy as np

from hil.sim.link import SimDeviceLink
from hil.sim.options import SimOptions
from hil.sim.truth import NFIELDS, SENT, SENT_NS, SimCounters, TruthRecorder
from sim.gyro import GyroSample
from sim.plant import Plant

__all__ = ["DeviceFaults"]

#: A frame of the delay line: (seq, rate, over_range, sensor_fault, its truth row, bit flips).
_HeldFrame = tuple[int, float, bool, bool, int, int]


class DeviceFaults:
    """The faults of ``options`` applied to the devices' output (see the module docstring).

    Parameters
    ----------
    options : SimOptions
        Gives ``gyro_dropout_s``, ``gyro_faults``, ``servo_faults`` and ``bus_off``.
    frames : SimDeviceLink
        Where the gyro's frames go.
    recorder : TruthRecorder
        The truth trace: a delayed frame's row is marked sent when it goes out.
    counters : SimCounters
        The run's counters, one per fault kind.

    Attributes
    ----------
    row_faulty : float
        1.0 when the last sample's frame was stuck, biased or delayed, else 0.0 (its truth row's ``faulty``).
    """

    def __init__(self, options: SimOptions, frames: SimDeviceLink, recorder: TruthRecorder,
                 counters: SimCounters) -> None:
        self.options = options
        self.frames = frames
        self.recorder = recorder
        self.counters = counters
        faults = options.gyro_faults
        self._rng = np.random.default_rng(faults.seed if faults is not None else 0)
        self._held: deque[_HeldFrame] = deque()   # [faults.gyro].delay_periods: the delay line
        self._stuck: tuple[float, bool, bool] | None = None  # [faults.gyro].stuck: the value held
        self.row_faulty = 0.0

    def bus_off(self, node: str, t_s: float) -> bool:
        """[faults.bus_off]: whether ``node`` is off the bus at ``t_s``.

        Parameters
        ----------
        node : str
            "gyro" or "fin_servos".
        t_s : float
            Simulated time, s.

        Returns
        -------
        bool
            True in the node's bus-off window.
        """
        off = self.options.bus_off
        return off is not None and off.node == node and off.start_s <= t_s < off.start_s + off.duration_s

    def gyro_silent(self, t_s: float) -> bool:
        """Whether the gyro node sends nothing at ``t_s`` (a dropout window, or bus-off).

        Parameters
        ----------
        t_s : float
            Simulated time, s.

        Returns
        -------
        bool
            True when it is silent.
        """
        for a, b in self.options.gyro_dropout_s:
            if a <= t_s < b:
                return True
        return self.bus_off("gyro", t_s)

    def update(self, plant: Plant, t_s: float) -> None:
        """At each sample: open or close the servo fault's window ([faults.servo]); count bus-off periods.

        Parameters
        ----------
        plant : Plant
            Its servos get the fault.
        t_s : float
            Simulated time of the sample, s.
        """
        sf = self.options.servo_faults
        if sf is not None:
            servo = plant.actuators.servos[sf.fin - 1]
            active = sf.start_s <= t_s < sf.start_s + sf.duration_s
            if active:
                self.counters.servo_fault_samples += 1
                if servo.fault is None:
                    servo.set_fault(sf.kind, sf.slew_rad_s)
                    self.recorder.event(t_s, f"fin {sf.fin} servo {sf.kind}")
            elif servo.fault is not None:
                servo.set_fault(None)
                self.recorder.event(t_s, f"fin {sf.fin} servo healthy again")
        off = self.options.bus_off
        if off is not None and self.bus_off(off.node, t_s):
            self.counters.bus_off_samples += 1

    def send_sample(self, sample: GyroSample, seq: int, t_s: float,
                    stamp_s: float) -> tuple[float, bool, int, int | None]:
        """Send what the faults leave of a gyro sample; `row_faulty` says whether its frame is faulty.

        [faults.gyro].delay_periods is a delay line: in the window each frame
        goes out that many periods late (so its first periods are silent), and
        the first sample after the window releases the frames still held at once,
        before its own. The answer due is the last frame's.

        Parameters
        ----------
        sample : GyroSample
            The plant's gyro sample at t_k (a dropped frame was still measured: same noise stream).
        seq : int
            The sample's seq.
        t_s : float
            Its simulated time, s.
        stamp_s : float
            The time stamp its frame carries (where the transport has one), s.

        Returns
        -------
        (value, sent, sent_ns, answer_seq) : tuple
            The value sample k's frame carries, whether it went out now, when
            the last frame went out, and the seq of the FIN_CMD to wait for
            (None: nothing went out, no answer is due).
        """
        c = self.counters
        self.row_faulty = 0.0
        if self.gyro_silent(t_s):
            if not self.bus_off("gyro", t_s):  # bus-off periods are counted by update
                c.samples_dropped += 1
            return sample.rate_rad_s, False, 0, None
        rate, over_range, sensor_fault = sample.rate_rad_s, sample.over_range, sample.fault
        flips = 0
        faults = self.options.gyro_faults
        in_window = faults is not None and faults.start_s <= t_s < faults.start_s + faults.duration_s
        if in_window:
            rng = self._rng
            if faults.drop_probability and rng.random() < faults.drop_probability:
                c.samples_dropped += 1
                return rate, False, 0, None
            if faults.bit_error_rate:
                bits = rng.random(64) < faults.bit_error_rate
                flips = int(np.packbits(bits, bitorder="little").view("<u8")[0]) if bits.any() else 0
                c.frames_corrupted += 1 if flips else 0
            if faults.stuck:  # the value of start_s; the counter runs on, the CRC is right
                if self._stuck is None:
                    self._stuck = (rate, over_range, sensor_fault)
                rate, over_range, sensor_fault = self._stuck
                c.frames_stuck += 1
                self.row_faulty = 1.0
            if faults.bias_step_rad_s:
                rate += faults.bias_step_rad_s
                c.frames_biased += 1
                self.row_faulty = 1.0
        else:
            self._stuck = None
        held = self._held
        if in_window and faults.delay_periods:
            held.append((seq, rate, over_range, sensor_fault, len(self.recorder.samples) // NFIELDS, flips))
            c.frames_delayed += 1
            self.row_faulty = 1.0
            if len(held) <= faults.delay_periods:
                return rate, False, 0, None  # the delay line's first periods: silence
            sent_ns = time.monotonic_ns()
            answer_seq = self._send_held(held.popleft(), stamp_s, sent_ns)
            return rate, False, sent_ns, answer_seq
        sent_ns = time.monotonic_ns()  # before the send: the round trip includes our own send
        while held:  # the delay window is over: what it still holds goes out at once
            self._send_held(held.popleft(), stamp_s, sent_ns)
        self.frames.send_gyro(rate, seq, over_range=over_range, sensor_fault=sensor_fault, t_s=stamp_s,
                              flip_mask=flips)
        c.samples_sent += 1
        return rate, True, sent_ns, seq

    def _send_held(self, frame: _HeldFrame, stamp_s: float, sent_ns: int) -> int:
        """Send a frame of the delay line; its truth row is marked sent now. Returns its seq."""
        seq, rate, over_range, sensor_fault, row, flips = frame
        self.frames.send_gyro(rate, seq, over_range=over_range, sensor_fault=sensor_fault, t_s=stamp_s,
                              flip_mask=flips)
        self.counters.samples_sent += 1
        samples = self.recorder.samples
        samples[row * NFIELDS + SENT] = 1.0
        samples[row * NFIELDS + SENT_NS] = sent_ns
        return seq
