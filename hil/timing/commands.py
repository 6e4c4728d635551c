"""The timing suite's command lines, and the CPU and SCHED_FIFO priorities they run at.

What each measured process is: ``flightsw run --clock wall`` (the executive on
its own), the bare loop of ``flightsw.timing.sleep_floor`` (the floor),
``cyclictest`` and ``hil run SCENARIO``. Pure functions of their arguments;
`hil.timing.measure` starts them.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

__all__ = ["PRIORITY", "FLOOR_PRIORITY", "FLOOR_LAG_NS", "PERIOD_S", "REGRESSIONS", "floor_priority",
           "flightsw_wall_command", "floor_command", "cyclictest_command", "hil_run_command",
           "target_cpu_priority"]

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
#: The floor's releases this long after the executive's (its grid, phase-locked):
#: a host stall that makes the executive later than T_s/2 then covers the
#: floor's release too, and makes it later than T_s/2 - 1 ms > T_s/4. A floor at
#: a free phase samples a stall shorter than T_s only with probability D/T_s.
FLOOR_LAG_NS = 1_000_000
#: The control period T_s, s (100 Hz).
PERIOD_S = 0.01
#: --inject-regression KIND -> flightsw --set options ([debug], flightsw.app.debug_stall):
#: every control cycle from 1 s on sleeps 4 ms more (a control task running long).
REGRESSIONS = {
    "slow-control": ["debug.stall_control_after_s=1.0", "debug.stall_cycle_s=0.004"],
}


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
