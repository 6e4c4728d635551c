"""CPU and memory load on the test machine during a SIL run ([faults.load]): stress-ng, started on cue.

The flight software must keep its period, and the vehicle its attitude, while
other work competes for the processor and the memory. ``hil run`` starts
``stress-ng`` (Debian package ``stress-ng``) once the simulated flight reaches
``start_s`` (the simulator's progress reports, every 0.2 s of wall time) and
lets it run ``duration_s`` of wall time; in real time the two are the same
clock. It loads the whole machine, so both the flight software and the
simulator feel it: the simulator stands for hardware that would not, which is
why a load scenario runs it under SCHED_FIFO ([sim].sched_fifo_priority).

The load is stress-ng's: ``cpu_workers`` busy loops at ``cpu_load_percent``
each, ``vm_workers`` that keep writing ``vm_bytes`` of memory (page faults,
cache and TLB pressure). ``stress-ng`` missing is a clear error, never a run
without its fault.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
from dataclasses import dataclass
from typing import Any

from flightsw.base.schema import ConfigError, spec

__all__ = ["LoadSection", "LoadGenerator", "stress_command", "STRESS_NG"]

STRESS_NG = "stress-ng"


@dataclass(frozen=True)
class LoadSection:
    """[faults.load]: stress-ng load on the machine running the flight software and the simulator."""

    start_s: float = spec(ge=0.0, default=2.0, doc="simulated time the load starts")
    duration_s: float = spec(gt=0.0, le=3600.0, default=5.0, doc="how long it lasts, s (wall time)")
    cpu_workers: int = spec(ge=0, le=64, default=2, doc="stress-ng --cpu: busy-loop workers")
    cpu_load_percent: int = spec(ge=1, le=100, default=100, doc="stress-ng --cpu-load of each")
    vm_workers: int = spec(ge=0, le=64, default=1, doc="stress-ng --vm: workers writing memory")
    vm_bytes_mib: int = spec(ge=1, le=65536, default=256, doc="stress-ng --vm-bytes of each, MiB")


def stress_command(load: LoadSection, executable: str = STRESS_NG) -> list[str]:
    """The stress-ng command line for ``load``.

    Parameters
    ----------
    load : LoadSection
        What to run.
    executable : str
        stress-ng's path.

    Returns
    -------
    list of str
        argv; stress-ng ends by itself after ``duration_s`` (``--timeout``).

    Raises
    ------
    ConfigError
        When the section asks for no load at all.
    """
    if load.cpu_workers == 0 and load.vm_workers == 0:
        raise ConfigError("[faults.load]: cpu_workers and vm_workers are both 0: no load")
    cmd = [executable, "--timeout", f"{load.duration_s:g}s", "--quiet"]
    if load.cpu_workers:
        cmd += ["--cpu", str(load.cpu_workers), "--cpu-load", str(load.cpu_load_percent)]
    if load.vm_workers:
        cmd += ["--vm", str(load.vm_workers), "--vm-bytes", f"{load.vm_bytes_mib}M"]
    return cmd


class LoadGenerator:
    """Starts stress-ng when the simulated flight reaches ``start_s``; stops it at the end of the run.

    Parameters
    ----------
    load : LoadSection
        The scenario's [faults.load].

    Raises
    ------
    ConfigError
        stress-ng is not installed.
    """

    def __init__(self, load: LoadSection) -> None:
        exe = shutil.which(STRESS_NG)
        if exe is None:
            raise ConfigError("[faults.load] needs stress-ng, which is not installed "
                              "(Debian: apt-get install stress-ng)")
        self.load = load
        self.command = stress_command(load, exe)
        self._proc: subprocess.Popen | None = None
        self.started_at_sim_s: float | None = None
        self.status: int | None = None

    def poll(self, sim_time_s: float) -> None:
        """Start the load once ``sim_time_s`` reached ``start_s`` (call it as progress comes in).

        Parameters
        ----------
        sim_time_s : float
            The simulated flight's time, s.
        """
        if self._proc is None and sim_time_s >= self.load.start_s:
            self.started_at_sim_s = sim_time_s
            self._proc = subprocess.Popen(self.command, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                          stderr=subprocess.DEVNULL, start_new_session=True)

    def stop(self) -> None:
        """End stress-ng (and its workers) if it still runs."""
        proc = self._proc
        if proc is None:
            return
        if proc.poll() is None:
            # Its own session (start_new_session): the signal reaches every worker it forked.
            os.killpg(proc.pid, signal.SIGTERM)
            try:
                proc.wait(10.0)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
        self.status = proc.returncode

    def facts(self) -> dict[str, Any]:
        """What was run, for the run's summary.

        Returns
        -------
        dict
            ``command``, ``started_at_sim_s`` (None: the flight never got there), ``status``.
        """
        return {"command": self.command, "started_at_sim_s": self.started_at_sim_s, "status": self.status}
