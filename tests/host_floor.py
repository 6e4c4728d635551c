"""The host's own stalls, measured beside a timed test.

A deadline in a test ("answered within 200 ms") judges the software only if
the machine was running it. Two floors, measured in the same window as the
assertion, say how much the host itself took:

- `StallMeter`: a bare 1 ms sleep loop in a thread of the test process; how
  late its wake-ups come is what the host added there (preempted,
  descheduled, a stalled VM).
- `runqueue_wait_s`: how long another process (the one that answers) was
  ready to run and waited for a CPU, from the kernel's schedstat.

A timed assertion allows their sum on top of its budget. A software
regression still fails: the allowance grows only with what the floors saw.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time

#: Late wake-ups below this are noise (the GIL's 5 ms switch interval aside).
NOTED_S = 0.001


class StallMeter:
    """A sleep loop in a daemon thread, noting each wake-up later than ``NOTED_S``.

    Use as a context manager; `stalled_s` gives the lateness seen between two
    ``time.monotonic()`` readings.
    """

    def __init__(self, period_s: float = 0.001) -> None:
        self.period_s = period_s
        self._late: list[tuple[float, float]] = []  # (wake-up time, lateness), appended only
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="stall-meter", daemon=True)

    def _run(self) -> None:
        period = self.period_s
        while not self._stop.is_set():
            due = time.monotonic() + period
            time.sleep(period)
            now = time.monotonic()
            if now - due > NOTED_S:
                self._late.append((now, now - due))

    def __enter__(self) -> StallMeter:
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join()

    def stalled_s(self, start: float, end: float | None = None) -> float:
        """The lateness of the wake-ups whose stall overlaps [start, end] (end: now), summed."""
        end = time.monotonic() if end is None else end
        # A wake-up at t that came ``late`` late stood still over [t - late, t].
        return sum(late for t, late in list(self._late) if start <= t and t - late <= end)


def runqueue_wait_s(pid: int) -> float:
    """Seconds process ``pid`` has spent runnable but waiting for a CPU (its main
    thread; /proc/PID/schedstat), 0 if it is gone or the kernel does not say."""
    try:
        with open(f"/proc/{pid}/schedstat") as f:
            return int(f.read().split()[1]) / 1e9
    except (OSError, IndexError, ValueError):
        return 0.0


def cpu_time_s(pid: int) -> float:
    """User plus system CPU seconds of process ``pid`` so far (/proc/PID/stat)."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


#: Voluntary context switches that show a sleep loop running, where /proc/PID/wchan says nothing.
LOOP_SLEEPS = 20


def _in_sleep_loop(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/wchan") as f:
            if "nanosleep" in f.read():
                return True
        with open(f"/proc/{pid}/status") as f:
            fields = dict(line.split(":", 1) for line in f if ":" in line)
        return int(fields["voluntary_ctxt_switches"]) >= LOOP_SLEEPS
    except (OSError, KeyError, ValueError):
        return False


class MachineFloor:
    """`flightsw.timing.sleep_floor` on every CPU at once, beside a run of the flight
    software: the machine's own stalls in that window, whichever CPU they hit.

    Use as a context manager around the run; `running` says when the loops
    have started (the window begins); `result` sums the CPUs' slips and
    stalls and takes the worst percentiles.
    """

    def __init__(self, duration_s: float, priority: int = 80) -> None:
        self._procs = [subprocess.Popen(
            [sys.executable, "-m", "flightsw.timing.sleep_floor", "--duration", str(duration_s),
             "--priority", str(priority), "--cpu", str(cpu), "--json"],
            stdout=subprocess.PIPE, text=True) for cpu in sorted(os.sched_getaffinity(0))]
        self._result: dict | None = None

    def __enter__(self) -> MachineFloor:
        return self

    def running(self) -> bool:
        """Whether every CPU's loop has begun (or already ended): its process seen asleep in
        the clock's wait, the first sleep it makes, or, where the kernel hides that,
        `LOOP_SLEEPS` sleeps made (start-up makes a handful)."""
        return all(p.poll() is not None or _in_sleep_loop(p.pid) for p in self._procs)

    def __exit__(self, *exc) -> None:
        results = [json.loads(p.communicate(timeout=600)[0]) for p in self._procs]
        self._result = {key: (sum if key in ("cycles", "slips", "stalls", "long_stalls") else max)(
            r[key] for r in results) for key in results[0] if key != "policy"}
        self._result["policy"] = results[0]["policy"]

    @property
    def result(self) -> dict:
        assert self._result is not None, "the floor is read after its window"
        return self._result
