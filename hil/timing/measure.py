"""The timing suite's measurements: every process side by side, over consecutive windows.

One flight of each kind spans all windows (one start-up, not one per phase):
the wall-clock flight software, the realtime ``hil run`` and the floor. The
windows are cut out of their per-cycle records by CLOCK_MONOTONIC, which the
flight logs, the simulator's trace and the floor's samples all carry
(`hil.timing.figures`). cyclictest runs once per window; the lockstep flight
flies inside the stress window, and after the windows without load.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import threading
import time
from pathlib import Path
from typing import Any

from hil.timing.commands import (
    FLOOR_LAG_NS,
    PRIORITY,
    REGRESSIONS,
    cyclictest_command,
    flightsw_wall_command,
    floor_command,
    floor_priority,
    hil_run_command,
)
from hil.timing.processes import finish, first_release_ns, kill, sleep_until, start, wait_for_files, wait_for_records
from hil.timing.stress import StressLoad

__all__ = ["REALTIME_LEAD_S", "WALL_LEAD_S", "REALTIME_PORT", "LOCKSTEP_PORT", "LOCKSTEP_QUIET_PORT",
           "LOAD_SETTLE_S", "SLACK_S", "run_measurements", "finish_pending"]

#: Of the realtime flight, before the first window opens (its first cycles).
REALTIME_LEAD_S = 0.5
#: The wall-clock flight software starts with the realtime flight, whose start-up
#: (two processes) is longer, and is stopped (SIGTERM) when the windows close;
#: its --duration is this much longer than the windows, a bound only.
WALL_LEAD_S = 120.0
#: udp_multicast ports of the simulated flights (hil run's default is 43113): the lockstep
#: flight of the stress window may still fly when the quiet one starts.
REALTIME_PORT, LOCKSTEP_PORT, LOCKSTEP_QUIET_PORT = 43121, 43122, 43123
#: From starting the load to the stress window: stress-ng forks its workers (ms) and its
#: memory writer touches its 128 MiB (~0.1 s here).
LOAD_SETTLE_S = 0.5
#: Longer than the windows need: processes that end by themselves must not end early
#: (the realtime flight's simulated time starts a little before the suite sees it).
SLACK_S = 1.0


def run_measurements(out_dir: Path, window_s: float, phases: list[str], *, target: bool,
                     regression: str | None, cpu: int, lockstep_quiet: bool, priority: int = PRIORITY,
                     config: str | None = None, config_bus: bool = False) -> dict[str, Any]:
    """Run every measurement once, over consecutive windows (quiet, then under load).

    One flight of each kind spans all windows (one start-up, not one per
    phase); the windows are cut out of their per-cycle records by
    CLOCK_MONOTONIC, which the flight logs, the simulator's trace and the
    floor's samples all carry. cyclictest runs once per window. The lockstep
    flight runs inside the stress window (more load to the other figures),
    and once more after the windows without load if ``lockstep_quiet`` or
    if there is no stress window.

    Parameters
    ----------
    out_dir : Path
    window_s : float
        Seconds of each window.
    phases : list of str
        ``quiet`` and/or ``stress``, in order.
    target : bool
        No simulator: no realtime or lockstep flight.
    regression : str, optional
        A `REGRESSIONS` key to inject into the wall-clock flight software.
    cpu : int
        CPU of the executive, the floor and cyclictest.
    lockstep_quiet : bool
        Also fly the lockstep flight after the windows, without load (not in ``--quick``:
        its time); with a stress window it flies inside that one in any case.
    priority : int
        SCHED_FIFO priority of the executive and cyclictest (the floor's: `floor_priority`).
    config : str, optional
        Flight config of the wall-clock flight software (default: the shipped one).
    config_bus : bool
        Its config's [bus] instead of a virtual bus.

    Returns
    -------
    dict
        ``windows`` ({phase: (start_ns, end_ns)}), ``dir``, ``load``, ``errors``, ``marks_s``
        (when each step happened, s since the start) and ``pending`` (the realtime ``hil run``,
        whose flight is over and its files written, still scoring it: `finish_pending`);
        `hil.timing.figures.window_figures` reads the rest from the files.

    Raises
    ------
    SuiteError
        A measurement could not start.
    """
    d = out_dir / "raw"
    shutil.rmtree(d, ignore_errors=True)  # the suite's own: a stale flight log would look like a started one
    d.mkdir(parents=True)
    generator = StressLoad(window_s * len(phases) + 120.0) if "stress" in phases else None
    run = _Measurement(d, window_s, phases, target, cpu, priority, generator)
    try:
        t_open = run.start_flights(REGRESSIONS[regression] if regression else [], config, config_bus)
        run.fly_windows(t_open)
        run.wind_down(lockstep_quiet)
    except BaseException:
        run.release(failed=True)
        raise
    run.release(failed=False)
    run.result["wall_s"] = time.monotonic() - run.t0
    return run.result


def finish_pending(m: dict[str, Any]) -> None:
    """Wait for the processes `run_measurements` left scoring (``m["pending"]``); errors go to ``m["errors"]``.

    Parameters
    ----------
    m : dict
        `run_measurements`' result.
    """
    for name, proc in m.pop("pending", {}).items():
        finish(proc, name, 120.0, m["errors"], ok=(0, 1))


def _import_pyplot() -> None:
    from hil.timing.plots import import_pyplot

    import_pyplot()


class _Measurement:
    """One `run_measurements` call: its processes, its result and its step marks (s since its start)."""

    def __init__(self, d: Path, window_s: float, phases: list[str], target: bool, cpu: int, priority: int,
                 generator: StressLoad | None) -> None:
        self.d, self.window_s, self.phases, self.target = d, window_s, phases, target
        self.cpu, self.priority, self.generator = cpu, priority, generator
        self.cyclictest = shutil.which("cyclictest")
        self.span_s = len(phases) * window_s + ("stress" in phases) * LOAD_SETTLE_S
        self.errors: list[str] = []
        self.result: dict[str, Any] = {"dir": d, "windows": {}, "errors": self.errors, "target": target,
                                       "load": generator.kind if generator else None, "cyclictest": {},
                                       "lockstep_phases": []}
        self.procs: dict[str, subprocess.Popen] = {}
        self.stopper: threading.Thread | None = None
        self.pin: list[str] = []
        self.t0 = time.monotonic()
        self.marks = self.result["marks_s"] = {}

    def mark(self, name: str) -> None:
        """Step ``name`` happened now (``marks_s``, s since the start: timing.json's ``steps_s``)."""
        self.marks[name] = round(time.monotonic() - self.t0, 3)

    def _start(self, name: str, cmd: list[str], stem: str) -> None:
        """Start ``cmd`` as ``procs[name]``, its output to ``raw/<stem>.stdout.txt`` and ``.stderr.txt``."""
        self.procs[name] = start(cmd, self.d / f"{stem}.stdout.txt", self.d / f"{stem}.stderr.txt")

    def start_flights(self, sets: list[str], config: str | None, config_bus: bool) -> float:
        """Start the realtime and wall-clock flights, then the floor once both fly; returns when
        the first window may open (CLOCK_MONOTONIC, s)."""
        d = self.d
        if not self.target:
            rt_s = REALTIME_LEAD_S + self.span_s + SLACK_S
            # Off the executive's CPU: its flight software, at the same SCHED_FIFO priority, would hold
            # that CPU from the executive (SCHED_FIFO does not preempt its equal) unseen by the floor.
            others = sorted(os.sched_getaffinity(0) - {self.cpu})
            self.pin = ["taskset", "-c", ",".join(map(str, others))] if others and shutil.which("taskset") else []
            self.result["realtime_cpus"] = others if self.pin else None
            self._start("realtime", self.pin + hil_run_command("realtime_nominal", rt_s, d / "realtime",
                                                               REALTIME_PORT), "realtime")
        # Both start up at once; the wall flight flies until SIGTERM once the windows closed
        # (its --duration only bounds a run whose suite died).
        wall_s = self.span_s + SLACK_S + WALL_LEAD_S
        self._start("wall", flightsw_wall_command(wall_s, d / "wall_flight.log", d / "wall_summary.json",
                                                  self.cpu, sets, priority=self.priority, config=config,
                                                  config_bus=config_bus), "wall")
        t_open = wait_for_records(d / "wall_flight.log", self.procs, 60.0) + 0.5
        self.mark("wall_first_record")
        wall_origin_ns = first_release_ns(d / "wall_flight.log")
        if not self.target:
            t_rt = wait_for_records(d / "realtime" / "flight.log", self.procs, 120.0, fresh=True)
            self.mark("realtime_first_fresh")
            t_open = max(t_open, t_rt + REALTIME_LEAD_S)
        self.procs["floor"] = start(floor_command(t_open - time.monotonic() + self.span_s + 0.3, self.cpu,
                                                  d / "floor_samples.bin", wall_origin_ns + FLOOR_LAG_NS,
                                                  floor_priority(self.priority)),
                                    d / "floor.json", d / "floor.stderr.txt")
        return t_open

    def fly_windows(self, t_open: float) -> None:
        """The windows, one after the other from ``t_open`` (the floor is up within a few ms)."""
        t_cursor = t_open
        for n, phase in enumerate(self.phases):
            sleep_until(t_cursor)
            if phase == "stress" and self.generator is not None:
                self.generator.start()
                t_cursor += LOAD_SETTLE_S
                sleep_until(t_cursor)
            start_ns = time.monotonic_ns()
            self.mark(f"{phase}_open")
            self._open_window(phase)
            if n == len(self.phases) - 1:  # matplotlib's import (1-3 s) off the reports' critical path
                threading.Thread(target=_import_pyplot, daemon=True).start()
            t_cursor += self.window_s
            sleep_until(t_cursor)
            self.result["windows"][phase] = (start_ns, time.monotonic_ns())
            self.mark(f"{phase}_close")

    def _open_window(self, phase: str) -> None:
        """What runs in this window only: cyclictest, and in the stress window the lockstep flight."""
        if self.cyclictest:
            self._start(f"cyclictest_{phase}", cyclictest_command(self.cyclictest, self.window_s, self.cpu,
                                                                  self.d / f"cyclictest_{phase}.json",
                                                                  self.priority), f"cyclictest_{phase}")
        if phase == "stress" and not self.target:
            # The lockstep flight inside the stress window: to the windows' figures it is more
            # load (SCHED_OTHER, off the executive's CPU), and it costs the suite no time of its own.
            self.result["lockstep_phases"].append("stress")
            self._start("lockstep (stress)", self.pin + hil_run_command("nominal", self.window_s,
                                                                        self.d / "lockstep_stress", LOCKSTEP_PORT),
                        "lockstep_stress")

    def wind_down(self, lockstep_quiet: bool) -> None:
        """The windows closed: stop the wall flight and the load, fly the quiet lockstep flight, wait
        for every process but the realtime ``hil run`` still scoring (left in ``pending``)."""
        procs = self.procs
        if procs["wall"].poll() is None:
            procs["wall"].send_signal(signal.SIGTERM)  # a clean stop: its summary and log are written
        if self.generator is not None:  # stress-ng takes seconds to end its workers: not on the critical path
            self.stopper = threading.Thread(target=self.generator.stop, daemon=True)
            self.stopper.start()
        # A quiet lockstep flight after the windows, beside the other flights' tails (not
        # measured): without a stress window (--load none), or in the full suite.
        if not self.target and (lockstep_quiet or "stress" not in self.phases):
            self.result["lockstep_phases"].append("quiet")
            self._start("lockstep (quiet)", hil_run_command("nominal", self.window_s, self.d / "lockstep_quiet",
                                                            LOCKSTEP_QUIET_PORT), "lockstep_quiet")
        if "realtime" in procs:
            # Its flight log and the simulator's trace are complete once both summaries are
            # written; `hil run` then scores the flight for seconds, beside the suite's reports.
            rt = procs.pop("realtime")
            wait_for_files([self.d / "realtime" / "sim_summary.json", self.d / "realtime" / "flightsw_summary.json"],
                           rt, 60.0 + SLACK_S)
            self.result["pending"] = {"realtime": rt}
            self.mark("realtime_flown")
        for name, proc in procs.items():
            finish(proc, name, 120.0 + WALL_LEAD_S, self.errors, ok=(0, 1) if name.startswith("lockstep") else (0,))
            self.mark(f"{name}_ended")
        if self.stopper is not None:
            self.stopper.join(15.0)
            self.mark("load_stopped")

    def release(self, failed: bool) -> None:
        """Kill what still runs; if the run ``failed`` (an exception), also the realtime ``hil run``
        left scoring."""
        for proc in self.procs.values():
            if proc.poll() is None:
                kill(proc)
        if self.generator is not None:
            self.generator.stop()
        if failed:
            for proc in self.result.get("pending", {}).values():
                kill(proc)
