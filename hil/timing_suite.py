"""Timing qualification of the flight software on this machine, judged against its own floor.

Each phase (``quiet``, then ``stress`` under stress-ng or the suite's own CPU
and memory hogs) runs side by side, in one window:

* ``flightsw run --clock wall`` (SCHED_FIFO where permitted, pinned to the
  last CPU): the executive's period error and the control group's execution
  time, per cycle from its flight log;
* ``hil run realtime_nominal`` (the gyro-triggered clock, simulator over the
  real bus): gyro frame -> FIN_CMD latency per cycle and the simulator's
  round trip per sample;
* the floor: ``python -m flightsw.timing.sleep_floor`` (a bare loop on the
  same clock, CPU and priority) always, and ``cyclictest`` at the same period
  and priority where installed;

and ``hil run nominal`` in lockstep for its real-time factor, inside the
stress window (SCHED_OTHER, off the executive's CPU: more load), and in the
full suite once more after the windows, without load. Criteria
(hil.timing_criteria) are ratios or budgets against the floor of the same
window. Reports in the output directory: junit.xml, timing.json, summary.md
and PNG plots. ``--target`` leaves out the simulator and the namespace: the
executive and the floor only, as on the flight computer, at the flight
config's own SCHED_FIFO priority and CPU (``--config FILE``, default the
shipped one) on a virtual bus (``--config-bus``: the config's own). The suite's
own form runs the executive at `PRIORITY` (89), above the flight software of
other jobs on a shared CI machine. ``timing.json`` records where the wall time
went (``steps_s``, ``breakdown_s``).

Exit status: 0 every criterion passed, 1 one failed, 2 a config error (``--config``),
3 the suite could not run.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

from hil.timing_criteria import (
    Criterion,
    judge_cycles,
    judge_exec_time,
    judge_latency,
    judge_lockstep_rtf,
    judge_period_error,
    judge_round_trip,
    judge_slips,
    percentiles_us,
)

__all__ = ["EXIT_PASS", "EXIT_FAIL", "EXIT_CONFIG", "EXIT_RUN", "QUICK_WINDOW_S", "FULL_WINDOW_S", "REGRESSIONS",
           "add_arguments", "main", "run_suite"]

EXIT_PASS, EXIT_FAIL, EXIT_CONFIG, EXIT_RUN = 0, 1, 2, 3
#: Seconds of each measurement window: --quick gives >= 5000 cycles at 100 Hz per criterion.
QUICK_WINDOW_S = 50.5
FULL_WINDOW_S = 300.0
#: SCHED_FIFO priority of the executive and cyclictest in the suite's own (CI) form: above
#: the shipped flight config's 80, which every other flight-software process on a shared CI
#: machine runs at (this VM: other jobs' tests). SCHED_FIFO does not preempt its equal, and
#: the floor one above would not see such a process holding the executive's CPU: in one run
#: a flight-software test of another job did (an 8 ms late release, the floor on time, a
#: FAIL). The software behaves the same at any priority that no competitor holds; with
#: ``--target`` the suite runs at the flight config's own priority (there a competitor at
#: it is a finding).
PRIORITY = 89
#: The bare loop's: one above, on the same CPU. The stalls of this VM hit one
#: vCPU at a time (a floor on the other CPU missed a 46 ms stall of the flight
#: software's), so the floor must share the CPU; at the same priority a control
#: task holding the CPU would delay the floor as much as itself (SCHED_FIFO does
#: not preempt its equal) and a criterion relative to the floor would excuse it.
#: One above, the floor preempts the software, and only the host delays it.
FLOOR_PRIORITY = PRIORITY + 1


def floor_priority(priority: int) -> int:
    """The floor's SCHED_FIFO priority for an executive at ``priority``: one above (0 stays 0).

    Parameters
    ----------
    priority : int

    Returns
    -------
    int
    """
    return min(99, priority + 1) if priority > 0 else 0
#: The floor's releases this long after the executive's (its grid, phase-locked):
#: a host stall that makes the executive later than T_s/2 then covers the
#: floor's release too, and makes it later than T_s/2 - 1 ms > T_s/4. A floor at
#: a free phase samples a stall shorter than T_s only with probability D/T_s.
FLOOR_LAG_NS = 1_000_000


def stall_events(late_ns, skipped, threshold_ns: int) -> int:
    """Stalls of a loop on an absolute grid: releases later than ``threshold_ns``, plus releases
    with points skipped before them that do not just follow such a late one (one stall, once).

    Parameters
    ----------
    late_ns : array_like
        Each release's lateness (the wall clock's period error), ns.
    skipped : array_like
        Release points skipped before each release.
    threshold_ns : int

    Returns
    -------
    int
    """
    import numpy as np

    late = np.asarray(late_ns) > threshold_ns
    skip = np.asarray(skipped) > 0
    after_late = np.concatenate([[False], late[:-1]]) if late.size else late
    return int(late.sum() + (skip & ~late & ~after_late).sum())
PERIOD_S = 0.01
#: --inject-regression KIND -> flightsw --set options ([debug], flightsw.app.debug_stall):
#: every control cycle from 1 s on sleeps 4 ms more (a control task running long).
REGRESSIONS = {
    "slow-control": ["debug.stall_control_after_s=1.0", "debug.stall_cycle_s=0.004"],
}
#: stress-ng as the issue and hil.load run it: 2 busy loops and one memory writer.
STRESS_CPU_WORKERS, STRESS_VM_WORKERS, STRESS_VM_MIB = 2, 1, 128

_HOG_CPU = "while True: pass"
_HOG_MEM = ("b = bytearray({mib} << 20)\n"
            "while True:\n"
            "    for i in range(0, len(b), 4096): b[i] = (b[i] + 1) & 255\n")


class SuiteError(Exception):
    """A measurement could not run (exit status 3)."""


# ------------------------------------------------------------------------------------ load
class Load:
    """stress-ng where installed, else CPU and memory hog processes at normal priority.

    Parameters
    ----------
    duration_s : float
        Upper bound of its life (stress-ng's --timeout); `stop` ends it earlier.
    """

    def __init__(self, duration_s: float) -> None:
        from hil.load import LoadGenerator, LoadSection

        self.generator = None
        self.hogs: list[subprocess.Popen] = []
        if shutil.which("stress-ng"):
            section = LoadSection(start_s=0.0, duration_s=duration_s, cpu_workers=STRESS_CPU_WORKERS,
                                  vm_workers=STRESS_VM_WORKERS, vm_bytes_mib=STRESS_VM_MIB)
            self.generator = LoadGenerator(section)
            self.kind = " ".join(self.generator.command)
        else:
            self.kind = (f"own hogs: {STRESS_CPU_WORKERS} CPU loops, {STRESS_VM_WORKERS} writer of "
                         f"{STRESS_VM_MIB} MiB (stress-ng not installed)")

    def start(self) -> None:
        """Start the load."""
        if self.generator is not None:
            self.generator.poll(0.0)
            return
        codes = [_HOG_CPU] * STRESS_CPU_WORKERS + [_HOG_MEM.format(mib=STRESS_VM_MIB)] * STRESS_VM_WORKERS
        self.hogs = [subprocess.Popen([sys.executable, "-c", code], stdin=subprocess.DEVNULL) for code in codes]

    def stop(self) -> None:
        """End the load."""
        if self.generator is not None:
            self.generator.stop()
        for hog in self.hogs:
            hog.kill()
            hog.wait()
        self.hogs = []


# ------------------------------------------------------------------------------------ commands
def _python_m(module: str, *args: str) -> list[str]:
    return [sys.executable, "-m", module, *args]


def flightsw_wall_command(window_s: float, log: Path, summary: Path, cpu: int, extra_sets: list[str], *,
                          priority: int = PRIORITY, config: str | None = None,
                          config_bus: bool = False) -> list[str]:
    """``flightsw run`` on the wall clock with no gyro (standby): the executive on its own.

    Parameters
    ----------
    window_s : float
    log, summary : Path
        Flight log and summary JSON to write.
    cpu : int
        CPU to pin it to (the floor runs on the same one).
    extra_sets : list of str
        More ``--set`` options (the injected regression).
    priority : int
        Its SCHED_FIFO priority.
    config : str, optional
        The flight config (default: the shipped one).
    config_bus : bool
        Use the config's [bus] (the real CAN interface) instead of a python-can virtual bus.

    Returns
    -------
    list of str
    """
    cmd = _python_m("flightsw", "run", *(["--config", config] if config else []))
    if not config_bus:  # nothing goes on a real bus: the executive has no gyro, in standby
        cmd += ["--can-interface", "virtual", "--can-channel", "timing-suite"]
    cmd += ["--clock", "wall", "--duration", f"{window_s:g}", "--log", str(log),
            "--summary-json", str(summary), "--set", f"realtime.cpu_affinity=[{cpu}]",
            "--set", f"realtime.sched_fifo_priority={priority}"]
    for item in extra_sets:
        cmd += ["--set", item]
    return cmd


def floor_command(window_s: float, cpu: int, samples: Path, align_ns: int | None = None,
                  priority: int = FLOOR_PRIORITY) -> list[str]:
    """The bare loop: same clock, period and CPU as the executive, one priority above (`floor_priority`).

    Parameters
    ----------
    window_s : float
    cpu : int
    samples : Path
        Gets its per-release period errors.
    align_ns : int, optional
        Its release grid (`FLOOR_LAG_NS` after the executive's).
    priority : int
        Its SCHED_FIFO priority.

    Returns
    -------
    list of str
    """
    cmd = _python_m("flightsw.timing.sleep_floor", "--duration", f"{window_s:g}", "--priority", str(priority),
                    "--cpu", str(cpu), "--json", "--samples", str(samples))
    return cmd + (["--align-ns", str(align_ns)] if align_ns is not None else [])


def cyclictest_command(exe: str, window_s: float, cpu: int, out_json: Path, priority: int = PRIORITY) -> list[str]:
    """cyclictest for one window (its loops) at the executive's period and priority, one thread on its CPU.

    A histogram to 10 ms (-h) gives its distribution; later wake-ups count as its overflows.

    Parameters
    ----------
    exe : str
    window_s : float
    cpu : int
    out_json : Path
    priority : int
        The executive's SCHED_FIFO priority.

    Returns
    -------
    list of str
    """
    return [exe, "-q", "-l", str(max(1, round(window_s / PERIOD_S))), "-p", str(priority),
            "-i", str(round(PERIOD_S * 1e6)),
            "-t1", "-m", "-a", str(cpu), "-h", str(round(PERIOD_S * 1e6)), "--json", str(out_json)]


def hil_run_command(scenario: str, window_s: float, out: Path, port: int) -> list[str]:
    """``hil run SCENARIO`` with its duration set to the window.

    Parameters
    ----------
    scenario : str
    window_s : float
        Simulated seconds.
    out : Path
    port : int
        Its udp_multicast port: two flights at once in one namespace must not hear each other.

    Returns
    -------
    list of str
    """
    return _python_m("hil", "run", scenario, "--duration", f"{window_s:g}", "--out", str(out), "--no-progress",
                     "--bus-port", str(port))


# ------------------------------------------------------------------------------------ parsing
def read_cyclictest(path: Path) -> dict[str, Any]:
    """cyclictest's JSON: its cycles, max and the histogram's percentiles (µs).

    Parameters
    ----------
    path : Path

    Returns
    -------
    dict
        ``cycles``, ``max_us``, ``p50_us``, ``p99_us``, ``p999_us``, ``stalls`` (wake-ups
        later than a quarter period) and ``histogram_us`` ({latency: count}).
    """
    import numpy as np

    data = json.loads(path.read_text())
    thread = data["thread"]["0"]
    hist = {int(k): int(v) for k, v in thread.get("histogram", {}).items()}
    cycles = int(thread["cycles"])
    overflow = max(0, cycles - sum(hist.values()))  # beyond the histogram's 10 ms
    values = np.repeat(np.array(list(hist), dtype=float), list(hist.values())) if hist else np.zeros(0)
    values = np.concatenate([values, np.full(overflow, float(thread["max"]))])
    pct = np.percentile(values, [50, 99, 99.9]) if values.size else [0.0, 0.0, 0.0]
    quarter_us = PERIOD_S * 1e6 / 4
    return {"cycles": cycles, "max_us": float(thread["max"]), "p50_us": float(pct[0]), "p99_us": float(pct[1]),
            "p999_us": float(pct[2]), "stalls": int(np.count_nonzero(values > quarter_us)),
            "histogram_us": hist}


def _read_samples(path: Path):
    import numpy as np

    return np.fromfile(path, dtype="<i8") if path.is_file() else np.zeros(0, dtype="<i8")


# ------------------------------------------------------------------------------------ a phase
def _start(cmd: list[str], stdout_path: Path, stderr_path: Path) -> subprocess.Popen:
    # Its own process group: `_kill` must reach what it starts (hil run's simulator and flight software).
    with open(stdout_path, "w") as out, open(stderr_path, "w") as err:
        return subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=out, stderr=err, start_new_session=True)


def _kill(proc: subprocess.Popen) -> None:
    """SIGKILL a child's whole process group (a run that failed half-way leaves no orphan at SCHED_FIFO)."""
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    proc.wait()


def _finish(proc: subprocess.Popen, name: str, timeout_s: float, errors: list[str], ok=(0,)) -> int | None:
    try:
        code = proc.wait(timeout_s)
    except subprocess.TimeoutExpired:
        _kill(proc)
        errors.append(f"{name} did not end within {timeout_s:.0f} s: killed")
        return None
    if code not in ok:
        errors.append(f"{name} exited with status {code}")
    return code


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


def _wait_for_records(path: Path, procs: dict[str, subprocess.Popen], timeout_s: float,
                      fresh: bool = False) -> float:
    """CLOCK_MONOTONIC when the flight log at ``path`` has its first record (``fresh``: its first
    record of a cycle with a new gyro sample; a gyro clock releases on its watchdog before that)."""
    import struct

    magic = b"DMPFCLOG 1\n"
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            data = path.read_bytes()
            nl = data.index(b"\n", len(magic))
            header = json.loads(data[len(magic):nl])
            size, body = header["record_size"], data[nl + 1:]
            if len(body) >= size and not fresh:
                return time.monotonic()
            if len(body) >= size:
                column = header["fields"].index("sample_fresh")
                records = struct.iter_unpack(header["struct"], body[:len(body) // size * size])
                if any(rec[column] for rec in records):
                    return time.monotonic()
        except (OSError, ValueError, KeyError):
            pass
        for name, proc in procs.items():
            if proc.poll() is not None:
                raise SuiteError(f"{name} exited with status {proc.returncode} before {path.name} had a record")
        time.sleep(0.05)
    raise SuiteError(f"no record in {path} within {timeout_s:.0f} s")


def _first_release_ns(path: Path) -> int:
    """release_ns of a flight log's first record."""
    import struct

    from flightsw.app.flight_log import MAGIC

    data = path.read_bytes()
    nl = data.index(b"\n", len(MAGIC))
    header = json.loads(data[len(MAGIC):nl])
    record = struct.unpack_from(header["struct"], data, nl + 1)
    return int(record[header["fields"].index("release_ns")])


def _sleep_until(t_s: float) -> None:
    delay = t_s - time.monotonic()
    if delay > 0:
        time.sleep(delay)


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
    priority : int
        SCHED_FIFO priority of the executive and cyclictest (the floor's: `floor_priority`).
    config : str, optional
        Flight config of the wall-clock flight software (default: the shipped one).
    config_bus : bool
        Its config's [bus] instead of a virtual bus.
    lockstep_quiet : bool
        Also fly the lockstep flight after the windows, without load (not in ``--quick``:
        its time); with a stress window it flies inside that one in any case.

    Returns
    -------
    dict
        ``windows`` ({phase: (start_ns, end_ns)}), ``dir``, ``load``, ``errors``, ``marks_s``
        (when each step happened, s since the start) and ``pending`` (the realtime ``hil run``,
        whose flight is over and its files written, still scoring it: `finish_pending`);
        `window_figures` reads the rest from the files.

    Raises
    ------
    SuiteError
        A measurement could not start.
    """
    d = out_dir / "raw"
    shutil.rmtree(d, ignore_errors=True)  # the suite's own: a stale flight log would look like a started one
    d.mkdir(parents=True)
    errors: list[str] = []
    sets = REGRESSIONS[regression] if regression else []
    generator = Load(window_s * len(phases) + 120.0) if "stress" in phases else None
    cyclictest = shutil.which("cyclictest")
    span_s = len(phases) * window_s + ("stress" in phases) * LOAD_SETTLE_S
    result: dict[str, Any] = {"dir": d, "windows": {}, "errors": errors, "target": target,
                              "load": generator.kind if generator else None, "cyclictest": {},
                              "lockstep_phases": []}
    procs: dict[str, subprocess.Popen] = {}
    stopper: threading.Thread | None = None
    pin: list[str] = []
    t0 = time.monotonic()
    marks = result["marks_s"] = {}

    def mark(name: str) -> None:
        marks[name] = round(time.monotonic() - t0, 3)

    try:
        if not target:
            rt_s = REALTIME_LEAD_S + span_s + SLACK_S
            # Off the executive's CPU: its flight software, at the same SCHED_FIFO priority, would hold
            # that CPU from the executive (SCHED_FIFO does not preempt its equal) unseen by the floor.
            others = sorted(os.sched_getaffinity(0) - {cpu})
            pin = ["taskset", "-c", ",".join(map(str, others))] if others and shutil.which("taskset") else []
            result["realtime_cpus"] = others if pin else None
            procs["realtime"] = _start(pin + hil_run_command("realtime_nominal", rt_s, d / "realtime",
                                                             REALTIME_PORT),
                                       d / "realtime.stdout.txt", d / "realtime.stderr.txt")
        # Both start up at once; the wall flight flies until SIGTERM once the windows closed
        # (its --duration only bounds a run whose suite died).
        wall_s = span_s + SLACK_S + WALL_LEAD_S
        procs["wall"] = _start(flightsw_wall_command(wall_s, d / "wall_flight.log", d / "wall_summary.json",
                                                     cpu, sets, priority=priority, config=config,
                                                     config_bus=config_bus),
                               d / "wall.stdout.txt", d / "wall.stderr.txt")
        t_open = _wait_for_records(d / "wall_flight.log", procs, 60.0) + 0.5
        mark("wall_first_record")
        wall_origin_ns = _first_release_ns(d / "wall_flight.log")
        if not target:
            t_rt = _wait_for_records(d / "realtime" / "flight.log", procs, 120.0, fresh=True)
            mark("realtime_first_fresh")
            t_open = max(t_open, t_rt + REALTIME_LEAD_S)
        procs["floor"] = _start(floor_command(t_open - time.monotonic() + span_s + 0.3, cpu,
                                              d / "floor_samples.bin", wall_origin_ns + FLOOR_LAG_NS,
                                              floor_priority(priority)),
                                d / "floor.json", d / "floor.stderr.txt")
        t_cursor = t_open  # the floor is up within a few ms (no imports of note)
        for n, phase in enumerate(phases):
            _sleep_until(t_cursor)
            if phase == "stress" and generator is not None:
                generator.start()
                t_cursor += LOAD_SETTLE_S
                _sleep_until(t_cursor)
            start_ns = time.monotonic_ns()
            mark(f"{phase}_open")
            if cyclictest:
                out = d / f"cyclictest_{phase}.json"
                procs[f"cyclictest_{phase}"] = _start(cyclictest_command(cyclictest, window_s, cpu, out, priority),
                                                      d / f"cyclictest_{phase}.stdout.txt",
                                                      d / f"cyclictest_{phase}.stderr.txt")
            if phase == "stress" and not target:
                # The lockstep flight inside the stress window: to the windows' figures it is more
                # load (SCHED_OTHER, off the executive's CPU), and it costs the suite no time of its own.
                result["lockstep_phases"].append("stress")
                procs["lockstep (stress)"] = _start(pin + hil_run_command("nominal", window_s,
                                                                          d / "lockstep_stress", LOCKSTEP_PORT),
                                                    d / "lockstep_stress.stdout.txt",
                                                    d / "lockstep_stress.stderr.txt")
            if n == len(phases) - 1:  # matplotlib's import (1-3 s) off the reports' critical path
                threading.Thread(target=_import_pyplot, daemon=True).start()
            t_cursor += window_s
            _sleep_until(t_cursor)
            result["windows"][phase] = (start_ns, time.monotonic_ns())
            mark(f"{phase}_close")
        if procs["wall"].poll() is None:
            procs["wall"].send_signal(signal.SIGTERM)  # a clean stop: its summary and log are written
        if generator is not None:  # stress-ng takes seconds to end its workers: not on the critical path
            stopper = threading.Thread(target=generator.stop, daemon=True)
            stopper.start()
        # A quiet lockstep flight after the windows, beside the other flights' tails (not
        # measured): without a stress window (--load none), or in the full suite.
        if not target and (lockstep_quiet or "stress" not in phases):
            result["lockstep_phases"].append("quiet")
            procs["lockstep (quiet)"] = _start(hil_run_command("nominal", window_s, d / "lockstep_quiet",
                                                               LOCKSTEP_QUIET_PORT),
                                               d / "lockstep_quiet.stdout.txt", d / "lockstep_quiet.stderr.txt")
        if "realtime" in procs:
            # Its flight log and the simulator's trace are complete once both summaries are
            # written; `hil run` then scores the flight for seconds, beside the suite's reports.
            rt = procs.pop("realtime")
            _wait_for_files([d / "realtime" / "sim_summary.json", d / "realtime" / "flightsw_summary.json"],
                            rt, 60.0 + SLACK_S)
            result["pending"] = {"realtime": rt}
            mark("realtime_flown")
        for name, proc in procs.items():
            _finish(proc, name, 120.0 + WALL_LEAD_S, errors, ok=(0, 1) if name.startswith("lockstep") else (0,))
            mark(f"{name}_ended")
        if stopper is not None:
            stopper.join(15.0)
            mark("load_stopped")
    finally:
        for proc in procs.values():
            if proc.poll() is None:
                _kill(proc)
        if generator is not None:
            generator.stop()
        if sys.exc_info()[0] is not None:
            for proc in result.get("pending", {}).values():
                _kill(proc)
    result["wall_s"] = time.monotonic() - t0
    return result


def finish_pending(m: dict[str, Any]) -> None:
    """Wait for the processes `run_measurements` left scoring (``m["pending"]``); errors go to ``m["errors"]``.

    Parameters
    ----------
    m : dict
        `run_measurements`' result.
    """
    for name, proc in m.pop("pending", {}).items():
        _finish(proc, name, 120.0, m["errors"], ok=(0, 1))


def _import_pyplot() -> None:
    from hil.timing_report import import_pyplot

    import_pyplot()


def _wait_for_files(paths: list[Path], proc: subprocess.Popen, timeout_s: float) -> None:
    """Until every file in ``paths`` exists, or ``proc`` ended (then its status tells), or the timeout."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and proc.poll() is None and not all(p.is_file() for p in paths):
        time.sleep(0.02)


def _in(times_ns, window: tuple[int, int]):
    return (times_ns >= window[0]) & (times_ns < window[1])


def window_figures(m: dict[str, Any], phase: str) -> dict[str, Any]:
    """The figures and per-cycle arrays of one window, cut from the files of `run_measurements`.

    Parameters
    ----------
    m : dict
        `run_measurements`' result.
    phase : str

    Returns
    -------
    dict
        ``floor`` (as flightsw.timing.sleep_floor prints it, over the window), ``cyclictest``,
        ``wall``, ``realtime``, ``lockstep`` and per-cycle arrays (ns): ``period_error_ns``,
        ``release_s``, ``exec_ns``, ``latency_ns``, ``round_trip_ns``, ``floor_samples_ns``;
        ``errors``: what could not be read.
    """
    import numpy as np

    from flightsw.app.flight_log import read_flight_log

    d: Path = m["dir"]
    win = m["windows"][phase]
    window_s = (win[1] - win[0]) / 1e9
    points = round(window_s / PERIOD_S)
    quarter_ns, half_ns = round(PERIOD_S * 1e9 / 4), round(PERIOD_S * 1e9 / 2)
    errors: list[str] = []
    r: dict[str, Any] = {"phase": phase, "window_s": window_s, "errors": errors,
                         "load": m["load"] if phase == "stress" else None}
    try:
        policy = json.loads((d / "floor.json").read_text())["policy"]
        rows = np.fromfile(d / "floor_samples.bin", dtype="<i8").reshape(-1, 3)
        rows = rows[_in(rows[:, 0], win)]
        err, skipped = rows[:, 1], rows[:, 2]
        p = percentiles_us(err)
        r["floor_samples_ns"] = err
        r["floor"] = {"cycles": int(err.size), "slips": int(skipped.sum() + (err > half_ns).sum()),
                      "stalls": int(skipped.sum() + (err > quarter_ns).sum()),
                      "stall_events": stall_events(err, skipped, quarter_ns), "p50_us": p["p50"],
                      "p99_us": p["p99"], "p999_us": p["p999"], "max_us": p["max"], "policy": policy}
    except (OSError, ValueError, KeyError) as exc:
        errors.append(f"floor: no result ({exc})")
    ct = d / f"cyclictest_{phase}.json"
    if ct.is_file():
        try:
            r["cyclictest"] = read_cyclictest(ct)
        except (OSError, ValueError, KeyError) as exc:
            errors.append(f"cyclictest: unreadable result ({exc})")
    try:
        _, cols = read_flight_log(d / "wall_flight.log")
        sel = _in(cols["release_ns"], win)
        cycle = cols["cycle"][sel]
        pe = cols["period_error_ns"][sel]
        gaps = np.concatenate([[0], np.clip(np.diff(cycle) - 1, 0, None)]) if cycle.size else np.zeros(0)
        skipped = int(gaps.sum())
        r["period_error_ns"] = pe
        r["release_s"] = (cols["release_ns"][sel] - win[0]) / 1e9
        exec_ns = cols["prev_exec_ns"][sel]
        r["exec_ns"] = exec_ns[exec_ns > 0]
        group = json.loads((d / "wall_summary.json").read_text())["executive"]["groups"]["control"]
        r["group_exec_us"] = {k: group["exec_us"][k] for k in ("count", "p50", "p99", "p999", "max")}
        stderr = (d / "wall.stderr.txt").read_text(errors="replace")
        r["wall"] = {"cycles": int(sel.sum()), "cycle_slips": skipped + int((pe > half_ns).sum()),
                     "slip_events": stall_events(pe, gaps, half_ns),
                     "release_points": points,
                     "sched_fifo_refused": any("SCHED_FIFO" in line and "refused" in line
                                               for line in stderr.splitlines())}
    except (OSError, ValueError, KeyError) as exc:
        errors.append(f"flightsw --clock wall: no result ({exc})")
    if m["target"]:
        return r
    try:
        _, cols = read_flight_log(d / "realtime" / "flight.log")
        sel = _in(cols["release_ns"], win)
        lat = cols["latency_ns"][sel]
        r["latency_ns"] = lat[lat >= 0]
        trace = np.load(d / "realtime" / "sim_trace.npz")
        sent = trace["sample_sent_ns"]
        answered = trace["sample_answered"].astype(bool) & _in(sent, win)
        r["round_trip_ns"] = trace["sample_answer_rx_ns"][answered] - sent[answered]
        r["realtime"] = {"samples_sent": int(_in(sent, win).sum()), "answered": int(answered.sum())}
    except (OSError, ValueError, KeyError) as exc:
        errors.append(f"hil run realtime_nominal: no result ({exc})")
    lockstep = d / f"lockstep_{phase}" / "summary.json"
    if phase in m.get("lockstep_phases", ()):
        try:
            ls = json.loads(lockstep.read_text())
            r["lockstep"] = {"real_time_factor": float(ls["results"]["real_time_factor"]),
                             "cycles": int(ls["results"]["flightsw"]["cycles"])}
        except (OSError, ValueError, KeyError, TypeError) as exc:
            errors.append(f"hil run nominal (lockstep): no result ({exc})")
    return r


# ------------------------------------------------------------------------------------ judging
def judge_phase(r: dict[str, Any]) -> tuple[list[Criterion], dict[str, Any]]:
    """The criteria of one measured phase, and its figures table.

    Parameters
    ----------
    r : dict
        `window_figures`' result.

    Returns
    -------
    criteria : list of Criterion
    figures : dict
        Percentiles (µs) of every distribution, the floors' summaries, counts.
    """
    phase = r["phase"]
    floor = r.get("floor", {})
    floor_p99 = float(floor.get("p99_us", 0.0))
    figures: dict[str, Any] = {"floor": dict(floor), "load": r.get("load"), "window_s": r["window_s"]}
    if "cyclictest" in r:
        figures["cyclictest"] = {k: v for k, v in r["cyclictest"].items() if k != "histogram_us"}
    crits: list[Criterion] = []
    if "wall" in r:
        pe = percentiles_us(r["period_error_ns"])
        ex = percentiles_us(r["exec_ns"])
        figures.update(period_error_us=pe, exec_us=ex, wall=r["wall"])
        w = r["wall"]
        crits += [judge_cycles("wall_cycles", phase, w["cycles"] + w["cycle_slips"], w["release_points"]),
                  judge_period_error(phase, pe["p99"], floor_p99),
                  judge_slips(phase, w["slip_events"], int(floor.get("stall_events", 0))),
                  judge_exec_time(phase, ex["p99"], floor_p99)]
    if "latency_ns" in r:
        lat = percentiles_us(r["latency_ns"])
        rt = percentiles_us(r["round_trip_ns"])
        figures.update(latency_us=lat, round_trip_us=rt, realtime=r["realtime"])
        crits += [judge_cycles("realtime_samples", phase, r["realtime"]["answered"],
                               r["realtime"]["samples_sent"]),
                  judge_latency(phase, lat["p99"], floor_p99),
                  judge_round_trip(phase, rt["p99"], floor_p99)]
    if "lockstep" in r:
        figures["lockstep"] = r["lockstep"]
        crits.append(judge_lockstep_rtf(phase, r["lockstep"]["real_time_factor"]))
    return crits, figures


# ------------------------------------------------------------------------------------ the suite
def run_suite(out_dir: Path, *, window_s: float, loads: list[str], target: bool,
              regression: str | None, lockstep_quiet: bool = True, config: str | None = None,
              config_bus: bool = False) -> tuple[int, dict[str, Any]]:
    """Run the phases, judge them, write the reports.

    Parameters
    ----------
    out_dir : Path
    window_s : float
        Seconds of each phase's measurement window.
    loads : list of str
        Phases: ``quiet`` and/or ``stress``.
    target : bool
        No simulator.
    regression : str, optional
        A `REGRESSIONS` key.
    lockstep_quiet : bool
        Also a lockstep flight without load, after the windows (with a stress window, one
        flies inside it in any case).
    config : str, optional
        The flight config of the wall-clock flight software (``--target``: also its CPU and
        priority); default the shipped one.
    config_bus : bool
        Fly it on the config's [bus] rather than on a virtual one.

    Returns
    -------
    status : int
        `EXIT_PASS`, `EXIT_FAIL` or `EXIT_RUN`.
    report : dict
        What timing.json holds.
    """
    from hil.timing_report import write_plots, write_reports

    out_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.monotonic()
    cpu, priority = max(os.sched_getaffinity(0)), PRIORITY
    if target:  # the flight config's own CPU and priority, as it flies
        cpu, priority = target_cpu_priority(config)
    phases, criteria, errors = [], [], []
    print(f"hil timing: {' then '.join(loads)}: {window_s:g} s windows, executive at SCHED_FIFO {priority} "
          f"on CPU {cpu} ...", file=sys.stderr, flush=True)
    try:
        m = run_measurements(out_dir, window_s, loads, target=target, regression=regression, cpu=cpu,
                             lockstep_quiet=lockstep_quiet, priority=priority, config=config,
                             config_bus=config_bus)
    except (SuiteError, OSError) as exc:
        m = {"windows": {}, "errors": [f"could not run: {exc}"]}
    t_measured = time.monotonic()
    for phase in loads:
        if phase not in m["windows"]:
            continue
        r = window_figures(m, phase)
        crits, figures = judge_phase(r)
        phases.append((r, figures))
        criteria += crits
        errors += [f"{phase}: {e}" for e in r["errors"]]
        for c in crits:
            print(f"hil timing: {c.line()}", file=sys.stderr, flush=True)
    if phases and "group_exec_us" in phases[-1][0]:
        # The control group's own time (the pitch loop and every task after it) is the executive's
        # figure over the whole wall-clock run, both windows: no per-cycle record of it exists.
        group = phases[-1][0]["group_exec_us"]
        worst_floor = max(f["floor"].get("p99_us", 0.0) for _, f in phases)
        c = judge_exec_time("run", group["p99"], worst_floor, name="group_exec_p99")
        criteria.append(c)
        print(f"hil timing: {c.line()}", file=sys.stderr, flush=True)
    t_judged = time.monotonic()
    # The plots while the realtime `hil run` still scores its flight (another process).
    plot_files, plot_error = [], None
    try:
        plot_files = write_plots(out_dir, [r for r, _ in phases], {(c.name, c.phase): c.limit for c in criteria})
    except (OSError, ValueError) as exc:
        plot_error = f"plots: {exc}"
    t_plotted = time.monotonic()
    finish_pending(m)
    for _, figures in phases:
        if "realtime" in figures:  # its own verdict, reported (not a criterion)
            figures["realtime"].update(realtime_run_verdict(m["dir"]))
    errors = m["errors"] + errors
    sched_fifo = all(p[1]["floor"].get("policy", "").startswith("SCHED_FIFO") for p in phases)
    passed = bool(criteria) and all(c.passed for c in criteria)
    status = EXIT_RUN if errors or not criteria else (EXIT_PASS if passed else EXIT_FAIL)
    marks = m.get("marks_s", {})
    report = {
        "verdict": {EXIT_PASS: "PASS", EXIT_FAIL: "FAIL", EXIT_RUN: "ERROR"}[status], "exit_status": status,
        "sched_fifo_granted": sched_fifo, "target": target, "regression": regression,
        "window_s": window_s, "wall_s": time.monotonic() - t0, "cpu": cpu,
        "priority": priority, "floor_priority": floor_priority(priority), "config": config,
        "bus": "the config's [bus]" if config_bus else "python-can virtual (nothing on a real bus)",
        "cyclictest": shutil.which("cyclictest"), "stress_ng": shutil.which("stress-ng"),
        "errors": errors, "criteria": [c.to_dict() for c in criteria],
        "phases": {r["phase"]: figures for r, figures in phases},
        "control_group_exec_us": phases[-1][0].get("group_exec_us") if phases else None,
        "windows_monotonic_ns": m["windows"],
        "steps_s": {**marks, "measured": round(t_measured - t0, 3), "judged": round(t_judged - t0, 3),
                    "plotted": round(t_plotted - t0, 3), "scored": round(time.monotonic() - t0, 3)},
    }
    report["breakdown_s"] = wall_breakdown(report["steps_s"], loads)
    try:
        if plot_error:
            raise ValueError(plot_error)
        report["files"] = write_reports(out_dir, report, criteria, [r for r, _ in phases], plots=plot_files)
    except (OSError, ValueError) as exc:
        report["errors"].append(f"reports: {exc}")
        status = EXIT_RUN
    print("hil timing: wall time: " + ", ".join(f"{k} {v:.1f} s" for k, v in report["breakdown_s"].items())
          + f"; reports written at {time.monotonic() - t0:.1f} s", file=sys.stderr, flush=True)
    return status, report


def wall_breakdown(steps_s: dict[str, float], loads: list[str]) -> dict[str, float]:
    """Where the suite's wall time went, from its step marks (s since its start).

    Parameters
    ----------
    steps_s : dict
        `run_suite`'s ``steps_s``.
    loads : list of str
        The phases, in order.

    Returns
    -------
    dict
        ``startup`` (to the first window), one entry per window (``quiet``, ``stress``), ``load
        settle``, ``tail`` (windows closed -> the flights' files written), ``judging``,
        ``plots``, ``scoring wait`` (the realtime run's own scoring past the plots), ``total``.
    """
    out: dict[str, float] = {}
    opened = [steps_s[f"{p}_open"] for p in loads if f"{p}_open" in steps_s]
    if not opened:
        return {"total": steps_s.get("scored", 0.0)}
    out["startup"] = opened[0]
    cursor = opened[0]
    for p in loads:
        if f"{p}_open" in steps_s and f"{p}_close" in steps_s:
            if steps_s[f"{p}_open"] > cursor + 1e-3:
                out["load settle" if p == "stress" else f"before {p}"] = steps_s[f"{p}_open"] - cursor
            out[f"{p} window"] = steps_s[f"{p}_close"] - steps_s[f"{p}_open"]
            cursor = steps_s[f"{p}_close"]
    out["tail"] = steps_s["measured"] - cursor
    out["judging"] = steps_s["judged"] - steps_s["measured"]
    out["plots"] = steps_s["plotted"] - steps_s["judged"]
    out["scoring wait"] = steps_s["scored"] - steps_s["plotted"]
    out["total"] = steps_s["scored"]
    return {k: round(v, 2) for k, v in out.items()}


def realtime_run_verdict(d: Path) -> dict[str, Any]:
    """The realtime ``hil run``'s own verdict (its summary.json), reported beside the criteria.

    Parameters
    ----------
    d : Path
        The raw directory.

    Returns
    -------
    dict
        ``run_passed`` and ``run_errors`` (None and [] when it wrote no summary).
    """
    try:
        rt = json.loads((d / "realtime" / "summary.json").read_text())
    except (OSError, ValueError):
        return {"run_passed": None, "run_errors": ["no summary.json"]}
    return {"run_passed": rt.get("passed"), "run_errors": rt.get("errors", [])}


def target_cpu_priority(config: str | None) -> tuple[int, int]:
    """The CPU and SCHED_FIFO priority the flight config gives the executive.

    Parameters
    ----------
    config : str, optional
        The flight config (default: the shipped one).

    Returns
    -------
    cpu : int
        The last CPU of ``[realtime].cpu_affinity``, else the last CPU this process may use.
    priority : int
        ``[realtime].sched_fifo_priority``.

    Raises
    ------
    ConfigError
        The config does not load.
    """
    from flightsw.app.config import load_flight

    cfg = load_flight(config)
    cpus = list(cfg.realtime.cpu_affinity)
    return (max(cpus) if cpus else max(os.sched_getaffinity(0))), int(cfg.realtime.sched_fifo_priority)


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The ``hil timing`` options.

    Parameters
    ----------
    p : argparse.ArgumentParser
    """
    p.add_argument("--quick", action="store_true",
                   help=f"CI form: {QUICK_WINDOW_S:g} s windows (>= 5000 cycles per criterion), about 2 min "
                        f"(default: {FULL_WINDOW_S:g} s windows)")
    p.add_argument("--out", metavar="DIR", default="out/timing",
                   help="output directory (default out/timing, relative to the working directory)")
    p.add_argument("--load", choices=("none", "stress", "both"), default="both",
                   help="none: the quiet phase only; stress: under load only; both (default): one then the other")
    p.add_argument("--inject-regression", choices=sorted(REGRESSIONS), metavar="KIND",
                   help="fault injection to check that the suite fails: slow-control = every control cycle "
                        "runs 4 ms longer ([debug].stall_control_after_s / stall_cycle_s)")
    p.add_argument("--target", action="store_true",
                   help="on the flight computer: no simulator, no network namespace; the executive (at its "
                        "config's SCHED_FIFO priority and CPU), the bare loop and cyclictest, same verdicts")
    p.add_argument("--config", metavar="FILE",
                   help="--target: the flight config you fly (default: the shipped flight.toml); its "
                        "[realtime] priority and CPU are used, its [bus] only with --config-bus")
    p.add_argument("--config-bus", action="store_true",
                   help="--target: fly the executive on the config's [bus] (the real CAN interface: its "
                        "FIN_CMDs of neutral fins go out at 100 Hz, the servos hold neutral); default a "
                        "python-can virtual bus, nothing on the real bus")
    p.add_argument("--duration", type=float, metavar="S",
                   help="seconds of each measurement window (overrides --quick; short ones are for tests)")


def main(args: argparse.Namespace) -> int:
    """``hil timing``.

    Parameters
    ----------
    args : argparse.Namespace

    Returns
    -------
    int
        0 pass, 1 a criterion failed, 2 a config error, 3 the suite could not run.
    """
    window_s = args.duration if args.duration is not None else (QUICK_WINDOW_S if args.quick else FULL_WINDOW_S)
    if not 0 < window_s <= 3600:
        print(f"hil timing: --duration must be in (0, 3600] s, got {window_s}", file=sys.stderr)
        return EXIT_RUN
    if (args.config or args.config_bus) and not args.target:
        print("hil timing: --config and --config-bus are --target options (the suite's own form flies the "
              "shipped config on a virtual bus)", file=sys.stderr)
        return EXIT_RUN
    config = str(Path(args.config).resolve()) if args.config else None
    if args.target:
        from flightsw.base.errors import ConfigError

        try:
            target_cpu_priority(config)
        except (ConfigError, ValueError) as exc:
            print(f"hil timing: config error: {exc}", file=sys.stderr)
            return EXIT_CONFIG
    # The caller's cwd, before a re-execution (which keeps it anyway): absolute from here on.
    out_dir = Path(args.out).resolve()
    if not args.target:
        from hil.netns import reexec_in_private_netns

        try:
            reexec_in_private_netns()  # the realtime and lockstep flights' udp_multicast bus
        except RuntimeError as exc:
            print(f"hil timing: cannot run: {exc}", file=sys.stderr)
            return EXIT_RUN
    loads = {"none": ["quiet"], "stress": ["stress"], "both": ["quiet", "stress"]}[args.load]
    # SIGTERM (a CI timeout) unwinds like Ctrl-C: the children, each in its own process group, are killed.
    signal.signal(signal.SIGTERM, lambda signum, frame: sys.exit(EXIT_RUN))
    status, report = run_suite(out_dir, window_s=window_s, loads=loads, target=args.target,
                               regression=args.inject_regression, lockstep_quiet=not args.quick,
                               config=config, config_bus=args.config_bus)
    if not report["sched_fifo_granted"]:
        print("hil timing: SCHED_FIFO was not granted here: figures are of SCHED_OTHER (reported, not failed)",
              file=sys.stderr)
    for e in report["errors"]:
        print(f"hil timing: error: {e}", file=sys.stderr)
    n_pass = sum(c["passed"] for c in report["criteria"])
    print(f"hil timing: {report['verdict']} ({n_pass}/{len(report['criteria'])} criteria) in "
          f"{report['wall_s']:.0f} s; reports in {out_dir}")
    return status
