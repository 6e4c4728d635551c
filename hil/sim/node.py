"""The simulator node: the gyro (node 2) and the fin servos (node 3) of the ICD, driven by the ``sim`` models::

    FIN_CMD in -> fin servos (dynamics, limits) -> airframe at the physics step -> gyro -> GYRO_PITCH_RATE out
                  FIN_POS out (100 Hz, seq = last FIN_CMD applied), NODE_STATUS of nodes 2 and 3 (1 Hz)

:class:`SimNode` owns the plant, the truth recorder, the counters and the
devices' fault channel, and gives the steps of one sample period (physics,
command applied, devices' frames, misses and answers) that the lockstep and
real-time loops (:mod:`hil.sim.loops`) are made of; it writes the truth trace
and the end-of-run summary. It does not know its transport
(:class:`hil.sim.link.SimDeviceLink`).
"""

from __future__ import annotations

import gc
import logging
import time
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from flightsw.base.errors import ConfigError
from flightsw.control.airframe import AirframeConfig
from flightsw.devices.link import FinFrame, NodeId, NodeState
from hil.sim.faults import DeviceFaults
from hil.sim.flown_plant import build_plant
from hil.sim.link import SimDeviceLink
from hil.sim.loops import SimLoops
from hil.sim.options import SimOptions
from hil.sim.truth import SimCounters, TruthRecorder

__all__ = ["SimNode", "PROGRESS_INTERVAL_S"]

_log = logging.getLogger("hil.sim")

#: Progress lines on --progress-fd at most this often (wall clock).
PROGRESS_INTERVAL_S = 0.2


class SimNode(SimLoops):
    """The simulated gyro and fin servos on one transport (see the module docstring).

    Parameters
    ----------
    cfg : AirframeConfig
        Airframe config (with any overrides already merged).
    options : SimOptions
        The run's options (checked here).
    frames : SimDeviceLink
        The devices' side of the transport: CAN frames on a bus (`hil.sim.can_frames.DeviceFrames`),
        or PX4-style HIL MAVLink (`hil.sim.mavlink_frames.MavlinkDeviceFrames`).
    progress : callable(sim_time_s, duration_s or None), optional
        Called at most every PROGRESS_INTERVAL_S of wall time.

    Raises
    ------
    ConfigError
        A bad option, a sample time that is no whole number of physics steps, or a plant
        parameter the simulator refuses.
    """

    def __init__(self, cfg: AirframeConfig, options: SimOptions, frames: SimDeviceLink,
                 progress: Callable[[float, float | None], None] | None = None) -> None:
        options.check()
        self.cfg = cfg
        self.options = options
        self.frames = frames
        self.recorder = TruthRecorder()
        self.counters = SimCounters()
        self.progress = progress
        self.sample_time_s = cfg.timing.sample_time_s
        self.physics_step_s = cfg.simulation.physics_step_s
        self.steps_per_sample = round(self.sample_time_s / self.physics_step_s)
        if abs(self.steps_per_sample * self.physics_step_s - self.sample_time_s) > 1e-9:
            raise ConfigError(f"{cfg.source}: [timing].sample_time_s {self.sample_time_s} is not a whole "
                              f"number of [simulation].physics_step_s {self.physics_step_s}")
        lockstep = options.time_mode == "lockstep"
        delay_s = (cfg.timing.computational_delay_s if options.computational_delay_s is None
                   else options.computational_delay_s)
        # Lockstep: T_d is the plant's delay line. Real time: the delay is real, so none here.
        self.command_delay_s = delay_s if lockstep else 0.0
        self.plant = build_plant(cfg, options, self.command_delay_s)
        self.fin_limit_rad = cfg.actuator.fin_limit_rad
        self.faults = DeviceFaults(options, frames, self.recorder, self.counters)
        self._stop = False
        self._last_applied_seq = 0
        # Lockstep: seq = k from 0, so that the flight log is the same in every run. Real time:
        # what the transport says (frames.realtime_seq_offset: CAN starts past the last FIN_CMD heard).
        self._seq_offset = 0
        # Real time, streamed start: the transport's time stamp of sample k is (k + this) T_s,
        # and the loop starts at sample _first_k (the samples before it were streamed at rest).
        self._stamp_offset_s = 0.0
        self._first_k = 0
        self._misses_in_row = 0
        self._silent = False
        self._last_progress = 0.0
        self.loop_wall_s = 0.0
        self.startup_wait_s = 0.0

    # -- control -------------------------------------------------------------------------------
    def request_stop(self) -> None:
        """End the run after the current sample (safe from a signal handler)."""
        self._stop = True

    def run(self) -> None:
        """Run in the configured time mode, with the garbage collector out of the loop.

        As in the flight software's executive: a generation-2 collection walks
        every object numpy, scipy and cantools brought in and can stall the
        process for over 10 ms, a missed gyro deadline in real time. The loop
        makes no reference cycles, so reference counting frees everything.

        Raises
        ------
        StartupTimeout
            The flight software was not heard within ``startup_timeout_s`` (or a stop came first).
        """
        gc.collect()
        gc.freeze()
        gc.disable()
        try:
            if self.options.time_mode == "lockstep":
                self.run_lockstep()
            else:
                self.run_realtime()
        finally:
            gc.unfreeze()
            gc.enable()

    # -- one sample period ---------------------------------------------------------------------
    def _n_samples(self) -> int | None:
        d = self.options.duration_s
        return None if d is None else int(round(d / self.sample_time_s))

    def _seq(self, k: int) -> int:
        """GYRO_PITCH_RATE seq of sample k."""
        return (k + self._seq_offset) & 0xFF

    def _step(self, n: int) -> None:
        plant, rec = self.plant, self.recorder
        for _ in range(n):
            plant.step(1)
            rec.physics_point(plant)

    def _apply(self, fin_cmd: FinFrame) -> None:
        if self.faults.bus_off("fin_servos", self.plant.time_s):  # bus-off: the servos hear nothing
            self.counters.fin_cmds_ignored += 1
            return
        self.plant.set_fin_commands(*fin_cmd.fins_rad)
        self._last_applied_seq = fin_cmd.seq

    def _device_frames(self, k: int, t_s: float, fin_pos: bool = True) -> None:
        """FIN_POS every sample, NODE_STATUS of both devices once per simulated second."""
        frames = self.frames
        servos_on = not self.faults.bus_off("fin_servos", t_s)  # a bus-off node sends nothing at all
        if fin_pos and servos_on:
            frames.send_fin_pos(self.plant.fin_positions_rad, self._last_applied_seq)
        per_second = max(1, round(1.0 / self.sample_time_s))
        if k % per_second == 0:
            if not self.faults.gyro_silent(t_s):  # a silent gyro node sends nothing at all
                frames.send_status(NodeId.GYRO, int(t_s), NodeState.OPERATIONAL)
            if servos_on:
                frames.send_status(NodeId.FIN_SERVOS, int(t_s), NodeState.OPERATIONAL)

    def _send_sample(self, k: int, t_s: float) -> tuple[float, bool, int, int | None]:
        """Sample the gyro at t_k and send what the faults leave of it (`DeviceFaults.send_sample`)."""
        sample = self.plant.sample_gyro()  # a dropped frame was still measured: same noise stream
        return self.faults.send_sample(sample, self._seq(k), t_s, t_s + self._stamp_offset_s)

    def _miss(self, t_s: float) -> None:
        c = self.counters
        c.missed_cycles += 1
        self._misses_in_row += 1
        if self._misses_in_row == self.options.not_answering_after_misses:
            c.not_answering_reports += 1
            text = (f"flight software not answering: {self._misses_in_row} samples in a row without "
                    f"FIN_CMD; holding the last command (seq {self._last_applied_seq}) and stepping on")
            _log.warning("t = %.2f s: %s", t_s, text)
            self.recorder.event(t_s, text)
            self._silent = True

    def _answered(self, t_s: float) -> None:
        self.counters.answered += 1
        self._misses_in_row = 0
        if self._silent:
            self._silent = False
            _log.warning("t = %.2f s: flight software answering again", t_s)
            self.recorder.event(t_s, "flight software answering again")

    def _report_progress(self, t_s: float, force: bool = False) -> None:
        if self.progress is None:
            return
        now = time.monotonic()
        if force or now - self._last_progress >= PROGRESS_INTERVAL_S:
            self._last_progress = now
            self.progress(t_s, self.options.duration_s)

    # -- results -------------------------------------------------------------------------------
    def summary(self) -> dict[str, Any]:
        """Counters, timing and latency (gyro sent -> FIN_CMD received, this side).

        Returns
        -------
        dict
            The counters of `SimCounters` (but the latencies), the time mode, simulated
            and wall time, the real-time factor, the start-up wait, the round trip's
            percentiles (ms), the transport's counters (``can``) and the last seq applied.
        """
        c = self.counters
        lat = np.asarray(c.latency_ns, dtype=float) / 1e6
        sim_time_s = self.plant.time_s
        out = {k: v for k, v in asdict(c).items() if k != "latency_ns"}
        out.update({
            "time_mode": self.options.time_mode,
            "sim_time_s": sim_time_s,
            "loop_wall_s": self.loop_wall_s,
            "real_time_factor": sim_time_s / self.loop_wall_s if self.loop_wall_s > 0 else None,
            "startup_wait_s": self.startup_wait_s,
            "round_trip_ms": ({"p50": float(np.percentile(lat, 50)), "p99": float(np.percentile(lat, 99)),
                               "max": float(lat.max()), "n": int(lat.size)} if lat.size else None),
            "can": self.frames.counters(),
            "last_applied_seq": self._last_applied_seq,
        })
        return out

    def meta(self) -> dict[str, Any]:
        """What the truth trace stores beside its arrays.

        Returns
        -------
        dict
            The options, the summary, the airframe config's source and the timing constants.
        """
        return {"options": asdict(self.options), "summary": self.summary(),
                "airframe_config": self.cfg.source, "sample_time_s": self.sample_time_s,
                "physics_step_s": self.physics_step_s, "command_delay_s": self.command_delay_s,
                "fin_limit_rad": self.fin_limit_rad, "with_delay_line": self.command_delay_s > 0}

    def save_trace(self, path: str | Path) -> None:
        """Write the truth trace (`TruthRecorder.save`).

        Parameters
        ----------
        path : str or Path
            The ``.npz`` file.
        """
        self.recorder.save(path, self.meta())
